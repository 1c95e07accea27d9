#!/usr/bin/env bash
# The main job: set up, then run every stale stage of the pipeline (arguments go to `pipeline run`).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/bootstrap.sh" test
cd "$root"
exec "$root/.venv/bin/pipeline" run all "$@"
