#!/usr/bin/env bash
# Issue 36: the eight-task table (the paper's Table 2) on the demonstrations-only recipe, for DP,
# the paper's Cal. DP, the lifted Cal. DP and PM-DP, on the test seeds 200000-200049 only (the rule:
# docs/results/ablations_cpu/README.md#the-eight-task-table-on-the-demonstrations-only-recipe-issue-36).
# One invocation over every task and method, so that a lane never idles while the other trains
# (the runner sorts them into the suite's order: DP, Cal. DP, PM-DP, the lifted twin; the tasks in
# the paper's). Run it twice, side by side, as two lanes of one folder (the runner's job claims
# split the work; each job runs once):
#   setsid nohup docs/results/ablations_cpu/run_table2.sh > outputs/logs/table2-a.log 2>&1 &
#   setsid nohup docs/results/ablations_cpu/run_table2.sh > outputs/logs/table2-b.log 2>&1 &
# Beside another runner, every training goes before every evaluation; to see cells before the
# trainings are all done, a third invocation restricted to methods and tasks whose trainings are
# finished runs only their evaluations (e.g. --methods dp --tasks pull_drawer,plan_path).
# Resumable: a finished job is skipped, an interrupted training resumes from its last.pt. Suite
# trainings write no periodic step_N.pt (checkpoint_every=0); the first session's lanes, started
# before that, deleted theirs every 10 minutes.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
source .venv/bin/activate
export MUJOCO_GL=egl OMP_WAIT_POLICY=PASSIVE
TASKS=${TASKS:-pick_cube,pull_drawer,plan_path,strike_ball,insert_stick,arrange_bottle,classify_fruits,push_stick}
METHODS=pm_dp,dp,cal_dp,cal_dp_lifted_scratch
anyview benchmark --suite table2 --scale cpu --out outputs/ablations_cpu --tasks "$TASKS" --methods "$METHODS" \
  --eval-seed 200000 --threads 1 --workers 1
