#!/usr/bin/env bash
# Science runs one after another on one core, so that a core never idles between runs:
#   nohup launch/science/queue.sh CORE QUEUE_FILE >> SCIENCE_DIR/logs/queue_CORE.log 2>&1 &
# Each line of QUEUE_FILE is `NAME [train flags...]`, as on run.sh's command line (blank lines
# and # comments are skipped). A finished run (its newest checkpoint at its config's target env
# steps) is skipped; any other is started or resumed by run.sh. When a run returns unfinished
# (stop.sh at a session's end, a crash, a non-finite stop), the queue stops there: a stopped
# session never has the next run started behind its back, and the same command resumes it all.
set -uo pipefail
SCIENCE_DIR=${SCIENCE_DIR:-/root/dclpp-science}
here=$(cd "$(dirname "$0")" && pwd)
core=${1:?usage: queue.sh CORE QUEUE_FILE}; queue=${2:?usage: queue.sh CORE QUEUE_FILE}
[ -r "$queue" ] || { echo "queue file not readable: $queue" >&2; exit 2; }
stamp() { date -u +%FT%TZ; }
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
