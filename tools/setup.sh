#!/usr/bin/env bash
# The README's setup command: system packages, the main venv (.venv) and the nuscenes-devkit interop venv
# (.venv-devkit; the devkit pins numpy<2, so it cannot share .venv). Safe to rerun.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}

# open3d (the `pose` extra) needs libusb at import time on Debian/Ubuntu.
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  if command -v apt-get >/dev/null 2>&1; then
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get install -y -q libusb-1.0-0 >/dev/null 2>&1 || { $SUDO apt-get update -q >/dev/null && $SUDO apt-get install -y -q libusb-1.0-0 >/dev/null; }
  else
    echo "warning: install libusb-1.0 with your package manager for the 'pose' extra (open3d)" >&2
  fi
fi

[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
# constraints.txt pins torch to the CPU build (never a multi-GB CUDA one).
.venv/bin/python -m pip install -q -c constraints.txt -e '.[dev]'

[ -x .venv-devkit/bin/python ] || "$PY" -m venv .venv-devkit
.venv-devkit/bin/python -m pip install -q -c constraints.txt -r tests/interop/requirements.txt
echo "setup done: .venv (toolkit) and .venv-devkit (nuscenes-devkit interop)"
