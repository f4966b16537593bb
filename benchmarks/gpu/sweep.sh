#!/usr/bin/env bash
# The single-GPU sweep of issue #8, timed: one experiment, its four action spaces x SEEDS,
# on the local engine (one run after another in one process, so the second seed of an
# action space reuses the first one's compiled trainer), each run STEPS env steps.
# Prints the sweep's summary table (per-run seconds, wall vs the sum of the runs) and packs
# it with the runs' metrics, manifests and policies into $OUT/results-sweep-<exp>.tar.gz.
# BUDGET_S cuts the sweep (SIGTERM); finished runs are kept and skipped when it runs again.
#   EXP=fig-pick-sim SEEDS="[0,1]" STEPS=500000 EVALS=3 BUDGET_S=400 bash benchmarks/gpu/sweep.sh
set -uo pipefail
source /tmp/abenv
source "$(dirname "$0")/pack.sh"
EXP=${EXP:-fig-pick-sim}; SEEDS=${SEEDS:-"[0,1]"}; STEPS=${STEPS:-500000}; EVALS=${EVALS:-3}
RES=${RES:-/tmp/sweep}; BUDGET_S=${BUDGET_S:-540}
nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null | sed 's/^/card: /'
start=$(date +%s.%N)
timeout -s TERM "$BUDGET_S" actionbench sweep "$EXP" --out "$RES" --set "seeds=$SEEDS" --set "ppo.num_timesteps=$STEPS" --set "ppo.num_evals=$EVALS" \
    ${EXTRA_ARGS:-} 2>&1 | grep -v -E "^Module |linesearch|solver iterations|To disable the print|Warp CUDA|^   " | tr '\r' '\n' \
  | grep -v -E "^\s*$" | awk '!/step\/s/ || /reward=/'
rc=${PIPESTATUS[0]}
echo "sweep exit $rc, $(python3 -c "import time; print(round(time.time() - $start, 1))") s in all (wall of the command)"
for d in $(find "$RES" -name DONE -printf '%h\n'); do [ -f "$d/policy.npz" ] || export_run "$d"; done
cp "$RES/$EXP"/sweep-summary.* "${OUT:-/tmp/out}/" 2>/dev/null
pack_results "$RES" "sweep-$EXP"
