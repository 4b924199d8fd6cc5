"""MuJoCo on rwm's robot files: the other side of `rwm bench sim --mujoco`.

Reads a JSON description written by `rwm bench sim` (one entry per robot: URDF file, joints
with PD gains, effort limits, armature and default pose, physics and control rates), loads
each URDF with MuJoCo's own URDF importer, adds what a URDF cannot say (a free joint under a
floating base, a ground plane, position actuators with the same Kp, Kd and effort limits,
contacts only between the robot and the ground, as rwm's worlds have), and times N
independent MjData stepped one after another on one core holding the default pose, the same
work `rwm bench sim --action zero` times. Prints one JSON line per robot.

Usage: python3 mujoco_sim.py ROBOTS.json ENVS STEPS
"""

import json
import sys
import time

import mujoco
import numpy as np


def build(robot):
    urdf = open(robot["urdf"]).read()
    # Keep the root link a body of its own (a floating base needs one) and use the collision
    # shapes only, as rapier does.
    compiler = '<mujoco><compiler fusestatic="false" discardvisual="true" balanceinertia="false"/></mujoco>'
    head_end = urdf.index(">", urdf.index("<robot")) + 1
    spec = mujoco.MjSpec.from_string(urdf[:head_end] + compiler + urdf[head_end:])
    spec.option.timestep = robot["physics_dt"]
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    root = spec.worldbody.first_body()
    if robot["floating_base"]:
        root.add_freejoint()
    for geom in spec.geoms:
        geom.contype, geom.conaffinity = 1, 0
        geom.friction = [robot["friction"], 0.005, 0.0001]
    floor = spec.worldbody.add_geom()
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = [100.0, 100.0, 0.1]
    floor.contype, floor.conaffinity = 0, 1
    floor.friction = [robot["friction"], 0.005, 0.0001]
    for j in robot["joints"]:
        spec.joint(j["name"]).armature = j["armature"]
        act = spec.add_actuator()
        act.name = j["name"]
        act.target = j["name"]
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.set_to_position(kp=j["kp"], kv=j["kd"])
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-j["effort"], j["effort"]]
    model = spec.compile()
    return model


def reset(model, data, robot):
    mujoco.mj_resetData(model, data)
    default = np.array([j["default"] for j in robot["joints"]])
    adr = [model.jnt_qposadr[model.joint(j["name"]).id] for j in robot["joints"]]
    data.qpos[adr] = default
    data.ctrl[:] = default
    if robot["floating_base"]:
        mujoco.mj_forward(model, data)
        # Lift the base so that the lowest collision shape starts 5 mm above the ground.
        lowest = min(
            data.geom_xpos[g][2] - model.geom_rbound[g]
            for g in range(model.ngeom)
            if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_PLANE
        )
        data.qpos[2] += 0.005 - lowest
    mujoco.mj_forward(model, data)


def main():
    robots = json.load(open(sys.argv[1]))
    envs, steps = int(sys.argv[2]), int(sys.argv[3])
    for robot in robots:
        model = build(robot)
        substeps = max(1, round(robot["control_dt"] / robot["physics_dt"]))
        datas = [mujoco.MjData(model) for _ in range(envs)]
        for d in datas:
            reset(model, d, robot)
        for _ in range(50):
            for d in datas:
                mujoco.mj_step(model, d, nstep=substeps)
        start = time.perf_counter()
        for _ in range(steps):
            for d in datas:
                mujoco.mj_step(model, d, nstep=substeps)
        seconds = time.perf_counter() - start
        heights = [float(d.qpos[2]) for d in datas] if robot["floating_base"] else []
        print(
            json.dumps(
                {
                    "robot": robot["name"],
                    "mujoco": mujoco.__version__,
                    "control_steps_per_s": envs * steps / seconds,
                    "physics_hz": 1.0 / robot["physics_dt"],
                    "integrator": "implicitfast",
                    "dofs": int(model.nv),
                    "mean_base_height_m": float(np.mean(heights)) if heights else None,
                    "min_base_height_m": float(np.min(heights)) if heights else None,
                }
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
