#!/usr/bin/env bash
# Create .venv/ (if missing or stale) with every runtime and test dependency, including the
# ROS 2 Jazzy wheels, and install this package into it in editable mode.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
py="${PYTHON:-python3}"
stamp=".venv/.requirements.sha256"
want="$(cat requirements.txt setup.py | sha256sum | cut -d' ' -f1)"
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  exit 0
fi
echo "[setup] creating .venv with $("$py" --version)" >&2
"$py" -m venv .venv
# pip warns about every unused local index location on this machine; keep real errors only.
pipq() { .venv/bin/python -m pip install --quiet "$@" 2> >(grep -v "^WARNING: Location" >&2); }
pipq --upgrade pip
pipq -r requirements.txt
pipq --no-deps -e .
echo "$want" > "$stamp"
echo "[setup] .venv ready" >&2
