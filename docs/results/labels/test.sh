#!/usr/bin/env bash
# Issue 33: once the recipe is fixed on the development seeds, evaluate each run of run_more.sh
# once on the test seeds 200000-200049 (choose.sh did pick_cube's). Resumable.
set -euo pipefail
export MUJOCO_GL=egl
for run in outputs/labels/*/; do
  run=${run%/}; [ -f $run/eval_dev/eval_info.json ] && [ ! -f $run/eval_test/eval_info.json ] || continue
  case $(basename $run) in pm_dp-pick_cube-*) continue ;; esac  # the candidates: only the chosen one, by choose.sh
  task=$(python -c "import json,sys; print(json.load(open(sys.argv[1]))['task'])" $run/eval_dev/eval_info.json)
  view=$(python -c "import json,sys; print(json.load(open(sys.argv[1]))['view_space'])" $run/eval_dev/eval_info.json)
  anyview eval --checkpoint $run --task $task --episodes 50 --seed 200000 --view-space $view --workers 2 --videos 2 --out $run/eval_test
done
