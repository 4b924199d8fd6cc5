"""The Python client against real rwm processes on loopback.

A MuJoCo pendulum written in Python (examples/mujoco_pendulum.py) attaches to a real
`rwm launch` cluster: its spec must be accepted, every batch recorded to MCAP without a
gap, its transitions trained on by the learner, and a second Python actor must take up the
cluster's policy and run it in numpy. Then an exported quadruped policy must give rwm's own
actions outside rwm.
"""

import json
import os
import subprocess

import numpy as np
from conftest import free_port, stop, wait
from mcap.reader import make_reader

import mujoco_pendulum
from rwm_client import log
from rwm_client import spec as specs
from rwm_client import wire
from rwm_client.cluster import Cluster

YEAR_2020_NS = 1_577_836_800 * 10**9


def test_a_mujoco_actor_in_python_is_recorded_and_trained_on_and_runs_the_clusters_policy(rwm_bin, tmp_path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    run_dir = tmp_path / "run"
    log_file = open(tmp_path / "launch.log", "w")
    launcher = subprocess.Popen(
        [rwm_bin, "launch", "--actors", "0", "--imaginers", "1", "--listen", endpoint, "--duration", "300", "--run-dir", str(run_dir)],
        stdout=log_file, stderr=subprocess.STDOUT,
    )
    try:
        with Cluster(endpoint) as c:
            cluster_spec = wait("the cluster's spec", lambda: c.spec(timeout=1.0), 90, launcher)
            raw = [r.ok.payload.to_bytes() for r in c.session.get(c.keys.cluster_spec(), timeout=2.0) if r.ok]
            assert wire.encode("RobotSpec", cluster_spec) == raw[0], "re-encoding the learner's spec changes its bytes"
            ours = mujoco_pendulum.pendulum_spec(mujoco_pendulum.URDF, 8)
            assert specs.mismatch(cluster_spec, ours) is None
            board, _sub = c.latest_metrics()

            first = mujoco_pendulum.run(endpoint, "default", "py-0", envs=8, steps=1500, steps_per_batch=25, seed=1)
            assert first["recorder_confirmed"] and first["transitions_sent"] == 12000, first
            assert first["spec_digest"] == specs.spec_digest(cluster_spec)

            def learner():
                return next((m for (role, _), m in list(board.items()) if role == "learner"), None)

            trained = wait(
                "the learner to ingest the Python actor's transitions, train on them and publish a policy",
                lambda: (m := learner()) is not None
                and m["scalars"].get("learner/transitions", 0) >= 12000
                and m["scalars"].get("learner/model_steps", 0) > 0
                and m["scalars"].get("learner/policy_version", 0) >= 1
                and m,
                120, launcher,
            )
            assert trained["scalars"]["learner/transitions"] == 12000, "the learner heard only the Python actor"

            second = mujoco_pendulum.run(endpoint, "default", "py-1", envs=4, steps=200, steps_per_batch=25, seed=2, wait_policy_s=60)
            assert second["recorder_confirmed"], second
            assert second["policy_version"] >= 1 and second["policy_steps"] > 0, second
    finally:
        try:
            stop(launcher)
        finally:
            log_file.close()
    assert launcher.returncode == 0, open(tmp_path / "launch.log").read()[-3000:]

    spec_by_topic, batches = log.read(str(run_dir / "mcap"))
    assert {"rwm/default/actor/py-0/spec", "rwm/default/actor/py-1/spec"} <= set(spec_by_topic)
    for actor, sent in (("py-0", first), ("py-1", second)):
        mine = [b for b in batches if b["actor_id"] == actor]
        assert [b["seq"] for b in mine] == list(range(sent["batches_sent"])), f"{actor}: a gap or a duplicate"
        assert sum(b["count"] for b in mine) == sent["transitions_sent"]
    followed = [b for b in batches if b["actor_id"] == "py-1" and b["policy_version"] > 0]
    assert followed, "no batch of the second actor names the cluster's policy"
    for name in log.files(str(run_dir / "mcap")):
        with open(name, "rb") as f:
            stats = make_reader(f).get_summary().statistics
        assert stats.message_start_time > YEAR_2020_NS, f"{name} starts at {stats.message_start_time} ns (1970?)"


def test_an_exported_quadruped_policy_gives_rwms_actions_without_rwm(rwm_bin, tmp_path):
    trained = tmp_path / "mf"
    subprocess.run(
        [rwm_bin, "train-model-free", "--robot", "anymal", "--iterations", "3", "--envs", "16", "--save", str(trained)],
        check=True, capture_output=True,
    )
    out = tmp_path / "export"
    done = subprocess.run(
        [rwm_bin, "export", "--policy", str(trained), "--robot", "anymal", "--out", str(out)],
        check=True, capture_output=True, text=True,
    )
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert (summary["obs_dim"], summary["act_dim"]) == (48, 12)
    assert sorted(os.listdir(out)) == ["policy.json", "policy.onnx", "policy.py", "policy.safetensors"]
    # The exported folder alone, with numpy: no rwm_client on the path.
    check = subprocess.run(
        ["python3" if not os.environ.get("RWM_PYTHON") else os.environ["RWM_PYTHON"], str(out / "policy.py"), str(out)],
        capture_output=True, text=True, cwd=tmp_path, env={"PATH": os.environ["PATH"]},
    )
    assert check.returncode == 0, check.stdout + check.stderr
    result = json.loads(check.stdout)
    assert result["passed"] and result["max_abs_error"] <= 1e-4, result
    meta = json.loads((out / "policy.json").read_text())
    assert meta["robot"] == "anymal" and len(meta["self_test"]["observations"]) == 64
    assert np.asarray(meta["self_test"]["actions"]).shape == (64, 12)
