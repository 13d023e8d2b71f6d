#!/usr/bin/env bash
# Installs the headless browser the web oracle's end-to-end test drives (tests/oracle_web.rs):
# Debian's chromium and its WebDriver server chromedriver (/usr/bin/chromium,
# /usr/bin/chromedriver). Does nothing when both are there; otherwise needs root (apt-get).
set -euo pipefail
if command -v chromium >/dev/null 2>&1 && command -v chromedriver >/dev/null 2>&1; then
    exit 0
fi
if [ "$(id -u)" -ne 0 ]; then
    echo "install_browser.sh: chromium or chromedriver is missing and apt-get needs root: run 'sudo apt-get install -y chromium chromium-driver'" >&2
    exit 1
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends chromium chromium-driver >/dev/null
command -v chromium >/dev/null && command -v chromedriver >/dev/null
