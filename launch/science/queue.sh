#!/usr/bin/env bash
# Science runs one after another on one core, so that a core never idles between runs:
#   nohup launch/science/queue.sh CORE QUEUE_FILE >> SCIENCE_DIR/logs/queue_CORE.log 2>&1 &
# Each line of QUEUE_FILE is `NAME [train flags...]`, as on run.sh's command line (blank lines
# and # comments are skipped). A finished run (its newest checkpoint at its config's target env
# steps) is skipped; any other is started or resumed by run.sh. When a run returns unfinished
# (stop.sh at a session's end, a crash, a non-finite stop), the queue stops there: a stopped
# session never has the next run started behind its back, and the same command resumes it all.
# On a new machine (the science directory lost) the committed copies decide: RESULTS_DIR (default:
# the results/ of the repository that `snapshot.sh` copied, recorded in SCIENCE_DIR/RESULTS_DIR)
# holds `collect`'s copy of every run. A run with no checkpoint here whose copy there is finished
# is skipped; one whose copy there stopped short is not started again under its name (that would
# be a second start with the first one's name, and its `collect` would overwrite the first's
# committed outputs): the queue stops and says to give the restart a new name.
set -uo pipefail
SCIENCE_DIR=${SCIENCE_DIR:-/root/dclpp-science}
here=$(cd "$(dirname "$0")" && pwd)
core=${1:?usage: queue.sh CORE QUEUE_FILE}; queue=${2:?usage: queue.sh CORE QUEUE_FILE}
[ -r "$queue" ] || { echo "queue file not readable: $queue" >&2; exit 2; }
results=${RESULTS_DIR:-$(cat "$SCIENCE_DIR/RESULTS_DIR" 2>/dev/null)}
stamp() { date -u +%FT%TZ; }
has_checkpoint() { compgen -G "$SCIENCE_DIR/runs/$1/checkpoints/step_*.pt" >/dev/null; }
committed() {  # NAME: prints the status of its committed copy, if RESULTS_DIR holds one
  [ -n "$results" ] || return 1
  python3 - "$results/$1/run_info.json" <<'PY'
import json, sys
try:
    print(json.load(open(sys.argv[1]))["status"])
except (OSError, ValueError, KeyError, TypeError):
    sys.exit(1)
PY
}
finished() {  # NAME: true when its newest checkpoint has reached its target env steps
  python3 - "$SCIENCE_DIR/runs/$1" <<'PY'
import json, pathlib, sys
d = pathlib.Path(sys.argv[1])
try:
    target = int(json.loads((d / "config.json").read_text())["run"]["env_steps"])
except (OSError, ValueError, KeyError, TypeError):
    sys.exit(1)
steps = [int(p.stem[len("step_"):]) for p in (d / "checkpoints").glob("step_*.pt")]
sys.exit(0 if steps and max(steps) >= target else 1)
PY
}
# The queue is read on fd 3, so that a run never reads it from its stdin.
while read -r -u 3 name flags; do
  [[ -z ${name:-} || $name == \#* ]] && continue
  if finished "$name"; then echo "$(stamp) $name: finished, skipped"; continue; fi
  if ! has_checkpoint "$name" && status=$(committed "$name"); then
    if [ "$status" = finished ]; then
      echo "$(stamp) $name: finished (committed in $results/$name), skipped"; continue
    fi
    echo "$(stamp) $name: $results/$name holds a start of this run ($status), but" \
      "$SCIENCE_DIR/runs/$name has no checkpoint (its directory was lost): not started again" \
      "under the same name; give the restart a new name in $queue (for example ${name}r)"
    exit 1
  fi
  echo "$(stamp) $name: run.sh $name $core $flags"
  # shellcheck disable=SC2086  # the flags are words, as typed on run.sh's command line
  "$here/run.sh" "$name" "$core" $flags < /dev/null
  rc=$?
  if ! finished "$name"; then
    echo "$(stamp) $name: returned unfinished (exit $rc); the queue stops here"
    exit 1
  fi
  echo "$(stamp) $name: finished"
done 3< "$queue"
echo "$(stamp) queue $queue: every run finished"
