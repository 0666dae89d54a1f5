#!/usr/bin/env bash
# Evaluate every new checkpoint of the science runs on the 100 validation tasks, then wait a
# minute and look again (at most ITERATIONS rounds): `evaluate RUN_DIR` skips evaluated ones.
SCIENCE_DIR=${SCIENCE_DIR:-/root/dclpp-science}
cd "$SCIENCE_DIR" || exit 1
export PYTHONPATH=$SCIENCE_DIR/code-$(cat CODE_SHA) MPLBACKEND=Agg OMP_NUM_THREADS=1
for _ in $(seq 1 "${ITERATIONS:-2000}"); do
  for r in runs/*/; do
    ls "$r"checkpoints/step_*.pt >/dev/null 2>&1 || continue
    nice -n 3 venv/bin/python -m dclpp_dist evaluate "$r" --tasks 100 --workers 1 \
      >> "logs/eval_$(basename "$r").log" 2>&1
  done
  sleep 60
done
