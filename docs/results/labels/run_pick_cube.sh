#!/usr/bin/env bash
# Issue 33, pick_cube: pm_dp with the demonstrations' auxiliary target, each candidate target
# trained on the store that went through `anyview export --format folder` and `anyview import`
# (no object poses in it), evaluated on the development seeds 100000-100049. Resumable: a
# finished training resumes to its end at once, a finished evaluation is skipped.
set -euo pipefail
export MUJOCO_GL=egl
S=outputs/labels/pick_cube_300_imported.zarr
for spec in ${SPECS:-next_event ahead16 end next_event+ahead16}; do
  run=outputs/labels/pm_dp-pick_cube-${spec//+/_}
  anyview train --policy pm_dp --dataset $S --out $run --preset cpu --max-steps 6400 \
    policy.aux_object_weight=0 policy.aux_demo_weight=1 policy.aux_demo_target=$spec threads=2
  [ -f $run/eval_dev/eval_info.json ] || anyview eval --checkpoint $run --task pick_cube --episodes 50 \
    --seed 100000 --workers 2 --videos 2 --out $run/eval_dev
done
