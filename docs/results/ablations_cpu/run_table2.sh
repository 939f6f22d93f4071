#!/usr/bin/env bash
# Issue 36: the eight-task table (the paper's Table 2) on the demonstrations-only recipe, for DP,
# the paper's Cal. DP, the lifted Cal. DP and PM-DP, on the test seeds 200000-200049 only (the rule:
# docs/results/ablations_cpu/README.md#the-eight-task-table-on-the-demonstrations-only-recipe-issue-36).
# One invocation over every task, so that a lane never idles while the other trains; the methods
# in the order their rows are wanted (PM-DP, then DP and its stage 2, then the slowest, the lifted
# twin), the tasks in the order their columns are wanted. Run it twice, side by side, as two lanes
# of one folder (the runner's job claims split the work; each job runs once):
#   setsid nohup docs/results/ablations_cpu/run_table2.sh > outputs/logs/table2-a.log 2>&1 &
#   setsid nohup docs/results/ablations_cpu/run_table2.sh > outputs/logs/table2-b.log 2>&1 &
# Resumable: a finished job is skipped, an interrupted training resumes from its last.pt. The
# periodic step_N.pt checkpoints (93 MB each, 12 per training) are deleted every 10 minutes: the
# table evaluates the final policy, and a resume needs only last.pt.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
source .venv/bin/activate
export MUJOCO_GL=egl OMP_WAIT_POLICY=PASSIVE
TASKS=${TASKS:-pick_cube,pull_drawer,plan_path,strike_ball,insert_stick,arrange_bottle,classify_fruits,push_stick}
METHODS=pm_dp,dp,cal_dp,cal_dp_lifted_scratch
( while sleep 600; do find outputs/ablations_cpu/runs -name 'step_*.pt' -mmin +5 -delete; done ) &
cleaner=$!
trap 'kill $cleaner 2>/dev/null' EXIT
anyview benchmark --suite table2 --scale cpu --out outputs/ablations_cpu --tasks "$TASKS" --methods "$METHODS" \
  --eval-seed 200000 --threads 1 --workers 1
