#!/usr/bin/env bash
# Issue 32 with the demonstrations-only recipe (issue 33: the sim-only object head off, the
# next_event head on, as in every preset now): does `cpu_fast` (batch 128, bf16) hold the `cpu`
# recipe's success? Each candidate trains on the same store and is evaluated on the development
# seeds 100000-100049; the chosen ones then once on the test seeds (test_labels.sh).
# Resumable: a finished training resumes to its end at once, a finished evaluation is skipped.
#   pm_dp, free view, 300 episodes (scene seeds 0-299): cpu_fast at the cpu recipe's samples
#     (3,200 x 128) and at 1.5x them (4,800 x 128); the cpu recipe's own figure on these seeds is
#     docs/results/labels/pm_dp-pick_cube-next_event (94%).
#   DP, the fixed camera, 200 episodes (scene seeds 0-199, the ladder's rung 1 store): the cpu
#     recipe (6,400 x 64) and cpu_fast at 4,800 x 128; epochs are raised so the steps bind.
set -euo pipefail
export MUJOCO_GL=egl
O=${O:-outputs/speed}
FREE=outputs/stores/pick_cube_default_300.zarr
FIXED=outputs/stores/pick_cube_fixed_200.zarr
[ -d $FREE ] || anyview generate --task pick_cube --episodes 300 --seed 0 --out $FREE --workers 2
[ -d $FIXED ] || anyview generate --task pick_cube --episodes 200 --seed 0 --view-space fixed --out $FIXED --workers 2

run() {  # name policy store view-space preset steps [overrides...]
  local name=$1 policy=$2 store=$3 space=$4 preset=$5 steps=$6; shift 6
  anyview train --policy $policy --dataset $store --out $O/$name --preset $preset --max-steps $steps threads=2 "$@"
  [ -f $O/$name/eval_dev/eval_info.json ] || anyview eval --checkpoint $O/$name --task pick_cube --episodes 50 \
    --seed 100000 --view-space $space --workers 2 --videos 2 --out $O/$name/eval_dev
}
for job in ${JOBS:-pm_fast3200 pm_fast4800 dp_fast4800 dp_cpu6400}; do
  case $job in
    pm_fast3200) run $job pm_dp $FREE default cpu_fast 3200 ;;
    pm_fast4800) run $job pm_dp $FREE default cpu_fast 4800 ;;
    dp_fast4800) run $job dp $FIXED fixed cpu_fast 4800 epochs=1000 ;;
    dp_cpu6400) run $job dp $FIXED fixed cpu 6400 epochs=1000 ;;
  esac
done
