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

# The sim extra's GUI test (tests/test_sim_gui.py) runs PyBullet's OpenGL window on a virtual X server and
# screenshots it: Xvfb (and xauth, which xvfb-run needs), ImageMagick's `import`, and Mesa's software GL
# (llvmpipe) with its GLX client side.
if [[ ",$extras," == *",sim,"* ]] && { ! command -v Xvfb >/dev/null || ! command -v xauth >/dev/null \
  || [ ! -x /usr/bin/import ] || ! ls /usr/lib/*/dri/swrast_dri.so >/dev/null 2>&1 \
  || ! ldconfig -p 2>/dev/null | grep -q libGLX_mesa.so.0; }; then
  sudo_cmd=""; [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  $sudo_cmd apt-get install -y --no-install-recommends xvfb xauth imagemagick libgl1 libglx-mesa0 libgl1-mesa-dri \
    || { $sudo_cmd apt-get update \
      && $sudo_cmd apt-get install -y --no-install-recommends xvfb xauth imagemagick libgl1 libglx-mesa0 libgl1-mesa-dri; }
fi

# The dev extra's viewer test (tests/test_viewer.py) drives Debian's headless Chromium.
if [[ ",$extras," == *",dev,"* ]] && ! command -v chromium >/dev/null; then
  sudo_cmd=""; [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  $sudo_cmd apt-get install -y --no-install-recommends chromium \
    || { $sudo_cmd apt-get update && $sudo_cmd apt-get install -y --no-install-recommends chromium; }
fi

# The browser viewer (GET /viewer) loads three.js from the server: vendored from the npm registry by
# scripts/vendor_three.sh (npm pack, so the npm client; Debian's when there is none).
viewer_vendor=service/serving/viewer/vendor
if [ ! -f "$viewer_vendor/three.module.js" ] || [ ! -f "$viewer_vendor/three.core.js" ] \
  || [ ! -f "$viewer_vendor/OrbitControls.js" ] || [ ! -f "$viewer_vendor/LICENSE" ]; then
  if ! command -v npm >/dev/null; then
    sudo_cmd=""; [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
    $sudo_cmd apt-get install -y --no-install-recommends npm \
      || { $sudo_cmd apt-get update && $sudo_cmd apt-get install -y --no-install-recommends npm; }
  fi
  scripts/vendor_three.sh
fi

# `containers` (scripts/containers.sh, make containers; asked for on its own so that make test does not
# pay for it): podman with runc (this VM refuses crun), debootstrap for the images' base, and catatonit,
# the pause process of the pods `podman kube play` makes. podman-compose comes from PyPI into .venv:
# Debian's 1.0.3 attaches a network to services that say network_mode: host, which podman refuses.
containers=""
if [[ ",$extras," == *",containers,"* ]]; then
  containers=1
  extras=$(echo ",$extras," | sed 's/,containers,/,/; s/^,//; s/,$//')
  if ! command -v podman >/dev/null || ! command -v runc >/dev/null || ! command -v debootstrap >/dev/null \
    || ! command -v catatonit >/dev/null; then
    sudo_cmd=""; [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
    $sudo_cmd apt-get install -y --no-install-recommends podman runc debootstrap catatonit \
      || { $sudo_cmd apt-get update && $sudo_cmd apt-get install -y --no-install-recommends podman runc debootstrap catatonit; }
  fi
fi

python_bin="${PYTHON:-python3.11}"
command -v "$python_bin" >/dev/null || python_bin=python3
[ -x .venv/bin/python ] || "$python_bin" -m venv .venv

if [ -n "$containers" ]; then
  [ -x .venv/bin/podman-compose ] || .venv/bin/python -m pip install --quiet "podman-compose==1.5.0"
  # Only containers asked for and graspd already installed with some extras: nothing more to do.
  if [ -z "$extras" ] && compgen -G ".venv/.installed-*" >/dev/null; then
    exit 0
  fi
fi

spec="."
[ -n "$extras" ] && spec=".[${extras}]"
stamp=".venv/.installed-${extras:-base}"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  .venv/bin/python -m pip install --quiet --upgrade pip
  .venv/bin/python -m pip install --quiet -e "$spec"
  touch "$stamp"
fi
