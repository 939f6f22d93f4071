#!/usr/bin/env bash
# Issue 35: pm_dp trained on default (no sim labels), evaluated on the other view spaces, test seeds
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
source .venv/bin/activate
export MUJOCO_GL=egl OMP_WAIT_POLICY=PASSIVE
O=outputs/views
run=outputs/labels/pm_dp-pick_cube-next_event
for sp in wide paper y2; do
  out=$O/pm_dp-pick_cube-next_event/$sp-200000
  [ -f $out/eval_info.json ] || anyview eval --checkpoint $run --task pick_cube --episodes 50 --seed 200000 --view-space $sp --workers 1 --videos 2 --out $out
done
# the default space again, so its rows carry the camera placement too (same seeds and policy as eval_test)
out=$O/pm_dp-pick_cube-next_event/default-200000
[ -f $out/eval_info.json ] || anyview eval --checkpoint $run --task pick_cube --episodes 50 --seed 200000 --view-space default --workers 1 --out $out
anyview plot-views $O/pm_dp-pick_cube-next_event/default-200000=default $O/pm_dp-pick_cube-next_event/wide-200000=wide \
  $O/pm_dp-pick_cube-next_event/paper-200000=paper $O/pm_dp-pick_cube-next_event/y2-200000=y2 --out $O/pm_dp-pick_cube-next_event/views.png

# pm_dp with the workspace view, trained on default; pm_dp trained on wide (its store generated,
# exported and imported as the labels runs'); each evaluated on every space, dev and test seeds
L=outputs/labels
s=$L/pick_cube_wide_300
if [ ! -d $s.zarr ]; then
  [ -d $s.sim.zarr ] || anyview generate --task pick_cube --episodes 300 --seed 0 --image-size 64 --view-space wide --out $s.sim.zarr --workers 1
  rm -rf $s.folder; anyview export $s.sim.zarr --format folder --out $s.folder
  anyview import $s.folder --out $s.zarr && rm -rf $s.folder
fi
anyview train --policy pm_dp --dataset $L/pick_cube_300_imported.zarr --out $O/pm_dp-pick_cube-default-workspace_view --preset cpu \
  --max-steps 6400 threads=1 policy.aux_demo_target=next_event policy.extra.pm_view=workspace
anyview train --policy pm_dp --dataset $s.zarr --out $O/pm_dp-pick_cube-wide --preset cpu --max-steps 6400 threads=1 \
  policy.aux_demo_target=next_event
for run in $O/pm_dp-pick_cube-default-workspace_view $O/pm_dp-pick_cube-wide; do
  for sp in default wide paper y2; do
    for seed in 100000 200000; do
      out=$run/eval-$sp-$seed
      [ -f $out/eval_info.json ] || anyview eval --checkpoint $run --task pick_cube --episodes 50 --seed $seed --view-space $sp --workers 2 --videos 2 --out $out
    done
  done
done
