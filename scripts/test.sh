#!/usr/bin/env bash
# Fresh machine -> installed package -> full test suite (CPU only; 10 min 50 s of pytest, 12 min 32 s
# in all, on the 2-core development machine, 2026-12-22, a new clone with the JAX cache of earlier runs).
#   bash scripts/test.sh
# Creates .venv (reused when present), installs actionbench with its [dev] extra, the
# system libraries for headless MuJoCo rendering (EGL/OSMesa, when run as root with apt),
# the franka-sim server's own virtualenv for the real-backend tests, then runs pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
VENV=${ACTIONBENCH_VENV:-.venv}
export ACTIONBENCH_CACHE=${ACTIONBENCH_CACHE:-$HOME/.cache/actionbench}
export ACTIONBENCH_JAX_CACHE=${ACTIONBENCH_JAX_CACHE:-$ACTIONBENCH_CACHE/jax}
export MUJOCO_GL=${MUJOCO_GL:-egl}
mkdir -p "$ACTIONBENCH_CACHE"

bash scripts/system_deps.sh

[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip setuptools wheel 2>&1 | grep -v "^WARNING: Location" || true
"$VENV/bin/python" -m pip install -q -e ".[dev,ray,real]" 2>&1 | grep -v "^WARNING: Location" || true
"$VENV/bin/python" -c "import actionbench.core, jax, mujoco.mjx, brax" 

# franka-sim aborts a motion that breaks the robot's limits with a reflex, as a real
# robot does (ACTIONBENCH_FRANKA_SIM_STRICT=0 only logs the violations).
export ACTIONBENCH_FRANKA_SIM_STRICT=${ACTIONBENCH_FRANKA_SIM_STRICT:-1}
if [ -f .ci/franka_sim.sh ]; then
  if FS_PY=$(bash .ci/franka_sim.sh); then
    export ACTIONBENCH_FRANKA_SIM_PY="$FS_PY"
  else
    echo "warning: franka-sim environment could not be built; its tests will skip" >&2
  fi
fi

set +e
"$VENV/bin/python" -m pytest -q -ra --durations=15 "$@"
rc=$?
set -e
if [ "$rc" = 5 ]; then
  echo "error: pytest collected no tests (setup problem)" >&2
  exit 1
fi
exit $rc
