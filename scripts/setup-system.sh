#!/usr/bin/env bash
# Installs the system libraries the Python wheels need, only where they are missing.
# Open3D's wheel links against libusb-1.0 (`import open3d` fails without it).
set -euo pipefail
if ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  exit 0
fi
echo "rmfcli setup: installing libusb-1.0-0 (needed by Open3D)"
SUDO=""
if [ "$(id -u)" != "0" ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
