#!/usr/bin/env bash
# Regenerate docs/results.md and docs/figures/ in one command: train the paper workspace
# into out/ (gitignored; an up-to-date directory is reused), then evaluate it with the
# paper's protocol (RRT*: 700 vertices, 50 trials per transition).
#
#   scripts/make_results.sh [extra evaluate_policies options, e.g. --rrt-trials 10]
#
# Environment: METHOD (initial | qp | pgd; default: the trainer's default), JOBS (processes
# for training and for the RRT* trials, default 2), OUT (policy directory, default
# out/paper). Needs .venv (scripts/setup_venv.sh).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bin=.venv/bin
if [ ! -x "$bin/evaluate_policies" ]; then
  echo "make_results: $bin/evaluate_policies not found; run scripts/setup_venv.sh first" >&2
  exit 2
fi
out="${OUT:-out/paper}"
jobs="${JOBS:-2}"
train=(train_policies config/paper_workspace.yaml --out "$out" --jobs "$jobs")
if [ -n "${METHOD:-}" ]; then
  train+=(--method "$METHOD")
fi
echo "+ ${train[*]}" >&2
"$bin/${train[0]}" "${train[@]:1}"

mkdir -p docs/figures
rm -f docs/figures/*.png
evaluate=(evaluate_policies "$out" --plots docs/figures --report docs/results.md
          --json "$out/evaluation.json" --jobs "$jobs" "$@")
echo "+ ${evaluate[*]}" >&2
"$bin/${evaluate[0]}" "${evaluate[@]:1}" --train-command "${train[*]}"
echo "make_results: wrote docs/results.md, docs/figures/ and $out/evaluation.json" >&2
