#!/usr/bin/env bash
# Issue 34: pm_dp told the markerless self-calibration fitted to each test episode's own first
# 4 frames (anyview eval --calib self), never the true calibration; test seeds 200000-200049.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
export MUJOCO_GL=egl
r=outputs/labels/pm_dp-pick_cube-next_event
out=outputs/calib_self/pm_dp-pick_cube-next_event/self-200000-first4consecutive
[ -f $out/eval_info.json ] || .venv/bin/anyview eval --checkpoint $r --task pick_cube --episodes 50 --seed 200000 \
  --view-space default --workers 1 --videos 2 --calib self --out $out
