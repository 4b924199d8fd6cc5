"""A recorder killed under `rwm launch`, and the one the launcher starts in its place: the
actor resends what the first never confirmed, so the folder can hold a batch twice (once in
the killed recorder's file, once in the next), and `rwm_client.log.read` returns every batch
of the actor exactly once, with no seq missing."""

import os
import signal
import subprocess
import time

from conftest import free_port, stop, wait

from rwm_client import log


def recorder_pids(run_dir):
    """Pids of the `rwm record` processes whose command line names `run_dir`."""
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                argv = f.read().split(b"\0")
        except OSError:
            continue
        if len(argv) > 1 and argv[1] == b"record" and any(str(run_dir).encode() in a for a in argv):
            pids.append(int(entry))
    return pids


def test_after_a_recorder_kill_the_python_reader_returns_every_batch_once(rwm_bin, tmp_path):
    port = free_port()
    run_dir = tmp_path / "run"
    log_path = tmp_path / "launch.log"
    with open(log_path, "w") as log_file:
        # The data plane alone, the actor flat out: batches keep coming while the recorder dies.
        launcher = subprocess.Popen(
            [rwm_bin, "launch", "--ingest-only", "--imaginers", "0", "--realtime", "false", "--listen",
             f"tcp/127.0.0.1:{port}", "--cluster", f"kill-{port}", "--duration", "120", "--run-dir", str(run_dir)],
            stdout=log_file, stderr=subprocess.STDOUT,
        )
        try:
            mcap_dir = run_dir / "mcap"
            wait("a recording with data", lambda: any(os.path.getsize(p) > 0 for p in log.files(str(mcap_dir))), 90, launcher)
            first = wait("the recorder", lambda: recorder_pids(run_dir), 30, launcher)
            # Let it write (and confirm) for a moment, then kill it mid-stream.
            time.sleep(2.0)
            os.kill(first[0], signal.SIGKILL)
            second = wait("the next recorder", lambda: [p for p in recorder_pids(run_dir) if p not in first], 60, launcher)
            assert second, "the launcher started another recorder"
            # The actor resends what the killed one never confirmed; the next records it.
            time.sleep(8.0)
        finally:
            stop(launcher)
    assert launcher.returncode == 0, log_path.read_text()[-3000:]

    specs, batches = log.read(str(run_dir / "mcap"))
    assert len(log.files(str(run_dir / "mcap"))) >= 2, "the killed recorder's file and the next one's"
    actors = {b["actor_id"] for b in batches}
    spec_actors = {spec["actor_id"] for spec in specs.values()}
    assert actors and actors <= spec_actors, (actors, spec_actors)
    for actor in actors:
        keys = [(b["epoch"], b["seq"]) for b in batches if b["actor_id"] == actor]
        assert len(keys) == len(set(keys)), f"{actor}: a batch returned twice"
        for epoch in {e for e, _ in keys}:
            seqs = sorted(s for e, s in keys if e == epoch)
            assert seqs == list(range(len(seqs))), f"{actor} epoch {epoch}: seqs {seqs[:5]}... are not 0..{len(seqs) - 1}"
