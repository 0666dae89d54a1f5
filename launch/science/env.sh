# Sourced by run.sh, run_dist.sh, eval_loop.sh, baselines.sh and reevaluate.sh after their own
# arguments are shifted off, as
#   source "$(dirname "$0")/env.sh" "$@"
# Enters SCIENCE_DIR, points Python at the current snapshot (code-$(cat CODE_SHA)) with one thread
# per math library, records the snapshot's commit for the run log, and sets `args` to the flags
# with their config paths read from the snapshot, as the run will see them.
SCIENCE_DIR=${SCIENCE_DIR:-/root/dclpp-science}
# eval_loop.sh and baselines.sh run without `set -e`: a missing SCIENCE_DIR must stop them here.
cd "$SCIENCE_DIR" || exit 1
short=$(cat CODE_SHA)
code=$SCIENCE_DIR/code-$short
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 MPLBACKEND=Agg
export PYTHONPATH=$code DCLPP_GIT_COMMIT=$(cat "$code/.commit" 2>/dev/null || echo "$short")
mkdir -p runs logs
args=(); for a in "$@"; do [[ $a == configs/* ]] && a=$code/$a; args+=("$a"); done
