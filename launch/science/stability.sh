#!/usr/bin/env bash
# The default profile's stability check (issue "Training works out of the box"): default B0 and
# default E3, `train --serial`, each seed for ENV_STEPS (20,000) env steps, one after another on
# one core, through run.sh (so each is resumable and named stab_<variant>_s<seed>).
#   launch/science/stability.sh CORE "b0:1 b0:2 e3:3 ..."
# A run already at ENV_STEPS is skipped. Afterwards `python launch/science/stability_table.py
# SCIENCE_DIR/runs/stab_*` reads every health file and run log into the table.
set -uo pipefail
SCIENCE_DIR=${SCIENCE_DIR:-/root/dclpp-science}
ENV_STEPS=${ENV_STEPS:-20000}
here=$(cd "$(dirname "$0")" && pwd)
core=$1; shift
for item in $1; do
  variant=${item%%:*}; seed=${item##*:}
  name=stab_${variant}_s${seed}
  done_ckpt=$(printf '%s/runs/%s/checkpoints/step_%09d.pt' "$SCIENCE_DIR" "$name" "$ENV_STEPS")
  [ -e "$done_ckpt" ] && continue
  nice -n "${TRAIN_NICE:-0}" "$here/run.sh" "$name" "$core" --variant "$variant" \
    --set run.seed="$seed" --env-steps "$ENV_STEPS"
done
