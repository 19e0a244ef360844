#!/usr/bin/env bash
# Install asph on a fresh Debian 12 machine: the Debian packages it builds against, a
# virtual environment in ./.venv, and the package itself (with its test and readers extras:
# yt, pynbody and swiftsimio, which tests/test_readers.py opens snapshots with).
# Run as root (or with sudo available). Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."

packages=(gfortran libfftw3-dev libfftw3-mpi-dev libopenmpi-dev openmpi-bin libhdf5-dev pkg-config git python3-venv)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  echo "install.sh: installing Debian packages: ${missing[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q '.[test,readers]'
echo "install.sh: installed $(.venv/bin/asph --version) into .venv (commands: .venv/bin/asph, .venv/bin/asphpm)"
