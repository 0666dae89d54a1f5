#!/usr/bin/env bash
# GPU check of the learner: torch/CUDA info, the CUDA unit tests, then `bench learner` on CUDA
# eager (with and without prefetch, with a host sync per update for comparison) and with
# --compile --cudagraphs. Every step runs even if an earlier one failed; the exit status is
# non-zero when any failed. Needs a CUDA build of torch (the Makefile's default is the CPU one:
# TORCH_INDEX=https://download.pytorch.org/whl/cu126 make install).
#
#   launch/gpu_check.sh                    # about 3-6 minutes on one H100, most of it compiling
#   PYTHON=.venv/bin/python UPDATES=500 launch/gpu_check.sh
#   DEVICE=cpu UPDATES=20 SKIP_COMPILE=1 launch/gpu_check.sh    # dry run of this script on a CPU
#
# Output: the console, and $OUT/gpu_check.log plus $OUT/bench.jsonl (one JSON result per bench)
# when OUT is set.
set -uo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python}
UPDATES=${UPDATES:-2000}
export DEVICE=${DEVICE:-cuda}
SKIP_COMPILE=${SKIP_COMPILE:-}
STEP_TIMEOUT_S=${STEP_TIMEOUT_S:-300}
OUT=${OUT:-}
export MPLBACKEND=Agg
if [ -n "$OUT" ]; then
    mkdir -p "$OUT"
    exec > >(tee -a "$OUT/gpu_check.log") 2>&1
fi

failed=()
step() {  # step NAME COMMAND...: run one step under a timeout, remember a failure
    local name=$1
    shift
    echo
    echo "=== $name: $*"
    local start=$SECONDS
    timeout "$STEP_TIMEOUT_S" "$@"
    local rc=$?
    echo "=== $name: rc=$rc in $((SECONDS - start)) s"
    [ "$rc" -eq 0 ] || failed+=("$name (rc $rc)")
}
bench() {  # bench NAME FLAGS...: one `bench learner` run on CUDA; its JSON line goes to bench.jsonl
    local name=$1
    shift
    local log
    log=$(mktemp)
    step "$name" "$PYTHON" -m dclpp_dist bench learner --device "$DEVICE" --updates "$UPDATES" "$@" \
        > >(tee "$log") 2>&1
    sleep 0.2  # let tee flush
    if [ -n "$OUT" ]; then
        grep '^{' "$log" | tail -n 1 | sed "s/^{/{\"check\": \"$name\", /" >> "$OUT/bench.jsonl"
    fi
    rm -f "$log"
}

step info "$PYTHON" - <<'EOF'
import os, platform, torch
print("python", platform.python_version(), "torch", torch.__version__, "cuda build", torch.version.cuda)
print("cuda available", torch.cuda.is_available())
if not torch.cuda.is_available() and os.environ["DEVICE"] != "cpu":
    raise SystemExit("no CUDA device visible to torch: install a CUDA build of torch")
for i in range(torch.cuda.device_count()):
    p = torch.cuda.get_device_properties(i)
    print(f"device {i}: {p.name}, {p.total_memory / 2**30:.1f} GiB, capability {p.major}.{p.minor}")
print("cudnn", torch.backends.cudnn.version(), "tf32 matmul", torch.backends.cuda.matmul.allow_tf32)
try:
    import triton
    print("triton", triton.__version__)
except ImportError:
    print("triton: not installed (torch.compile on CUDA needs it)")
EOF
if [ ${#failed[@]} -ne 0 ]; then
    echo "no usable CUDA device; nothing else to check" >&2
    exit 2
fi

step unit-tests "$PYTHON" -m pytest -q -p no:cacheprovider -rs tests/unit/test_learner.py -k cuda
bench eager
bench eager-prefetch4 --set replay.prefetch_batches=4
bench eager-sync-every-update --sync-metrics
if [ -z "$SKIP_COMPILE" ]; then
    bench compile-cudagraphs --compile --cudagraphs --warmup 20 --set replay.prefetch_batches=4
fi

echo
if [ -n "$OUT" ] && [ -f "$OUT/bench.jsonl" ]; then
    echo "updates/s:"
    "$PYTHON" - "$OUT/bench.jsonl" <<'EOF'
import json, sys
for line in open(sys.argv[1]):
    r = json.loads(line)
    print(f"  {r['check']:28s} {r['updates_per_s']:9.1f}  ({r['updates']} updates, {r['seconds']} s)")
EOF
fi
if [ ${#failed[@]} -ne 0 ]; then
    echo "FAILED: ${failed[*]}" >&2
    exit 1
fi
echo "all GPU checks passed"
