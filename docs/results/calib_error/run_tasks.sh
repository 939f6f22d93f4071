#!/usr/bin/env bash
# Issue 34: the calibration-error table beyond pm_dp on pick_cube. WHAT names the policy and task:
#   pm_dp:push_stick        pm_dp, the published push_stick recipe (cpu, 6,400 steps, `end` target)
#   pm_dp:arrange_bottle    pm_dp, arrange_bottle's published recipe (cpu_fast for 90 epochs)
#   cal_lifted:pick_cube    the one-stage lifted Cal. DP, its published pick_cube recipe
# Each is trained again from its published recipe on the same imported store (the checkpoints are
# not in the repository; docs/results/labels has the recipes), then evaluated on the test seeds
# 200000-200049 only, since nothing is chosen here: the exact calibration, a calibration 1 cm, 1°
# and 3 cm, 3° off as it is, and the same two refined by the markerless routine before the episode
# (--calib self --self-routine 5, chosen on pick_cube: docs/results/markerless). THREADS=1 runs it
# beside another job. Resumable: a finished step is skipped, a training resumes.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
source .venv/bin/activate
export MUJOCO_GL=egl OMP_WAIT_POLICY=PASSIVE
L=outputs/labels
what=${WHAT:?WHAT=pm_dp:push_stick, pm_dp:arrange_bottle or cal_lifted:pick_cube}
task=${what##*:}
case $what in
  pm_dp:push_stick) JOBS=$what TARGET=end bash docs/results/labels/run_more.sh; run=$L/pm_dp-push_stick-end ;;
  pm_dp:arrange_bottle) TASK=arrange_bottle bash docs/results/labels/run_epochs.sh; run=$L/pm_dp-arrange_bottle-next_event-fast90ep ;;
  cal_lifted:pick_cube) JOBS=$what bash docs/results/labels/run_more.sh; run=$L/cal_dp_lifted-pick_cube-next_event ;;
  *) echo "WHAT must be pm_dp:push_stick, pm_dp:arrange_bottle or cal_lifted:pick_cube, not $what" >&2; exit 2 ;;
esac
cell() {  # name [eval flags...]: 50 test episodes, skipped once written
  local out=$run/calib-$1-200000; shift
  [ -f $out/eval_info.json ] || anyview eval --checkpoint $run --task $task --episodes 50 --seed 200000 \
    --workers 2 --out $out "$@"
}
cell exact --videos 2
cell err1cm --calib-error 1cm,1deg
cell err3cm --calib-error 3cm,3deg
cell routine5-1cm --calib self --self-routine 5 --calib-error 1cm,1deg
cell routine5-3cm --calib self --self-routine 5 --calib-error 3cm,3deg --videos 2
