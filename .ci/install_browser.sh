#!/usr/bin/env bash
# Install the headless browser used by the browser tests (tests/browser).
#
# Debian's `chromium` package is used; Playwright drives it through
# executable_path=$(command -v chromium). Never run `playwright install`:
# it downloads a browser build, which this environment cannot fetch.
# Idempotent: does nothing when chromium is already on PATH.
set -euo pipefail

if command -v chromium >/dev/null 2>&1; then
    echo "chromium already installed: $(command -v chromium)"
    exit 0
fi

SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    SUDO="sudo"
fi

export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update
$SUDO apt-get install -y chromium chromium-driver
command -v chromium
