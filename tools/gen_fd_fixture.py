#!/usr/bin/env python3
"""Generate a forward-dynamics reference fixture for a URDF with MuJoCo.

The URDF is loaded through MjSpec (visuals discarded, inertia only from <inertial>,
fixed links fused), optionally given a free joint on its root body, and compiled with
gravity (0, 0, -9.81) and contacts, joint limits and frictionloss disabled. For N random
states (fixed seed) we apply joint torques through qfrc_applied, call mj_forward and
record qacc. The result goes to tests/fixtures/fd_<urdf stem>.json.

Conventions (MuJoCo's, kept as is; also stored in the JSON as "conventions"):
  free joint qpos = (x, y, z, qw, qx, qy, qz): position of the root body origin in the
      world frame and its orientation (world-from-body, scalar first);
  free joint qvel = (vx, vy, vz, wx, wy, wz): linear velocity of the body origin in the
      WORLD frame, angular velocity in the BODY frame;
  qacc = time derivative of qvel (same frames).
  The remaining qpos/qvel/qacc entries follow MuJoCo's dof order, named in
  dof_joint_names. "tau" holds only those non-free dofs (free-joint forces are zero).

Mass properties for every MuJoCo body (after fusing) are written to "bodies":
  mass, com (= body_ipos, body frame), inertia (3x3 about the CoM in the body frame,
  rotated back from MuJoCo's principal frame body_iquat), pos/quat relative to the parent.

Usage: tools/gen_fd_fixture.py tests/fixtures/wheeled_quad.urdf --floating
"""

import argparse
import json
import math
from pathlib import Path

import mujoco
import numpy as np

from mj_urdf import REPO_ROOT, load_spec, repo_relative, urdf_link_mass_sum

CONVENTIONS = (
    "MuJoCo conventions. Free joint qpos = (x,y,z, qw,qx,qy,qz) of the root body origin, "
    "world-from-body quaternion, scalar first; free joint qvel = (linear velocity of the body "
    "origin in WORLD frame, angular velocity in BODY frame); qacc = time derivative of qvel. "
    "Other entries follow MuJoCo dof order (dof_joint_names); hinge qpos in rad. tau is the "
    "generalized force on the non-free dofs only (qfrc_applied; zero on free dofs). "
    "Contacts, joint limits and frictionloss disabled; gravity as given. Body inertia is about "
    "the CoM in the body frame; com = body_ipos; pos/quat relative to the parent body. "
    "total_mass excludes bodies fused into the world."
)


def body_props(m):
    """Per-body mass properties of compiled model `m` as a list of dicts."""
    out = []
    for i in range(m.nbody):
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, m.body_iquat[i])
        rot = rot.reshape(3, 3)
        inertia = rot @ np.diag(m.body_inertia[i]) @ rot.T
        inertia = 0.5 * (inertia + inertia.T)  # exact symmetry despite rounding
        out.append(dict(
            name=m.body(i).name,
            parent=m.body(m.body_parentid[i]).name if i > 0 else None,
            mass=float(m.body_mass[i]),
            com=m.body_ipos[i].tolist(),
            inertia=inertia.tolist(),
            pos=m.body_pos[i].tolist(),
            quat=m.body_quat[i].tolist(),
        ))
    return out


def random_state(m, rng, floating):
    """Random qpos, qvel and non-free-dof torques for model `m`."""
    qpos = np.zeros(m.nq)
    for j in range(m.njnt):
        adr, jtype = m.jnt_qposadr[j], mujoco.mjtJoint(m.jnt_type[j])
        if jtype == mujoco.mjtJoint.mjJNT_FREE:
            qpos[adr:adr + 3] = rng.uniform([-1.0, -1.0, 0.0], [1.0, 1.0, 1.0])
            q = rng.normal(size=4)  # normalized Gaussian 4-vector: uniform on SO(3)
            qpos[adr + 3:adr + 7] = q / np.linalg.norm(q)
        elif jtype in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
            lo, hi = m.jnt_range[j] if m.jnt_limited[j] else (-math.pi, math.pi)
            qpos[adr] = rng.uniform(lo, hi)
        else:
            raise ValueError(f"unsupported joint type {jtype} ({m.joint(j).name})")
    qvel = rng.normal(0.0, 1.0, size=m.nv)
    nfree = 6 if floating else 0
    tau = rng.normal(0.0, 10.0, size=m.nv - nfree)
    return qpos, qvel, tau


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("urdf", type=Path, help="URDF file")
    ap.add_argument("--floating", action="store_true", help="add a free joint to the root body")
    ap.add_argument("-n", "--num-states", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("-o", "--out", type=Path, help="default: tests/fixtures/fd_<stem>.json")
    args = ap.parse_args()

    spec = load_spec(args.urdf, args.floating)
    spec.option.disableflags |= (mujoco.mjtDisableBit.mjDSBL_CONTACT
                                 | mujoco.mjtDisableBit.mjDSBL_LIMIT
                                 | mujoco.mjtDisableBit.mjDSBL_FRICTIONLOSS)
    m = spec.compile()
    d = mujoco.MjData(m)
    nfree = 6 if args.floating else 0
    assert not args.floating or mujoco.mjtJoint(m.jnt_type[0]) == mujoco.mjtJoint.mjJNT_FREE

    rng = np.random.default_rng(args.seed)
    states = []
    for _ in range(args.num_states):
        qpos, qvel, tau = random_state(m, rng, args.floating)
        mujoco.mj_resetData(m, d)
        d.qpos[:], d.qvel[:] = qpos, qvel
        d.qfrc_applied[:] = 0.0
        d.qfrc_applied[nfree:] = tau
        mujoco.mj_forward(m, d)
        states.append(dict(qpos=qpos.tolist(), qvel=qvel.tolist(), tau=tau.tolist(),
                           qacc=d.qacc.tolist()))

    fixture = {
        "urdf": repo_relative(args.urdf),
        "floating": args.floating,
        "mujoco_version": mujoco.__version__,
        "conventions": CONVENTIONS,
        "seed": args.seed,
        "gravity": m.opt.gravity.tolist(),
        "dof_joint_names": [m.joint(m.dof_jntid[i]).name for i in range(nfree, m.nv)],
        "body_names": [m.body(i).name for i in range(m.nbody)],
        "total_mass": float(mujoco.mj_getTotalmass(m)),
        "urdf_link_mass_sum": urdf_link_mass_sum(args.urdf),
        "bodies": body_props(m),
        "states": states,
    }
    out = args.out or REPO_ROOT / "tests" / "fixtures" / f"fd_{args.urdf.stem}.json"
    out.write_text(json.dumps(fixture, indent=1) + "\n")
    print(f"wrote {repo_relative(out)}: {len(states)} states, nq={m.nq} nv={m.nv} "
          f"nbody={m.nbody} mass={fixture['total_mass']:.6g} (mujoco {mujoco.__version__})")


if __name__ == "__main__":
    main()
