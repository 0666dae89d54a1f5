#!/usr/bin/env bash
# Start or resume one paper-scale serial run, pinned to one core, outside the work tree.
#   launch/science/run.sh NAME CORE [train flags...]      e.g.
#   launch/science/run.sh e3_s1 0 --variant e3 --set run.seed=1
#   launch/science/run.sh b0_s1 1 --variant b0 --set run.seed=1 --set run.stop_on_nonfinite=false
#   launch/science/run.sh b0floor_s1 1 --config configs/b0_floor.yaml --set run.seed=1
# A run directory that holds a checkpoint is resumed (`train --serial --resume`; the flags are
# then taken from its stored config), else the run starts. SCIENCE_DIR (default
# /root/dclpp-science) holds venv/, runs/, logs/ and code-<commit>/ snapshots of the package, so
# that editing the work tree never changes a running run. `snapshot.sh` makes the snapshot.
set -euo pipefail
name=$1; core=$2; shift 2
source "$(dirname "$0")/env.sh" "$@"
if ls "runs/$name"/checkpoints/step_*.pt >/dev/null 2>&1; then
  exec taskset -c "$core" venv/bin/python -m dclpp_dist train --serial --resume "runs/$name" \
    >> "logs/$name.log" 2>&1
else
  exec taskset -c "$core" venv/bin/python -m dclpp_dist train --serial --run-dir "runs/$name" \
    --run-id "$name" "${args[@]}" >> "logs/$name.log" 2>&1
fi
