#!/usr/bin/env bash
# The baselines (PID expert, privileged avoider, random actions, standing still) on the 100
# validation tasks, into SCIENCE_DIR/OUT/NAME.json (skipped when already there).
#   launch/science/baselines.sh                                     # the paper's scenario
#   launch/science/baselines.sh baselines_dense --config configs/scenario_dense.yaml
# Config paths are read from the science snapshot, as the runs see them. CORES (default 0-1)
# pins the evaluation; WORKERS (default 2) processes play the tasks.
out=${1:-baselines}; shift || true
source "$(dirname "$0")/env.sh" "$@"
mkdir -p "$out"
for b in pid avoider random still; do
  [ -s "$out/$b.json" ] && continue
  nice -n 3 taskset -c "${CORES:-0-1}" venv/bin/python -m dclpp_dist evaluate --baseline "$b" \
    --tasks 100 --workers "${WORKERS:-2}" "${args[@]}" --out "$out/$b.json" \
    > "logs/${out}_$b.log" 2>&1
done
