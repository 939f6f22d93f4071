#!/usr/bin/env bash
# Issue 35: pm_dp with the top-down view (policy.extra.pm_view=top_down) on a 128 px store of
# pick_cube (TASK=push_stick: another task) in the default space (SPACE=wide: the wide space), the
# network fed 64 px views (pm_view_size=64), no simulator labels (the store went through export
# and import); evaluated on every view space, development seeds 100000+ first,
# then the test seeds 200000+. SIZE=64: the ablation from a 64 px store (the view's share of the
# gain without the resolution's). Resumable: a finished step is skipped, a training resumes.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
source .venv/bin/activate
export MUJOCO_GL=egl OMP_WAIT_POLICY=PASSIVE
O=outputs/views
SPACE=${SPACE:-default} TASK=${TASK:-pick_cube} SIZE=${SIZE:-128}
s=$O/${TASK}_${SPACE}_300_$SIZE
if [ ! -d $s.zarr ]; then
  [ -d $s.sim.zarr ] || anyview generate --task $TASK --episodes 300 --seed 0 --image-size $SIZE --view-space $SPACE --out $s.sim.zarr --workers 2
  rm -rf $s.folder; anyview export $s.sim.zarr --format folder --out $s.folder
  anyview import $s.folder --out $s.zarr && rm -rf $s.folder
fi
run=$O/${RUN:-pm_dp-$TASK-$SPACE-top_down$([ $SIZE = 128 ] || echo -$SIZE)}
anyview train --policy pm_dp --dataset $s.zarr --out $run --preset cpu --max-steps 6400 threads=${THREADS:-2} policy.image_size=$SIZE \
  policy.aux_demo_target=next_event policy.extra.pm_view=${VIEW:-top_down} policy.extra.pm_view_size=64
for seed in ${SEEDS:-100000 200000}; do
  for sp in default wide paper y2; do
    out=$run/eval-$sp-$seed
    [ -f $out/eval_info.json ] || anyview eval --checkpoint $run --task $TASK --episodes 50 --seed $seed --view-space $sp --workers 2 --videos 2 --out $out
  done
done
