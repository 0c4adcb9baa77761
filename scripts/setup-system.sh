#!/usr/bin/env bash
# What rmfcli needs from the system before a virtual environment can be made, checked and,
# where apt can, installed; otherwise named, with how to get it.
#
# * Python 3.11 ($PYTHON, default python3.11): pybullet 3.2.x has wheels up to 3.11 only.
# * its venv module with ensurepip (Debian/Ubuntu ship it apart, as python3.11-venv).
# * libusb-1.0, which Open3D's wheel links against (`import open3d` fails without it).
set -euo pipefail
PYTHON="${PYTHON:-python3.11}"

say() { echo "rmfcli setup: $*" >&2; }

SUDO=""
if [ "$(id -u)" != "0" ]; then SUDO="sudo"; fi
APT_UPDATED=""
apt_install() {
  # Installs Debian packages where apt exists and has them; returns 1 where it cannot.
  command -v apt-get >/dev/null 2>&1 || return 1
  if [ -z "$APT_UPDATED" ]; then
    $SUDO apt-get update -qq || return 1
    APT_UPDATED=1
  fi
  for pkg in "$@"; do
    apt-cache policy "$pkg" 2>/dev/null | grep 'Candidate: [^(]' >/dev/null || return 1
  done
  say "installing $* with apt"
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "$@" >/dev/null
}

is_311() { "$1" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; }

# -- Python 3.11 --------------------------------------------------------------------------------
if ! command -v "$PYTHON" >/dev/null 2>&1; then
  if [ "$PYTHON" = "python3.11" ] && apt_install python3.11 python3.11-venv; then
    :
  else
    say "$PYTHON not found. rmfcli needs Python 3.11 (pybullet has no wheels for later ones):"
    if command -v python3 >/dev/null 2>&1 && is_311 python3; then
      say "  your python3 is 3.11: run make PYTHON=python3 test (or demo)"
    else
      say "  Debian 12: sudo apt-get install python3.11 python3.11-venv;"
      say "  elsewhere: pyenv install 3.11, uv python install 3.11, or python.org;"
      say "  then run make PYTHON=/path/to/python3.11 test (or demo)"
    fi
    exit 1
  fi
fi
if ! is_311 "$PYTHON"; then
  say "$PYTHON is Python $("$PYTHON" -c 'import platform; print(platform.python_version())' 2>/dev/null || echo '?'), rmfcli needs 3.11 (pybullet has no wheels for later ones): install 3.11 and run make PYTHON=/path/to/python3.11 test (or demo)"
  exit 1
fi
if ! "$PYTHON" -c 'import ensurepip, venv' 2>/dev/null; then
  if ! apt_install python3.11-venv || ! "$PYTHON" -c 'import ensurepip, venv' 2>/dev/null; then
    say "$PYTHON has no venv module (or no ensurepip): install it — Debian/Ubuntu: sudo apt-get install python3.11-venv; pyenv and python.org builds include it"
    exit 1
  fi
fi

# -- libusb for Open3D --------------------------------------------------------------------------
# grep reads all of ldconfig's output: with pipefail, grep -q's early exit can fail the pipe
# (SIGPIPE) and report a library that is there as missing.
if ! ldconfig -p 2>/dev/null | grep 'libusb-1.0.so.0' >/dev/null; then
  if ! apt_install libusb-1.0-0; then
    say "libusb-1.0 not found (Open3D needs it): install libusb-1.0-0 (Debian/Ubuntu) or libusb1 (Fedora)"
    exit 1
  fi
fi
