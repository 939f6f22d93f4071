#!/usr/bin/env bash
# Issue 34: pm_dp trained with calibration error up to 3cm,3deg beside the same recipe without it
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
export MUJOCO_GL=egl OMP_WAIT_POLICY=PASSIVE
PY=.venv/bin/anyview
O=outputs/calib_error
run=$O/pm_dp-pick_cube-err3cm3deg
$PY train --policy pm_dp --dataset outputs/labels/pick_cube_300_imported.zarr --out $run --preset cpu --max-steps 6400 \
  threads=1 policy.aux_demo_target=next_event calib_error=3cm,3deg
base=outputs/labels/pm_dp-pick_cube-next_event
for r in $run $base; do
  n=$(basename $r)
  for err in none 1cm,1deg 3cm,3deg; do
    for seed in 100000 200000; do
      out=$O/eval/$n/${err/,/_}-$seed
      [ -f $out/eval_info.json ] && continue
      extra=(); [ $err != none ] && extra=(--calib-error $err)
      $PY eval --checkpoint $r --task pick_cube --episodes 50 --seed $seed --view-space default --workers 2 --videos 2 --out $out "${extra[@]}"
    done
  done
done
echo LANE_B_DONE
