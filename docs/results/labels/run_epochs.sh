#!/usr/bin/env bash
# Issue 33: the training length as the lever. The cpu preset's published runs stop at 6,400
# steps: 27 epochs of arrange_bottle's and 26 of plan_path's 300-episode stores (60 of
# pick_cube's). These runs train the `cpu_fast` preset (batch 128, the same networks) for the
# presets' own 90 epochs with the preset's next_event target, on the same imported stores as
# run_more.sh (generate -> export --format folder -> import; made here if missing).
#   TASK=arrange_bottle bash docs/results/labels/run_epochs.sh   # then, if chosen, the test seeds:
#   SPLIT=test TASK=arrange_bottle bash docs/results/labels/run_epochs.sh
# arrange_bottle was chosen on the development seeds 100000-100049 against its two earlier
# candidates (next_event 56%, next_event+end 70%); only then were the test seeds 200000-200049
# evaluated, once. Resumable.
set -euo pipefail
export MUJOCO_GL=egl
L=outputs/labels
t=${TASK:-arrange_bottle}
s=$L/${t}_default_300
if [ ! -d $s.zarr ]; then
  [ -d $s.sim.zarr ] || anyview generate --task $t --episodes 300 --seed 0 --image-size 64 --view-space default --out $s.sim.zarr --workers 2
  rm -rf $s.folder; anyview export $s.sim.zarr --format folder --out $s.folder
  anyview import $s.folder --out $s.zarr && rm -rf $s.folder
fi
# PRESET=cpu: the cpu preset's own 90 epochs, without the published runs' 6,400-step cap.
preset=${PRESET:-cpu_fast}
run=$L/pm_dp-$t-next_event-${preset#cpu_}90ep
anyview train --policy pm_dp --dataset $s.zarr --out $run --preset $preset --epochs ${EPOCHS:-90} threads=2 \
  policy.aux_demo_target=next_event
split=${SPLIT:-dev}
if [ $split = test ]; then seed=200000; else seed=100000; fi
[ -f $run/eval_$split/eval_info.json ] || anyview eval --checkpoint $run --task $t --episodes 50 \
  --seed $seed --view-space default --workers 2 --videos 2 --out $run/eval_$split
