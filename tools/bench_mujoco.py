#!/usr/bin/env python3
"""MuJoCo throughput reference for the uprise-vs-MuJoCo comparison benchmark.

Builds the URDF through MjSpec with a free joint on the root body, a ground plane
(friction 1.0), timestep 0.005, implicitfast integrator, Newton solver, pyramidal cone.
Robot geoms collide only with the floor (robot: contype=1 conaffinity=0; plane:
contype=0 conaffinity=1). Each revolute joint gets a position actuator (kp, kv=kd) and each
continuous joint a velocity actuator (kv=wheel-kd), both force-limited to the joint's
URDF effort.

Scenes:
  standing  upright at the default-pose standing height + 0.01 m, targets = default pose.
  lying     on its back (pi about x), dropped from 0.5 m, default targets, 1 s settle
            (not timed).
  flailing  as lying, then every 0.2 s new leg targets uniform within the joint limits and
            wheel velocity targets uniform in +-10 rad/s (seeded RNG).
Only mj_step is timed, in chunks of 40 steps (0.2 s); single thread. The mean contact
count is d.ncon sampled after every chunk.

Example (Go2-W, RL setting):
  tools/bench_mujoco.py --urdf assets/robots/go2w.urdf --scene flailing --kp 25 --kd 0.5 \
      --wheel-kd 0.5 --default-pose '*hip_joint=0,*thigh_joint=0.8,*calf_joint=-1.5' --json
"""

import argparse
import fnmatch
import json
import math
import time
from pathlib import Path

import mujoco
import numpy as np

from mj_urdf import add_floor, load_spec, repo_relative, urdf_joints

CHUNK = 40  # steps between target changes (0.2 s at dt = 0.005)


def parse_pose(arg):
    """'name=val,...' (fnmatch patterns allowed, later entries win) or a JSON file path."""
    if not arg:
        return {}
    if Path(arg).is_file():
        return {k: float(v) for k, v in json.loads(Path(arg).read_text()).items()}
    pose = {}
    for item in filter(None, (s.strip() for s in arg.split(","))):
        name, val = item.split("=")
        pose[name.strip()] = float(val)
    return pose


def build(urdf, args):
    """Compile the benchmark model; return (model, leg joint names, wheel joint names)."""
    spec = load_spec(urdf, floating=True)
    add_floor(spec)
    info = urdf_joints(urdf)
    per_joint = json.loads(Path(args.joint_settings).read_text()) if args.joint_settings else {}
    legs, wheels = [], []
    for j in spec.joints:
        if j.type != mujoco.mjtJoint.mjJNT_HINGE:
            continue
        u = info[j.name]
        js = per_joint.get(j.name, {})
        # Joint properties the URDF does not carry (armature, damping, friction loss).
        for key in ("armature", "frictionloss"):
            if key in js:
                setattr(j, key, js[key])
        if "damping" in js:
            # MuJoCo 4 keeps damping as polynomial coefficients; the first is viscous.
            damping = list(j.damping)
            damping[0] = js["damping"]
            j.damping = damping
        effort = u["effort"] if math.isfinite(u["effort"]) else 1e6
        act = spec.add_actuator(name=j.name, target=j.name,
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        if u["type"] == "continuous":
            act.set_to_velocity(kv=js.get("kd", args.wheel_kd))
            wheels.append(j.name)
        else:
            act.set_to_position(kp=js.get("kp", args.kp), kv=js.get("kd", args.kd))
            legs.append(j.name)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-effort, effort]
    return spec.compile(), legs, wheels


def lowest_point(m, d):
    """Lowest world z over all robot box/sphere/capsule/cylinder geoms (plane excluded)."""
    zmin = math.inf
    for g in range(m.ngeom):
        t, size = m.geom_type[g], m.geom_size[g]
        if t == mujoco.mjtGeom.mjGEOM_PLANE:
            continue
        z, rot = d.geom_xpos[g][2], d.geom_xmat[g].reshape(3, 3)
        az = abs(rot[2, 2])  # |z component of the geom's local z axis|
        if t == mujoco.mjtGeom.mjGEOM_SPHERE:
            ext = size[0]
        elif t == mujoco.mjtGeom.mjGEOM_BOX:
            ext = np.abs(rot[2]) @ size
        elif t == mujoco.mjtGeom.mjGEOM_CAPSULE:
            ext = size[0] + size[1] * az
        elif t == mujoco.mjtGeom.mjGEOM_CYLINDER:
            ext = size[0] * math.sqrt(max(0.0, 1.0 - az * az)) + size[1] * az
        else:  # meshes etc.: fall back to the bounding sphere
            ext = m.geom_rbound[g]
        zmin = min(zmin, z - ext)
    return zmin


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--urdf", type=Path, required=True)
    ap.add_argument("--scene", "--settings", dest="scene", default="standing",
                    choices=["standing", "lying", "flailing"])
    ap.add_argument("--steps", type=int, default=20000, help="timed steps (rounded up to 40s)")
    ap.add_argument("--seconds", type=float, help="timed simulated seconds (overrides --steps)")
    ap.add_argument("--kp", type=float, default=25.0)
    ap.add_argument("--kd", type=float, default=0.5)
    ap.add_argument("--wheel-kd", type=float, default=0.5)
    ap.add_argument("--default-pose", default="",
                    help="'name=val,...' (fnmatch patterns ok) or a JSON file {name: angle}")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--joint-settings", help="JSON {joint: {kp, kd, armature, damping, "
                    "frictionloss, default}} overriding the gains and default pose per joint")
    ap.add_argument("--json", action="store_true", help="print one JSON line only")
    args = ap.parse_args()

    m, legs, wheels = build(args.urdf, args)
    d = mujoco.MjData(m)
    dt = m.opt.timestep
    steps = round(args.seconds / dt) if args.seconds is not None else args.steps
    nchunks = max(1, -(-steps // CHUNK))

    # Default pose (clipped into the joint limits) and actuator index per joint.
    pose = parse_pose(args.default_pose)
    default = {}
    for name in legs:
        val = 0.0
        for pat, v in pose.items():
            if fnmatch.fnmatchcase(name, pat):
                val = v
        if args.joint_settings:
            val = json.loads(Path(args.joint_settings).read_text()).get(name, {}).get("default", val)
        lo, hi = m.jnt_range[m.joint(name).id]
        default[name] = float(np.clip(val, lo, hi)) if m.jnt_limited[m.joint(name).id] else val
    qadr = {n: m.jnt_qposadr[m.joint(n).id] for n in legs + wheels}
    act = {n: m.actuator(n).id for n in legs + wheels}

    def set_pose(z, quat):
        mujoco.mj_resetData(m, d)
        d.qpos[:3], d.qpos[3:7] = [0.0, 0.0, z], quat
        for n in legs:
            d.qpos[qadr[n]] = d.ctrl[act[n]] = default[n]

    if args.scene == "standing":
        set_pose(0.0, [1, 0, 0, 0])
        mujoco.mj_kinematics(m, d)
        set_pose(-lowest_point(m, d) + 0.01, [1, 0, 0, 0])
    else:
        set_pose(0.5, [0, 1, 0, 0])  # rotated pi about x: on its back
        mujoco.mj_step(m, d, nstep=round(1.0 / dt))  # settle, not timed

    rng = np.random.default_rng(args.seed)
    leg_lo = np.array([m.jnt_range[m.joint(n).id][0] for n in legs])
    leg_hi = np.array([m.jnt_range[m.joint(n).id][1] for n in legs])
    leg_act = np.array([act[n] for n in legs], dtype=int)
    wheel_act = np.array([act[n] for n in wheels], dtype=int)
    wall, ncon = 0.0, 0
    for _ in range(nchunks):
        if args.scene == "flailing":
            d.ctrl[leg_act] = rng.uniform(leg_lo, leg_hi)
            d.ctrl[wheel_act] = rng.uniform(-10.0, 10.0, size=len(wheels))
        t0 = time.perf_counter()
        mujoco.mj_step(m, d, nstep=CHUNK)
        wall += time.perf_counter() - t0
        ncon += d.ncon

    nsteps = nchunks * CHUNK
    result = {
        "scene": args.scene,
        "steps_per_s": nsteps / wall,
        "mean_contacts": ncon / nchunks,
        "mujoco_version": mujoco.__version__,
        "urdf": repo_relative(args.urdf),
        "steps": nsteps,
        "wall_s": wall,
        "timestep": dt,
        "integrator": mujoco.mjtIntegrator(m.opt.integrator).name,
        "solver": mujoco.mjtSolver(m.opt.solver).name,
        "cone": mujoco.mjtCone(m.opt.cone).name,
        "nv": m.nv,
        "ngeom": m.ngeom,
        "nu": m.nu,
        "base_z_final": float(d.qpos[2]),
        "warnings": {mujoco.mjtWarning(i).name: int(w.number)
                     for i, w in enumerate(d.warning) if w.number},
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(f"model: {result['urdf']}  nv={m.nv} ngeom={m.ngeom} nu={m.nu} "
              f"({len(legs)} position, {len(wheels)} velocity actuators)")
        print(f"options: dt={dt} integrator={result['integrator']} solver={result['solver']} "
              f"cone={result['cone']} kp={args.kp} kd={args.kd} wheel_kd={args.wheel_kd}")
        print(f"default pose: {default}")
        for k in ("scene", "steps", "wall_s", "steps_per_s", "mean_contacts", "base_z_final",
                  "warnings", "mujoco_version"):
            print(f"{k}: {result[k]}")


if __name__ == "__main__":
    main()
