#!/usr/bin/env bash
# The GPU benchmark batch (after setup.sh): env throughput vs the raw MJX-Warp ceiling,
# IK throughput, DR cost. JSON goes to $OUT (and benchmarks/results/ there).
set -uo pipefail
source /tmp/abenv
export ACTIONBENCH_BENCH_OUT=${OUT:-benchmarks/results}
filter() { grep -v -E "^Module |linesearch|solver iterations|Warp CUDA|^   " ; }
python3 benchmarks/env_throughput.py --worlds ${ENV_WORLDS:-256 1024 4096} --steps ${ENV_STEPS:-40} --testspeed --compare-action-spaces 1024 --repeats ${ENV_REPEATS:-1} 2>&1 | filter
python3 benchmarks/ik_throughput.py 2>&1 | filter | tail -12
[ -f benchmarks/dr_cost.py ] && timeout 180 python3 benchmarks/dr_cost.py --worlds 1024 2>&1 | filter | tail -12
true
