#!/usr/bin/env bash
# Issue 35: the baselines beside pm_dp's top-down view on the view spaces. DP (METHOD=dp) or the
# one-stage lifted Cal. DP (METHOD=cal_dp_lifted), each with its cpu-scale Table 2 recipe
# (6,400 steps, the auxiliary target in the base frame) but the demonstrations' next_event head
# (no simulator labels: the store went through export and import), trained on TASK (pick_cube)
# in SPACE (default|wide) at 64 px: the same 300 scenes and cameras (seed 0) as the 128 px
# stores of run_top_down.sh. Evaluated on the test seeds 200000+ only: nothing is chosen here.
# Resumable: a finished step is skipped, a training resumes.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
source .venv/bin/activate
export MUJOCO_GL=egl OMP_WAIT_POLICY=PASSIVE
source docs/results/wide/common.sh
SPACE=${SPACE:-default} TASK=${TASK:-pick_cube} METHOD=${METHOD:-dp}
label_free_store $TASK $SPACE 64
# The method's own overrides go last: the command takes its overrides as one run of words.
case $METHOD in
  dp) policy=dp own=() ;;
  cal_dp_lifted) policy=cal_dp own=(policy.cal_input=lifted policy.cal_lift_encoder=copy policy.cal_mode=from_scratch) ;;
  *) echo "METHOD must be dp or cal_dp_lifted, not $METHOD" >&2; exit 2 ;;
esac
run=$O/$METHOD-$TASK-$SPACE
anyview train --policy $policy --dataset $store --out $run --preset cpu --max-steps 6400 threads=${THREADS:-2} \
  policy.aux_demo_target=next_event policy.aux_demo_frame=base "${own[@]}"
eval_spaces $run $TASK ${SEEDS:-200000}
