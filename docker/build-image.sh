#!/usr/bin/env bash
# Build the teleop image, from the first base that can be had:
#   1. the official Python image (OFFICIAL_BASE, default python:3.11-slim-bookworm), present or
#      pulled; BASE_IMAGE, when set, instead of it (and nothing else is tried);
#   2. else, on a machine without a container registry, docker/base/build-base.sh ->
#      teleop-base:<recipe-hash> (debootstrap: root or passwordless sudo the first time, reused after);
#   then docker build --build-arg BASE_IMAGE=<that base> -t teleop:latest .
# Exit status 3: no base can be had here (no registry, and neither root nor sudo for debootstrap).
# Extra arguments are passed to `docker build` (e.g. --build-arg EXTRAS=test, --no-cache).
# TELEOP_IMAGE overrides the tag (default teleop:latest).
# pip index / proxy settings in the environment (PIP_INDEX_URL, PIP_EXTRA_INDEX_URL,
# PIP_TRUSTED_HOST, HTTP(S)_PROXY, NO_PROXY) are forwarded as build args when set.
set -euo pipefail

cd "$(dirname "${BASH_SOURCE[0]}")/.."
IMAGE="${TELEOP_IMAGE:-teleop:latest}"
now() { date +%s.%N; }
secs() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.1f", b - a }'; }

if ! command -v docker >/dev/null 2>&1; then
    echo "build-image: ERROR: the docker command is not installed" >&2
    exit 2
fi
if ! docker info >/dev/null 2>&1; then
    echo "build-image: ERROR: the Docker daemon is not reachable (docker info failed)." >&2
    echo "build-image: start dockerd or check DOCKER_HOST / permissions on the docker socket." >&2
    exit 2
fi

t0=$(now)
OFFICIAL_BASE="${OFFICIAL_BASE:-python:3.11-slim-bookworm}"
if [ -n "${BASE_IMAGE:-}" ]; then
    echo "build-image: using BASE_IMAGE=$BASE_IMAGE" >&2
elif docker image inspect "$OFFICIAL_BASE" >/dev/null 2>&1 || timeout 300 docker pull -q "$OFFICIAL_BASE" >/dev/null 2>&1; then
    BASE_IMAGE="$OFFICIAL_BASE"
else
    echo "build-image: $OFFICIAL_BASE cannot be pulled here: a Debian base of our own (docker/base/build-base.sh)" >&2
    rc=0
    BASE_IMAGE="$(bash docker/base/build-base.sh)" || rc=$?
    if [ "$rc" -ne 0 ]; then
        echo "build-image: ERROR: no base image: $OFFICIAL_BASE cannot be pulled and docker/base/build-base.sh failed ($rc)" >&2
        exit "$rc"
    fi
fi
t1=$(now)

args=(--build-arg "BASE_IMAGE=$BASE_IMAGE")
for v in PIP_INDEX_URL PIP_EXTRA_INDEX_URL PIP_TRUSTED_HOST \
         HTTP_PROXY HTTPS_PROXY NO_PROXY http_proxy https_proxy no_proxy; do
    if [ -n "${!v:-}" ]; then args+=(--build-arg "$v=${!v}"); fi
done

echo "build-image: building $IMAGE from $BASE_IMAGE" >&2
if ! docker build --force-rm "${args[@]}" -t "$IMAGE" "$@" .; then
    echo "build-image: ERROR: docker build of $IMAGE failed (base $BASE_IMAGE: $(secs "$t0" "$t1") s)" >&2
    exit 1
fi
t2=$(now)

size=$(docker image inspect -f '{{.Size}}' "$IMAGE" | awk '{ printf "%.0f MB", $1 / 1e6 }')
echo "build-image: base $BASE_IMAGE: $(secs "$t0" "$t1") s" >&2
echo "build-image: project $IMAGE: $(secs "$t1" "$t2") s ($size)" >&2
