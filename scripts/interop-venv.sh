#!/usr/bin/env bash
# Creates (once) the Python venv of independent peers the interop tests use, and prints the path
# of its python. Idempotent and safe to call from parallel tests (flock). Location:
# $FAULTMARGIN_INTEROP_VENV, default target/interop-venv.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
venv="${FAULTMARGIN_INTEROP_VENV:-$root/target/interop-venv}"
req="$root/scripts/interop-requirements.txt"
mkdir -p "$(dirname "$venv")"
exec 9>"$venv.lock"
flock 9
stamp="$venv/.requirements.sha256"
want="$(sha256sum "$req" | cut -d' ' -f1)"
if [ ! -x "$venv/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  python3 -m venv "$venv" >&2
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$req" >&2
  echo "$want" >"$stamp"
fi
echo "$venv/bin/python"
