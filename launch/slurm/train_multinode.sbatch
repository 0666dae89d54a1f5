#!/bin/bash
# One training run over several nodes of a Slurm allocation (docs/cluster.md):
#
#   sbatch --nodes=3 --cpus-per-task=8 launch/slurm/train_multinode.sbatch \
#       --variant e3 --run-id e3_big --config configs/smoke.yaml [--set k=v ...]
#
# Its arguments go to both the learner and every actor (variant, run id, config files, --set).
# The learner runs here, on the allocation's first node, and listens on that node's address
# (`scontrol show node`'s NodeAddr) at DCLPP_PORT; `srun --relative=1` starts one
# `dclpp-dist actor --connect` on each other node with DCLPP_ACTORS_PER_NODE actor processes.
# Every process reports its Slurm node on the status topic (`dclpp-dist status`). When the run
# reaches its env steps the actors exit 0, then this job ends with the learner's exit code.
#
# Settings (environment, all optional):
#   DCLPP_RUN_DIR           the run directory on the shared filesystem (runs/slurm_<job id>)
#   DCLPP_PORT              the learner's TCP port (7447)
#   DCLPP_ACTORS_PER_NODE   actor processes on each actor node (the CPUs Slurm gave a task there)
#   DCLPP_LEARNER_ARGS      learner-only flags, split on spaces (e.g. "--env-steps 200000 --device cuda")
#   DCLPP_PYTHON            the interpreter that has dclpp_dist (python3)
#
# Preemption: SIGTERM (a preemption, or --signal's lead before --time) stops the learner at a
# checkpoint with its replay, the actors stop, and an unfinished run requeues this job; the
# requeued job resumes with `--auto-resume` (a preemption is requeued by Slurm itself). `scancel`
# stops it the same way without requeueing.
#SBATCH --job-name=dclpp-multinode
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=1
#SBATCH --requeue
#SBATCH --signal=B:TERM@300
#SBATCH --open-mode=append
set -uo pipefail
[ -n "${SLURM_JOB_ID:-}" ] || { echo "dclpp: submit this script with sbatch" >&2; exit 2; }
PY=${DCLPP_PYTHON:-python3}
PORT=${DCLPP_PORT:-7447}
RUN_DIR=${DCLPP_RUN_DIR:-runs/slurm_${SLURM_JOB_ID}}
ACTORS=${DCLPP_ACTORS_PER_NODE:-${SLURM_CPUS_PER_TASK:-1}}
read -r -a LEARNER_ARGS <<<"${DCLPP_LEARNER_ARGS:-}"
NODES=${SLURM_JOB_NUM_NODES:-1}
say() { echo "[dclpp $(date +%FT%T)] job $SLURM_JOB_ID (restart ${SLURM_RESTART_COUNT:-0}): $*"; }
[ "$NODES" -ge 2 ] || { say "needs --nodes=2 or more (the learner's node and actor nodes)"; exit 2; }

first=$(scontrol show hostnames "$SLURM_JOB_NODELIST" | head -n 1)
addr=$(scontrol show node "$first" | grep -o 'NodeAddr=[^ ]*' | head -n 1 | cut -d= -f2)
addr=${addr:-$first}
ENDPOINT="tcp/$addr:$PORT"

stopping=0
learner=
actors=
on_term() {
    stopping=1
    say "SIGTERM: stopping the run at a checkpoint"
    [ -z "$learner" ] || kill -TERM "$learner" 2>/dev/null
    [ -z "$actors" ] || kill -TERM "$actors" 2>/dev/null
}
trap on_term TERM
wait_for() {  # PID: its exit code, waiting again when a trapped signal interrupted `wait`
    local rc=0
    wait "$1" || rc=$?
    while [ "$rc" -gt 128 ] && kill -0 "$1" 2>/dev/null; do
        rc=0
        wait "$1" || rc=$?
    done
    return "$rc"
}

mkdir -p "$RUN_DIR"
say "learner on $first ($ENDPOINT), $((NODES - 1)) actor node(s) x $ACTORS actor(s); run dir $RUN_DIR"
"$PY" -m dclpp_dist learner --auto-resume --run-dir "$RUN_DIR" --listen "$ENDPOINT" \
    "$@" "${LEARNER_ARGS[@]}" &
learner=$!
srun --relative=1 --nodes=$((NODES - 1)) --ntasks=$((NODES - 1)) --ntasks-per-node=1 \
    --kill-on-bad-exit=0 \
    "$PY" -m dclpp_dist actor --connect "$ENDPOINT" --actors "$ACTORS" "$@" &
actors=$!
lrc=0
wait_for "$learner" || lrc=$?
learner=
say "learner exited $lrc"
# The actors leave by themselves once the learner said the run finished; bound the wait.
for _ in $(seq 120); do
    kill -0 "$actors" 2>/dev/null || break
    sleep 1
done
kill -0 "$actors" 2>/dev/null && { say "actors still running 120 s after the learner: stopping them"; kill -TERM "$actors"; }
arc=0
wait_for "$actors" || arc=$?
actors=
say "actors exited $arc"
if [ "$stopping" = 1 ]; then
    info=$(scontrol show job -o "$SLURM_JOB_ID" 2>/dev/null)
    state=$(grep -o 'JobState=[A-Z_]*' <<<"$info" | head -n 1)
    restarts=$(grep -o 'Restarts=[0-9]*' <<<"$info" | head -n 1 | cut -d= -f2)
    # RUNNING with Restarts unchanged: --signal's lead before the time limit, requeued here. A
    # preemption or `scontrol requeue` (Restarts already counted) is requeued by Slurm itself;
    # `scancel` (COMPLETING, Restarts unchanged) is not requeued.
    [ "${restarts:-0}" -gt "${SLURM_RESTART_COUNT:-0}" ] && state=requeued-by-slurm
    if [ "$state" = JobState=RUNNING ] && ! "$PY" - "$RUN_DIR" <<'PYEOF'
import json, sys
from pathlib import Path
events = [json.loads(l) for l in (Path(sys.argv[1]) / "run_log.jsonl").read_text().splitlines() if l.strip()]
sys.exit(0 if events and events[-1].get("stopped_by") == "finished" else 1)
PYEOF
    then
        say "not finished: requeueing job $SLURM_JOB_ID (it resumes from its checkpoint)"
        scontrol requeue "$SLURM_JOB_ID" && exit 0
    fi
fi
[ "$lrc" -ne 0 ] && exit "$lrc"
exit "$arc"
