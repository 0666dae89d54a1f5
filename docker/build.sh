#!/usr/bin/env bash
# Build the image dclpp-dist:cpu from the repository. Usage:
#   docker/build.sh [--local-base] [--offline]
#     --local-base  base image made from Debian's own packages (debootstrap --variant=minbase
#                   bookworm, then docker import), tagged $DCLPP_LOCAL_BASE (dclpp-base:bookworm);
#                   made once, reused while `docker image inspect` finds it
#     --offline     the host's pip fills docker/wheelhouse/ (torch 2.13.0 CPU and every
#                   dependency, as wheels) and the image is built from it with --network none
#     --base-only   with --local-base: make the base image and stop (CI caches it this way)
#   Without flags: FROM python:3.11-slim, packages from the index (as a plain `docker build`).
# Environment: DCLPP_IMAGE (tag, default dclpp-dist:cpu), DCLPP_LOCAL_BASE, DCLPP_BASE_IMAGE
# (any base with python3 >= 3.10 and its venv module), DCLPP_DEBIAN_MIRROR, PYTHON (the host
# Python whose pip fills the wheelhouse; default .venv/bin/python, else python3).
# Each step prints its wall time as `build.sh: <step> took N s`.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
root=$(dirname "$here")
IMAGE=${DCLPP_IMAGE:-dclpp-dist:cpu}
LOCAL_BASE=${DCLPP_LOCAL_BASE:-dclpp-base:bookworm}
MIRROR=${DCLPP_DEBIAN_MIRROR:-http://deb.debian.org/debian}
WHEELHOUSE=$here/wheelhouse
local_base=0 offline=0 base_only=0
for arg in "$@"; do
    case $arg in
        --local-base) local_base=1 ;;
        --offline) offline=1 ;;
        --base-only) base_only=1 ;;
        -h|--help) awk 'NR > 1 && !/^#/ { exit } NR > 1 { sub(/^# ?/, ""); print }' "$0"; exit 0 ;;
        *) echo "build.sh: unknown option $arg (usage: docker/build.sh [--local-base] [--offline] [--base-only])" >&2
           exit 2 ;;
    esac
done
if [ "$base_only" = 1 ] && [ "$local_base" = 0 ]; then
    echo "build.sh: --base-only needs --local-base" >&2
    exit 2
fi
if [ -z "${PYTHON:-}" ]; then
    if [ -x "$root/.venv/bin/python" ]; then PYTHON=$root/.venv/bin/python; else PYTHON=python3; fi
fi

die() { echo "build.sh: $*" >&2; exit 2; }
took() { echo "build.sh: $1 took $(( $(date +%s) - $2 )) s"; }

command -v docker >/dev/null || die "docker not found (Debian: apt-get install docker.io)"
docker info >/dev/null 2>&1 || die "no Docker daemon reachable (start dockerd, or check DOCKER_HOST)"

make_local_base() {
    if docker image inspect "$LOCAL_BASE" >/dev/null 2>&1; then
        echo "build.sh: base image $LOCAL_BASE exists, reused"
        return
    fi
    command -v debootstrap >/dev/null || die "debootstrap not found (apt-get install debootstrap)"
    [ "$(id -u)" = 0 ] || die "--local-base needs root (debootstrap)"
    local t0 dir
    t0=$(date +%s)
    dir=$(mktemp -d /tmp/dclpp-base.XXXXXX)
    # python3-venv brings ensurepip's wheels: the image makes its own venv (no Debian pip, PEP 668).
    if ! debootstrap --variant=minbase --include=python3,python3-venv bookworm "$dir" "$MIRROR" \
            >"$dir.log" 2>&1; then
        tail -n 20 "$dir.log" >&2
        rm -rf "$dir"
        die "debootstrap failed (log above, full log $dir.log)"
    fi
    rm -rf "$dir"/var/cache/apt/archives/*.deb "$dir"/var/lib/apt/lists/* "$dir.log"
    tar -C "$dir" -c . | docker import -c 'ENV LANG=C.UTF-8' -c 'CMD ["/bin/bash"]' - "$LOCAL_BASE" >/dev/null
    rm -rf "$dir"
    took "base image $LOCAL_BASE (debootstrap + import)" "$t0"
}

fill_wheelhouse() {
    local t0
    t0=$(date +%s)
    mkdir -p "$WHEELHOUSE"
    # The package's dependencies (not the package: its sources enter the image by COPY) and the
    # build backend, so that `pip install --no-index /app` works offline. The host's pip config
    # (`pip config list`) decides where the CPU build of torch comes from.
    "$PYTHON" - "$root/pyproject.toml" >"$WHEELHOUSE/requirements.txt" <<'PY'
import sys, tomllib
project = tomllib.load(open(sys.argv[1], "rb"))
print("\n".join(project["project"]["dependencies"] + project["build-system"]["requires"]))
PY
    "$PYTHON" -m pip wheel -q --wheel-dir "$WHEELHOUSE" -r "$WHEELHOUSE/requirements.txt"
    took "wheelhouse ($(find "$WHEELHOUSE" -name '*.whl' | wc -l) wheels, $(du -sh "$WHEELHOUSE" | cut -f1))" "$t0"
}

build_args=()
if [ "$local_base" = 1 ]; then
    make_local_base
    [ "$base_only" = 0 ] || exit 0
    base=${DCLPP_BASE_IMAGE:-$LOCAL_BASE}
else
    base=${DCLPP_BASE_IMAGE:-python:3.11-slim}
fi
build_args+=(--build-arg "BASE_IMAGE=$base")
if [ "$offline" = 1 ]; then
    fill_wheelhouse
    build_args+=(--build-arg PIP_SOURCE=wheelhouse --network none)
fi
t0=$(date +%s)
# The context is streamed as a tar of what the image needs: the same with the classic builder
# (which ignores docker/Dockerfile.dockerignore) and BuildKit, and never .venv, runs/ or .git.
tar -C "$root" -c --exclude=__pycache__ --exclude='*.pyc' \
        pyproject.toml README.md dclpp_dist configs docker/Dockerfile docker/wheelhouse \
    | docker build -f docker/Dockerfile -t "$IMAGE" "${build_args[@]}" -
took "image $IMAGE (docker build, base $base)" "$t0"
echo "build.sh: $IMAGE is $(docker image inspect -f '{{.Size}}' "$IMAGE" | awk '{printf "%.0f MB", $1/1e6}')"
