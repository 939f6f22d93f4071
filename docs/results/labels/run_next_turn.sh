#!/usr/bin/env bash
# Issue 36, plan_path without the simulator label: the `next_turn` head target (the tool point at the
# demonstration path's next corner; the corners sit before and after each gap between the walls).
# The same store (300 default episodes, scene seeds 0-299, exported and imported: no object pose),
# the same recipe (cpu preset, 6,400 steps) as the published `next_event` run, which got 26% (13/50)
# on the development seeds: a paired lever. Rule, fixed before it trains: the test seeds
# 200000-200049 are evaluated, once, only if the development seeds 100000-100049 give >= 20/50.
# THREADS=1 runs it beside another job. Resumable.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
source .venv/bin/activate
export MUJOCO_GL=egl OMP_WAIT_POLICY=PASSIVE
TARGET=next_turn JOBS=pm_dp:plan_path bash docs/results/labels/run_more.sh
run=outputs/labels/pm_dp-plan_path-next_turn
ok=$(python -c "import json; print(int(json.load(open('$run/eval_dev/eval_info.json'))['aggregated']['n_success'] >= 20))" 2>/dev/null || echo err)
if [ "$ok" = 1 ]; then
  [ -f $run/eval_test/eval_info.json ] || anyview eval --checkpoint $run --task plan_path --episodes 50 \
    --seed 200000 --view-space default --workers 2 --videos 2 --out $run/eval_test
else
  echo "dev seeds under 20/50 (or unreadable: $ok): no test seeds, by the rule"
fi
