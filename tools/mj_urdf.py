"""Shared helpers: load a URDF into a MuJoCo MjSpec the way our cross-checks expect.

Used by gen_fd_fixture.py and bench_mujoco.py (import works when those scripts are run
directly, since Python puts the script's directory on sys.path).

MuJoCo notes (checked with mujoco 4.0.1):
  * The URDF importer already sets compiler.fusestatic=True and discardvisual=True; we set
    them again explicitly. Fusing happens at compile time, so a root link without a joint
    is fused into the world body (its mass then disappears from model.body_mass). For a
    floating robot we therefore add the free joint to the root body *before* compiling.
  * URDF <limit effort> becomes the joint's actuatorfrcrange (jnt_actfrcrange, limited);
    it clamps actuator forces only, not qfrc_applied. <limit velocity> is ignored.
  * compiler.inertiafromgeom is set to FALSE: only the URDF <inertial> blocks count.
"""

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco

REPO_ROOT = Path(__file__).resolve().parent.parent


def load_spec(urdf_path, floating):
    """Parse `urdf_path` into an MjSpec; add a free joint to the root body if `floating`."""
    spec = mujoco.MjSpec.from_file(str(urdf_path))
    spec.compiler.discardvisual = True
    spec.compiler.fusestatic = True
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.option.gravity = [0.0, 0.0, -9.81]
    if floating:
        roots = [b for b in spec.worldbody.bodies]
        if len(roots) != 1:
            raise ValueError(f"expected one root body, got {[b.name for b in roots]}")
        if list(roots[0].joints):
            raise ValueError(f"root body {roots[0].name!r} already has joints")
        roots[0].add_freejoint(name="root")
    return spec


def add_floor(spec, incline_deg=0.0):
    """The cross-checks' physics: dt 5 ms, implicitfast, Newton, pyramidal cone, and a plane
    of friction 1.0 (tilted about y by `incline_deg`) that the robot's geoms collide with
    (robot: contype=1 conaffinity=0; plane: contype=0 conaffinity=1; no self-collision)."""
    opt = spec.option
    opt.timestep = 0.005
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
    opt.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    for g in spec.geoms:
        g.contype, g.conaffinity = 1, 0
    tilt = math.radians(incline_deg)
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[100, 100, 0.1],
                            quat=[math.cos(tilt / 2), 0.0, math.sin(tilt / 2), 0.0],
                            friction=[1.0, 0.005, 0.0001], contype=0, conaffinity=1)


def urdf_joints(urdf_path):
    """Return {joint name: dict(type, lower, upper, effort, velocity)} read from the URDF XML."""
    joints = {}
    for j in ET.parse(str(urdf_path)).getroot().iter("joint"):
        lim = j.find("limit")
        get = (lambda k, d: float(lim.get(k, d))) if lim is not None else (lambda k, d: d)
        joints[j.get("name")] = dict(
            type=j.get("type"),
            lower=get("lower", -math.inf),
            upper=get("upper", math.inf),
            effort=get("effort", math.inf),
            velocity=get("velocity", math.inf),
        )
    return joints


def urdf_link_mass_sum(urdf_path):
    """Sum of all <link><inertial><mass> values in the URDF (fused world links included)."""
    root = ET.parse(str(urdf_path)).getroot()
    return sum(float(m.get("value")) for m in root.findall("link/inertial/mass"))


def repo_relative(path):
    """`path` relative to the repository root when it lies inside it, else absolute."""
    p = Path(path).resolve()
    try:
        return p.relative_to(REPO_ROOT).as_posix()
    except ValueError:
        return p.as_posix()
