#!/usr/bin/env bash
# Installs a headless browser for tests/web on a fresh Debian machine: Debian's chromium and
# chromium-driver from apt (no browser can be downloaded from elsewhere here: Playwright's and
# Selenium's own downloads are unreachable). Needs root. Idempotent: both already on PATH,
# nothing is done.
set -euo pipefail

need=()
command -v chromium >/dev/null 2>&1 || need+=(chromium)
command -v chromedriver >/dev/null 2>&1 || need+=(chromium-driver)
if [ ${#need[@]} -gt 0 ]; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q
  apt-get install -y -q "${need[@]}"
fi
chromium --version
