#!/usr/bin/env bash
# Snapshot the committed package (HEAD) for the science runs and make it the current one, with
# launch/science's scripts and queues copied into SCIENCE_DIR and the repository's results/
# recorded for queue.sh (SCIENCE_DIR/RESULTS_DIR); create SCIENCE_DIR/venv with the
# package's dependencies the first time.
set -euo pipefail
SCIENCE_DIR=${SCIENCE_DIR:-/root/dclpp-science}
repo=$(cd "$(dirname "$0")/../.." && pwd)
sha=$(git -C "$repo" rev-parse HEAD); short=${sha:0:7}
mkdir -p "$SCIENCE_DIR/code-$short" "$SCIENCE_DIR/runs" "$SCIENCE_DIR/logs"
git -C "$repo" archive HEAD | tar -x -C "$SCIENCE_DIR/code-$short"
echo "$sha" > "$SCIENCE_DIR/code-$short/.commit"
echo "$short" > "$SCIENCE_DIR/CODE_SHA"
# queue.sh reads the committed copies of the runs here (a lost run is never restarted silently).
echo "$repo/results" > "$SCIENCE_DIR/RESULTS_DIR"
# The scripts and queues run from SCIENCE_DIR at the snapshot's version, so that editing the work
# tree never changes a running loop. Each file is replaced by a rename, never rewritten in place:
# a running bash keeps reading the file it opened.
mkdir -p "$SCIENCE_DIR/queues"
for f in "$SCIENCE_DIR/code-$short"/launch/science/*.sh "$SCIENCE_DIR/code-$short"/launch/science/queues/*.txt; do
  [ -e "$f" ] || continue
  dest=$SCIENCE_DIR/$([[ $f == */queues/* ]] && echo queues/)$(basename "$f")
  cp "$f" "$dest.new" && mv -f "$dest.new" "$dest"
done
if [ ! -x "$SCIENCE_DIR/venv/bin/python" ]; then
  python3 -m venv "$SCIENCE_DIR/venv"
  "$SCIENCE_DIR/venv/bin/pip" install -q torch==2.13.0
  "$SCIENCE_DIR/venv/bin/pip" install -q "$SCIENCE_DIR/code-$short"
fi
echo "science code is now $short ($SCIENCE_DIR/code-$short)"
