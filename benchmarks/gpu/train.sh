#!/usr/bin/env bash
# Train one experiment's action spaces one after another on the GPU, each for STEPS env
# steps (paper: 15M pick, 20M push), export each run's policy (float16) and pack the small
# files of the results tree (metrics, manifests, policies, DONE; not the 5.6 MB training
# checkpoints or TensorBoard events) into $OUT/results-<tag>.tar.gz: a batch host
# may return only a few files of bounded size.
#   EXP=fig-pick-sim SPACES="joint_velocity joint_position_increment" STEPS=5000000 BUDGET_S=540 bash benchmarks/gpu/train.sh
# SEEDS="1 2 3" trains those seeds (each space of one seed, then the next seed; default: SEED, 0).
# BATCH_SEEDS=K trains SEEDS K at a time in one process instead (`actionbench train --batch-seeds K`:
# each space once for all the seeds, their worlds batched in one env; the same runs and records).
# CPU check: ABENV=/dev/null OUT=/tmp/o EXTRA_ARGS="--set ppo.num_envs=4 ..." (see docs/gpu.md).
set -uo pipefail
source "${ABENV:-/tmp/abenv}"
source "$(dirname "$0")/pack.sh"
EXP=${EXP:-fig-pick-sim}; STEPS=${STEPS:-5000000}; SEED=${SEED:-0}; SEEDS=${SEEDS:-$SEED}; BUDGET_S=${BUDGET_S:-540}
SPACES=${SPACES:-"joint_velocity joint_position_increment ee_pose_increment ee_pose_velocity"}
RES=${RES:-/tmp/results}; TAG=${TAG:-$EXP}
# RESUME=DIR: a results tree that came back from an earlier job (carried, e.g. .resume/<exp>);
# its unfinished runs' checkpoints are copied in (never over this machine's newer files) and resume.
if [ -n "${RESUME:-}" ] && [ -d "$RESUME" ]; then
  mkdir -p "$RES" && cp -rn "$RESUME"/. "$RES"/ && echo "resume from $RESUME: $(find "$RES" -name 'ckpt_*.npz' | wc -l) checkpoint(s)"
fi
BATCH_SEEDS=${BATCH_SEEDS:-1}
if [ "$BATCH_SEEDS" -gt 1 ]; then SEED_GROUPS=("$SEEDS"); else read -r -a SEED_GROUPS <<< "$SEEDS"; fi
# line by line through the filters (the progress bar's \r made lines), so that a job run by
# bg.sh shows its progress as it goes, not at the end of each run
LINEBUF=$(command -v stdbuf > /dev/null && echo "stdbuf -oL")
AWK=awk; awk -W version 2>&1 | grep -q mawk && AWK="awk -W interactive"  # mawk reads its input in blocks otherwise
start=$(date +%s)
for G in "${SEED_GROUPS[@]}"; do
for a in $SPACES; do
  left=$(( BUDGET_S - ($(date +%s) - start) ))
  [ $left -lt 60 ] && { echo "budget left ${left}s: skipping $a seed(s) $G"; continue; }
  echo "=== $EXP $a seed(s) $G: $STEPS steps, ${left}s left"
  seed_args=""; for s in $G; do seed_args="$seed_args --seed $s"; done
  # --time-limit stops at the last epoch boundary that fits (checkpointed, nothing of a cut
  # epoch lost); `timeout` stays as the hard guard a few seconds later
  timeout $left actionbench train $EXP --action-space $a $seed_args --batch-seeds $BATCH_SEEDS --steps $STEPS --out $RES \
    --time-limit $(( left > 30 ? left - 10 : left )) ${EXTRA_ARGS:-} 2>&1 \
    | $LINEBUF tr '\r' '\n' | grep --line-buffered -v -E "^Module |linesearch|solver iterations|To disable the print|Warp CUDA|^   |^\s*$" \
    | $AWK '(NR%20==1 || /eval|seed|Error|error|Traceback|done|steps in/) { print; fflush() }'
  for s in $G; do
    run=$RES/$EXP/train/$a/seed$s
    export_run "$run"
    tail -n 3 $run/metrics.csv 2>/dev/null | cut -c1-200
  done
done
done
pack_results "$RES" "$TAG"
