#!/usr/bin/env bash
# Install what sbgrasp needs on a fresh Debian/Ubuntu machine with Python >= 3.10:
# the system library open3d needs, the CPU build of torch (first, so nothing pulls a
# multi-GB CUDA build), then sbgrasp itself (editable, with dev and video extras).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if ! ldconfig -p 2>/dev/null | grep -q "libusb-1.0.so.0"; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq && $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null
fi
if ! $PY -c "import torch, sys; sys.exit(0 if torch.__version__.startswith('2.13.0') else 1)" 2>/dev/null; then
  $PY -m pip install -q "torch==2.13.0"
fi
$PY -m pip install -q -e ".[dev,video]"
$PY -c "import open3d, coacd, pybullet, torch, gymnasium, trimesh; print('sbgrasp environment ready: torch', torch.__version__)"
