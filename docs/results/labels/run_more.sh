#!/usr/bin/env bash
# Issue 33, after the pick_cube choice: the chosen target (SPEC, default next_event; the cpu
# preset's) on more tasks and methods, every store through export --format folder and import
# (no object poses), evaluated on the development seeds 100000-100049 (test.sh evaluates the
# runs once on the test seeds 200000-200049 after the recipe is fixed). Resumable.
set -euo pipefail
export MUJOCO_GL=egl
L=outputs/labels
store() {  # task view_space episodes -> the imported store's path
  local t=$1 v=$2 n=$3 s=$L/$1_$2_$3
  if [ ! -d $s.zarr ]; then
    [ -d $s.sim.zarr ] || anyview generate --task $t --episodes $n --seed 0 --image-size 64 --view-space $v --out $s.sim.zarr --workers 2 >&2
    rm -rf $s.folder; anyview export $s.sim.zarr --format folder --out $s.folder >&2
    anyview import $s.folder --out $s.zarr >&2 && rm -rf $s.folder
  fi
  echo $s.zarr
}
job() {  # name policy store task eval-view-space overrides...
  local name=$1 policy=$2 s=$3 task=$4 view=$5; shift 5
  local run=$L/$name-${TARGET:-next_event}  # the target in the run's name
  anyview train --policy $policy --dataset $s --out $run --preset cpu --max-steps 6400 threads=${THREADS:-2} \
    policy.aux_demo_target=${TARGET:-next_event} "$@"
  [ -f $run/eval_dev/eval_info.json ] || anyview eval --checkpoint $run --task $task --episodes 50 \
    --seed 100000 --view-space $view --workers 2 --videos 2 --out $run/eval_dev
}
for what in ${JOBS:-pm_dp:pull_drawer pm_dp:push_stick pm_dp:arrange_bottle cal_lifted:pick_cube dp:pick_cube dp_fixed:pick_cube}; do
  m=${what%%:*} t=${what##*:}
  case $m in
    pm_dp) job pm_dp-$t pm_dp $(store $t default 300) $t default ;;
    cal_lifted) job cal_dp_lifted-$t cal_dp $(store $t default 300) $t default policy.cal_input=lifted \
        policy.cal_lift_encoder=copy policy.cal_mode=from_scratch policy.aux_demo_frame=base ;;
    dp) job dp-$t dp $(store $t default 300) $t default policy.aux_demo_frame=base ;;
    dp_fixed) job dp_fixed-$t dp $(store $t fixed 200) $t fixed ;;
  esac
done
