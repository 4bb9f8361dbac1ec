#!/usr/bin/env python3
"""Instructions per physics step, stage by stage, for a baseline commit and the working tree.

Wall-clock benchmarks on a shared VM vary by 10-30%; instruction counts do not. This builds
the baseline (a git worktree) and the working tree for x86-64-v3 (AVX2: Valgrind 3.19 does
not decode AVX-512, which `target-cpu=native` emits here), runs `uprise bench sim` on one
scene under Callgrind, and prints each stage's instructions per step and the ratio.

    python3 tools/instructions.py                 # baseline HEAD, Go2-W, all three scenes
    python3 tools/instructions.py --base HEAD~3 --robot kyon --scenes flailing --steps 2000

Needs valgrind (Debian: `apt install valgrind`). Counts are not times: a change can save
instructions and still lose time (a longer dependency chain, a cache miss), so a kept change
is also timed (`uprise bench sim`, alternated runs).
"""

import argparse
import os
import re
import subprocess
import sys
import tempfile

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
# forward::step's stages, as Callgrind names them (the rest of step is collision, inlined).
STAGES = [
    "kinematics::fwd_position",
    "kinematics::fwd_velocity",
    "actuation::fwd_actuation",
    "forward::fwd_smooth",
    "kinematics::predict_poses",
    "constraint::fwd_constraint",
    "actuation::actuator_readout",
    "integrate::integrate",
]


def build(src, target):
    env = dict(os.environ, RUSTFLAGS="-C target-cpu=x86-64-v3", CARGO_TARGET_DIR=target)
    subprocess.run(
        ["cargo", "build", "--release", "-q", "-p", "uprise"], cwd=src, env=env, check=True
    )
    return os.path.join(target, "release", "uprise")


def count(binary, robot, scene, steps, out):
    subprocess.run(
        ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", binary]
        + ["bench", "sim", "--no-mujoco", "--robots", robot, "--scenes", scene]
        + ["--envs", "0", "--steps", str(steps)],
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    text = subprocess.run(
        ["callgrind_annotate", "--tree=calling", "--inclusive=yes", "--threshold=100", out],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    # Callgrind lists a function once per source file its inlined code came from, and once
    # more for all of it together: that largest count is the function's.
    best, calls = {}, 0
    for line in text.splitlines():
        m = re.match(r"\s*([\d,]+) \([ \d.]+%\)\s+([*>])\s+\S*?:(\S+)(?: \(([\d,]+)x\))?", line)
        if not m:
            continue
        n, name = int(m.group(1).replace(",", "")), m.group(3).removeprefix("uprise_sim::")
        best[name] = max(best.get(name, 0), n)
        if name == "forward::fwd_smooth" and m.group(4):
            calls = max(calls, int(m.group(4).replace(",", "")))
    if not calls or "forward::step" not in best:
        sys.exit(f"{binary}: no physics steps found in Callgrind's output {out}")
    total = best["forward::step"]
    stages = {k: best.get(k, 0) for k in STAGES}
    stages["collision and the rest"] = total - sum(stages.values())
    return {k: v / calls for k, v in stages.items()}, total / calls


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", default="HEAD", help="baseline commit (default HEAD)")
    ap.add_argument("--robot", default="go2w")
    ap.add_argument("--scenes", default="standing,lying,flailing")
    ap.add_argument("--steps", type=int, default=2000, help="timed steps per round")
    args = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix="uprise-instr-")
    tree = os.path.join(tmp, "base")
    subprocess.run(
        ["git", "worktree", "add", "-q", "--detach", tree, args.base], cwd=ROOT, check=True
    )
    try:
        base = build(tree, os.path.join(ROOT, "target", "instr-base"))
        new = build(ROOT, os.path.join(ROOT, "target", "instr-new"))
        for scene in args.scenes.split(","):
            b, bt = count(base, args.robot, scene, args.steps, os.path.join(tmp, "b.out"))
            n, nt = count(new, args.robot, scene, args.steps, os.path.join(tmp, "n.out"))
            print(f"{args.robot} {scene}: instructions per physics step")
            print(f"  {'stage':<30}{args.base:>12}{'working tree':>14}{'ratio':>8}")
            for k in b:
                ratio = f"{n.get(k, 0) / b[k]:>8.3f}" if b[k] else f"{'-':>8}"
                print(f"  {k:<30}{b[k]:>12,.0f}{n.get(k, 0):>14,.0f}{ratio}")
            print(f"  {'step':<30}{bt:>12,.0f}{nt:>14,.0f}{nt / bt:>8.3f}")
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", tree], cwd=ROOT, check=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
