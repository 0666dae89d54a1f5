#!/usr/bin/env bash
# Stop the science runs so that they resume where they stopped: SIGTERM makes `train --serial`
# finish its step, write a final checkpoint (at the env steps reached, off the 10k grid) and its
# replay snapshot, then exit; `run.sh NAME CORE` resumes from it. A distributed run (run_dist.sh)
# is stopped the same way: its learner writes the final checkpoint. Waits up to WAIT_S (120) s.
#   launch/science/stop.sh [NAME...]       (no name: every run of SCIENCE_DIR that is training)
SCIENCE_DIR=${SCIENCE_DIR:-/root/dclpp-science}
pids=()
if [ $# -eq 0 ]; then
  mapfile -t pids < <(pgrep -f "dclpp_dist train .*runs/")
else
  for name in "$@"; do
    mapfile -t -O "${#pids[@]}" pids < <(pgrep -f "dclpp_dist train .*runs/$name( |$)")
  done
fi
[ ${#pids[@]} -gt 0 ] || { echo "no science run is training"; exit 0; }
# A zombie (exited, not yet reaped by its parent) has stopped: kill -0 alone would count it.
running() { [ -r "/proc/$1/status" ] && ! grep -q '^State:[[:space:]]*Z' "/proc/$1/status" 2>/dev/null; }
kill -TERM "${pids[@]}"
for _ in $(seq 1 "${WAIT_S:-120}"); do
  alive=0; for p in "${pids[@]}"; do running "$p" && alive=1; done
  [ $alive -eq 0 ] && { echo "stopped ${#pids[@]} run(s)"; exit 0; }
  sleep 1
done
echo "still running after ${WAIT_S:-120} s: ${pids[*]}" >&2
exit 1
