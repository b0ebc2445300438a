#!/usr/bin/env bash
# Set up .venv if needed, then run flake8 and the whole pytest suite (slow tests included).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup_venv.sh
. scripts/ros_env.sh
.venv/bin/python -m flake8 ahpf_nav_ros test benchmarks scripts setup.py
exec .venv/bin/python -m pytest test "$@"
