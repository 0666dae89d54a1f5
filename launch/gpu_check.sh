#!/usr/bin/env bash
# GPU check of dclpp-dist: one command, at most 10 minutes, on a GPU machine as it is (issue #14).
#
# Planned machine: one H100, 16 cores, Python 3.12, torch with CUDA (never reinstalled here), no
# internet, no torchrl/tensordict/eclipse-zenoh/ir-sim/shapely. Carry their wheels in .whl/:
#   here:   /work/shared/tools/device-wheels.sh   (from the repo root: torchrl, tensordict,
#           eclipse-zenoh, ir-sim, shapely and their small deps, ~17 MB), plus pytest for step 1:
#           python3 -m pip download -q --no-deps --only-binary=:all: -d .whl pytest pluggy \
#               iniconfig packaging pygments   (all pure-Python wheels)
#   there:  launch/gpu_check.sh                   (device tool: carry [".whl"], timeout_s 600)
# The wheels are installed with --no-index --no-deps into $SITE (default /tmp/dclpp-site), any
# torch/nvidia/triton wheel among them is left out, and the package runs as `python -m dclpp_dist`
# from this checkout (no console script). Without .whl/ the packages already importable are used.
#
# Steps, each under its own time limit, all within BUDGET_S (default 580 s):
#   versions  torch, CUDA, tensordict, torchrl, zenoh, ir-sim, triton, the GPU      ~10 s
#   1 tests   CUDA unit tests + the CPU tests of the graph path (pytest)            ~30-60 s, cap 75
#   2 bench   `bench learner`: eager, cudagraphs, compile, compile+cudagraphs, prefetch 0 and 4,
#             b0 then g2 (16 runs; each ~10 s, the first compile of a variant ~60 s), then
#             b0 compile+cudagraphs with the replay on the GPU (replay.device_storage)  cap 320 s
#             (estimates from a read of the code: no GPU has run this script yet)
#   3 serial  `train --serial --device cuda` to 400 env steps with checkpoints, then
#             `train --resume` (2 actors, CUDA learner) to 600                       ~50 s, cap 85
#   4 dist    `train --device cuda --actors 14` (cudagraphs, prefetch 4); env steps/s and
#             updates/s from the status topic after DIST_MEASURE_S (40 s)           ~70 s, cap 85
# A step that would start with too little time left reports "skipped: out of time"; on a machine
# without CUDA (or with GPU_CHECK_NO_CUDA=1) every step reports "skipped: no CUDA".
# Every bench prints updates/s against the 1000/s goal, GPU ms per update (CUDA events) next to
# wall ms, sample ms, kernels per update, warm-up (compile + capture) seconds and peak memory.
#
# Output, written as it goes (a partial log is useful): $OUT/gpu_check.log (console),
# $OUT/results.tsv (one line per finished step), $OUT/bench.jsonl (one bench JSON per line),
# $OUT/*.out (each step's own output). OUT defaults to ./gpu_check_out. A PASS/FAIL table ends it;
# the exit status is 1 when a step failed, else 0 (skipped steps do not fail).
#
#   launch/gpu_check.sh
#   PYTHON=.venv/bin/python GPU_CHECK_NO_CUDA=1 launch/gpu_check.sh     # dry run, ~15 s
#   VARIANTS=b0 MODES="eager compile+cudagraphs" UPDATES=500 launch/gpu_check.sh
#   DEVICE=cpu VARIANTS=b0 MODES=eager DEVICE_REPLAY_FLAGS=--cudagraphs UPDATES=20 ACTORS=2 \
#       DIST_MEASURE_S=10 launch/gpu_check.sh   # rehearsal of the mechanics on a CPU (~4 min)
set -uo pipefail
cd "$(dirname "$0")/.."
REPO=$PWD

PYTHON=${PYTHON:-python3}
WHEELS=${WHEELS:-.whl}
SITE=${SITE:-/tmp/dclpp-site}
OUT=${OUT:-$REPO/gpu_check_out}
BUDGET_S=${BUDGET_S:-580}
UPDATES=${UPDATES:-2000}
VARIANTS=${VARIANTS-b0 g2}  # "" runs no bench matrix
MODES=${MODES:-eager cudagraphs compile compile+cudagraphs}
PREFETCHES=${PREFETCHES:-0 4}
ACTORS=${ACTORS:-14}
DIST_MEASURE_S=${DIST_MEASURE_S:-40}
DEVICE=${DEVICE:-cuda}  # cpu: a rehearsal of this script's mechanics (no GPU figures)
DEVICE_REPLAY_FLAGS=${DEVICE_REPLAY_FLAGS---compile --cudagraphs}  # "" leaves that bench out
LIMIT_SCALE=${LIMIT_SCALE:-1}  # multiplies every step's and phase's limit (slow rehearsal boxes)
GOAL=1000
export MPLBACKEND=Agg PYTHONUNBUFFERED=1

mkdir -p "$OUT"
: > "$OUT/results.tsv"
: > "$OUT/bench.jsonl"
# tee ignores the signals that stop this script, so that the table still reaches the log.
exec > >(trap '' TERM INT HUP; exec tee "$OUT/gpu_check.log") 2>&1
END=$((SECONDS + BUDGET_S))

record() {  # record STEP RESULT DETAIL: one finished step, to the log and results.tsv at once
    printf '%s\t%s\t%s\n' "$1" "$2" "$3" >> "$OUT/results.tsv"
    echo "=== $1: $2${3:+ ($3)}"
}

table() {
    echo
    echo "step                                      result  detail"
    echo "----------------------------------------  ------  ------"
    while IFS=$'\t' read -r name result detail; do
        printf '%-40s  %-6s  %s\n' "$name" "$result" "$detail"
    done < "$OUT/results.tsv"
}
trap 'table' EXIT
CHILD=
STEP=
stopped() {
    echo "=== gpu_check: stopped by a signal${CHILD:+ (stopping the running step)}"
    [ -z "$CHILD" ] || { kill -TERM "$CHILD" 2>/dev/null; record "$STEP" FAIL "stopped by a signal"; }
    exit 143
}
trap stopped TERM INT HUP

phase() {  # phase BUDGET_S: later steps of this phase end by its deadline
    PHASE_END=$((SECONDS + $1 * LIMIT_SCALE))
    [ "$PHASE_END" -le "$END" ] || PHASE_END=$END
}

run_step() {  # run_step NAME LIMIT_S COMMAND...: output to $OUT/NAME.out and the console
    local name=$1 limit=$(($2 * LIMIT_SCALE))
    shift 2
    if [ "$HAVE_CUDA" != 1 ]; then
        record "$name" SKIP "skipped: no CUDA"
        return 1
    fi
    local left=$((PHASE_END - SECONDS))
    if [ "$left" -lt 15 ]; then
        record "$name" SKIP "skipped: out of time"
        return 1
    fi
    [ "$limit" -le "$left" ] || limit=$left
    echo
    echo "=== $name (limit ${limit} s): $*"
    local start=$SECONDS
    # In the background with `wait`, so that a signal stops the script at once (stdin passed on).
    timeout -k 5 "$limit" "$@" <&0 > >(tee "$OUT/$name.out") 2>&1 &
    CHILD=$! STEP=$name
    wait "$CHILD"
    STEP_RC=$?
    CHILD=
    sleep 0.2  # let tee flush
    STEP_S=$((SECONDS - start))
    if [ "$STEP_RC" -eq 124 ] || [ "$STEP_RC" -eq 137 ]; then
        record "$name" FAIL "timed out after ${limit} s"
    elif [ "$STEP_RC" -ne 0 ]; then
        record "$name" FAIL "exit $STEP_RC after ${STEP_S} s, see $name.out"
    fi
    return "$STEP_RC"
}

# ---- install and versions ------------------------------------------------------------------
echo "=== gpu_check $(date -u +%FT%TZ) on $(hostname), repo $REPO, python $PYTHON"
shopt -s nullglob
wheels=()
for w in "$WHEELS"/*.whl; do
    case $(basename "$w") in torch-*|nvidia_*|triton-*) echo "not installing $w (torch stays as it is)" ;;
        *) wheels+=("$w") ;;
    esac
done
shopt -u nullglob
if [ ${#wheels[@]} -gt 0 ]; then
    echo "=== installing ${#wheels[@]} carried wheels into $SITE (--no-index --no-deps)"
    if "$PYTHON" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
            --target "$SITE" "${wheels[@]}"; then
        record install PASS "${#wheels[@]} wheels into $SITE"
    else
        record install FAIL "pip install from $WHEELS failed"
    fi
    export PYTHONPATH=$SITE:$REPO
else
    record install SKIP "no wheels in $WHEELS: the packages $PYTHON already has"
    export PYTHONPATH=$REPO${PYTHONPATH:+:$PYTHONPATH}
fi

"$PYTHON" - <<'EOF'
import importlib.metadata as md
import platform

def version(dist, module=None):
    try:
        return md.version(dist)
    except md.PackageNotFoundError:
        try:
            return getattr(__import__(module or dist), "__version__", "?") + " (no metadata)"
        except ImportError as exc:
            return f"MISSING ({exc})"

import torch
print("torch", torch.__version__, "| cuda build", torch.version.cuda,
      "| cuda available", torch.cuda.is_available())
for dist, module in (("tensordict", None), ("torchrl", None), ("eclipse-zenoh", "zenoh"),
                     ("ir-sim", "irsim"), ("shapely", None), ("triton", None), ("pytest", None)):
    print(f"{dist} {version(dist, module)}")
print("python", platform.python_version())
for i in range(torch.cuda.device_count()):
    p = torch.cuda.get_device_properties(i)
    print(f"gpu {i}: {p.name}, {p.total_memory / 2**30:.1f} GiB, capability {p.major}.{p.minor}")
EOF
[ $? -eq 0 ] || record versions FAIL "python or torch did not start"
if [ -n "${GPU_CHECK_NO_CUDA:-}" ]; then
    HAVE_CUDA=0
    echo "GPU_CHECK_NO_CUDA is set: treating CUDA as absent (dry run)"
elif [ "$DEVICE" = cpu ]; then
    HAVE_CUDA=1
    echo "DEVICE=cpu: rehearsing every step on the CPU; none of its figures is a GPU figure"
else
    HAVE_CUDA=$("$PYTHON" -c 'import torch; print(int(torch.cuda.is_available()))' 2>/dev/null || echo 0)
fi
"$PYTHON" -c 'import dclpp_dist.learning.learner, zenoh, irsim' 2>/dev/null \
    && record imports PASS "dclpp_dist.learning.learner, zenoh, irsim" \
    || record imports FAIL "python -c 'import dclpp_dist.learning.learner, zenoh, irsim' failed"

# ---- 1. tests --------------------------------------------------------------------------------
phase 75
if [ "$HAVE_CUDA" = 1 ] && ! "$PYTHON" -c 'import pytest' 2>/dev/null; then
    record tests FAIL "pytest is not installed: carry its wheels (see this script's header)"
elif run_step tests 75 "$PYTHON" -m pytest -q -p no:cacheprovider -rs \
    tests/unit/test_learner.py tests/unit/learning/test_graph_capture.py tests/unit/learning/test_static_batch.py \
    tests/unit/learning/test_replay_device.py; then
    record tests PASS "$(grep -Eo '[0-9]+ passed[^=]*' "$OUT/tests.out" | tail -n 1)"
fi

# ---- 2. bench learner ------------------------------------------------------------------------
phase 320
bench_line() {  # the figures of the newest bench, one line
    "$PYTHON" - "$1" "$GOAL" <<'EOF'
import json, sys
lines = [l for l in open(sys.argv[1]) if l.startswith("{")]
r = json.loads(lines[-1])
f = lambda k, fmt: "n/a" if r.get(k) is None else format(r[k], fmt)
print(f"{r['updates_per_s']:.0f} upd/s ({'meets' if r['meets_goal'] else 'below'} goal "
      f"{sys.argv[2]}), gpu {f('gpu_ms_per_update', '.3f')} ms, wall {f('wall_ms_per_update', '.3f')} ms, "
      f"sample {f('sample_ms_per_update', '.3f')} ms, {f('kernels_per_update', '.0f')} kernels, "
      f"warm-up {f('warmup_s', '.1f')} s/{r['warmup_updates']} upd, peak {f('peak_memory_mib', '.0f')} MiB, "
      f"captured {r['captured']}")
EOF
}
for variant in $VARIANTS; do
    for mode in $MODES; do
        flags=()
        case $mode in
            eager) ;;
            cudagraphs) flags=(--cudagraphs) ;;
            compile) flags=(--compile) ;;
            compile+cudagraphs) flags=(--compile --cudagraphs) ;;
            *) record "bench-$mode" FAIL "unknown mode (eager, cudagraphs, compile, compile+cudagraphs)"; continue ;;
        esac
        for prefetch in $PREFETCHES; do
            name="bench-$variant-$mode-p$prefetch"
            if run_step "$name" 150 "$PYTHON" -m dclpp_dist bench learner --device "$DEVICE" \
                    --variant "$variant" --updates "$UPDATES" "${flags[@]}" \
                    --set "replay.prefetch_batches=$prefetch"; then
                grep '^{' "$OUT/$name.out" | tail -n 1 | sed "s/^{/{\"check\": \"$name\", /" >> "$OUT/bench.jsonl"
                record "$name" PASS "$(bench_line "$OUT/$name.out" 2>&1)"
            fi
        done
    done
done

# The GPU-resident replay (replay.device_storage), last: it is skipped first when time runs out.
name=bench-b0-compile+cudagraphs-p0-device-replay
# shellcheck disable=SC2086  # DEVICE_REPLAY_FLAGS is a list of flags
if [ -n "$DEVICE_REPLAY_FLAGS" ] && run_step "$name" 150 "$PYTHON" -m dclpp_dist bench learner --device "$DEVICE" --variant b0 \
        --updates "$UPDATES" $DEVICE_REPLAY_FLAGS --fill 100000 \
        --set replay.prefetch_batches=0 --set replay.device_storage=true; then
    grep '^{' "$OUT/$name.out" | tail -n 1 | sed "s/^{/{\"check\": \"$name\", /" >> "$OUT/bench.jsonl"
    record "$name" PASS "$(bench_line "$OUT/$name.out" 2>&1)"
fi

# ---- 3. serial training on CUDA, checkpoint, resume -----------------------------------------
phase 85
SERIAL_DIR=$OUT/runs/serial
rm -rf "$SERIAL_DIR"
common=(--config configs/smoke.yaml --set run.checkpoint_every_env_steps=200 --set run.warmup_episodes=2)
if run_step train-serial 45 "$PYTHON" -m dclpp_dist train --serial --device "$DEVICE" --run-dir "$SERIAL_DIR" \
        --run-id gpucheck-serial --env-steps 400 "${common[@]}"; then
    record train-serial PASS "$(ls "$SERIAL_DIR/checkpoints" | tr '\n' ' ')"
    port=$("$PYTHON" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
    if run_step train-resume 40 "$PYTHON" -m dclpp_dist train --resume "$SERIAL_DIR" --device "$DEVICE" \
            --actors 2 --env-steps 600 --listen "tcp/127.0.0.1:$port"; then
        if [ -f "$SERIAL_DIR/checkpoints/step_000000600.pt" ]; then
            record train-resume PASS "$(ls "$SERIAL_DIR/checkpoints" | tr '\n' ' ')"
        else
            record train-resume FAIL "no checkpoint at 600 env steps: $(ls "$SERIAL_DIR/checkpoints" | tr '\n' ' ')"
        fi
    fi
else
    [ "$HAVE_CUDA" = 1 ] && record train-resume SKIP "the serial run it resumes failed"
    [ "$HAVE_CUDA" = 1 ] || record train-resume SKIP "skipped: no CUDA"
fi

# ---- 4. distributed training on CUDA, rates from the status topic ----------------------------
phase 85
mkdir -p "$OUT/runs"
rm -rf "$OUT/runs/dist"
run_step train-dist 85 "$PYTHON" - "$OUT/runs/dist" "$ACTORS" "$DIST_MEASURE_S" "$DEVICE" <<'EOF' \
    && record train-dist PASS "$(tail -n 1 "$OUT/train-dist.out")"
import json, os, signal, socket, subprocess, sys, time
run_dir, actors, measure_s, device = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
py = [sys.executable, "-m", "dclpp_dist"]
train = subprocess.Popen(py + ["train", "--device", device, "--actors", str(actors), "--run-id",
                               "gpucheck", "--listen", endpoint, "--run-dir", run_dir,
                               "--config", "configs/smoke.yaml", "--env-steps", "1000000",
                               "--set", "sac.cudagraphs=true", "--set", "replay.prefetch_batches=4"],
                         stdout=open(run_dir + ".log", "w"), stderr=subprocess.STDOUT)

def status():
    out = subprocess.run(py + ["status", "--connect", endpoint, "--run-id", "gpucheck", "--once",
                               "--json", "--timeout", "10"], capture_output=True, text=True)
    rows = [json.loads(l) for l in out.stdout.splitlines() if l.startswith("{")]
    return next((r for r in rows if r["role"] == "learner"), None), [r for r in rows if r["role"] == "actor"]

started, first = time.monotonic(), None
learner, actor_rows = None, []
try:
    while time.monotonic() - started < 60 + measure_s and train.poll() is None:
        learner, actor_rows = status()
        if learner and learner["updates"] > 0 and first is None:
            first = time.monotonic()
            print(f"learner updating after {first - started:.0f} s; measuring for {measure_s:g} s")
        if first is not None and time.monotonic() - first >= measure_s:
            break
        time.sleep(5)
finally:
    if train.poll() is None:
        train.send_signal(signal.SIGINT)  # final checkpoint, exit 0
    try:
        rc = train.wait(30)
    except subprocess.TimeoutExpired:
        train.kill()
        rc = "killed"
print(f"train exit {rc}; its log: {run_dir}.log")
if not learner or first is None:
    sys.exit(f"no learner status with updates > 0 from {endpoint}")
actor_rate = sum(r.get("env_steps_per_s", 0.0) for r in actor_rows)
print(f"{learner['actors_alive']}/{actors} actors, env steps/s {learner['transitions_per_s']:.0f} "
      f"(actors report {actor_rate:.0f}), updates/s {learner['updates_per_s']:.0f}, "
      f"utd {learner['utd_ratio']:.2f}, updates {learner['updates']}")
sys.exit(0 if rc == 0 and learner["actors_alive"] == actors else 1)
EOF

# ---- summary ---------------------------------------------------------------------------------
trap - EXIT
table
if grep -q $'\tFAIL\t' "$OUT/results.tsv"; then
    echo "gpu_check: FAILED ($(grep -c $'\tFAIL\t' "$OUT/results.tsv") steps); log in $OUT"
    exit 1
fi
echo "gpu_check: no step failed ($(grep -c $'\tPASS\t' "$OUT/results.tsv") passed, $(grep -c $'\tSKIP\t' "$OUT/results.tsv") skipped); log in $OUT"
