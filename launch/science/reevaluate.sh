#!/usr/bin/env bash
# Re-evaluate committed checkpoints with the current science snapshot on this box, so that rows
# of one table come from one evaluator (one code commit, one host):
#   launch/science/reevaluate.sh results/e3_s1/checkpoints/step_000200000.pt ...
# Each checkpoint is copied to SCIENCE_DIR/reeval/<run>/checkpoints/, with its run's config.json
# (the committed file and its original evaluation stay untouched), and played on the 100
# validation tasks there; an existing re-evaluation is kept. Each reeval/<run> is then a run
# directory that `report` reads; commit its config.json and checkpoints/*.eval.* (not the
# checkpoint: it is committed already) under results/reeval/<run>/.
set -euo pipefail
# The checkpoints are named relative to the caller; env.sh enters SCIENCE_DIR.
ckpts=()
for ckpt in "$@"; do
  [ -f "$ckpt" ] || { echo "no such checkpoint: $ckpt" >&2; exit 2; }
  ckpts+=("$(cd "$(dirname "$ckpt")" && pwd)/$(basename "$ckpt")")
done
source "$(dirname "$0")/env.sh"
for ckpt in "${ckpts[@]}"; do
  run_dir=$(dirname "$(dirname "$ckpt")")
  run=$(basename "$run_dir")
  dest=$SCIENCE_DIR/reeval/$run/checkpoints
  mkdir -p "$dest"
  cp -n "$ckpt" "$dest/"
  [ -f "$run_dir/config.json" ] && cp -n "$run_dir/config.json" "$SCIENCE_DIR/reeval/$run/"
  nice -n "${EVAL_NICE:-0}" "$SCIENCE_DIR/venv/bin/python" -m dclpp_dist evaluate \
    "$dest/$(basename "$ckpt")" --tasks 100 --workers 1 >> "$SCIENCE_DIR/logs/reeval_$run.log" 2>&1
done
