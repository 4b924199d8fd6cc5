"""MuJoCo behind rwm's physics interface: the Python side of `actors/src/sim/mujoco.rs`.

rwm runs this file with `python3 -c` and speaks to it over stdin and stdout:

1. one JSON line describing the robot (URDF text, the joints a task reads with their PD
   gains, effort limits and armature, the floating base, the contact links, the tracked
   points, the links a viewer draws, the number of environments, physics rate, friction);
   answered by one JSON line: MuJoCo's version and every link's collision shapes, or
   {"error": ...};
2. then binary frames, one reply per request. A request is three little-endian u32 (op,
   environment, n) and n f64; a reply is two u32 (status, n) and n f64 of state (status 0)
   or n bytes of UTF-8 error text (status 1).

Every reply of status 0 is the environment's state after the request, in this order:
q and qdot of the task's joints, the base (position, quaternion x y z w, linear velocity
of its centre of mass and angular velocity, world frame; floating bases only), the normal
ground-contact force of each contact link (N), the world positions and velocities of the
tracked points, every drawn link's world pose (position, quaternion x y z w), and the
robot's total mass (kg).

The model is MuJoCo's own URDF import of the same file, with what a URDF cannot say added
as rwm's worlds have it: a free joint under a floating base, a ground plane at z = 0,
contacts only between the robot and the ground, a position actuator per driven joint with
the task's Kp, Kd and effort limit, and the task's armature. Each environment compiles its
own model, so that friction and added base mass can differ between them.
"""

import json
import os
import struct
import sys

import mujoco
import numpy as np

OP_STATE, OP_STEP, OP_JOINT_STATE, OP_BASE_STATE, OP_PUSH, OP_PLACE = 1, 2, 3, 4, 5, 6
OP_FRICTION, OP_ADDED_MASS, OP_EFFORTS, OP_ARMATURE = 7, 8, 9, 10


def spec_of(robot):
    """The robot's MjSpec: MuJoCo's URDF import plus the ground, the actuators and the free joint."""
    urdf = robot["urdf"]
    # Keep every link a body of its own (a floating base and a viewer need them) and use
    # the collision shapes only, as rapier does.
    meshdir = json.dumps(robot.get("meshdir") or ".")
    compiler = (
        f'<mujoco><compiler fusestatic="false" discardvisual="true" balanceinertia="false" meshdir={meshdir}/></mujoco>'
    )
    head_end = urdf.index(">", urdf.index("<robot")) + 1
    spec = mujoco.MjSpec.from_string(urdf[:head_end] + compiler + urdf[head_end:])
    spec.option.timestep = robot["physics_dt"]
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    if robot["floating_base"] is not None:
        spec.body(robot["floating_base"]).add_freejoint()
    for geom in spec.geoms:
        geom.contype, geom.conaffinity = 1, 0
    floor = spec.worldbody.add_geom()
    floor.name = "rwm_ground"
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = [100.0, 100.0, 0.1]
    floor.contype, floor.conaffinity = 0, 1
    for j in robot["joints"]:
        spec.joint(j["name"]).armature = j["armature"]
        act = j.get("actuator")
        if act is None:
            continue
        a = spec.add_actuator()
        a.name = j["name"]
        a.target = j["name"]
        a.trntype = mujoco.mjtTrn.mjTRN_JOINT
        a.set_to_position(kp=act["kp"], kv=act["kd"])
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        a.forcerange = [-act["effort"], act["effort"]]
    return spec


def lowest_point(model, data, g):
    """The lowest world z of geom g, exactly for MuJoCo's primitive shapes and meshes."""
    z, size, r = data.geom_xpos[g][2], model.geom_size[g], data.geom_xmat[g].reshape(3, 3)
    kind = model.geom_type[g]
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return z - size[0]
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return z - abs(r[2, 2]) * size[1] - size[0]
    if kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return z - abs(r[2, 2]) * size[1] - size[0] * np.sqrt(max(0.0, 1.0 - r[2, 2] ** 2))
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        return z - np.abs(r[2, :]) @ size
    if kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        return z - np.sqrt(np.sum((r[2, :] * size) ** 2))
    if kind == mujoco.mjtGeom.mjGEOM_MESH:
        mesh = model.geom_dataid[g]
        start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        verts = model.mesh_vert[start : start + count]
        return z + np.min(verts @ r[2, :])
    return z - model.geom_rbound[g]


class Env:
    """One environment: its own compiled model and data."""

    def __init__(self, robot, model):
        self.model, self.data = model, mujoco.MjData(model)
        m = model
        self.floating = robot["floating_base"] is not None
        self.base = m.body(robot["floating_base"]).id if self.floating else -1
        joints = [m.joint(j["name"]) for j in robot["joints"]]
        self.qadr = np.array([m.jnt_qposadr[j.id] for j in joints], dtype=int)
        self.dadr = np.array([m.jnt_dofadr[j.id] for j in joints], dtype=int)
        self.actuators = np.array([m.actuator(j["name"]).id for j in robot["joints"] if j.get("actuator")], dtype=int)
        self.contact_bodies = {}
        for slot, link in enumerate(robot["contact_links"]):
            self.contact_bodies[m.body(link).id] = slot
        self.n_contacts = len(robot["contact_links"])
        self.points = [(m.body(p["link"]).id, np.array(p["local"], dtype=float)) for p in robot["points"]]
        self.links = [m.body(name).id for name in robot["links"]]
        self.ground = m.geom("rwm_ground").id
        self.robot_geoms = [g for g in range(m.ngeom) if g != self.ground]
        self.loaded_mass = float(m.body_mass[self.base]) if self.floating else 0.0
        self.loaded_inertia = np.array(m.body_inertia[self.base]) if self.floating else None
        self.set_friction(robot["friction"])
        mujoco.mj_forward(m, self.data)

    def set_friction(self, friction):
        self.model.geom_friction[:, 0] = friction

    def set_added_mass(self, added):
        if not self.floating:
            return
        m, d = self.model, self.data
        mass = max(self.loaded_mass + added, 0.1 * self.loaded_mass)
        m.body_mass[self.base] = mass
        m.body_inertia[self.base] = self.loaded_inertia * (mass / self.loaded_mass)
        # mj_setConst recomputes what depends on the masses and uses the data as scratch.
        qpos, qvel = d.qpos.copy(), d.qvel.copy()
        mujoco.mj_setConst(m, d)
        d.qpos[:], d.qvel[:] = qpos, qvel

    def set_base_state(self, v):
        """Base pose and velocity, the centre of mass's linear velocity and the angular velocity in the world frame."""
        if not self.floating:
            return
        m, d = self.model, self.data
        pos, (x, y, z, w), lin, ang = v[0:3], v[3:7], v[7:10], v[10:13]
        quat = np.array([w, x, y, z]) / np.linalg.norm([w, x, y, z])
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, quat)
        rot = rot.reshape(3, 3)
        adr, dadr = m.jnt_qposadr[m.body_jntadr[self.base]], m.jnt_dofadr[m.body_jntadr[self.base]]
        d.qpos[adr : adr + 3], d.qpos[adr + 3 : adr + 7] = pos, quat
        # A free joint's velocity is its frame origin's linear velocity (world frame) and
        # the angular velocity in the body frame.
        com_offset = rot @ m.body_ipos[self.base]
        d.qvel[dadr : dadr + 3] = lin - np.cross(ang, com_offset)
        d.qvel[dadr + 3 : dadr + 6] = rot.T @ ang

    def push(self, dv):
        if self.floating:
            dadr = self.model.jnt_dofadr[self.model.body_jntadr[self.base]]
            self.data.qvel[dadr : dadr + 3] += dv

    def place(self, clearance):
        if not self.floating:
            return
        m, d = self.model, self.data
        mujoco.mj_forward(m, d)
        lowest = min(lowest_point(m, d, g) for g in self.robot_geoms)
        d.qpos[m.jnt_qposadr[m.body_jntadr[self.base]] + 2] += clearance - lowest

    def step(self, duration, targets):
        m, d = self.model, self.data
        d.ctrl[self.actuators] = targets
        mujoco.mj_step(m, d, nstep=max(1, round(duration / m.opt.timestep)))

    def velocity_at(self, body, point):
        jacp, jacr = np.zeros((3, self.model.nv)), np.zeros((3, self.model.nv))
        mujoco.mj_jac(self.model, self.data, jacp, jacr, point, body)
        return jacp @ self.data.qvel, jacr @ self.data.qvel

    def state(self):
        """The state vector of a reply (see the module's documentation)."""
        m, d = self.model, self.data
        # mj_step leaves the derived quantities at the state before its last integration.
        mujoco.mj_forward(m, d)
        out = [d.qpos[self.qadr], d.qvel[self.dadr]]
        if self.floating:
            b = self.base
            w, x, y, z = d.xquat[b]
            lin, ang = self.velocity_at(b, d.xipos[b])
            out += [d.xpos[b], [x, y, z, w], lin, ang]
        forces = np.zeros(self.n_contacts)
        wrench = np.zeros(6)
        for i in range(d.ncon):
            c = d.contact[i]
            for g in (c.geom1, c.geom2):
                slot = self.contact_bodies.get(m.geom_bodyid[g])
                if slot is not None:
                    mujoco.mj_contactForce(m, d, i, wrench)
                    forces[slot] += wrench[0]
        out.append(forces)
        positions, velocities = [], []
        for body, local in self.points:
            p = d.xpos[body] + d.xmat[body].reshape(3, 3) @ local
            positions.append(p)
            velocities.append(self.velocity_at(body, p)[0])
        out += positions + velocities
        for body in self.links:
            w, x, y, z = d.xquat[body]
            out += [d.xpos[body], [x, y, z, w]]
        out.append([float(np.sum(m.body_mass[1:]))])
        return np.concatenate([np.asarray(v, dtype=float).ravel() for v in out]) if out else np.zeros(0)


def shapes(model, links):
    """Every drawn link's collision shapes in its own frame, for viewers."""
    # Keyed by int: the bindings' enum members do not hash like the model's integers.
    kinds = {
        int(mujoco.mjtGeom.mjGEOM_BOX): "box",
        int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
        int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
        int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    }
    out = []
    for name in links:
        body = model.body(name).id
        per_link = []
        for g in range(model.ngeom):
            if model.geom_bodyid[g] != body:
                continue
            w, x, y, z = model.geom_quat[g]
            kind = kinds.get(int(model.geom_type[g]), "bound")
            size = model.geom_size[g].tolist() if kind != "bound" else [float(model.geom_rbound[g])] * 3
            per_link.append({"type": kind, "pos": model.geom_pos[g].tolist(), "quat": [x, y, z, w], "size": size})
        out.append(per_link)
    return out


def read_exact(stream, n):
    data = b""
    while len(data) < n:
        chunk = stream.read(n - len(data))
        if not chunk:
            return None
        data += chunk
    return data


def main():
    # Frames go to a private copy of stdout; anything MuJoCo or Python prints goes to stderr.
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    source = sys.stdin.buffer
    line = source.readline()
    if not line:
        return
    try:
        robot = json.loads(line)
        spec = spec_of(robot)
        envs = [Env(robot, spec.compile()) for _ in range(int(robot["envs"]))]
        hello = {"mujoco": mujoco.__version__, "shapes": shapes(envs[0].model, robot["links"])}
    except Exception as e:  # noqa: BLE001 - the message goes back to rwm, which names the robot
        hello = {"error": f"{type(e).__name__}: {e}"}
        envs = None
    out.write((json.dumps(hello) + "\n").encode())
    out.flush()
    if envs is None:
        return
    nj = len(robot["joints"])
    while True:
        header = read_exact(source, 12)
        if header is None:
            return
        op, index, n = struct.unpack("<III", header)
        payload = read_exact(source, 8 * n)
        if payload is None:
            return
        v = np.frombuffer(payload, dtype="<f8")
        try:
            env = envs[index]
            if op == OP_STEP:
                env.step(v[0], v[1:])
            elif op == OP_JOINT_STATE:
                env.data.qpos[env.qadr], env.data.qvel[env.dadr] = v[:nj], v[nj : 2 * nj]
            elif op == OP_BASE_STATE:
                env.set_base_state(v)
            elif op == OP_PUSH:
                env.push(v[:3])
            elif op == OP_PLACE:
                env.place(v[0])
            elif op == OP_FRICTION:
                env.set_friction(v[0])
            elif op == OP_ADDED_MASS:
                env.set_added_mass(v[0])
            elif op == OP_EFFORTS:
                env.data.qfrc_applied[env.dadr] = v[:nj]
            elif op == OP_ARMATURE:
                env.model.dof_armature[env.dadr] = v[:nj]
            elif op != OP_STATE:
                raise ValueError(f"unknown request {op}")
            state = env.state().astype("<f8")
            out.write(struct.pack("<II", 0, state.size) + state.tobytes())
        except Exception as e:  # noqa: BLE001 - reported to rwm, which stops the evaluation
            text = f"{type(e).__name__}: {e}".encode()
            out.write(struct.pack("<II", 1, len(text)) + text)
        out.flush()


if __name__ == "__main__":
    main()
