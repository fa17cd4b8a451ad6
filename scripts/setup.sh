#!/usr/bin/env bash
# Set up everything the planner and its tests need, from nothing: a virtual environment with ROS 2 Jazzy
# (PyPI wheels), CasADi and the rest (requirements.txt), and this package installed in editable mode.
# Idempotent. The environment goes to .venv in the repository (override with HEV_VENV=/path).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${HEV_VENV:-$root/.venv}"
python="${PYTHON:-python3}"
if [ ! -x "$venv/bin/python" ]; then
  "$python" -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$root/requirements.txt"
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps -e "$root"
echo "environment ready: $venv"
