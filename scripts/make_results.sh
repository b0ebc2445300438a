#!/usr/bin/env bash
# Regenerate docs/results.md and docs/figures/ in one command: train the paper workspace
# into out/ (gitignored; an up-to-date directory is reused), evaluate it with the paper's
# protocol (RRT*: 700 vertices, 50 trials per transition), then do the same for the
# warehouse example and append its report to the same page.
#
#   scripts/make_results.sh [extra evaluate_policies options, e.g. --rrt-trials 10]
#
# Environment: METHOD (initial | qp | pgd; default: the trainer's default), JOBS (processes
# for training and for the RRT* trials, default 2), OUT (paper policy directory, default
# out/paper), WAREHOUSE (0 skips the warehouse; its training takes ~30 min on 2 cores),
# WAREHOUSE_OUT (default out/warehouse), WAREHOUSE_RRT (evaluate_policies options for the
# warehouse's RRT*, default "--rrt-vertices 2000 --rrt-range 1.0 --rrt-trials 10": the
# paper's 700 vertices with 0.4 m edges do reach across the 20 m site, but on 1 -> 7 the
# path cost 196 against 160 with 2000 vertices and 1 m edges (1.1 s a query) and 158 with
# 5000 (3.3 s); 10 trials keep the 84 transitions at ~8 min on 2 cores).
# Needs .venv (scripts/setup_venv.sh).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bin=.venv/bin
if [ ! -x "$bin/evaluate_policies" ]; then
  echo "make_results: $bin/evaluate_policies not found; run scripts/setup_venv.sh first" >&2
  exit 2
fi
jobs="${JOBS:-2}"

# train_and_evaluate CONFIG OUT FIGURES [evaluate_policies options...]
train_and_evaluate() {
  local config="$1" out="$2" figures="$3"
  shift 3
  local train=(train_policies "$config" --out "$out" --jobs "$jobs")
  if [ -n "${METHOD:-}" ]; then
    train+=(--method "$METHOD")
  fi
  echo "+ ${train[*]}" >&2
  "$bin/${train[0]}" "${train[@]:1}"
  mkdir -p "$figures"
  rm -f "$figures"/*.png
  local evaluate=(evaluate_policies "$out" --plots "$figures" --json "$out/evaluation.json"
                  --jobs "$jobs" "$@")
  echo "+ ${evaluate[*]}" >&2
  "$bin/${evaluate[0]}" "${evaluate[@]:1}" --train-command "${train[*]}"
}

out="${OUT:-out/paper}"
train_and_evaluate config/paper_workspace.yaml "$out" docs/figures --report docs/results.md "$@"
echo "make_results: wrote docs/results.md, docs/figures/ and $out/evaluation.json" >&2

if [ "${WAREHOUSE:-1}" = 0 ]; then
  exit 0
fi
wout="${WAREHOUSE_OUT:-out/warehouse}"
read -r -a rrt <<< "${WAREHOUSE_RRT:---rrt-vertices 2000 --rrt-range 1.0 --rrt-trials 10}"
train_and_evaluate config/warehouse.yaml "$wout" docs/figures/warehouse \
  --report docs/results.md --append-report "${rrt[@]}" "$@"
echo "make_results: appended the warehouse to docs/results.md ($wout/evaluation.json)" >&2
