#!/usr/bin/env bash
# CI: a Docker daemon and the local base image for the `docker` integration test
# (tests/integration/test_docker_stack.py). Installs docker.io, docker-compose and debootstrap with
# apt where missing, starts dockerd where none answers, and makes the base image once (kept while
# `docker image inspect dclpp-base:bookworm` finds it). Prints the time of each step.
set -euo pipefail
cd "$(dirname "$0")/.."
took() { echo "ci: $1 took $(( $(date +%s) - $2 )) s" >&2; }

t0=$(date +%s)
missing=()
command -v dockerd >/dev/null || missing+=(docker.io)
command -v docker-compose >/dev/null || docker compose version >/dev/null 2>&1 || missing+=(docker-compose)
command -v debootstrap >/dev/null || missing+=(debootstrap)
if [ ${#missing[@]} -gt 0 ]; then
    apt-get update -q >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${missing[@]}" >/dev/null
    took "apt-get install ${missing[*]}" "$t0"
fi

t0=$(date +%s)
if ! docker info >/dev/null 2>&1; then
    log=${TMPDIR:-/tmp}/dockerd.log
    nohup dockerd >"$log" 2>&1 &
    for _ in $(seq 60); do
        docker info >/dev/null 2>&1 && break
        sleep 1
    done
    docker info >/dev/null 2>&1 || { tail -n 20 "$log" >&2; echo "ci: dockerd did not start" >&2; exit 1; }
    took "starting dockerd" "$t0"
fi

t0=$(date +%s)
docker/build.sh --local-base --base-only >&2
took "base image" "$t0"
