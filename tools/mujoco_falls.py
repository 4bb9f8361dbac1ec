#!/usr/bin/env python3
"""Random limp falls in MuJoCo, for comparison with the robot crate's `random_falls` test.

The same drop as `crates/robot/tests/robots.rs::fall`: a base orientation from a normalised
vector of four U[-0.5, 0.5] components, leg joints uniform within their limits, wheels at 0,
the lowest point 1.1 m above the ground, no actuator torque; the joints keep the settings
file's armature, viscous damping and friction loss (legs and wheels). Ground: a plane,
friction 1.0, optionally tilted. Options as bench_mujoco.py (dt 5 ms, implicitfast, Newton,
pyramidal cone). Prints how many falls still move (base speed >= 0.05 m/s) at 2 s and 3 s,
and the deepest contact penetration MuJoCo reports at any step (its soft contacts allow some
by design, so that figure is not a like-for-like measure of ours).

Example:
  tools/mujoco_falls.py --robot go2w --falls 1000
  tools/mujoco_falls.py --robot kyon --falls 1000 --incline-deg 21.8   # a 40% gradient
"""

import argparse
import json
import tomllib

import mujoco
import numpy as np

from bench_mujoco import lowest_point
from mj_urdf import REPO_ROOT, add_floor, load_spec, urdf_joints


def build(robot, incline_deg):
    """The robot from its settings file, limp (no actuators), over a plane."""
    settings = tomllib.loads((REPO_ROOT / "assets/robots" / f"{robot}.toml").read_text())
    urdf = REPO_ROOT / "assets/robots" / settings["urdf"]
    spec = load_spec(urdf, floating=True)
    add_floor(spec, incline_deg)
    info = urdf_joints(urdf)
    wheels = set(settings["wheel_joints"])
    legs = []
    for j in spec.joints:
        if j.type != mujoco.mjtJoint.mjJNT_HINGE:
            continue
        group = settings["wheels"] if j.name in wheels else settings["legs"]
        j.armature = group.get("armature", 0.0)
        j.frictionloss = group.get("frictionloss", 0.0)
        damping = list(j.damping)
        damping[0] = group.get("damping", 0.0)
        j.damping = damping
        if j.name not in wheels and info[j.name]["type"] != "continuous":
            legs.append(j.name)
    return spec.compile(), legs


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="go2w", help="a settings file under assets/robots/")
    ap.add_argument("--falls", type=int, default=1000)
    ap.add_argument("--incline-deg", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    m, legs = build(args.robot, args.incline_deg)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(args.seed)
    jid = [m.joint(n).id for n in legs]
    steps_2s, steps_3s = round(2.0 / m.opt.timestep), round(3.0 / m.opt.timestep)
    moving_2s = moving_3s = 0
    deepest = 0.0
    for _ in range(args.falls):
        mujoco.mj_resetData(m, d)
        quat = rng.uniform(-0.5, 0.5, size=4)  # (x, y, z, w), as the Rust test draws it
        quat /= np.linalg.norm(quat)
        d.qpos[3:7] = [quat[3], quat[0], quat[1], quat[2]]
        for j in jid:
            lo, hi = m.jnt_range[j]
            d.qpos[m.jnt_qposadr[j]] = rng.uniform(lo, hi)
        mujoco.mj_kinematics(m, d)
        d.qpos[2] = 1.1 - lowest_point(m, d)
        speed_2s = None
        for k in range(steps_3s):
            mujoco.mj_step(m, d)
            if d.ncon:
                deepest = max(deepest, -float(d.contact.dist[: d.ncon].min()))
            if k + 1 == steps_2s:
                speed_2s = float(np.linalg.norm(d.qvel[:3]))
                if speed_2s < 0.05:
                    break
        if speed_2s >= 0.05:
            moving_2s += 1
            if np.linalg.norm(d.qvel[:3]) >= 0.05:
                moving_3s += 1
    print(json.dumps({
        "robot": args.robot,
        "falls": args.falls,
        "incline_deg": args.incline_deg,
        "moving_at_2s": moving_2s,
        "moving_at_3s": moving_3s,
        "deepest_contact_penetration_mm": 1e3 * deepest,
        "mujoco_version": mujoco.__version__,
    }))


if __name__ == "__main__":
    main()
