#!/usr/bin/env bash
# Sets up OpenCV's Python bindings for `tabletcal compare-classical` (the
# classical hand-eye baseline, server/scripts/handeye.py): a private virtual
# environment with the versions requirements.txt pins (pip's cache makes a
# second run free). Without root, without touching the system's Python.
#
# Usage:   server/scripts/opencv.sh            set up (or check) the environment
#          server/scripts/opencv.sh --python   set up, then print its interpreter
# The folder is $TABLETCAL_OPENCV_ENV, by default
# ~/.cache/tabletcal/opencv-4.10.0.84 (tabletcal finds it there by itself;
# elsewhere, point TABLETCAL_PYTHON at its bin/python).
set -euo pipefail

WHEEL_VERSION=4.10.0.84
HERE="$(cd "$(dirname "$0")" && pwd)"
ENV_DIR="${TABLETCAL_OPENCV_ENV:-${XDG_CACHE_HOME:-$HOME/.cache}/tabletcal/opencv-$WHEEL_VERSION}"
PYTHON="${PYTHON:-python3}"

say() { echo "opencv-env: $*" >&2; }
die() { say "$*"; exit 1; }

command -v "$PYTHON" >/dev/null || die "no $PYTHON: install Python 3 (Debian: apt-get install python3 python3-venv)"
py="$ENV_DIR/venv/bin/python"
if [[ ! -x "$py" ]]; then
  say "creating a Python environment in $ENV_DIR/venv"
  mkdir -p "$ENV_DIR"
  "$PYTHON" -m venv "$ENV_DIR/venv" || die "$PYTHON -m venv failed (Debian: apt-get install python3-venv)"
fi
if ! "$py" -c "import cv2, numpy; assert cv2.__version__ == '${WHEEL_VERSION%.*}'" 2>/dev/null; then
  say "installing opencv-python-headless==$WHEEL_VERSION and numpy (server/scripts/requirements.txt)"
  for attempt in 1 2 3; do
    "$py" -m pip install --quiet --disable-pip-version-check -r "$HERE/requirements.txt" && break
    [[ $attempt == 3 ]] && die "pip could not install server/scripts/requirements.txt for $("$py" -V 2>&1)"
    say "pip failed (attempt $attempt of 3); trying again"
  done
fi
"$py" -c "import cv2; cv2.calibrateHandEye" || die "OpenCV in $ENV_DIR has no calibrateHandEye"
if [[ "${1:-}" == "--python" ]]; then
  echo "$py"
fi
