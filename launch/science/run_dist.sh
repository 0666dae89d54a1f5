#!/usr/bin/env bash
# Start or resume one distributed science run: `dclpp-dist train` (learner + ACTORS local actor
# processes over Zenoh on loopback), outside the work tree, on the CPUs given (issue 24, 2.4):
#   launch/science/run_dist.sh NAME CPUS [train flags...]      e.g.
#   launch/science/run_dist.sh dist_dense_e3_s1 0,1 --variant e3 \
#       --config configs/scenario_dense.yaml --set run.seed=1
# Underneath: `train --auto-resume --run-dir runs/NAME --run-id NAME --actors ${ACTORS:-1}
# --threads 1 --listen tcp/127.0.0.1:${PORT:-7447} FLAGS`, at the science snapshot, with one
# torch thread per process as the serial runs have. It resumes a run directory that holds a
# checkpoint; stop.sh stops it like a serial run (SIGTERM: the learner writes its final
# checkpoint). The learner and its actor are separate processes, so on two CPUs each has one.
set -euo pipefail
name=$1; cpus=$2; shift 2
source "$(dirname "$0")/env.sh" "$@"
exec taskset -c "$cpus" venv/bin/python -m dclpp_dist train --auto-resume --run-dir "runs/$name" \
  --run-id "$name" --actors "${ACTORS:-1}" --threads 1 --listen "tcp/127.0.0.1:${PORT:-7447}" \
  "${args[@]}" >> "logs/$name.log" 2>&1
