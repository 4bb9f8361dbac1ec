#!/usr/bin/env python3
"""Check an fd_*.json fixture against an independent Newton-Euler solve (numpy only).

Reads the URDF named in the fixture directly (no MuJoCo, no fixed-link merging), builds the
joint-space mass matrix and bias forces by recursive Newton-Euler in world coordinates,
solves qacc = M^-1 (tau - bias) for every stored state and reports the worst error
relative to max(1, |qacc|_inf). This validates the fixture and doubles as an executable
statement of its conventions (free joint: linear part = world-frame velocity/acceleration
of the root origin, angular part = body-frame angular velocity and its derivative).

Usage: tools/check_fd_fixture.py tests/fixtures/fd_arm3.json [--tol 1e-9]
"""

import argparse
import json
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent


def rpy_to_mat(r, p, y):
    """URDF fixed-axis roll-pitch-yaw: R = Rz(y) Ry(p) Rx(r)."""
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return (np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
            @ np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
            @ np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]]))


def axis_angle(a, q):
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(q) * k + (1 - np.cos(q)) * k @ k


def quat_to_mat(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def vec(elem, key, default="0 0 0"):
    return np.array([float(v) for v in (elem.get(key, default) if elem is not None
                                        else default).split()])


def load_urdf(path):
    """Links {name: (mass, com, inertia about CoM in link frame)}, joints in tree order, root."""
    root = ET.parse(path).getroot()
    links = {}
    for link in root.findall("link"):
        ine = link.find("inertial")
        if ine is None:
            links[link.get("name")] = (0.0, np.zeros(3), np.zeros((3, 3)))
            continue
        o, a = ine.find("origin"), {k: float(v) for k, v in ine.find("inertia").attrib.items()}
        i = np.array([[a["ixx"], a["ixy"], a["ixz"]], [a["ixy"], a["iyy"], a["iyz"]],
                      [a["ixz"], a["iyz"], a["izz"]]])
        r = rpy_to_mat(*vec(o, "rpy"))
        links[link.get("name")] = (float(ine.find("mass").get("value")), vec(o, "xyz"),
                                   r @ i @ r.T)
    joints = []
    for j in root.findall("joint"):
        o, ax = j.find("origin"), vec(j.find("axis"), "xyz", "1 0 0")
        joints.append(dict(name=j.get("name"), type=j.get("type"),
                           parent=j.find("parent").get("link"), child=j.find("child").get("link"),
                           pos=vec(o, "xyz"), rot=rpy_to_mat(*vec(o, "rpy")),
                           axis=ax / np.linalg.norm(ax)))
    base = next(n for n in links if n not in {j["child"] for j in joints})
    order, todo = [], [base]
    while todo:
        n = todo.pop(0)
        kids = [j for j in joints if j["parent"] == n]
        order += kids
        todo += [j["child"] for j in kids]
    return links, order, base


def rnea(model, fx, qpos, qvel, qacc, grav):
    """Generalized forces (MuJoCo dof order) needed for acceleration qacc at (qpos, qvel)."""
    links, order, base = model
    fl, names = fx["floating"], fx["dof_joint_names"]
    nb, qoff = (6, 7) if fl else (0, 0)
    q = {n: qpos[qoff + i] for i, n in enumerate(names)}
    qd = {n: qvel[nb + i] for i, n in enumerate(names)}
    qdd = {n: qacc[nb + i] for i, n in enumerate(names)}
    if fl:
        r0 = quat_to_mat(qpos[3:7])
        s = {base: dict(R=r0, p=np.array(qpos[:3]), w=r0 @ qvel[3:6],
                        a=np.array(qacc[:3]) - grav, dw=r0 @ qacc[3:6])}
    else:
        s = {base: dict(R=np.eye(3), p=np.zeros(3), w=np.zeros(3), a=-grav, dw=np.zeros(3))}
    z = {}
    for j in order:  # forward pass: world-frame kinematics of every link origin
        par = s[j["parent"]]
        rj = par["R"] @ j["rot"]
        moving = j["type"] != "fixed"
        rot = rj @ axis_angle(j["axis"], q[j["name"]]) if moving else rj
        p = par["p"] + par["R"] @ j["pos"]
        r = p - par["p"]
        z[j["name"]] = zj = rj @ j["axis"]
        w, dw = par["w"], par["dw"]
        if moving:
            w = w + zj * qd[j["name"]]
            dw = dw + zj * qdd[j["name"]] + np.cross(par["w"], zj * qd[j["name"]])
        a = par["a"] + np.cross(par["dw"], r) + np.cross(par["w"], np.cross(par["w"], r))
        s[j["child"]] = dict(R=rot, p=p, w=w, a=a, dw=dw)
    force, moment = {}, {}  # net force, moment about the link origin (world frame)
    for n, st in s.items():
        m, c, i = links[n]
        cw = st["R"] @ c
        acom = st["a"] + np.cross(st["dw"], cw) + np.cross(st["w"], np.cross(st["w"], cw))
        iw = st["R"] @ i @ st["R"].T
        force[n] = m * acom
        moment[n] = iw @ st["dw"] + np.cross(st["w"], iw @ st["w"]) + np.cross(cw, force[n])
    tau = {}
    for j in reversed(order):  # backward pass
        c, par = j["child"], j["parent"]
        tau[j["name"]] = z[j["name"]] @ moment[c]
        moment[par] = moment[par] + moment[c] + np.cross(s[c]["p"] - s[par]["p"], force[c])
        force[par] = force[par] + force[c]
    out = [tau[n] for n in names]
    if fl:
        out = list(force[base]) + list(s[base]["R"].T @ moment[base]) + out
    return np.array(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("fixture", type=Path)
    ap.add_argument("--tol", type=float, default=1e-9)
    args = ap.parse_args()
    fx = json.loads(args.fixture.read_text())
    model = load_urdf(REPO_ROOT / fx["urdf"])
    grav, nb = np.array(fx["gravity"]), 6 if fx["floating"] else 0
    worst = 0.0
    for st in fx["states"]:
        nv = len(st["qvel"])
        bias = rnea(model, fx, st["qpos"], st["qvel"], np.zeros(nv), grav)
        mass = np.column_stack([rnea(model, fx, st["qpos"], np.zeros(nv), e, np.zeros(3))
                                for e in np.eye(nv)])
        qacc = np.linalg.solve(mass, np.concatenate([np.zeros(nb), st["tau"]]) - bias)
        ref = np.array(st["qacc"])
        worst = max(worst, np.abs(qacc - ref).max() / max(1.0, np.abs(ref).max()))
    ok = worst <= args.tol
    print(f"{args.fixture}: {len(fx['states'])} states, worst relative error {worst:.3e} "
          f"({'OK' if ok else 'FAIL'})")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
