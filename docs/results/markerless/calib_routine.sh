#!/usr/bin/env bash
# Issue 34: the released pm_dp (releases/pm_dp-pick_cube) told the markerless calibration fitted
# to a 5-pose calibration routine shown before each episode (anyview eval --calib self
# --self-routine 5), never the true one; beside it the same policy told a rough calibration as it
# is, and the episode's own first frames' fit. The routine's pose count was chosen on the fits of
# development seeds 100000-100029 (4 poses: 28/30 fitted; 5 poses: 30/30); the dev run below was
# looked at before the test seeds 200000-200049 ran once. Each cell takes about a minute.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
export MUJOCO_GL=egl
R=releases/pm_dp-pick_cube
O=${O:-outputs/calib_self}
cell() {  # name seed [eval flags...]
  local name=$1 seed=$2; shift 2
  [ -f $O/$name-$seed/eval_info.json ] || .venv/bin/anyview eval --checkpoint $R --task pick_cube --episodes 50 \
    --seed $seed --workers 2 --out $O/$name-$seed "$@"
}
cell release-routine5 100000 --calib self --self-routine 5 --videos 2
cell release-routine5-3cm_3deg 100000 --calib self --self-routine 5 --calib-error 3cm,3deg
# Test seeds, run once after the choice.
cell release-routine5 200000 --calib self --self-routine 5 --videos 2
cell release-routine5-1cm_1deg 200000 --calib self --self-routine 5 --calib-error 1cm,1deg
cell release-routine5-3cm_3deg 200000 --calib self --self-routine 5 --calib-error 3cm,3deg
cell release-err1cm 200000 --calib-error 1cm,1deg
cell release-err3cm 200000 --calib-error 3cm,3deg
cell release-self-first4 200000 --calib self
cell release-self-every6-3cm 200000 --calib self --calib-error 3cm,3deg --self-every 6
# A second policy: issue 32's cpu_fast run (docs/results/speed), exact 86% on these seeds.
[ -f $O/pm_fast4800-routine5-200000/eval_info.json ] || .venv/bin/anyview eval --checkpoint outputs/speed/pm_fast4800 \
  --task pick_cube --episodes 50 --seed 200000 --workers 2 --calib self --self-routine 5 --out $O/pm_fast4800-routine5-200000
python docs/results/markerless/routine_picture.py
