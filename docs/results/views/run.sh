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
echo LANE_E_DONE
