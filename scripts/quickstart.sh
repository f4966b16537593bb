#!/usr/bin/env bash
# Fresh machine -> installed package -> the main job on its embedded default:
#   bash scripts/quickstart.sh
# = `actionbench reproduce table-real-pick`: the paper's real-robot pick table rebuilt on
# the twin backend (MuJoCo C stand-in robot, CPU, no GPU, no robot) with the shipped
# policies, then the report (Markdown/LaTeX/CSV tables, PNG/PDF figures).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
VENV=${ACTIONBENCH_VENV:-.venv}
export MUJOCO_GL=${MUJOCO_GL:-egl}
bash scripts/system_deps.sh
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip setuptools wheel 2>&1 | grep -v "^WARNING: Location" || true
# a regular install: the package as a user gets it from a wheel
"$VENV/bin/python" -m pip install -q . 2>&1 | grep -v "^WARNING: Location" || true
exec "$VENV/bin/actionbench" reproduce table-real-pick "$@"
