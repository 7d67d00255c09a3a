#!/usr/bin/env bash
# Create ./.venv with graspd and the given extras, on a fresh Debian machine.
# Usage: scripts/bootstrap.sh [extras]   e.g. scripts/bootstrap.sh dev
set -euo pipefail
cd "$(dirname "$0")/.."
extras="${1:-}"

# open3d needs libusb at import time ("libusb-1.0.so.0: cannot open shared object file").
if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0; then
  sudo_cmd=""; [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  $sudo_cmd apt-get install -y --no-install-recommends libusb-1.0-0 \
    || { $sudo_cmd apt-get update && $sudo_cmd apt-get install -y --no-install-recommends libusb-1.0-0; }
fi

# The dev extra's tests run the compose file's nginx config natively (tests/test_deploy.py, graspd bench load).
if [[ ",$extras," == *",dev,"* ]] && ! command -v nginx >/dev/null && [ ! -x /usr/sbin/nginx ]; then
  sudo_cmd=""; [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  $sudo_cmd apt-get install -y --no-install-recommends nginx-light \
    || { $sudo_cmd apt-get update && $sudo_cmd apt-get install -y --no-install-recommends nginx-light; }
fi

python_bin="${PYTHON:-python3.11}"
command -v "$python_bin" >/dev/null || python_bin=python3
[ -x .venv/bin/python ] || "$python_bin" -m venv .venv

spec="."
[ -n "$extras" ] && spec=".[${extras}]"
stamp=".venv/.installed-${extras:-base}"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  .venv/bin/python -m pip install --quiet --upgrade pip
  .venv/bin/python -m pip install --quiet -e "$spec"
  touch "$stamp"
fi
