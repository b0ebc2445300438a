#!/usr/bin/env bash
# The main job: set up .venv (ROS 2 Jazzy wheels included), train the paper workspace,
# print the evaluator's tables, then fly one ATSP mission round with sim_node, planner_node
# and mission_node as separate processes.
#
#   bash scripts/run_demo.sh [WORKSPACE_YAML] [OUT_DIR]
#
# Environment: JOBS (default 2: training and RRT* processes), RRT_TRIALS (RRT* trials per
# transition, default 4 to keep the first run short; the paper protocol is 50, see
# docs/results.md and scripts/make_results.sh), METHOD (qp | pgd | initial; default: the
# workspace file's training.method, else qp).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
config="${1:-config/paper_workspace.yaml}"
out="${2:-out/$(basename "${config%.yaml}")}"
bash scripts/setup_venv.sh
. scripts/ros_env.sh
method_args=()
[ -n "${METHOD:-}" ] && method_args=(--method "$METHOD")
echo "== 1/3 train_policies $config -> $out"
.venv/bin/train_policies "$config" --out "$out" --jobs "${JOBS:-2}" "${method_args[@]}"
echo "== 2/3 evaluate_policies $out"
.venv/bin/evaluate_policies "$out" --rrt-trials "${RRT_TRIALS:-4}" --jobs "${JOBS:-2}" \
  --json "$out/evaluation.json"
echo "== 3/3 mission round on the kinematic simulator"
.venv/bin/python scripts/run_mission_demo.py "$out"
