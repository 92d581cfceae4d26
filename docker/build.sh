#!/usr/bin/env bash
# Builds swarm-stack:latest, the image every service of docker/compose.yaml runs, and leaves no
# untagged image behind.
#   docker/build.sh              # online: base image python:3.11-slim-bookworm from Docker Hub
#   OFFLINE=1 docker/build.sh    # no registry, no package index: a base image made with
#                                # debootstrap (make-base-image.sh), wheels from this host only
# BASE_IMAGE=IMAGE chooses another base (Debian-like, Python 3.11 with venv). Needs Python 3.11
# on the host for the wheelhouse (make-wheelhouse.sh; PYTHON=python3.11 picks it).
# Usage: [OFFLINE=1] [BASE_IMAGE=IMAGE] docker/build.sh [TAG]
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
tag=${1:-swarm-stack:latest}
offline=${OFFLINE:-0}
default_offline_base=swarm-stack-base:bookworm

if [ "$offline" = 1 ]; then
  base=${BASE_IMAGE:-$default_offline_base}
  if [ "$base" = "$default_offline_base" ]; then
    "$here/make-base-image.sh" "$base"
  elif ! docker image inspect "$base" >/dev/null 2>&1; then
    echo "build: OFFLINE=1 needs the base image $base in the local engine; it has none" >&2
    exit 1
  fi
else
  base=${BASE_IMAGE:-python:3.11-slim-bookworm}
  if ! docker image inspect "$base" >/dev/null 2>&1 && ! docker pull "$base"; then
    cat >&2 <<MSG

build: cannot pull the base image $base (the error above; is a registry reachable from here?).
Build offline instead: a Debian base image made with debootstrap, and the Python wheels
downloaded on this host (needs debootstrap and Python 3.11):

    OFFLINE=1 $0

MSG
    exit 1
  fi
fi
"$here/make-wheelhouse.sh"

# the classic builder keeps the build stage as an untagged image: remove it, also on failure
trap 'docker image prune --force --filter label=org.swarm-stack.stage=build >/dev/null' EXIT
old=$(docker image inspect --format '{{.Id}}' "$tag" 2>/dev/null || true)
docker build --build-arg "BASE_IMAGE=$base" --build-arg "OFFLINE=$offline" -t "$tag" "$here"
new=$(docker image inspect --format '{{.Id}}' "$tag")
if [ -n "$old" ] && [ "$old" != "$new" ]; then
  # the image this build replaced is untagged now: remove it, unless a container or another
  # tag still holds it (docker then refuses, and it stays)
  docker rmi "$old" >/dev/null 2>&1 || echo "build: the previous $tag ($old) is still in use; kept" >&2
fi
echo "built $tag on $base$([ "$offline" = 1 ] && echo ', offline')"
