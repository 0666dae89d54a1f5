#!/usr/bin/env bash
# Rewrites results/stability/README.md from the collected bundles (run from the repo root):
#   launch/science/stability_readme.sh
# The table and table.json come from launch/science/stability_table.py; the prose around them
# says how the runs were made.
set -euo pipefail
py=${PYTHON:-.venv/bin/python}
table=$("$py" launch/science/stability_table.py --json results/stability/table.json results/stability/stab_*)
n=$(ls -d results/stability/stab_* | wc -l)
cat > results/stability/README.md <<MD
# The default profile's stability runs (issue "Training works out of the box", item 2)

Default B0 and default E3 (\`model.reciprocal_floor_m\` = 0.01 m, every other setting the
paper's), \`train --serial\`, 20,000 env steps each, one run per core, pinned. $n of the 10 runs
(variants B0 and E3 × seeds 1–5) are here; each folder is \`dclpp-dist collect\`'s bundle of one
run (config, run log, health files, CSV logs, final policy).

$table

A run passes when it reached 20,000 env steps, its run log records no stop, and every health
file is finite with no non-finite optimiser element (the learner checks its optimiser state every
100 updates and stops on a non-finite one, so a run that reached its target never held one at a
check). "largest critic Adam v": the largest \`exp_avg_sq\` element of the critic's optimiser in
any health file; with the paper's ε = 1e-8 the α element of that state overflowed to inf within
300–500 updates (issue 23's report).

Commands (machine: this project's 2-core AMD EPYC VM, no AMX). Seeds 1–3 took about 32 min per
run with two runs and other work sharing the box; \`stab_b0_s2\` and \`stab_e3_s1\` were paused
with SIGSTOP for 12 minutes while the docker test ran, and \`stab_b0_s3\` and \`stab_e3_s3\` ran at
nice 19 for an hour beside the full test suite; their run_info wall times include that. Seed 4
of both was stopped by the end of a session after its 10,000-step checkpoint and resumed from it
(\`train --serial --resume\`, two \`start\` entries in its run log). Seed 5 of both ran without a
break, about 16 min each, two runs on the box:

\`\`\`
launch/science/snapshot.sh && cp launch/science/*.sh launch/science/*.py /root/dclpp-science/
cd /root/dclpp-science
./stability.sh 0 "b0:1 e3:1 b0:3 b0:4 b0:5" &      # launch/science/stability.sh: core, variant:seed list
./stability.sh 1 "e3:2 b0:2 e3:3 e3:4 e3:5" &
dclpp-dist collect runs/stab_* --out results/stability
launch/science/stability_readme.sh                 # this file, with stability_table.py's table
\`\`\`
MD
