#!/usr/bin/env bash
# The baselines (PID expert, privileged avoider, random actions, standing still) on the 100
# validation tasks, into SCIENCE_DIR/OUT/NAME.json (skipped when already there).
#   launch/science/baselines.sh                                     # the paper's scenario
#   launch/science/baselines.sh baselines_dense --config configs/scenario_dense.yaml
# Config paths are read from the science snapshot, as the runs see them. CORES (default 0-1)
# pins the evaluation; WORKERS (default 2) processes play the tasks.
SCIENCE_DIR=${SCIENCE_DIR:-/root/dclpp-science}
cd "$SCIENCE_DIR" || exit 1
code=$SCIENCE_DIR/code-$(cat CODE_SHA)
export PYTHONPATH=$code MPLBACKEND=Agg OMP_NUM_THREADS=1
# The snapshot has no .git: the evaluation files record this commit instead of "unknown".
export DCLPP_GIT_COMMIT=$(cat "$code/.commit" 2>/dev/null || cat CODE_SHA)
out=${1:-baselines}; shift || true
args=(); for a in "$@"; do [[ $a == configs/* ]] && a=$code/$a; args+=("$a"); done
mkdir -p "$out" logs
for b in pid avoider random still; do
  [ -s "$out/$b.json" ] && continue
  nice -n 3 taskset -c "${CORES:-0-1}" venv/bin/python -m dclpp_dist evaluate --baseline "$b" \
    --tasks 100 --workers "${WORKERS:-2}" "${args[@]}" --out "$out/$b.json" \
    > "logs/${out}_$b.log" 2>&1
done
