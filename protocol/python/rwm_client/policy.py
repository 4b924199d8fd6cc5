"""The cluster's policy in numpy: the forward pass an actor runs, without rwm or libtorch.

A policy arrives as a Weights message (`weights/policy`) or as an exported folder
(`rwm export`: policy.json + policy.safetensors). The forward pass of the mean action:

    x  = clip((o - obs_norm.mean) / sqrt(obs_norm.var + 1e-8), -10, 10)
    h  = act(actor.layer0.weight @ x + actor.layer0.bias), ... for every hidden layer
    mu = actor.layer<k>.weight @ h + actor.layer<k>.bias      (k = number of hidden layers)

with `act` the architecture's activation (ELU with alpha 1 by default). A sampled action is
mu + exp(log_std) * N(0, I). The robot clips either to [-1, 1] before executing it.
"""

import json
import struct

import numpy as np

# The limits an rwm actor applies to a received architecture (nets/src/policy.rs).
MAX_POLICY_WIDTH = 4096
MAX_POLICY_LAYERS = 8
NORMALIZED_CLIP = 10.0

_DTYPES = {"F32": "<f4", "F64": "<f8", "F16": "<f2", "I64": "<i8", "I32": "<i4"}


class PolicyError(ValueError):
    """A policy that cannot be run: bad architecture, missing or non-finite weights."""


def read_safetensors(data):
    """The tensors of a safetensors buffer as {name: numpy array}."""
    data = bytes(data)
    if len(data) < 8:
        raise PolicyError(f"{len(data)} bytes are not a safetensors file")
    (header_len,) = struct.unpack("<Q", data[:8])
    if header_len > len(data) - 8:
        raise PolicyError(f"the safetensors header claims {header_len} bytes, the buffer has {len(data) - 8}")
    header = json.loads(data[8 : 8 + header_len])
    body = data[8 + header_len :]
    tensors = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        start, end = info["data_offsets"]
        dtype = _DTYPES.get(info["dtype"])
        if dtype is None:
            raise PolicyError(f"tensor {name} has dtype {info['dtype']}, which this reader does not know")
        tensors[name] = np.frombuffer(body[start:end], dtype=dtype).reshape(info["shape"]).astype(np.float32)
    return tensors


def _elu(x):
    return np.where(x > 0, x, np.expm1(np.minimum(x, 0)))


_ACTIVATIONS = {"elu": _elu, "relu": lambda x: np.maximum(x, 0), "tanh": np.tanh}


class Policy:
    """A Gaussian policy: the architecture JSON and its tensors."""

    def __init__(self, architecture_json, tensors):
        self.config = json.loads(architecture_json) if isinstance(architecture_json, str) else dict(architecture_json)
        hidden = list(self.config.get("hidden", []))
        self.obs_dim, self.act_dim = int(self.config["obs_dim"]), int(self.config["act_dim"])
        for what, got, limit in (
            ("obs_dim", self.obs_dim, MAX_POLICY_WIDTH),
            ("act_dim", self.act_dim, MAX_POLICY_WIDTH),
            ("hidden width", max(hidden, default=0), MAX_POLICY_WIDTH),
            ("hidden layer count", len(hidden), MAX_POLICY_LAYERS),
        ):
            if got > limit:
                raise PolicyError(f"the policy architecture {what} is {got}, above the limit of {limit}")
        activation = self.config.get("activation", "elu")
        if activation not in _ACTIVATIONS:
            raise PolicyError(f"unknown activation {activation!r}; rwm uses {sorted(_ACTIVATIONS)}")
        self._act = _ACTIVATIONS[activation]
        sizes = [self.obs_dim] + hidden + [self.act_dim]
        self.layers = []
        for i in range(len(sizes) - 1):
            w, b = tensors.get(f"actor.layer{i}.weight"), tensors.get(f"actor.layer{i}.bias")
            if w is None or b is None or w.shape != (sizes[i + 1], sizes[i]) or b.shape != (sizes[i + 1],):
                raise PolicyError(f"actor.layer{i} is missing or not {sizes[i + 1]} x {sizes[i]}")
            self.layers.append((w, b))
        self.mean = tensors["obs_norm.mean"].reshape(self.obs_dim)
        self.var = tensors["obs_norm.var"].reshape(self.obs_dim)
        self.log_std = tensors["log_std"].reshape(self.act_dim)
        for name, t in tensors.items():
            if not np.all(np.isfinite(t)):
                raise PolicyError(f"the policy weight {name} holds a non-finite value; such a policy is never run")

    @classmethod
    def from_weights(cls, weights):
        """The policy of a decoded Weights message."""
        if weights.get("kind") != "policy":
            raise PolicyError(f"weights of kind {weights.get('kind')!r} are not a policy")
        return cls(weights["architecture_json"], read_safetensors(weights["safetensors"]))

    @classmethod
    def load(cls, folder):
        """The policy exported by `rwm export` into `folder`."""
        with open(f"{folder}/policy.json") as f:
            meta = json.load(f)
        with open(f"{folder}/policy.safetensors", "rb") as f:
            tensors = read_safetensors(f.read())
        policy = cls(meta["architecture"], tensors)
        policy.meta = meta
        return policy

    def mean_action(self, obs):
        """mu(o), unclipped. Shape: [envs, obs_dim] -> [envs, act_dim] (float32)."""
        x = np.asarray(obs, dtype=np.float32).reshape(-1, self.obs_dim)
        x = np.clip((x - self.mean) / np.sqrt(self.var + np.float32(1e-8)), -NORMALIZED_CLIP, NORMALIZED_CLIP)
        last = len(self.layers) - 1
        for i, (w, b) in enumerate(self.layers):
            x = x @ w.T + b
            if i < last:
                x = self._act(x)
        return x.astype(np.float32)

    def sample(self, obs, rng):
        """mu(o) + sigma * eps, unclipped, as the actors explore."""
        mu = self.mean_action(obs)
        return (mu + np.exp(self.log_std) * rng.standard_normal(mu.shape)).astype(np.float32)


def self_test(folder, steps=2000):
    """Checks an exported policy against the actions rwm computed for it at export time, and
    times one single-robot step. Returns {"max_abs_error", "tolerance", "passed", "numpy_step_ms"}."""
    import time

    policy = Policy.load(folder)
    check = policy.meta["self_test"]
    obs = np.asarray(check["observations"], np.float32)
    want = np.asarray(check["actions"], np.float32)
    got = policy.mean_action(obs)
    err = float(np.max(np.abs(got - want))) if want.size else 0.0
    one = obs[:1]
    policy.mean_action(one)
    start = time.perf_counter()
    for _ in range(steps):
        policy.mean_action(one)
    step_ms = (time.perf_counter() - start) * 1e3 / steps
    tol = float(check["tolerance"])
    return {"max_abs_error": err, "tolerance": tol, "passed": err <= tol, "numpy_step_ms": step_ms}


if __name__ == "__main__":
    import sys

    if len(sys.argv) != 2:
        sys.exit("usage: python policy.py EXPORTED_FOLDER   (checks the numpy forward pass against rwm's actions)")
    result = self_test(sys.argv[1])
    print(json.dumps(result))
    sys.exit(0 if result["passed"] else 1)
