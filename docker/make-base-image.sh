#!/usr/bin/env bash
# Makes a Debian bookworm base image with Python 3.11 from debootstrap and imports it into
# the local Docker engine, for machines that cannot pull from a registry.
# Usage: docker/make-base-image.sh [IMAGE]   (default swarm-stack-base:bookworm)
# Then:  docker build --build-arg BASE_IMAGE=IMAGE ...   (see docker/Dockerfile)
set -euo pipefail
image=${1:-swarm-stack-base:bookworm}
mirror=${DEBIAN_MIRROR:-http://deb.debian.org/debian}

if docker image inspect "$image" >/dev/null 2>&1; then
  echo "$image already exists"
  exit 0
fi
rootfs=$(mktemp -d)
trap 'rm -rf "$rootfs"' EXIT
# python3-venv brings ensurepip, so the Dockerfile can make a venv without the network.
debootstrap --variant=minbase --include=python3,python3-venv bookworm "$rootfs" "$mirror"
rm -rf "$rootfs"/var/cache/apt/archives/*.deb "$rootfs"/var/lib/apt/lists/*
tar -C "$rootfs" -c . | docker import - "$image"
echo "imported $image"
