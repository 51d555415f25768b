#!/usr/bin/env bash
# Debian packages graspd needs at run time: the libraries open3d 0.20 links (libusb, libGL,
# libEGL), venv support for Debian's own python3, and a C++ compiler, which builds the sparse
# conv's CPU kernel on first use (models/native_conv.py). Installs only what is missing.
set -euo pipefail
need=()
ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0' || need+=(libusb-1.0-0)
ldconfig -p 2>/dev/null | grep -q 'libGL.so.1' || need+=(libgl1)
ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1' || need+=(libegl1)
python3 -c 'import ensurepip, venv' 2>/dev/null || need+=(python3-venv)
command -v c++ >/dev/null || command -v g++ >/dev/null || need+=(g++)
[ ${#need[@]} -eq 0 ] && exit 0
if ! command -v apt-get >/dev/null; then
    echo "graspd needs these system libraries: ${need[*]} (no apt-get here: install them by hand)" >&2
    exit 1
fi
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
echo "installing Debian packages: ${need[*]}"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
