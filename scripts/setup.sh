#!/usr/bin/env bash
# One-time set-up of a fresh Debian machine: system packages, a virtual environment in the
# checkout (.venv), the project installed editable with its test extras. Idempotent: a rerun
# only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

# open3d links libusb-1.0 at import time.
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  echo "setup: installing libusb-1.0-0 (needed by open3d)"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
fi

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null || PY=python3
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $($PY --version)"
  "$PY" -m venv .venv
  .venv/bin/python -m pip install -q --upgrade pip 2>/dev/null || true
fi
# pip here warns about every index location it skips; keep the set-up log readable.
VPIP_RAW=".venv/bin/python -m pip"
# With pipefail, a failing pip still fails the set-up.
vpip() { PYTHONWARNINGS=ignore $VPIP_RAW "$@" 2>&1 | { grep -v -e "is ignored: it is neither a file nor a directory" -e "BuildBackendWarning" || true; }; }
# torch first and pinned to the CPU wheel unless a GPU is present, so no dependency range can
# drag in a multi-GB CUDA build by accident.
if ! .venv/bin/python -c "import torch" 2>/dev/null; then
  if command -v nvidia-smi >/dev/null && nvidia-smi -L >/dev/null 2>&1; then
    vpip install -q "torch>=2.13,<2.15"
  else
    vpip install -q "torch==2.13.0"
  fi
fi
# Reinstall only when pyproject.toml changed since the last successful install.
stamp=.venv/.pomp-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  vpip install -q -e ".[dev]"
  touch "$stamp"
fi
.venv/bin/python -c "import open3d, rerun, numba, torch; print('setup: ok  open3d', open3d.__version__, '| rerun', rerun.__version__, '| torch', torch.__version__)"
