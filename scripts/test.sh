#!/usr/bin/env bash
# Fresh machine -> installed package -> full test suite (CPU only).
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

# Most tests are bound by one thread compiling XLA programs, so pytest-xdist runs them in
# parallel processes: one per core, at most 4 and one per ~6 GB of available memory (a worker
# peaks at ~5.4 GB); ACTIONBENCH_TEST_WORKERS sets the number, 0 runs them in this process.
# The franka-sim tests run afterwards on their own: franka-sim checks the robot's limits in
# real time, and on a loaded CPU its server threads take commands late.
if [ -z "${ACTIONBENCH_TEST_WORKERS:-}" ]; then
  cores=$(nproc)
  mem_gb=$(awk '/MemAvailable/ {print int($2 / 1048576)}' /proc/meminfo 2>/dev/null || echo 12)
  ACTIONBENCH_TEST_WORKERS=$(( cores < 4 ? cores : 4 ))
  [ $(( mem_gb / 6 )) -lt "$ACTIONBENCH_TEST_WORKERS" ] && ACTIONBENCH_TEST_WORKERS=$(( mem_gb / 6 ))
  [ "$ACTIONBENCH_TEST_WORKERS" -ge 2 ] || ACTIONBENCH_TEST_WORKERS=0
fi

set +e
"$VENV/bin/python" -m pytest -q -ra --durations=15 -n "$ACTIONBENCH_TEST_WORKERS" --dist loadgroup -m "not franka_sim" "$@"
rc=$?
"$VENV/bin/python" -m pytest -q -ra -m franka_sim "$@"
rc_sim=$?
# franka-sim's 1 kHz loop runs in Python threads beside the client's; on a shared 2-core host
# both are late at times, and the server then aborts a motion the robot would have taken. The
# tests tell those reflexes from the server's log, run such a test again and skip it after five
# (docs/real-robot.md); a pass that fails anyway runs once more on a fresh server, and its
# failure stands (a fault of the commands repeats: the fuzzed actions are seeded).
if [ "$rc_sim" != 0 ] && [ "$rc_sim" != 5 ]; then
  echo "franka-sim tests failed (exit $rc_sim): running them once more on a fresh server" >&2
  "$VENV/bin/python" -m pytest -q -ra -m franka_sim "$@"
  rc_sim=$?
fi
set -e
# 5: no test collected; an error only if neither run collected any (a path of one kind is fine)
if [ "$rc" = 5 ] && [ "$rc_sim" = 5 ]; then
  echo "error: pytest collected no tests (setup problem)" >&2
  exit 1
fi
[ "$rc" = 5 ] && rc=0
[ "$rc_sim" = 5 ] && rc_sim=0
[ "$rc" = 0 ] || exit "$rc"
exit "$rc_sim"
