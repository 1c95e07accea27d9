#!/usr/bin/env bash
# Create or refresh the project's virtual environment (.venv) from pyproject.toml
# and constraints.txt. Re-installs only when either file changed.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${VENV:-$root/.venv}"
python="${PYTHON:-python3}"
extras="${1:-test}"
if [ ! -x "$venv/bin/python" ]; then
  echo "[bootstrap] creating $venv" >&2
  "$python" -m venv "$venv"
  "$venv/bin/pip" install -q --upgrade pip >&2
fi
stamp="$venv/.installed-$(cat "$root/pyproject.toml" "$root/constraints.txt" | sha256sum | cut -c1-16)-$extras"
if [ ! -f "$stamp" ]; then
  echo "[bootstrap] installing the project into $venv" >&2
  "$venv/bin/pip" install -q -c "$root/constraints.txt" -e "$root[$extras]" >&2
  rm -f "$venv"/.installed-*
  touch "$stamp"
fi
