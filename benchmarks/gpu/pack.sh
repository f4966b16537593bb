# Sourced by train.sh and train_parallel.sh: export a run's policy and pack the small
# files of a results tree for the device tool (at most 8 files of at most 16 MiB come
# back, so not the 5.6 MB training checkpoints or TensorBoard events).

export_run() {  # export_run RUN_DIR: float16 policy of the newest checkpoint -> RUN_DIR/policy.npz
  python3 -c "from actionbench.plugins.training.checkpoints import export_policy; print('exported', export_policy('$1', '$1/policy.npz'))" 2>&1 | tail -1
}

pack_results() {  # pack_results RES TAG: metrics, manifests, policies, DONE -> $OUT/results-TAG.tar.gz
  mkdir -p "${OUT:-/tmp/out}"
  (cd "$1" && tar -czf "${OUT:-/tmp/out}/results-$2.tar.gz" $(find . -name metrics.csv -o -name manifest.json -o -name policy.npz -o -name DONE)) \
    && ls -la "${OUT:-/tmp/out}"
}
