#!/usr/bin/env bash
# Issue 34, the trained lever: pm_dp trained with calibration error up to 3 cm, 3 deg, with and
# without the gripper anchor (policy.extra.pm_anchor=gripper: keypoints relative to where the
# frame shows the gripper). Both with issue 32's cpu_fast recipe at 4,800 steps on the store of
# docs/results/speed (scene seeds 0-299), beside that recipe's exact-calibration run
# (outputs/speed/pm_fast4800, 94% dev / 86% test). Development seeds 100000+ for every cell;
# the test seeds 200000+ only when DEV_ONLY is unset, once, after the dev cells were read.
# Resumable: a finished training resumes to its end at once, a finished evaluation is skipped.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
export MUJOCO_GL=egl
PY=.venv/bin/anyview
S=outputs/stores/pick_cube_default_300.zarr
O=${O:-outputs/calib_error}
train() {  # name [overrides...]
  local name=$1; shift
  $PY train --policy pm_dp --dataset $S --out $O/$name --preset cpu_fast --max-steps 4800 threads=2 calib_error=3cm,3deg "$@"
}
evals() {  # run seed
  local r=$1 seed=$2
  for err in none 1cm,1deg 3cm,3deg; do
    out=$r/eval/${err/,/_}-$seed
    [ -f $out/eval_info.json ] && continue
    extra=(); [ $err != none ] && extra=(--calib-error $err)
    $PY eval --checkpoint $r --task pick_cube --episodes 50 --seed $seed --workers 2 --out $out "${extra[@]}"
  done
}
train fast-err3cm-anchor policy.extra.pm_anchor=gripper
evals $O/fast-err3cm-anchor 100000
train fast-err3cm
evals $O/fast-err3cm 100000
evals outputs/speed/pm_fast4800 100000
[ -n "${DEV_ONLY:-}" ] && exit 0
for r in $O/fast-err3cm-anchor $O/fast-err3cm outputs/speed/pm_fast4800; do evals $r 200000; done
