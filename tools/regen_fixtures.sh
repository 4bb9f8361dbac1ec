#!/usr/bin/env bash
# Regenerate all MuJoCo forward-dynamics reference fixtures (tests/fixtures/fd_*.json)
# and verify each one against the independent Newton-Euler check (tools/check_fd_fixture.py).
# Needs python3 with `mujoco` and `numpy` (pip install mujoco numpy).
# Usage: tools/regen_fixtures.sh   (from anywhere)
set -euo pipefail
cd "$(dirname "$0")/.."

gen() {  # gen URDF [--floating]
  python3 tools/gen_fd_fixture.py "$@"
  python3 tools/check_fd_fixture.py "tests/fixtures/fd_$(basename "$1" .urdf).json"
}

gen tests/fixtures/arm3.urdf                    # fixed base
gen tests/fixtures/wheeled_quad.urdf --floating
gen assets/robots/go2w.urdf --floating
gen assets/robots/kyon.urdf --floating
