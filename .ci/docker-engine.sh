#!/usr/bin/env bash
# Installs and starts a Docker engine on a fresh Debian machine (CI, or a user's; README.md,
# "Docker"): docker.io + docker-compose + debootstrap from apt, dockerd in the background, and
# a `docker compose` CLI plugin that execs Debian's docker-compose 1.29 (Debian ships no
# compose plugin). debootstrap is for docker/make-base-image.sh, the base image of an offline
# build where no registry can be reached. Needs root.
# Idempotent: an engine that already answers `docker info` is left alone.
# Usage: .ci/docker-engine.sh [LOG_DIR]   (dockerd's log and pid: LOG_DIR/dockerd.log, .pid)
set -euo pipefail

log_dir=${1:-${TMPDIR:-/tmp}/swarm-stack-dockerd}
ready_timeout_s=${DOCKERD_READY_TIMEOUT_S:-120}
mkdir -p "$log_dir"

need=()
command -v dockerd >/dev/null 2>&1 || need+=(docker.io)
command -v docker-compose >/dev/null 2>&1 || need+=(docker-compose)
command -v debootstrap >/dev/null 2>&1 || need+=(debootstrap)
if [ ${#need[@]} -gt 0 ]; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q
  apt-get install -y -q "${need[@]}"
fi

# `docker compose` (with a space) is a CLI plugin: docker runs it with the plugin name first,
# and asks it for metadata once.
plugin_dir=/usr/local/lib/docker/cli-plugins
mkdir -p "$plugin_dir"
cat > "$plugin_dir/docker-compose" <<'SHIM'
#!/bin/sh
if [ "${1:-}" = docker-cli-plugin-metadata ]; then
  printf '%s\n' '{"SchemaVersion":"0.1.0","Vendor":"swarm-stack","Version":"1.29-shim","ShortDescription":"runs docker-compose"}'
  exit 0
fi
[ "${1:-}" = compose ] && shift
exec /usr/bin/docker-compose "$@"
SHIM
chmod 755 "$plugin_dir/docker-compose"

if docker info >/dev/null 2>&1; then
  echo "docker engine already running"
  exit 0
fi

nohup dockerd --storage-driver=overlay2 >"$log_dir/dockerd.log" 2>&1 &
dockerd_pid=$!
echo "$dockerd_pid" >"$log_dir/dockerd.pid"

deadline=$((SECONDS + ready_timeout_s))
until docker info >/dev/null 2>&1; do
  if ! kill -0 "$dockerd_pid" 2>/dev/null; then
    echo "dockerd exited; its log:" >&2
    tail -n 40 "$log_dir/dockerd.log" >&2
    exit 1
  fi
  if [ $SECONDS -ge $deadline ]; then
    echo "dockerd not ready after ${ready_timeout_s}s; its log:" >&2
    tail -n 40 "$log_dir/dockerd.log" >&2
    exit 1
  fi
  sleep 0.2  # poll interval of the readiness check above, not a guess at readiness
done
echo "docker engine running (pid $dockerd_pid, log $log_dir/dockerd.log)"
