#!/usr/bin/env bash
# One-step setup of gaf on a fresh Debian/Ubuntu machine with Python 3.12:
# system libraries, uv, and the locked environment in .venv (gaf + its LeRobot plugins).
# Safe to rerun: every step is skipped when already done, and uv reuses its cache.
set -euo pipefail
cd "$(dirname "$0")/.."

need_pkgs=()
for pkg in libusb-1.0-0 ffmpeg; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need_pkgs+=("$pkg")
done
if [ ${#need_pkgs[@]} -gt 0 ]; then
  echo "setup: installing system packages: ${need_pkgs[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_pkgs[@]}" >/dev/null
fi

if ! command -v uv >/dev/null 2>&1; then
  echo "setup: installing uv"
  python3 -m pip install -q uv
  hash -r
fi

# Python 3.12: pyenv's when present, else python3.12 on PATH.
PY=""
if command -v pyenv >/dev/null 2>&1 && pyenv prefix 3.12 >/dev/null 2>&1; then
  PY="$(pyenv prefix 3.12)/bin/python"
elif command -v pyenv >/dev/null 2>&1 && [ -n "$(pyenv versions --bare 2>/dev/null | grep '^3\.12' | tail -1)" ]; then
  PY="$(pyenv prefix "$(pyenv versions --bare | grep '^3\.12' | tail -1)")/bin/python"
elif command -v python3.12 >/dev/null 2>&1 && python3.12 -c 'import sys' 2>/dev/null; then
  PY="$(command -v python3.12)"
fi
if [ -z "$PY" ]; then
  echo "setup: error: Python 3.12 not found (install it, e.g. 'pyenv install 3.12', then rerun)" >&2
  exit 1
fi

echo "setup: syncing .venv from uv.lock with $($PY --version)"
uv sync --frozen --python "$PY" --quiet
.venv/bin/python -c "import gafdata, lerobot, pybullet, torch" >/dev/null
echo "setup: ready (.venv/bin/gafdata, .venv/bin/lerobot-train, .venv/bin/pytest)"
