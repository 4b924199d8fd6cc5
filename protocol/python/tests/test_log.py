"""rwm_client.log.read against MCAP files laid out as the recorder writes them: a batch
recorded twice comes back once, as rwm's own reader keeps it (protocol/src/log/reader.rs)."""

import numpy as np
import pytest
from conftest import RECORDER_LAYOUT, RecorderLikeFile, recording_layout

from rwm_client import log
from rwm_client import spec as specs
from rwm_client import wire

T0 = 1_797_000_000 * 10**9  # log times: ns since the Unix epoch, as the recorder's
E1, E2 = T0 - 10**9, T0 + 50 * 10**9  # an actor's first epoch, and the epoch after its restart


def spec_of(actor_id):
    return {
        "protocol_version": wire.PROTOCOL_VERSION, "actor_id": actor_id, "robot": "pendulum", "task": "pendulum_swingup",
        "urdf_digest": "ab" * 32, "dt": 0.02, "substeps": 4,
        "observation": specs.layout(("q", 2, "rad")), "action": specs.layout(("a", 1, "1")),
        "privileged": specs.layout(("tip", 1, "m")), "policy_observation": specs.layout(("q", 2, "rad"), ("last", 1, "1")),
        "num_envs": 2, "episode_steps": 500, "command": specs.layout(),
    }


def batch(actor_id, epoch, seq, resent=False):
    """Two transitions whose values name the batch, so a kept copy shows which one it is."""
    mark = float(seq + (1000 if epoch == E2 else 0) + (2000 if actor_id == "b" else 0))
    return {
        "protocol_version": wire.PROTOCOL_VERSION, "actor_id": actor_id, "seq": seq, "epoch": epoch,
        "spec_digest": specs.spec_digest(spec_of(actor_id)), "count": 2, "sent_unix_ns": epoch + seq * 10**6,
        "env": [0, 1], "episode": [0, 0], "step": [seq, seq], "obs": np.full(4, mark, np.float32),
        "action": np.zeros(2, np.float32), "reward": np.full(2, mark, np.float32), "next_obs": np.full(4, mark, np.float32),
        "next_privileged": np.zeros(2, np.float32), "terminated": [False, False], "truncated": [False, False],
        "acked": 0 if not resent else seq, "resent": resent,
    }


def key(b):
    """A batch's identity, written out here rather than taken from the code under test."""
    return (b["actor_id"], b["epoch"], b["seq"])


def topic(actor_id, what):
    return f"rwm/lab/actor/{actor_id}/{what}"


def test_a_batch_recorded_twice_is_read_once_as_its_first_copy(tmp_path):
    # The first recorder's file (first in name order): it wrote and flushed batches 0-2 of
    # actor a, and was killed while writing the chunk of batch 3, before confirming 2 or 3.
    killed = tmp_path / "mcap" / "rwm-1797000000-100-0000.mcap"
    killed.parent.mkdir()
    f = RecorderLikeFile(killed)
    f.spec(topic("a", "spec"), spec_of("a"), T0)
    for seq in range(3):
        f.batch(topic("a", "transitions"), batch("a", E1, seq), T0 + seq + 1)
        flushed = f.flush()
    f.batch(topic("a", "transitions"), batch("a", E1, 3), T0 + 4)
    whole = f.flush()
    f.abandon()
    assert whole > flushed + 40
    killed.write_bytes(killed.read_bytes()[: flushed + 40])  # batch 3's chunk cut off 40 bytes in

    # The next recorder's file: each file starts with the specs; actor a resends 2 and 3
    # (2 is now in both files) and goes on; then a restarts (a new epoch numbers from 0
    # again) and actor b, with the same epoch and seq as a's batch 0, begins.
    later = tmp_path / "mcap" / "rwm-1797000060-200-0000.mcap"
    f = RecorderLikeFile(later)
    f.spec(topic("a", "spec"), spec_of("a"), T0 + 100)
    f.spec(topic("b", "spec"), spec_of("b"), T0 + 100)
    f.batch(topic("a", "transitions"), batch("a", E1, 2, resent=True), T0 + 101)
    f.batch(topic("a", "transitions"), batch("a", E1, 3, resent=True), T0 + 102)
    f.batch(topic("a", "transitions"), batch("a", E1, 4), T0 + 103)
    f.batch(topic("a", "transitions"), batch("a", E2, 0), T0 + 104)
    f.batch(topic("b", "transitions"), batch("b", E1, 0), T0 + 105)
    f.finish()
    assert recording_layout(later) == RECORDER_LAYOUT, "the test's file is not laid out as the recorder's"

    every = [(key(b), b["resent"]) for b in read_warning_once(tmp_path / "mcap", killed, keep_repeats=True)[1]]
    assert every.count((("a", E1, 2), False)) == 1 and every.count((("a", E1, 2), True)) == 1, f"batch 2 is not in both files: {every}"

    spec_by_topic, batches = read_warning_once(tmp_path / "mcap", killed)
    assert set(spec_by_topic) == {topic("a", "spec"), topic("b", "spec")}
    keys = [key(b) for b in batches]
    assert keys == [("a", E1, 0), ("a", E1, 1), ("a", E1, 2), ("a", E1, 3), ("a", E1, 4), ("a", E2, 0), ("b", E1, 0)], keys
    kept = batches[2]
    assert (kept["resent"], kept["log_time_ns"]) == (False, T0 + 3), "not the first copy (the killed recorder's) of batch 2"
    assert batches[3]["resent"] and batches[3]["log_time_ns"] == T0 + 102, "batch 3 is the resend that filled the hole"
    for b in batches:
        want = batch(b["actor_id"], b["epoch"], b["seq"], b["resent"])
        assert np.array_equal(b["obs"], want["obs"]) and b["count"] == 2, key(b)


def read_warning_once(path, truncated, **kw):
    """log.read(path, **kw), which must warn once, naming the file cut short."""
    with pytest.warns(log.TruncatedRecording) as caught:
        out = log.read(str(path), **kw)
    assert [str(truncated) in str(w.message) for w in caught] == [True], [str(w.message) for w in caught]
    return out
