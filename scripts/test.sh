#!/usr/bin/env bash
# Set up (scripts/setup.sh) and run the whole test suite. This is the README's test command; .ci/run calls it.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/setup.sh"
venv="${HEV_VENV:-$root/.venv}"
cd "$root"
# Keep DDS discovery on this machine; tests that start processes pick their own ROS_DOMAIN_IDs.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export MPLBACKEND=Agg
exec "$venv/bin/python" -m pytest -q -p no:cacheprovider "$@" test
