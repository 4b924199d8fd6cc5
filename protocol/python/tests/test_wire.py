"""The codec, the digest rule and the numpy policy, without a cluster."""

import json
import struct

import numpy as np
import pytest

from rwm_client import spec as specs
from rwm_client import wire
from rwm_client.policy import Policy, PolicyError, read_safetensors


def pendulum_like(actor_id="a", envs=1):
    return {
        "protocol_version": wire.PROTOCOL_VERSION,
        "actor_id": actor_id,
        "robot": "pendulum",
        "task": "pendulum_swingup",
        "urdf_digest": "ab" * 32,
        "dt": 0.02,
        "substeps": 4,
        "observation": specs.layout(("q", 2, "rad"), ("qd", 1, "rad/s")),
        "action": specs.layout(("target", 1, "1")),
        "privileged": specs.layout(("tip", 1, "m"), ("contact", 1, "1")),
        "policy_observation": specs.layout(("q", 2, "rad"), ("qd", 1, "rad/s"), ("last", 1, "1")),
        "num_envs": envs,
        "episode_steps": 500,
        "contact_indices": [1],
        "command": specs.layout(),
    }


def test_a_batch_survives_the_round_trip_with_every_column():
    n = 3
    batch = {
        "protocol_version": 1, "actor_id": "a0", "seq": 2**40 + 5, "spec_digest": "d" * 64, "policy_version": 7,
        "count": n, "sent_unix_ns": 1_797_000_000_000_000_000,
        "env": np.array([0, 1, 300], np.uint32), "episode": np.array([0, 2**33, 5], np.uint64),
        "step": np.array([0, 1, 499], np.uint32), "obs": np.arange(9, dtype=np.float32) - 4.5,
        "action": np.array([1, -1, 0.5], np.float32), "reward": np.array([0.1, -0.2, 0], np.float32),
        "next_obs": np.arange(9, dtype=np.float32), "next_privileged": np.ones(6, np.float32),
        "terminated": np.array([False, True, False]), "truncated": np.array([False, False, True]),
        "command": np.zeros(0, np.float32), "epoch": 1_797_000_000_000_000_001, "acked": 2**40, "resent": True,
    }
    back = wire.decode_checked("TransitionBatch", wire.encode("TransitionBatch", batch))
    for k, v in batch.items():
        assert np.array_equal(np.asarray(back[k]), np.asarray(v)), k


def test_unknown_fields_are_skipped_and_truncation_is_an_error():
    data = wire.encode("Weights", {"protocol_version": 1, "kind": "policy", "version": 3})
    # Field 99, varint 5: a newer sender's field.
    extra = data + bytes([(99 << 3) & 0x7F | 0x80, 99 >> 4, 5])
    assert wire.decode("Weights", extra)["version"] == 3
    with pytest.raises(wire.WireError):
        wire.decode("Weights", data[:-1] + bytes([0x80]))
    with pytest.raises(wire.WireError, match="protocol version 2"):
        wire.decode_checked("Weights", wire.encode("Weights", {"protocol_version": 2}))


def test_the_digest_ignores_id_envs_and_version_but_not_the_robot():
    a, b = pendulum_like("a", 1), pendulum_like("b", 64)
    b["protocol_version"] = 0
    assert specs.spec_digest(a) == specs.spec_digest(b)
    assert specs.mismatch(a, b) is None
    c = pendulum_like()
    c["observation"] = specs.layout(("q", 3, "rad"))
    assert specs.spec_digest(a) != specs.spec_digest(c)
    assert "observation" in specs.mismatch(a, c)
    # An empty layout on the wire is not an absent one: the digest tells them apart.
    d = pendulum_like()
    d["command"] = None
    assert specs.spec_digest(a) != specs.spec_digest(d)


def safetensors(tensors):
    header, body = {}, b""
    for name, t in tensors.items():
        raw = np.ascontiguousarray(t, "<f4").tobytes()
        header[name] = {"dtype": "F32", "shape": list(t.shape), "data_offsets": [len(body), len(body) + len(raw)]}
        body += raw
    h = json.dumps(header).encode()
    return struct.pack("<Q", len(h)) + h + body


def tiny_policy(rng, obs_dim=3, hidden=(4,), act_dim=2):
    sizes = [obs_dim, *hidden, act_dim]
    t = {}
    for i in range(len(sizes) - 1):
        t[f"actor.layer{i}.weight"] = rng.standard_normal((sizes[i + 1], sizes[i])).astype(np.float32)
        t[f"actor.layer{i}.bias"] = rng.standard_normal(sizes[i + 1]).astype(np.float32)
    t["obs_norm.mean"] = rng.standard_normal(obs_dim).astype(np.float32)
    t["obs_norm.var"] = rng.uniform(0.5, 2, obs_dim).astype(np.float32)
    t["obs_norm.count"] = np.array([10.0], np.float32)
    t["log_std"] = np.zeros(act_dim, np.float32)
    config = {"obs_dim": obs_dim, "act_dim": act_dim, "hidden": list(hidden), "init_std": 1.0, "activation": "elu"}
    return config, t


def test_the_numpy_forward_pass_is_the_documented_one():
    rng = np.random.default_rng(0)
    config, t = tiny_policy(rng)
    p = Policy(json.dumps(config), read_safetensors(safetensors(t)))
    o = rng.standard_normal((5, 3)).astype(np.float32) * 30  # far out: the clip matters
    x = np.clip((o - t["obs_norm.mean"]) / np.sqrt(t["obs_norm.var"] + 1e-8), -10, 10)
    h = x @ t["actor.layer0.weight"].T + t["actor.layer0.bias"]
    h = np.where(h > 0, h, np.exp(h) - 1)
    mu = h @ t["actor.layer1.weight"].T + t["actor.layer1.bias"]
    assert np.allclose(p.mean_action(o), mu, atol=1e-5)


def test_broken_or_oversized_policies_are_refused():
    rng = np.random.default_rng(1)
    config, t = tiny_policy(rng)
    t["log_std"] = np.array([np.nan, 0], np.float32)
    with pytest.raises(PolicyError, match="non-finite"):
        Policy(config, t)
    config, t = tiny_policy(rng)
    with pytest.raises(PolicyError, match="hidden layer count"):
        Policy(dict(config, hidden=[4] * 9), t)
    with pytest.raises(PolicyError, match="actor.layer0"):
        Policy(dict(config, obs_dim=4), t)


def test_every_message_the_client_knows_has_the_fields_of_rwm_proto():
    """wire.SCHEMAS is written by hand: hold it to protocol/proto/rwm.proto, field by field
    (a field missing here is skipped when decoding, as TransitionBatch's acked and resent were)."""
    import os
    import re

    from conftest import ROOT

    text = open(os.path.join(ROOT, "protocol", "proto", "rwm.proto")).read()
    text = re.sub(r"//[^\n]*", "", text)
    kinds = {"uint32": wire.U32, "uint64": wire.U64, "bool": wire.BOOL, "double": wire.DOUBLE, "float": wire.FLOAT, "string": wire.STRING, "bytes": wire.BYTES}
    proto = {}
    for name, body in re.findall(r"message\s+(\w+)\s*\{([^}]*)\}", text):
        fields = re.findall(r"(repeated\s+)?(\w+)\s+(\w+)\s*=\s*(\d+)\s*;", body)
        proto[name] = [
            (int(number), field, kinds.get(kind, wire.MESSAGE), bool(repeated), None if kind in kinds else kind)
            for repeated, kind, field, number in fields
        ]
    for message, fields in wire.SCHEMAS.items():
        assert sorted(fields) == sorted(proto[message]), message
