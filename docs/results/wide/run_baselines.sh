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
O=outputs/views
SPACE=${SPACE:-default} TASK=${TASK:-pick_cube} METHOD=${METHOD:-dp}
s=$O/${TASK}_${SPACE}_300_64
if [ ! -d $s.zarr ]; then
  [ -d $s.sim.zarr ] || anyview generate --task $TASK --episodes 300 --seed 0 --image-size 64 --view-space $SPACE --out $s.sim.zarr --workers 2
  rm -rf $s.folder; anyview export $s.sim.zarr --format folder --out $s.folder
  anyview import $s.folder --out $s.zarr && rm -rf $s.folder
fi
# The method's own overrides go last: the command takes its overrides as one run of words.
case $METHOD in
  dp) policy=dp own=() ;;
  cal_dp_lifted) policy=cal_dp own=(policy.cal_input=lifted policy.cal_lift_encoder=copy policy.cal_mode=from_scratch) ;;
  *) echo "METHOD must be dp or cal_dp_lifted, not $METHOD" >&2; exit 2 ;;
esac
run=$O/$METHOD-$TASK-$SPACE
anyview train --policy $policy --dataset $s.zarr --out $run --preset cpu --max-steps 6400 threads=${THREADS:-2} \
  policy.aux_demo_target=next_event policy.aux_demo_frame=base "${own[@]}"
for seed in ${SEEDS:-200000}; do
  for sp in default wide paper y2; do
    out=$run/eval-$sp-$seed
    [ -f $out/eval_info.json ] || anyview eval --checkpoint $run --task $TASK --episodes 50 --seed $seed --view-space $sp --workers 2 --videos 2 --out $out
  done
done
