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
# Two passes (test/conftest.py): the tests whose outcome does not depend on the wall clock on one worker process per
# CPU (pytest-xdist; a file's tests stay together), then the wall_clock ones (real ROS nodes) alone, on an otherwise
# idle machine. HEV_TEST_WORKERS overrides the number of workers (0: the first pass in this process too).
workers="${HEV_TEST_WORKERS:-auto}"
run() {
  # pytest's exit code 5 is "no test collected": a selection (arguments) that falls wholly in the other pass
  "$venv/bin/python" -m pytest -q -p no:cacheprovider "$@" || { rc=$?; [ "$rc" -eq 5 ] || return "$rc"; }
}
status=0
run -n "$workers" --dist loadfile -m "not wall_clock" "$@" test || status=$?
run -m wall_clock "$@" test || status=$?
exit "$status"
