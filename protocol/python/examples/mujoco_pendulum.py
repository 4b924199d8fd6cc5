"""A MuJoCo pendulum attached to an rwm cluster as an actor, in Python.

MuJoCo (PyPI `mujoco`) loads the same URDF file as rwm's built-in pendulum
(actors/robots/pendulum.urdf), so the spec matches the cluster's `pendulum /
pendulum_swingup` and its transitions are recorded and trained on like a rapier actor's.
The task is written here from its published definition (the pendulum_swingup module doc):
PD position control, 50 Hz control over 200 Hz physics, observation
[cos theta, sin theta, theta_dot, torque], privileged tip height, policy observation
[observation, last action], 500-step episodes, termination beyond 25 rad/s.

    python examples/mujoco_pendulum.py --connect tcp/127.0.0.1:7447 --steps 3000
    python examples/mujoco_pendulum.py --connect quic/HOST:7447 --credentials actor-ID --id ID   # rwm launch --tls

Until the cluster publishes a policy it acts with uniform noise in [-1, 1]; then with the
cluster's policy, run in numpy (rwm_client.Policy).
"""

import argparse
import json
import math
import os
import sys

import mujoco
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from rwm_client import spec as specs  # noqa: E402
from rwm_client.actor import Actor  # noqa: E402
from rwm_client.cluster import Cluster  # noqa: E402

URDF = os.path.join(os.path.dirname(__file__), "..", "..", "..", "actors", "robots", "pendulum.urdf")
DT, SUBSTEPS, EPISODE_STEPS = 0.02, 4, 500
KP, KD, EFFORT, ACTION_SCALE, MAX_VELOCITY = 10.0, 0.5, 2.0, math.pi, 25.0


def pendulum_spec(urdf, envs):
    """The RobotSpec of the pendulum_swingup task on this URDF."""
    return {
        "robot": "pendulum",
        "task": "pendulum_swingup",
        "urdf_digest": specs.urdf_digest(urdf),
        "dt": DT,
        "substeps": SUBSTEPS,
        "observation": specs.layout(("cos_theta", 1, "1"), ("sin_theta", 1, "1"), ("joint_vel", 1, "rad/s"), ("joint_torque", 1, "N m")),
        "action": specs.layout(("joint_pos_target", 1, "1")),
        "privileged": specs.layout(("tip_height", 1, "m")),
        "policy_observation": specs.layout(
            ("cos_theta", 1, "1"), ("sin_theta", 1, "1"), ("joint_vel", 1, "rad/s"), ("joint_torque", 1, "N m"), ("last_joint_pos_target", 1, "1")
        ),
        "num_envs": envs,
        "episode_steps": EPISODE_STEPS,
        "contact_indices": [],
        "command": specs.layout(),
    }


class Pendulums:
    """`envs` MuJoCo pendulums with rwm's PD actuator and pendulum_swingup's observation and reward."""

    def __init__(self, urdf, envs, seed):
        self.model = mujoco.MjModel.from_xml_path(urdf)
        self.model.opt.timestep = DT / SUBSTEPS
        self.data = [mujoco.MjData(self.model) for _ in range(envs)]
        self.rng = np.random.default_rng(seed)
        self.torque = np.zeros(envs)
        self.last_action = np.zeros(envs, np.float32)
        self.step_in_episode = np.zeros(envs, np.int64)
        self.episode = np.zeros(envs, np.int64)
        for i in range(envs):
            self.reset(i)

    def reset(self, i):
        d = self.data[i]
        mujoco.mj_resetData(self.model, d)
        d.qpos[0] = self.rng.uniform(-0.2, 0.2)
        d.qvel[0] = self.rng.uniform(-0.2, 0.2)
        mujoco.mj_forward(self.model, d)
        self.torque[i] = 0.0
        self.last_action[i] = 0.0
        self.step_in_episode[i] = 0

    def obs(self, i):
        q, qd = self.data[i].qpos[0], self.data[i].qvel[0]
        return np.array([-math.cos(q), -math.sin(q), qd, self.torque[i]], np.float32)

    def policy_obs(self):
        return np.stack([np.append(self.obs(i), self.last_action[i]) for i in range(len(self.data))]).astype(np.float32)

    def step(self, actions):
        """One control step of every environment: the columns of their transitions."""
        out = {k: [] for k in ("env", "episode", "step", "obs", "action", "reward", "next_obs", "next_privileged", "terminated", "truncated")}
        for i, d in enumerate(self.data):
            a = float(np.clip(actions[i], -1.0, 1.0))
            o = self.obs(i)
            target = ACTION_SCALE * a
            for _ in range(SUBSTEPS):
                error = (target - d.qpos[0] + math.pi) % (2 * math.pi) - math.pi
                tau = float(np.clip(KP * error - KD * d.qvel[0], -EFFORT, EFFORT))
                d.qfrc_applied[0] = tau
                mujoco.mj_step(self.model, d)
                self.torque[i] = tau
            o2 = self.obs(i)
            values = [0.5 * (1 + o2[0]), o2[2] ** 2, o2[3] ** 2, (a - self.last_action[i]) ** 2]
            reward = DT * (1.0 * values[0] - 0.001 * values[1] - 0.01 * values[2] - 0.01 * values[3])
            terminated = abs(o2[2]) > MAX_VELOCITY or not np.all(np.isfinite(o2))
            truncated = not terminated and self.step_in_episode[i] + 1 >= EPISODE_STEPS
            for k, v in zip(out, (i, self.episode[i], self.step_in_episode[i], o, [a], reward, o2, [o2[0]], terminated, truncated)):
                out[k].append(v)
            self.last_action[i] = a
            self.step_in_episode[i] += 1
            if terminated or truncated:
                self.episode[i] += 1
                self.reset(i)
        return {k: np.asarray(v) for k, v in out.items()}


def run(connect, cluster, actor_id, envs, steps, steps_per_batch, seed=0, urdf=URDF, wait_policy_s=0.0, credentials=None):
    """Steps the pendulums `steps` control steps as actor `actor_id` (after waiting up to
    `wait_policy_s` for the cluster's policy); returns a summary dict. `credentials`: the
    folder `rwm credentials issue --role actor --id <actor_id>` wrote, for a quic/ endpoint."""
    rng = np.random.default_rng(seed)
    sim = Pendulums(urdf, envs, seed)
    with Cluster(connect, cluster, credentials=credentials) as c:
        actor = Actor(c, actor_id, pendulum_spec(urdf, envs))
        if wait_policy_s > 0:
            actor.wait_policy(wait_policy_s)
        pending, upright, policy_steps = [], [], 0
        for t in range(steps):
            if not pending:
                actor.poll_policy()
            if actor.policy is None:
                actions = rng.uniform(-1, 1, envs).astype(np.float32)
            else:
                actions = actor.policy.sample(sim.policy_obs(), rng)[:, 0]
                policy_steps += 1
            cols = sim.step(actions)
            upright.append(float(np.mean(cols["next_obs"][:, 0])))
            pending.append(cols)
            if len(pending) == steps_per_batch or t == steps - 1:
                batch = {k: np.concatenate([p[k] for p in pending]) for k in pending[0]}
                actor.send(**batch)
                pending = []
        confirmed = actor.confirm()
        summary = {
            "actor": actor_id,
            "batches_sent": actor.seq,
            "transitions_sent": actor.transitions_sent,
            "recorder_confirmed": confirmed,
            "policy_version": actor.policy_version,
            "policy_steps": policy_steps,
            "spec_digest": actor.digest,
            "mean_cos_theta_last_100": float(np.mean(upright[-100:])),
        }
        actor.close()
    return summary


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the cluster's endpoint (rwm launch --listen)")
    p.add_argument("--cluster", default="default", help="cluster name (rwm launch --cluster)")
    p.add_argument("--id", default=f"mujoco-{os.getpid()}", help="actor id (letters, digits, '-', '_')")
    p.add_argument("--envs", type=int, default=8, help="pendulums stepped side by side")
    p.add_argument("--steps", type=int, default=3000, help="control steps to run (50 per second of robot time)")
    p.add_argument("--steps-per-batch", type=int, default=25, help="control steps per transition batch")
    p.add_argument("--seed", type=int, default=0, help="seed of the start states and the exploration")
    p.add_argument("--wait-policy-s", type=float, default=0.0, help="wait this long for the cluster's policy before stepping (0: explore until one arrives)")
    p.add_argument("--urdf", default=URDF, help="the pendulum's URDF (must be the cluster's file: its digest is checked)")
    p.add_argument(
        "--credentials",
        help="TLS folder for a quic/ endpoint (rwm launch --tls): what `rwm credentials issue --role actor --id ID` wrote; --id must be that ID",
    )
    a = p.parse_args()
    summary = run(a.connect, a.cluster, a.id, a.envs, a.steps, a.steps_per_batch, a.seed, a.urdf, a.wait_policy_s, a.credentials)
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
