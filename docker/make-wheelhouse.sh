#!/usr/bin/env bash
# Fills a wheelhouse with the project's wheel and every wheel it depends on, so that
# docker/Dockerfile can install with no package index (OFFLINE=1): containers here cannot
# reach the index, and air-gapped field deployments want the same.
# Usage: docker/make-wheelhouse.sh [DIR]   (default docker/wheelhouse)
# Run it with the Python the image will have (3.11: python:3.11-slim or Debian bookworm), so
# the wheels' tags match.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
out=${1:-$repo/docker/wheelhouse}
python=${PYTHON:-python3}
mkdir -p "$out"
"$python" - <<'PY'
import sys
if sys.version_info[:2] != (3, 11):
    sys.exit(f"make-wheelhouse: this Python is {sys.version.split()[0]}; the image has 3.11, "
             "so its wheels would not install there (set PYTHON=python3.11)")
PY
rm -f "$out"/swarm_stack-*.whl  # always the current source, never a stale build
"$python" -m pip wheel --quiet --wheel-dir "$out" "$repo"
echo "wheelhouse $out: $(ls "$out"/*.whl | wc -l) wheels"
