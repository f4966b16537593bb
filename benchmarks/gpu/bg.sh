#!/usr/bin/env bash
# Run one long GPU job in the background and look in on it with short commands, so that a
# job pre-empted mid-command loses only the minutes since the last look, not the whole job
# (a batch host may return nothing of a command it cuts).
#
#   bg.sh start 'COMMAND'            start COMMAND in a process group of its own (setsid: a host
#                                    that kills what a command leaves running spares it) with OUT=$BG_DIR/out
#   bg.sh wait SECONDS [RES TAG]     wait until the job ends or SECONDS pass; print the log since
#                                    the last wait and the last metrics row of each run under RES;
#                                    copy the log to $OUT/bg.log; while the job runs, pack RES into
#                                    $OUT/results-TAG.tar.gz (pack.sh: metrics, manifests, policies,
#                                    DONE and each unfinished run's newest checkpoint); once it has
#                                    ended, copy the job's results-*, resume-* and gpucache.* files
#                                    into $OUT, everything else it wrote to its OUT as one
#                                    $OUT/job-files.tar.gz, and exit with the job's status (0 while
#                                    it still runs)
#
# On a batch-job GPU host (docs/gpu.md), one command after another:
#   c3:  ... setup.sh && bash benchmarks/gpu/bg.sh start 'EXP=fig-pick-sim SPACES=joint_velocity STEPS=15000000 BUDGET_S=1500 bash benchmarks/gpu/train.sh' \
#          && bash benchmarks/gpu/bg.sh wait 240 /tmp/results fig-pick-sim
#   c4+: source /tmp/abenv && bash benchmarks/gpu/bg.sh wait 240 /tmp/results fig-pick-sim
set -uo pipefail
BG=${BG_DIR:-/tmp/bg}
OUT=${OUT:-/tmp/out}
usage() { echo "usage: bg.sh start 'COMMAND' | bg.sh wait SECONDS [RES TAG]" >&2; exit 2; }

running() { [ -f "$BG/pid" ] && [ ! -f "$BG/rc" ] && kill -0 "$(cat "$BG/pid")" 2>/dev/null; }

case "${1:-}" in
start)
  [ $# -eq 2 ] && [ -n "$2" ] || usage
  if running; then
    echo "bg.sh: a job is running already (pid $(cat "$BG/pid"): $(cat "$BG/cmd")); not starting another" >&2
    exit 3
  fi
  rm -rf "$BG" && mkdir -p "$BG/out" || exit 1
  printf '%s\n' "$2" > "$BG/cmd"
  date +%s > "$BG/started"
  # The job's shell writes its own pid (setsid may fork) and, through a rename so that a wait
  # never reads half of it, its exit status.
  cat > "$BG/job.sh" <<EOJ
echo \$\$ > "$BG/pid.tmp" && mv "$BG/pid.tmp" "$BG/pid"
bash "$BG/cmd"
echo \$? > "$BG/rc.tmp" && mv "$BG/rc.tmp" "$BG/rc"
EOJ
  OUT="$BG/out" PYTHONUNBUFFERED=1 setsid bash "$BG/job.sh" > "$BG/log" 2>&1 < /dev/null &
  for _ in $(seq 50); do [ -f "$BG/pid" ] && break; sleep 0.1; done
  [ -f "$BG/pid" ] || { echo "bg.sh: the job did not start (see $BG/log)" >&2; exit 1; }
  echo "bg.sh: started pid $(cat "$BG/pid"): $2"
  ;;
wait)
  [ $# -eq 2 ] || [ $# -eq 4 ] || usage
  [[ "$2" =~ ^[0-9]+$ ]] || { echo "bg.sh wait: SECONDS must be a whole number, not '$2'" >&2; exit 2; }
  [ -f "$BG/pid" ] || { echo "bg.sh wait: no job was started here ($BG/pid is missing)" >&2; exit 2; }
  end=$((SECONDS + $2))
  while running && [ $SECONDS -lt $end ]; do sleep 2; done
  seen=$(cat "$BG/seen" 2>/dev/null || echo 0)
  size=$(stat -c %s "$BG/log")
  tail -c +$((seen + 1)) "$BG/log" | head -c $((size - seen))
  echo "$size" > "$BG/seen"
  mkdir -p "$OUT" && cp "$BG/log" "$OUT/bg.log"
  if [ $# -eq 4 ] && [ -d "$3" ]; then
    find "$3" -name metrics.csv | sort | while read -r m; do
      awk -F, -v run="${m#"$3"/}" 'NR == 1 { for (i = 1; i <= NF; i++) col[$i] = i; next } { last = $0 }
        END { split(last, f, ","); sps = f[col["sps"]]
              printf "%s: step %s, eval success %s%s\n", run, f[col["step"]], f[col["eval/episode_success"]],
                     (sps == "" ? "" : sprintf(", %.0f env steps/s", sps)) }' "$m"
    done
  fi
  elapsed=$(( $(date +%s) - $(cat "$BG/started") ))
  if [ -f "$BG/rc" ]; then
    # The packed results, resume parts and caches come back as they are; everything else the
    # job wrote (logs, a final-eval folder, ...) as one job-files.tar.gz: a host that returns
    # only a few files per command returns them all.
    rest=()
    shopt -s nullglob dotglob
    for f in "$BG"/out/*; do
      case "${f##*/}" in
        results-*.tar.gz | resume-*.tar.part-* | gpucache.part.*) cp "$f" "$OUT/" ;;
        *) rest+=("./${f##*/}") ;;
      esac
    done
    shopt -u nullglob dotglob
    if [ ${#rest[@]} -gt 0 ]; then
      tar -czf "$OUT/job-files.tar.gz" -C "$BG/out" "${rest[@]}" && echo "bg.sh: the job's other files: $OUT/job-files.tar.gz (${#rest[@]} entries)"
    fi
    echo "bg.sh: the job ended after ${elapsed}s with status $(cat "$BG/rc")"
    exit "$(cat "$BG/rc")"
  fi
  if [ $# -eq 4 ] && [ -d "$3" ]; then
    source "$(dirname "$0")/pack.sh"
    pack_results "$3" "$4" > /dev/null
    if [ -s "$OUT/results-$4.tar.gz" ]; then echo "bg.sh: packed $OUT/results-$4.tar.gz"
    else echo "bg.sh: packing $3 failed" >&2; fi
  fi
  if ! running; then  # killed without writing its status (out of memory, say); what it left is packed above
    echo "bg.sh: the job is gone after ${elapsed}s without an exit status" >&2
    exit 1
  fi
  echo "bg.sh: the job is running (${elapsed}s)"
  ;;
*) usage ;;
esac
