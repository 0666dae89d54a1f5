#!/usr/bin/env bash
# The three baselines (PID expert, random actions, standing still) on the 100 validation tasks of
# the paper's scenario, into SCIENCE_DIR/baselines/NAME.json (skipped when already there).
SCIENCE_DIR=${SCIENCE_DIR:-/root/dclpp-science}
cd "$SCIENCE_DIR" || exit 1
export PYTHONPATH=$SCIENCE_DIR/code-$(cat CODE_SHA) MPLBACKEND=Agg OMP_NUM_THREADS=1
mkdir -p baselines
for b in pid random still; do
  [ -s "baselines/$b.json" ] && continue
  nice -n 3 venv/bin/python -m dclpp_dist evaluate --baseline "$b" --tasks 100 --workers 2 \
    --out "baselines/$b.json" > "logs/baseline_$b.log" 2>&1
done
