#!/usr/bin/env bash
# Creates the virtual environment ($VENV, default .venv) with $PYTHON (default python3.11) and
# installs rmfcli with its tested versions (constraints.txt), torch first as the CPU build.
#
# Where torch comes from: pip's default index serves the CUDA build on Linux (≈ 3 GB more), so
# torch is installed from a CPU-wheel source first, and the rest then finds it installed:
# * TORCH_INDEX_URL, when set: that index (PyTorch's CPU index, a mirror of it); set but empty:
#   whatever pip's configuration says;
# * else pip's configuration, when it names a local source (find-links, or an index at a
#   file:// URL or a path — a folder of wheels such as a CI cache);
# * else PyTorch's CPU index, https://download.pytorch.org/whl/cpu.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-python3.11}"
VENV="${VENV:-.venv}"
BIN="$VENV/bin"
CPU_INDEX="https://download.pytorch.org/whl/cpu"

say() { echo "rmfcli setup: $*" >&2; }

local_source() {
  # `pip config list` shows the config files' and PIP_* variables' settings alike. (Read whole
  # first: `grep -q` on a pipe would stop pip early, and pipefail count that as no match.)
  local config
  config="$("$BIN/pip" config list 2>/dev/null || true)"
  grep -Eq "^[^=]*\.(find-links|index-url|extra-index-url)='(file:|/)" <<<"$config"
}

test -x "$BIN/python" || "$PYTHON" -m venv "$VENV"
"$BIN/pip" install --quiet --upgrade pip

torch_version="$(sed -n 's/^torch==//p' constraints.txt)"
if [ "${TORCH_INDEX_URL+set}" = set ]; then
  index="$TORCH_INDEX_URL"
elif local_source; then
  index=""
else
  index="$CPU_INDEX"
fi
say "torch $torch_version (CPU build) from ${index:-the sources pip is configured with}"
"$BIN/pip" install --quiet ${index:+--index-url "$index"} "torch==$torch_version"
"$BIN/pip" install --quiet -c constraints.txt -e '.[dev,sources]'
# ouster-sdk (Ouster pcap captures) without its declared dependencies: 1.0.1 pins
# rosbags==0.9.23, click<8.1.8, flask==3.0 and psutil<6, which would downgrade what rmfcli
# needs (rosbags 0.11, click 8.5). Reading a pcap uses only numpy and its own extension
# (tests/test_sources_real.py); the versions tested together are in constraints.txt.
"$BIN/pip" install --quiet --no-deps "ouster-sdk==$(sed -n 's/^ouster-sdk==//p' constraints.txt)"
