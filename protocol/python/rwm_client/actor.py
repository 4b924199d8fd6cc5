"""Attaching a robot written in any Python code to an rwm cluster as an actor.

What an actor does, in order (protocol/PROTOCOL.md, "Actors"):
1. build its RobotSpec and refuse to start if the cluster's spec differs;
2. answer queries on actor/<id>/spec, declare the liveliness token alive/actor/<id>;
3. wait until a recorder is alive, then put the spec on actor/<id>/spec (so it is logged);
4. publish TransitionBatch messages on actor/<id>/transitions, seq 0, 1, 2, ... with no gap;
5. take up policy weights from weights/policy (newest version, same spec digest) only as a
   batch begins, and name that version in the batch;
6. before leaving, wait until a recorder's progress reaches the number of batches sent.
"""

import threading
import time

import numpy as np
import zenoh

from . import spec as specs
from . import wire
from .cluster import check_chunk
from .policy import Policy, PolicyError

# Columns of a batch and their width per transition, by the spec vector they follow.
_COLUMNS = {
    "obs": "observation",
    "action": "action",
    "next_obs": "observation",
    "next_privileged": "privileged",
    "command": "command",
}


class Refused(RuntimeError):
    """The cluster trains another robot or task than this actor's."""


class Actor:
    """One actor of `cluster` (a Cluster) stepping `spec`'s robot with `spec["num_envs"]` environments."""

    def __init__(self, cluster, actor_id, spec, wait_recorder_s=30.0):
        self.cluster, self.id = cluster, check_chunk("actor id", actor_id)
        self.spec = dict(spec, protocol_version=wire.PROTOCOL_VERSION, actor_id=actor_id)
        self.digest = specs.spec_digest(self.spec)
        keys, session = cluster.keys, cluster.session
        theirs = cluster.spec()
        if theirs is not None:
            why = specs.mismatch(theirs, self.spec)
            if why is not None:
                raise Refused(f"refused by cluster {cluster.name!r}: {why}")
        spec_bytes = wire.encode("RobotSpec", self.spec)
        self._queryable = session.declare_queryable(
            keys.actor_spec(actor_id), lambda q: q.reply(keys.actor_spec(actor_id), spec_bytes)
        )
        self._publisher = session.declare_publisher(
            keys.actor_transitions(actor_id), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._token = session.liveliness().declare_token(keys.alive("actor", actor_id))
        self._latest_weights, self._lock = None, threading.Lock()
        self.policy, self.policy_version, self.refused_policies = None, 0, 0
        self._weights_sub = session.declare_subscriber(keys.policy_weights(), self._on_weights)
        deadline = time.monotonic() + wait_recorder_s
        while wait_recorder_s > 0 and not cluster.alive("recorder"):
            if time.monotonic() > deadline:
                raise TimeoutError(f"no recorder in cluster {cluster.name!r} after {wait_recorder_s} s")
            time.sleep(0.2)
        session.put(keys.actor_spec(actor_id), spec_bytes, congestion_control=zenoh.CongestionControl.BLOCK)
        # This process's epoch: a restart under the same id numbers from 0 again.
        self.epoch, self.seq, self.transitions_sent = time.time_ns(), 0, 0

    def _on_weights(self, sample):
        try:
            w = wire.decode_checked("Weights", sample.payload.to_bytes())
        except (wire.WireError, ValueError):
            return
        if w["spec_digest"] == self.digest:
            with self._lock:
                if self._latest_weights is None or w["version"] > self._latest_weights["version"]:
                    self._latest_weights = w

    def poll_policy(self):
        """Takes up the newest policy received, if newer; call it as a batch begins. Returns the version in use."""
        with self._lock:
            w, self._latest_weights = self._latest_weights, None
        if w is None or w["version"] <= self.policy_version:
            return self.policy_version
        try:
            p = Policy.from_weights(w)
            if (p.obs_dim, p.act_dim) != (specs.dim(self.spec, "policy_observation"), specs.dim(self.spec, "action")):
                raise PolicyError(f"policy for {p.obs_dim} inputs and {p.act_dim} actions")
        except (PolicyError, KeyError, ValueError):
            self.refused_policies += 1
            return self.policy_version
        self.policy, self.policy_version = p, w["version"]
        return self.policy_version

    def wait_policy(self, timeout):
        """Waits up to `timeout` seconds for a policy (weights are published after each PPO
        update; a late joiner gets the next one). Returns the version in use (0: none came)."""
        deadline = time.monotonic() + timeout
        while self.poll_policy() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        return self.policy_version

    def send(self, env, episode, step, obs, action, reward, next_obs, next_privileged, terminated, truncated, command=None):
        """Publishes one batch of `len(env)` transitions (columns as in TransitionBatch); returns its seq."""
        count = len(env)
        columns = {"obs": obs, "action": action, "next_obs": next_obs, "next_privileged": next_privileged}
        columns["command"] = np.zeros((count, 0), np.float32) if command is None else command
        batch = {
            "protocol_version": wire.PROTOCOL_VERSION,
            "actor_id": self.id,
            "seq": self.seq,
            "epoch": self.epoch,
            "spec_digest": self.digest,
            "policy_version": self.policy_version,
            "count": count,
            "sent_unix_ns": time.time_ns(),
            "env": np.asarray(env, np.uint32),
            "episode": np.asarray(episode, np.uint64),
            "step": np.asarray(step, np.uint32),
            "reward": np.asarray(reward, np.float32).reshape(count),
            "terminated": np.asarray(terminated, bool).reshape(count),
            "truncated": np.asarray(truncated, bool).reshape(count),
        }
        for name, which in _COLUMNS.items():
            values = np.asarray(columns[name], np.float32).reshape(-1)
            width = specs.dim(self.spec, which)
            if values.size != count * width:
                raise ValueError(f"{name} has {values.size} values, expected {count} x {width} ({which} width)")
            if not np.all(np.isfinite(values)):
                raise ValueError(f"{name} holds NaN or infinite values; the cluster drops such a batch")
            batch[name] = values
        self._publisher.put(wire.encode("TransitionBatch", batch))
        self.seq += 1
        self.transitions_sent += count
        return self.seq - 1

    def confirm(self, timeout=10.0):
        """Waits until some recorder has written batches 0..seq of this actor; True when one has."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for progress in self.cluster.recorder_progress().values():
                if progress.get(self.id, 0) >= self.seq:
                    return True
            time.sleep(0.1)
        return False

    def close(self):
        self._weights_sub.undeclare()
        self._token.undeclare()
        self._queryable.undeclare()
        self._publisher.undeclare()
