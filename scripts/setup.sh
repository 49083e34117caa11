#!/usr/bin/env bash
# Installs what a fresh Debian machine lacks for lbdrake: system libraries (Open3D/VTK need
# libusb, GL and EGL; the browser test needs Chromium; `lbdrake diagram` needs Graphviz; the
# Meshcat privacy test reads the listening sockets with iproute2's ss), then a virtual
# environment at .venv with lbdrake and its Python dependencies.
set -euo pipefail
cd "$(dirname "$0")/.."

debs=(libusb-1.0-0 libgl1 libegl1 chromium graphviz python3-venv iproute2)
missing=()
for pkg in "${debs[@]}"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
if ((${#missing[@]})); then
  sudo=""
  if [ "$(id -u)" -ne 0 ]; then sudo="sudo"; fi
  echo "setup: installing Debian packages: ${missing[*]}"
  $sudo apt-get update
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y --no-install-recommends "${missing[@]}"
fi

python=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $($python --version)"
  "$python" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -e '.[test]'
echo "setup: done"
