#!/usr/bin/env bash
# Build (once) the virtualenv franka-sim runs in, and print its interpreter's path.
#
# franka-sim (a MuJoCo server that speaks the libfranka protocol, used by
# tests/test_real_franka_sim.py) pins numpy==1.26.4 and mujoco<3.3, which cannot share
# the project's environment (numpy 2, mujoco 3.17). So it gets its own venv:
#
#   ${ACTIONBENCH_CACHE:-$HOME/.cache/actionbench}/franka-sim-venv
#
# Usage (from .ci/run):
#   export ACTIONBENCH_FRANKA_SIM_PY="$(.ci/franka_sim.sh)"
#
# The tests run the server with its motion-limit enforcement on (a violation aborts the
# motion with a reflex, as on a real robot); scripts/test.sh exports
# ACTIONBENCH_FRANKA_SIM_STRICT=1 unless it is set, and 0 only logs violations.
#
# Idempotent: a second run only checks the stamp file and an import (well under a
# second). Set FRANKA_SIM_BASE_PYTHON to choose the interpreter the venv is made from
# (default: python3.11, else python3). Progress goes to stderr; stdout is only the path.
set -euo pipefail

CACHE="${ACTIONBENCH_CACHE:-$HOME/.cache/actionbench}"
VENV="$CACHE/franka-sim-venv"
# Everything that decides the venv's contents; a change rebuilds it.
REQUIREMENTS=("franka-sim==1.1.7" "mujoco==3.2.7" "numpy==1.26.4")
SPEC="v1 ${REQUIREMENTS[*]}"
STAMP="$VENV/.actionbench-franka-sim"

if [[ -z "${FRANKA_SIM_BASE_PYTHON:-}" ]]; then
  if command -v python3.11 >/dev/null 2>&1; then FRANKA_SIM_BASE_PYTHON=python3.11; else FRANKA_SIM_BASE_PYTHON=python3; fi
fi

ready() {
  [[ -x "$VENV/bin/python" && -f "$STAMP" ]] || return 1
  [[ "$(cat "$STAMP")" == "$SPEC" ]] || return 1
  "$VENV/bin/python" -c "import franka_sim, mujoco, numpy; assert numpy.__version__ == '1.26.4'" >/dev/null 2>&1
}

if ! ready; then
  echo "franka_sim.sh: building $VENV ($SPEC) with $FRANKA_SIM_BASE_PYTHON" >&2
  mkdir -p "$CACHE"
  rm -rf "$VENV"  # the stamp is written last, so an interrupted build is redone
  "$FRANKA_SIM_BASE_PYTHON" -m venv "$VENV"
  "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --no-input "${REQUIREMENTS[@]}" >&2
  echo "$SPEC" > "$STAMP"
  ready || { echo "franka_sim.sh: $VENV is not usable after the build" >&2; exit 1; }
  echo "franka_sim.sh: ready ($("$VENV/bin/python" -c 'import mujoco; print("mujoco", mujoco.__version__)'))" >&2
fi

echo "$VENV/bin/python"
