# Sourced by train.sh and train_parallel.sh: export a run's policy and pack the small
# files of a results tree into one file (a batch host may return only a few files of
# bounded size, so not the 5.6 MB training checkpoints or TensorBoard events, except the newest one
# of a run that did not finish).

export_run() {  # export_run RUN_DIR: float16 policy of the newest checkpoint -> RUN_DIR/policy.npz
  python3 -c "from actionbench.plugins.training.checkpoints import export_policy; print('exported', export_policy('$1', '$1/policy.npz'))" 2>&1 | tail -1
}

resume_kit() {  # resume_kit RES: the newest checkpoint of each unfinished run (no DONE), 64 MiB at most
  # A run cut by the job's limit resumes from it in a later job (train.sh RESUME=...),
  # not only on the same warm machine: the checkpoints of a batch of 10 seeds (5.6 MB each) fit.
  local total=0 f sz
  (cd "$1" && for ck in $(find . -type d -name checkpoints | sort); do
    [ -f "$(dirname "$ck")/DONE" ] && continue
    f=$(ls "$ck"/ckpt_*.npz 2>/dev/null | sort | tail -1); [ -n "$f" ] || continue
    sz=$(stat -c %s "$f"); [ $((total + sz)) -gt 67108864 ] && { echo "resume kit full: not packing $f" >&2; continue; }
    total=$((total + sz)); echo "$f"
  done)
}

pack_results() {  # pack_results RES TAG -> $OUT/results-TAG.tar.gz (metrics, manifests, policies, final evaluations, DONE)
  # and, for unfinished runs, $OUT/resume-TAG.tar.part-NN: their newest checkpoints as one tar
  # split into 15 MiB parts (a returned file is at most 16 MiB; ingest.py joins them)
  local out=${OUT:-/tmp/out} kit
  mkdir -p "$out" && rm -f "$out/resume-$2.tar.part-"*
  kit=$(resume_kit "$1")
  (cd "$1" && find . \( -name metrics.csv -o -name manifest.json -o -name policy.npz -o -name final_eval.json -o -name DONE \) -print0 \
     | tar --null -T - -czf "$out/results-$2.tar.gz") || return 1
  if [ -n "$kit" ]; then
    (cd "$1" && tar -cf - $kit | split -b 15m -d - "$out/resume-$2.tar.part-") || return 1
  fi
  ls -la "$out"
}
