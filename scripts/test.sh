#!/usr/bin/env bash
# The test suite: set up, then pytest (arguments go to pytest) on every core (pytest-xdist;
# PYTEST_WORKERS=N picks the count, `-n 0` among the arguments runs in one process; a module
# stays on one worker, so its module fixtures are built once).
# `-m "not slow"` is the fast lane.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/bootstrap.sh" test
cd "$root"
exec "$root/.venv/bin/python" -m pytest -n "${PYTEST_WORKERS:-auto}" --dist loadscope "$@"
