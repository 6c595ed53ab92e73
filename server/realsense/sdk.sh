#!/usr/bin/env bash
# Prepares librealsense 2.56.5 for `cargo build --features realsense`, without
# root and without building the SDK: Intel's `pyrealsense2` wheel from the
# Python package index carries the whole SDK, statically linked into its Python
# extension module, which exports the SDK's C API (rs2_*). This script
#
#   1. installs that wheel into a private virtual environment (pip's cache
#      makes a second run free),
#   2. makes a library folder with `librealsense2.so.2.56`: a copy of that
#      extension module, renamed (soname) and told by patchelf (from PyPI too)
#      that it needs the Python library, which the module uses for its own
#      (never called) Python parts but, as a Python module, does not list,
#   3. writes `realsense2.pc`, which `realsense-sys` finds with pkg-config
#      (realsense-sys ships its bindings, so no headers and no libclang are needed).
#
# Usage:   server/realsense/sdk.sh            set up (or check) the SDK folder
#          eval "$(server/realsense/sdk.sh --env)"   set up, then export
#                PKG_CONFIG_PATH, LD_LIBRARY_PATH and TABLETCAL_REALSENSE_PYTHON
# The folder is $TABLETCAL_REALSENSE_SDK, by default
# ~/.cache/tabletcal/librealsense-2.56.5. USB access to a real camera also needs
# libusb-1.0 (Debian: libusb-1.0-0) and Intel's udev rules (see README.md).
set -euo pipefail

VERSION=2.56.5
WHEEL_VERSION=2.56.5.9235
SDK="${TABLETCAL_REALSENSE_SDK:-${XDG_CACHE_HOME:-$HOME/.cache}/tabletcal/librealsense-$VERSION}"
PYTHON="${PYTHON:-python3}"

say() { echo "realsense-sdk: $*" >&2; }
die() { say "$*"; exit 1; }

want_env=false
[[ "${1:-}" == "--env" ]] && want_env=true

setup() {
  command -v "$PYTHON" >/dev/null || die "no $PYTHON: the wheel needs CPython 3.7-3.12"
  command -v pkg-config >/dev/null || die "no pkg-config (Debian: apt-get install pkg-config)"
  if [[ ! -x "$SDK/venv/bin/python" ]]; then
    say "creating a Python environment in $SDK/venv"
    mkdir -p "$SDK"
    "$PYTHON" -m venv "$SDK/venv" || die "$PYTHON -m venv failed (Debian: apt-get install python3-venv)"
  fi
  local py="$SDK/venv/bin/python"
  if ! "$py" -c "import pyrealsense2" 2>/dev/null; then
    say "installing pyrealsense2==$WHEEL_VERSION (librealsense $VERSION)"
    local attempt
    for attempt in 1 2 3; do
      "$py" -m pip install --quiet --disable-pip-version-check "pyrealsense2==$WHEEL_VERSION" && break
      [[ $attempt == 3 ]] \
        && die "pip could not install pyrealsense2==$WHEEL_VERSION for $("$py" -V 2>&1): Intel ships it for x86_64 Linux and CPython 3.7-3.12"
      say "pip failed (attempt $attempt of 3); trying again"
    done
  fi
  if [[ ! -x "$SDK/venv/bin/patchelf" ]]; then
    "$py" -m pip install --quiet --disable-pip-version-check patchelf \
      || die "pip could not install patchelf"
  fi
  # The extension module that carries the SDK, and the Python library it links to.
  local module pylib pylibdir pysoname
  module="$("$py" -c 'import glob, os, pyrealsense2 as p; d = os.path.dirname(p.__file__); print(glob.glob(os.path.join(d, "pyrealsense2.*.so"))[0])')"
  pylibdir="$("$py" -c 'import sysconfig as s; print(s.get_config_var("LIBDIR"))')"
  pylib="$pylibdir/$("$py" -c 'import sysconfig as s; print(s.get_config_var("LDLIBRARY"))')"
  pysoname="$("$py" -c 'import sysconfig as s; print(s.get_config_var("INSTSONAME"))')"
  [[ "$pylib" == *.so* && -e "$pylib" ]] \
    || die "$("$py" -V 2>&1) has no shared libpython ($pylib); use a Python built with --enable-shared (Debian's python3 is)"
  local lib="$SDK/lib/librealsense2.so.${VERSION%.*}"
  mkdir -p "$SDK/lib/pkgconfig"
  if [[ ! -e "$lib" || "$module" -nt "$lib" ]]; then
    cp "$module" "$lib.tmp"
    "$SDK/venv/bin/patchelf" --set-soname "$(basename "$lib")" --add-needed "$pysoname" \
      --set-rpath "$pylibdir" "$lib.tmp"
    mv "$lib.tmp" "$lib"
  fi
  ln -sf "$(basename "$lib")" "$SDK/lib/librealsense2.so"
  cat >"$SDK/lib/pkgconfig/realsense2.pc" <<EOF
# Written by tabletcal's server/realsense/sdk.sh: librealsense $VERSION from the
# pyrealsense2 $WHEEL_VERSION wheel (the SDK is inside its extension module).
prefix=$SDK
libdir=\${prefix}/lib

Name: realsense2
Description: Intel(R) RealSense(tm) Cross Platform API (from pyrealsense2 $WHEEL_VERSION)
Version: $VERSION
Libs: -L\${libdir} -lrealsense2
Cflags:
EOF
  # Fail here, in words, rather than in cargo's link step.
  PKG_CONFIG_PATH="$SDK/lib/pkgconfig" pkg-config --exists realsense2 || die "pkg-config cannot read $SDK/lib/pkgconfig/realsense2.pc"
  if ! ldconfig -p 2>/dev/null | grep -c "libusb-1.0.so.0" >/dev/null; then
    say "note: libusb-1.0 is missing: the SDK will not load (Debian: apt-get install libusb-1.0-0)"
  fi
}

setup
if $want_env; then
  echo "export PKG_CONFIG_PATH=\"$SDK/lib/pkgconfig\${PKG_CONFIG_PATH:+:\$PKG_CONFIG_PATH}\""
  echo "export LD_LIBRARY_PATH=\"$SDK/lib\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}\""
  echo "export TABLETCAL_REALSENSE_PYTHON=\"$SDK/venv/bin/python\""
else
  say "ready in $SDK; for cargo and the tests:  eval \"\$($0 --env)\""
fi
