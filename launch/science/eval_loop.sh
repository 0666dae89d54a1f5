#!/usr/bin/env bash
# Evaluate every new checkpoint of the science runs on the 100 validation tasks, then wait a
# minute and look again (at most ITERATIONS rounds). Only the protocol's checkpoints are played,
# those at multiples of EVAL_EVERY env steps (default 10,000): a run stopped by `stop.sh` writes
# a final checkpoint at whatever step it had reached, so that it resumes without losing work,
# and that one is not a point of the success curve. RUNS="e3_s1 b0_s1" restricts it to those
# runs (default: every run), so that two loops can share the runs without racing; EVAL_NICE (3)
# is its niceness beside the training runs.
EVAL_EVERY=${EVAL_EVERY:-10000}
# SCIENCE_DIR (default /root/dclpp-science), the snapshot, its commit (recorded in each
# evaluation file) and one thread per math library.
source "$(dirname "$0")/env.sh"
for _ in $(seq 1 "${ITERATIONS:-2000}"); do
  for r in runs/*/; do
    if [ -n "${RUNS:-}" ] && [[ " $RUNS " != *" $(basename "$r") "* ]]; then continue; fi
    for c in "$r"checkpoints/step_*.pt; do
      [ -e "$c" ] || continue
      step=$(basename "$c" .pt); step=$((10#${step#step_}))
      [ $((step % EVAL_EVERY)) -eq 0 ] || continue
      [ -e "${c%.pt}.eval.json" ] && continue
      nice -n "${EVAL_NICE:-3}" venv/bin/python -m dclpp_dist evaluate "$c" --tasks 100 --workers 1 \
        >> "logs/eval_$(basename "$r").log" 2>&1
    done
  done
  sleep 60
done
