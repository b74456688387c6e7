#!/usr/bin/env bash
# Set up crossdem on a fresh Debian machine and run the tests or the main job.
#   bash setup.sh test   # system packages (YADE, LIGGGHTS), a venv in .venv, the kernels compiled, the test suite
#   bash setup.sh main   # the same set-up, then the main job on the reference engine
set -euo pipefail
cd "$(dirname "$0")"
mode="${1:-test}"
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
export DEBIAN_FRONTEND=noninteractive
if command -v apt-get >/dev/null 2>&1; then
  $SUDO apt-get update -q
  $SUDO apt-get install -y -q --no-install-recommends python3 python3-venv python3-pip yade liggghts openmpi-bin chromium \
    paraview python3-paraview xvfb xauth
fi
[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e '.[test]'
# compile every kernel of the shipped cases' stage plans now (kernel cache + numba's cache, keyed by the effect
# set and the sources), so that the first crossdem run of any shipped case loads them instead (issue 18)
.venv/bin/crossdem warm
case "$mode" in
  test) .venv/bin/python -m pytest -q ;;
  main) .venv/bin/crossdem run cases/biaxial46.toml --out runs/biaxial46
        # exit 3 means "the engines differ": a finding written in the report, not a failed job
        .venv/bin/crossdem compare cases/biaxial46.toml --engines reference,yade,liggghts || [ $? -eq 3 ] ;;
  *) echo "usage: bash setup.sh [test|main]" >&2; exit 2 ;;
esac
