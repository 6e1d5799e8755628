#!/usr/bin/env bash
# Install what sbgrasp needs on a fresh Debian/Ubuntu machine with Python >= 3.10:
# the system library open3d needs, torch 2.13.0 (first, so that sbgrasp's own install finds
# it and pulls no other build), then sbgrasp itself (editable, with dev and video extras).
#
# Environment:
#   PYTHON                   interpreter to install into (default python3)
#   SBGRASP_EXTRAS           the extras sbgrasp is installed with (default dev,video); CI (.ci/run)
#                            adds ray, for the Ray backend and its cluster tests:
#                              SBGRASP_EXTRAS=dev,video,ray bash scripts/setup.sh
#   SBGRASP_TORCH_INDEX_URL  pip index to install torch from, e.g. PyTorch's CPU wheels:
#                              SBGRASP_TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu bash scripts/setup.sh
#                            On Linux a plain `pip install torch` from PyPI brings the CUDA build
#                            (several GB of nvidia-* wheels); sbgrasp runs on the CPU and needs none
#                            of it. Unset (the default), torch comes from pip's configured index
#                            and find-links, as before. Passed to pip as --index-url (pip's
#                            extra-index-url / find-links configuration still applies).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
EXTRAS=${SBGRASP_EXTRAS:-dev,video}
if ! [[ "$EXTRAS" =~ ^[a-z]+(,[a-z]+)*$ ]]; then
  echo "scripts/setup.sh: SBGRASP_EXTRAS must be a comma-separated list of extras (dev, video, ray), got '$EXTRAS'" >&2
  exit 2
fi
TORCH_VERSION=2.13.0
if ! ldconfig -p 2>/dev/null | grep -q "libusb-1.0.so.0"; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq && $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null
fi
TORCH_PIP_ARGS=()
if [ -n "${SBGRASP_TORCH_INDEX_URL:-}" ]; then
  TORCH_PIP_ARGS=(--index-url "$SBGRASP_TORCH_INDEX_URL")
fi
if ! $PY -c "import torch, sys; sys.exit(0 if torch.__version__.startswith('$TORCH_VERSION') else 1)" 2>/dev/null; then
  echo "installing torch==$TORCH_VERSION${SBGRASP_TORCH_INDEX_URL:+ from $SBGRASP_TORCH_INDEX_URL}"
  $PY -m pip install -q ${TORCH_PIP_ARGS[@]+"${TORCH_PIP_ARGS[@]}"} "torch==$TORCH_VERSION"
elif [ -n "${SBGRASP_TORCH_INDEX_URL:-}" ]; then
  echo "torch $($PY -c 'import torch; print(torch.__version__)') is already installed:" \
       "SBGRASP_TORCH_INDEX_URL not used (uninstall torch first to switch builds)"
fi
$PY -m pip install -q -e ".[$EXTRAS]"
# an editable install leaves the package uncompiled; where PYTHONDONTWRITEBYTECODE is set every run
# would compile it again (about 0.1 s per process at start-up): compile it once, as a wheel install does
$PY -m compileall -q sbgrasp >/dev/null
if [[ ",$EXTRAS," == *",ray,"* ]]; then
  $PY -c "import ray; print('Ray', ray.__version__, 'installed (the ray extra)')"
fi
$PY -c "import open3d, coacd, pybullet, torch, gymnasium, trimesh; print('sbgrasp environment ready: torch', torch.__version__, '(CUDA ' + torch.version.cuda + ')' if torch.version.cuda else '(CPU build)')"
