"""The launcher's record of the metrics stream, read back with TensorBoard's own reader.

A short `rwm launch` runs while this test listens to the same metrics stream over zenoh.
Every report it heard must then be in the run folder twice: in `metrics.jsonl` with the
same values, and in the TensorBoard event files of `tb/` (hand-written by rwm, without
TensorFlow or a protobuf library) under the tag `<role>/<id>/<metric>`, at the report's
step and wall time, with the value as TensorBoard's 32-bit float.
"""

import glob
import json
import signal
import subprocess

import numpy as np
from conftest import free_port
from tensorboard.backend.event_processing import event_accumulator, event_file_loader

from rwm_client.cluster import Cluster


def role_and_id(key):
    # rwm/<cluster>/metrics/<role>/<id>
    parts = key.split("/")
    return parts[3], parts[4]


def test_every_report_heard_on_the_stream_is_in_metrics_jsonl_and_in_tensorboard(rwm_bin, tmp_path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    cluster = f"tb-{port}"
    run_dir = tmp_path / "run"
    log_path = tmp_path / "launch.log"
    heard = []
    with open(log_path, "w") as log_file:
        launcher = subprocess.Popen(
            [rwm_bin, "launch", "--listen", endpoint, "--cluster", cluster, "--actors", "1", "--ingest-only",
             "--duration", "8", "--run-dir", str(run_dir)],
            stdout=log_file, stderr=subprocess.STDOUT,
        )
        try:
            with Cluster(endpoint, cluster=cluster) as c:
                _sub = c.subscribe_metrics(heard.append)
                launcher.wait(timeout=120)
        finally:
            if launcher.poll() is None:
                launcher.send_signal(signal.SIGINT)
                launcher.wait(timeout=60)
    assert launcher.returncode == 0, open(log_path).read()[-3000:]
    assert {role_and_id(m["key"])[0] for m in heard} >= {"actor", "learner", "recorder"}, heard[:3]

    # metrics.jsonl: every report heard, with the same values (float64, exactly).
    lines = [json.loads(line) for line in open(run_dir / "metrics.jsonl")]
    by_report = {(ln["role"], ln["id"], ln["step"], ln["unix_ms"]): ln["scalars"] for ln in lines}
    for m in heard:
        role, ident = role_and_id(m["key"])
        assert by_report.get((role, ident, m["step"], m["unix_ms"])) == m["scalars"], m

    # The event files, as TensorBoard reads them: one file, opened by its version event.
    files = glob.glob(str(run_dir / "tb" / "events.out.tfevents.*"))
    assert len(files) == 1, files
    loader = getattr(event_file_loader, "LegacyEventFileLoader", event_file_loader.EventFileLoader)
    events = list(loader(files[0]).Load())
    assert events[0].file_version == "brain.Event:2"
    assert len(events) == 1 + sum(len(s) for s in by_report.values()), "one event per scalar of every report"

    acc = event_accumulator.EventAccumulator(str(run_dir / "tb"), size_guidance={event_accumulator.SCALARS: 0})
    acc.Reload()
    tensorboard = {}
    for tag in acc.Tags()["scalars"]:
        for e in acc.Scalars(tag):
            tensorboard[(tag, e.step, e.wall_time)] = e.value
    assert len(tensorboard) == len(events) - 1, "two events with one tag, step and time"
    for m in heard:
        role, ident = role_and_id(m["key"])
        for name, value in m["scalars"].items():
            key = (f"{role}/{ident}/{name}", m["step"], m["unix_ms"] / 1000)
            assert key in tensorboard, f"{key} is not in the event files"
            assert tensorboard[key] == float(np.float32(value)), (key, tensorboard[key], value)
    assert "learner/learner/learner/transitions" in acc.Tags()["scalars"]
    assert max(e.value for e in acc.Scalars("recorder/recorder/recorder/transitions")) > 0
