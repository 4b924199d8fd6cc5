"""A real full disk under the recorder of an `rwm launch` cluster, read back in Python.

The recording folder is on a small tmpfs that a filler file leaves a few KiB of. The
recorder fills it, says so and holds (confirming nothing more, so the actor keeps its
batches); a few seconds later the filler goes and the recorder writes again. Afterwards
every file of the folder must read to its end with the `mcap` package's readers, the
seeking one (through the summary) and the streaming one (record by record), and with
`rwm_client.log.read`, without an error or a truncation warning; no file may be empty; and
every batch the actor sent must be in the folder exactly once by (actor, epoch, seq). The
Rust side of this is tests/faults.rs `a_full_disk_holds_the_batches_until_space_is_back`.
Mounting needs root (CAP_SYS_ADMIN): without it the test is skipped, saying why.
"""

import collections
import json
import os
import subprocess
import time
import warnings

import pytest
from conftest import free_port, stop, wait
from mcap.reader import NonSeekingReader, SeekingReader

from rwm_client import log, wire

# The tmpfs, and what the filler leaves free on it: a few seconds of the actor's batches.
DISK_KIB = 4096
LEFT_KIB = 48

# One actor of 16 pendulums at real time, 4 steps a batch (800 transitions/s, as the Rust
# test), the learner only ingesting, no imaginers; the recorder flushes every 200 ms.
CONFIG = """
[actors]
envs = 16
steps_per_batch = 4

[recorder]
flush_ms = 200
"""


@pytest.fixture
def small_disk(tmp_path):
    """A DISK_KIB tmpfs mounted at tmp_path/disk, unmounted afterwards; skips without the right to mount."""
    disk = tmp_path / "disk"
    disk.mkdir()
    try:
        mounted = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={DISK_KIB}k", "tmpfs", str(disk)], capture_output=True, text=True
        )
    except FileNotFoundError:
        pytest.skip("no `mount` command to make a small tmpfs with")
    if mounted.returncode != 0:
        pytest.skip(f"mounting a tmpfs is not permitted here (needs root): {mounted.stderr.strip()}")
    try:
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)


def free_bytes(path):
    s = os.statvfs(path)
    return s.f_bavail * s.f_frsize


def last_json(text):
    """The last JSON object among the lines of `text` (a process's summary)."""
    for line in reversed(text.splitlines()):
        try:
            value = json.loads(line)
        except ValueError:
            continue
        if isinstance(value, dict):
            return value
    raise AssertionError(f"no JSON summary in:\n{text[-3000:]}")


def read_text(path):
    return path.read_text(errors="replace") if path.exists() else ""


def test_after_a_full_disk_every_file_reads_in_python_and_holds_each_batch_once(rwm_bin, tmp_path, small_disk):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    # The run folder stays on the real disk (its logs must go on); its recording folder is the tmpfs.
    (small_disk / "mcap").mkdir()
    os.symlink(small_disk / "mcap", run_dir / "mcap")
    filler = small_disk / "filler"
    with open(filler, "wb") as f:
        f.write(b"\0" * (free_bytes(small_disk) - LEFT_KIB * 1024))
    config = tmp_path / "cluster.toml"
    config.write_text(CONFIG)
    recorder_log = run_dir / "logs" / "recorder.log"
    port = free_port()
    started = time.monotonic()
    with open(tmp_path / "launch.log", "w") as launch_log:
        launcher = subprocess.Popen(
            [rwm_bin, "launch", "--config", str(config), "--ingest-only", "--imaginers", "0", "--listen",
             f"tcp/127.0.0.1:{port}", "--cluster", f"fulldisk-{port}", "--duration", "120", "--run-dir", str(run_dir)],
            stdout=launch_log, stderr=subprocess.STDOUT,
        )
        try:
            wait("the recorder to hold on the full disk", lambda: "cannot write the recording" in read_text(recorder_log), 90, launcher)
            held_at = time.monotonic()
            # Some seconds with the disk full: the actor goes on and keeps what is not confirmed.
            time.sleep(4.0)
            assert launcher.poll() is None, "the cluster runs on while the disk is full"
            filler.unlink()
            wait("the recorder to write again", lambda: "writing again after holding" in read_text(recorder_log), 30, launcher)
            # The actor resends what was not confirmed; then more batches on the freed disk.
            time.sleep(4.0)
        finally:
            stop(launcher)
    launch_out = read_text(tmp_path / "launch.log")
    assert launcher.returncode == 0, launch_out[-3000:]
    print(f"held {held_at - started:.1f} s after the start; the run took {time.monotonic() - started:.1f} s")

    recorder = last_json(read_text(recorder_log))
    actor = last_json(read_text(run_dir / "logs" / "actor-0.log"))
    assert recorder["write_failures"] >= 1, recorder
    assert actor["recorder_confirmed"] is True, actor

    folder = small_disk / "mcap"
    names = sorted(os.listdir(folder))
    sizes = {n: os.path.getsize(folder / n) for n in names}
    assert len(names) >= 2, f"the file held on the full disk and the one after it: {sizes}"
    assert all(n.endswith(".mcap") for n in names), f"only MCAP files in the recording folder: {sizes}"
    assert all(size > 0 for size in sizes.values()), f"an empty file is left: {sizes}"

    copies, summaries = collections.Counter(), {}
    for name in names:
        path = folder / name
        with open(path, "rb") as f:
            streamed = [m.data for s, _, m in NonSeekingReader(f).iter_messages(log_time_order=False) if s.name == "rwm.v1.TransitionBatch"]
        # The seeking reader goes through the summary's chunk index where there is one (a file
        # cut back on the full disk ends without one, which MCAP allows, and is read in order).
        with open(path, "rb") as f:
            reader = SeekingReader(f)
            summaries[name] = reader.get_summary() is not None
            indexed = [m.data for s, _, m in reader.iter_messages(log_time_order=False) if s.name == "rwm.v1.TransitionBatch"]
        assert streamed == indexed, f"{name}: the two readers disagree"
        for data in streamed:
            copies[log.batch_key(wire.decode("TransitionBatch", data))] += 1
    print(f"files (bytes, with a summary): { {n: (sizes[n], summaries[n]) for n in names} }")
    assert summaries[names[-1]], f"the file finished at the stop has a summary: {summaries}"
    twice = [k for k, n in copies.items() if n > 1]
    assert not twice, f"batches in the folder more than once: {twice[:5]}"
    by_epoch = collections.defaultdict(list)
    for actor_id, epoch, seq in copies:
        by_epoch[(actor_id, epoch)].append(seq)
    assert list(by_epoch) and all(a == "actor-0" for a, _ in by_epoch), list(by_epoch)
    assert len(by_epoch) == 1, "one actor process, one epoch"
    (seqs,) = by_epoch.values()
    assert sorted(seqs) == list(range(actor["batches_sent"])), f"every batch sent, once: {actor}"

    # rwm's Python reader: no error, no file read short, the same batches.
    with warnings.catch_warnings():
        warnings.simplefilter("error", log.TruncatedRecording)
        specs, batches = log.read(str(run_dir / "mcap"), keep_repeats=True)
    assert sorted(log.batch_key(b) for b in batches) == sorted(copies), "rwm_client reads what the mcap package reads"
    assert any(spec["actor_id"] == "actor-0" for spec in specs.values())
    assert sum(b["count"] for b in batches) == recorder["transitions"], recorder
