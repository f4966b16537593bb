#!/usr/bin/env bash
# Train several runs at once on one GPU, each in its own process, then export each run's
# policy (float16) and pack the small files of the results tree into
# $OUT/results-<tag>.tar.gz, as train.sh does. Measured (docs/measurements.md): four
# processes give about what one process gives in all (H200: ~29k env steps/s; H100: ~37k
# vs 36.8k alone); the card time-slices. Use it when several short runs must come back
# from one call, train.sh for one long run. Each process is cut at BUDGET_S; a cut run
# resumes from its newest checkpoint when the same command runs again on the same machine.
#   RUNS="fig-pick-sim:joint_velocity fig-pick-sim:ee_pose_increment" BUDGET_S=540 bash benchmarks/gpu/train_parallel.sh
# STEPS (optional) overrides every run's num_timesteps (default: the experiment's, 15M pick, 20M push).
set -uo pipefail
source /tmp/abenv
source "$(dirname "$0")/pack.sh"
RUNS=${RUNS:?set RUNS to "experiment:action_space ..."}; SEED=${SEED:-0}; BUDGET_S=${BUDGET_S:-540}
RES=${RES:-/tmp/results}; TAG=${TAG:-parallel}; LOGS=${LOGS:-/tmp/logs}
mkdir -p "$LOGS"
start=$(date +%s)
pids=()
for r in $RUNS; do
  exp=${r%%:*}; a=${r#*:}
  steps=(); [ -n "${STEPS:-}" ] && steps=(--steps "$STEPS")
  echo "=== start $exp $a seed $SEED ${STEPS:+($STEPS steps)}"
  timeout -s TERM "$BUDGET_S" actionbench train "$exp" --action-space "$a" --seed "$SEED" --out "$RES" \
    "${steps[@]}" ${EXTRA_ARGS:-} >> "$LOGS/$exp-$a-seed$SEED.log" 2>&1 &
  pids+=($!)
done

last_row() {  # step, sps, eval success of a run's newest metrics row
  local m=$RES/$1/train/$2/seed$SEED/metrics.csv
  [ -f "$m" ] && python3 - "$m" <<'EOP' || echo "no metrics yet"
import csv, sys
rows = list(csv.DictReader(open(sys.argv[1])))
r = rows[-1] if rows else {}
print(f"step {int(float(r.get('step', 0))):>9}  sps {float(r.get('sps') or 0):8.0f}  "
      f"success {float(r.get('eval/episode_success') or 0):.3f}  reward {float(r.get('eval/episode_reward') or 0):.2f}")
EOP
}

while :; do
  alive=0; for p in "${pids[@]}"; do kill -0 "$p" 2>/dev/null && alive=1; done
  [ $alive -eq 0 ] && break
  sleep 60
  echo "--- $(( $(date +%s) - start ))s"
  for r in $RUNS; do printf '%-44s ' "$r"; last_row "${r%%:*}" "${r#*:}"; done
  nvidia-smi --query-gpu=utilization.gpu,memory.used --format=csv,noheader 2>/dev/null | sed 's/^/    gpu /'
done
wait

for r in $RUNS; do
  exp=${r%%:*}; a=${r#*:}; run=$RES/$exp/train/$a/seed$SEED
  echo "=== $r: $( [ -f "$run/DONE" ] && echo done || echo 'not done (resumes on rerun)')"
  grep -E "Error|Traceback" "$LOGS/$exp-$a-seed$SEED.log" | tail -n 3
  tail -c 600 "$LOGS/$exp-$a-seed$SEED.log" | tr '\r' '\n' | grep -v '^\s*$' | tail -n 2
  export_run "$run"
done
pack_results "$RES" "$TAG"
