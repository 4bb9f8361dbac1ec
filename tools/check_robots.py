#!/usr/bin/env python3
"""Sanity-check the hand-written robot URDFs (assets/robots/*.urdf) with MuJoCo.

For each robot the URDF is loaded with ``mujoco.MjSpec.from_file`` (visuals discarded,
inertia from the <inertial> blocks only, fusestatic on so fixed links merge), a free
joint is added to the root body, and the model is compiled. The script prints:

  * nq, nv, body names, joint names in dof order, total mass;
  * the standing base height at the default pose: base at z = 0 with identity
    orientation, forward kinematics, height = -(lowest point of any wheel collision
    cylinder), i.e. the base height at which the wheels just touch flat ground;
  * per wheel: the collision cylinder axis and the wheel joint axis in the world frame
    at the default pose (they must be parallel), and the cylinder centre's offset from
    the joint anchor along that axis;
  * a mirror-symmetry check of the link CoMs (left/right at the default pose; left/right
    and front/rear at the zero pose, where the front/rear mirror applies);
  * self-contacts and near misses (non-adjacent collision geoms closer than --gap) at
    the default pose, informational: whether self-collision stays on is decided elsewhere.

Exits non-zero if a check fails (compile error, mass / height outside the expected
band, wheel axis not parallel to the joint axis, asymmetry).

Usage: python3 tools/check_robots.py [--robot go2w|kyon|all] [--assets DIR]
Needs only python3, mujoco and numpy.
"""

import argparse
import sys
from pathlib import Path

import mujoco
import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent

# Per robot: URDF file, default pose {joint: angle}, wheel bodies / joints, expected total
# mass (value, relative tolerance), accepted standing-height band, and the leg ids and
# body-name templates used by the mirror-symmetry check (leg order FL, FR, RL, RR).
LEGS_GO2W = ["FL", "FR", "RL", "RR"]
LEGS_KYON = ["1", "2", "3", "4"]


def go2w_default():
    q = {}
    for leg in LEGS_GO2W:
        q[f"{leg}_hip_joint"] = 0.0
        q[f"{leg}_thigh_joint"] = 0.8
        q[f"{leg}_calf_joint"] = -1.5
    return q


def kyon_default():
    roll = [0.15, -0.15, -0.15, 0.15]
    pitch = [-0.7, 0.7, -0.7, 0.7]
    knee = [1.4, -1.4, 1.4, -1.4]
    q = {}
    for i, leg in enumerate(LEGS_KYON):
        q[f"hip_roll_{leg}"] = roll[i]
        q[f"hip_pitch_{leg}"] = pitch[i]
        q[f"knee_pitch_{leg}"] = knee[i]
        q[f"ankle_yaw_{leg}"] = 0.0
    return q


ROBOTS = {
    "go2w": dict(
        file="go2w.urdf",
        default=go2w_default(),
        wheel_bodies=[f"{leg}_foot" for leg in LEGS_GO2W],
        wheel_joints=[f"{leg}_foot_joint" for leg in LEGS_GO2W],
        mass=(19.5, 0.01),  # expected total, relative tolerance
        height=(0.39, 0.43),  # robots.md: about 0.41 m
        # body-name templates for the symmetry check, leg ids in order FL, FR, RL, RR
        leg_ids=LEGS_GO2W,
        leg_bodies=["{}_hip", "{}_thigh", "{}_calf", "{}_foot"],
        # rear legs mirror only part of the inertial data (hip CoM x), so front/rear
        # symmetry of the CoMs is not exact: compare only the wheel and calf origins there.
        x_mirror_bodies=["{}_hip", "{}_thigh", "{}_calf", "{}_foot"],
        x_mirror_use_com=False,
    ),
    "kyon": dict(
        file="kyon.urdf",
        default=kyon_default(),
        wheel_bodies=[f"wheel_{leg}" for leg in LEGS_KYON],
        wheel_joints=[f"wheel_joint_{leg}" for leg in LEGS_KYON],
        mass=(72.7, 0.01),
        height=(0.60, 0.64),  # robots.md: 0.60..0.63 m
        leg_ids=LEGS_KYON,
        leg_bodies=["hip_roll_link_{}", "hip_pitch_link_{}", "knee_link_{}",
                    "ankle_yaw_link_{}", "wheel_{}"],
        x_mirror_bodies=["hip_roll_link_{}", "hip_pitch_link_{}", "knee_link_{}",
                         "ankle_yaw_link_{}", "wheel_{}"],
        x_mirror_use_com=True,
    ),
}


def load(path):
    """Parse the URDF into an MjSpec, add a free joint to the root body, compile."""
    spec = mujoco.MjSpec.from_file(str(path))
    spec.compiler.discardvisual = True
    spec.compiler.fusestatic = True
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    root = spec.worldbody.first_body()
    root.add_freejoint(name="root")
    model = spec.compile()
    return model


def name(model, obj, i):
    return mujoco.mj_id2name(model, obj, i) or f"<{i}>"


def set_pose(model, data, pose, base_z=0.0):
    data.qpos[:] = model.qpos0
    data.qpos[0:3] = [0.0, 0.0, base_z]
    data.qpos[3:7] = [1.0, 0.0, 0.0, 0.0]
    for jn, q in pose.items():
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, jn)
        if jid < 0:
            raise KeyError(f"joint {jn!r} not in model")
        data.qpos[model.jnt_qposadr[jid]] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)


def wheel_geoms(model, body_names):
    out = []
    for bn in body_names:
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, bn)
        geoms = [g for g in range(model.ngeom)
                 if model.geom_bodyid[g] == bid and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER]
        if len(geoms) != 1:
            raise ValueError(f"body {bn!r}: expected one cylinder geom, found {len(geoms)}")
        out.append(geoms[0])
    return out


def cylinder_lowest_z(data, model, g):
    r, h = model.geom_size[g][0], model.geom_size[g][1]
    c = data.geom_xpos[g]
    a = data.geom_xmat[g].reshape(3, 3)[:, 2]
    return c[2] - h * abs(a[2]) - r * np.sqrt(max(0.0, 1.0 - a[2] ** 2))


def mirror_error(model, data, ids, templates, pairs, use_com):
    """Max |p_other - M p_ref| over bodies, for (ref leg, other leg, M diag) pairs."""
    worst = 0.0
    for ref, other, m in pairs:
        for t in templates:
            b0 = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, t.format(ids[ref]))
            b1 = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, t.format(ids[other]))
            src = data.xipos if use_com else data.xpos
            worst = max(worst, float(np.max(np.abs(src[b1] - np.asarray(m) * src[b0]))))
    return worst


def check(robot, cfg, assets, args_gap=0.01):
    ok = True
    path = assets / cfg["file"]
    print(f"=== {robot}: {path}")
    model = load(path)
    data = mujoco.MjData(model)
    print(f"nq = {model.nq}, nv = {model.nv}, nu = {model.nu}")
    print("bodies:", ", ".join(name(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(model.nbody)))
    dof_joints = [name(model, mujoco.mjtObj.mjOBJ_JOINT, model.dof_jntid[d]) for d in range(model.nv)]
    order = []
    for jn in dof_joints:
        if not order or order[-1][0] != jn:
            order.append([jn, 0])
        order[-1][1] += 1
    print("joints in dof order:", ", ".join(f"{j}[{n}]" if n > 1 else j for j, n in order))
    total = float(np.sum(model.body_mass))
    want, tol = cfg["mass"]
    good = abs(total - want) <= tol * want
    ok &= good
    print(f"total mass = {total:.4f} kg (expected {want} +- {tol:.0%}) {'ok' if good else 'FAIL'}")

    # standing height at the default pose
    set_pose(model, data, cfg["default"])
    wg = wheel_geoms(model, cfg["wheel_bodies"])
    lows = [cylinder_lowest_z(data, model, g) for g in wg]
    height = -min(lows)
    lo, hi = cfg["height"]
    good = lo <= height <= hi
    ok &= good
    print(f"standing base height at default pose = {height:.4f} m (expected {lo}..{hi}) "
          f"{'ok' if good else 'FAIL'}; per-wheel lowest z: "
          + ", ".join(f"{z:+.4f}" for z in lows))

    # wheel cylinder axis vs wheel joint axis (world frame, default pose)
    for g, jn in zip(wg, cfg["wheel_joints"]):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, jn)
        ja = data.xaxis[jid]
        anchor = data.xanchor[jid]
        ga = data.geom_xmat[g].reshape(3, 3)[:, 2]
        c = data.geom_xpos[g]
        par = abs(float(np.dot(ja, ga)))
        d = c - anchor
        along = float(np.dot(d, ja))
        across = float(np.linalg.norm(d - along * ja))
        good = par > 1.0 - 1e-9 and across < 1e-9
        ok &= good
        print(f"  {jn}: joint axis {np.round(ja, 4)}, cylinder axis {np.round(ga, 4)}, "
              f"|dot| = {par:.6f}; cylinder centre offset along axis {along:+.4f} m, "
              f"off-axis {across:.1e} m; wheel centre {np.round(c, 4)} {'ok' if good else 'FAIL'}")

    # mirror symmetry
    ids, tmpl = cfg["leg_ids"], cfg["leg_bodies"]
    my, mx, mxy = (1, -1, 1), (-1, 1, 1), (-1, -1, 1)
    lr_pairs = [(0, 1, my), (2, 3, my)]
    err = mirror_error(model, data, ids, tmpl, lr_pairs, True)
    good = err < 1e-9
    ok &= good
    print(f"left/right CoM mirror error at default pose: {err:.1e} m {'ok' if good else 'FAIL'}")
    set_pose(model, data, {})
    err = mirror_error(model, data, ids, tmpl, lr_pairs, True)
    err_x = mirror_error(model, data, ids, cfg["x_mirror_bodies"], [(0, 2, mx), (0, 3, mxy)],
                         cfg["x_mirror_use_com"])
    good = err < 1e-9 and err_x < 1e-9
    ok &= good
    what = "CoM" if cfg["x_mirror_use_com"] else "body origin"
    print(f"zero pose: left/right CoM mirror error {err:.1e} m, front/rear {what} mirror "
          f"error {err_x:.1e} m {'ok' if good else 'FAIL'}")

    # self-contacts and near misses at the default pose (no floor in the model)
    set_pose(model, data, cfg["default"], base_z=height + 0.05)
    mujoco.mj_forward(model, data)
    pairs = sorted({tuple(sorted((name(model, mujoco.mjtObj.mjOBJ_BODY, model.geom_bodyid[c.geom1]),
                                  name(model, mujoco.mjtObj.mjOBJ_BODY, model.geom_bodyid[c.geom2]))))
                    for c in data.contact[:data.ncon]})
    print(f"self-contacts at default pose: {data.ncon}"
          + (" between " + "; ".join(f"{a}-{b}" for a, b in pairs) if pairs else ""))
    near = {}
    for g1 in range(model.ngeom):
        for g2 in range(g1 + 1, model.ngeom):
            b1, b2 = model.geom_bodyid[g1], model.geom_bodyid[g2]
            if b1 == b2 or model.body_parentid[b1] == b2 or model.body_parentid[b2] == b1:
                continue  # MuJoCo filters parent-child contacts by default
            dist = mujoco.mj_geomDistance(model, data, g1, g2, args_gap, None)
            if dist < args_gap:
                key = (name(model, mujoco.mjtObj.mjOBJ_BODY, b1), name(model, mujoco.mjtObj.mjOBJ_BODY, b2))
                near[key] = min(dist, near.get(key, np.inf))
    print(f"non-adjacent collision pairs closer than {args_gap * 1000:.0f} mm at default pose: "
          + ("; ".join(f"{a}-{b} {d * 1000:.1f} mm" for (a, b), d in sorted(near.items(), key=lambda kv: kv[1]))
             or "none"))
    print(f"{robot}: {'PASS' if ok else 'FAIL'}\n")
    return ok


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", choices=[*ROBOTS, "all"], default="all")
    ap.add_argument("--assets", type=Path, default=REPO_ROOT / "assets" / "robots",
                    help="directory holding go2w.urdf and kyon.urdf")
    ap.add_argument("--gap", type=float, default=0.01,
                    help="report non-adjacent collision geoms closer than this (m) at the default pose")
    args = ap.parse_args()
    print(f"mujoco {mujoco.__version__}")
    names = list(ROBOTS) if args.robot == "all" else [args.robot]
    ok = all([check(r, ROBOTS[r], args.assets, args.gap) for r in names])
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
