#!/usr/bin/env bash
# Issue 36: rung 0 (DP on the privileged object poses, no images) on the tasks pm_dp leaves below
# 90%: can actions, chunking, horizon and control do the task at all? The ladder's recipe, as on
# pick_cube (200 fixed-camera expert episodes, the cpu preset, 6,400 steps, 1 thread); no recipe
# is chosen between variants here, so each run is evaluated on the development seeds
# 100000-100049 and then once on the test seeds 200000-200049. Resumable.
#   bash docs/results/ladder/rung0_hard_tasks.sh [TASK ...]   # default: the four tasks below
set -euo pipefail
export MUJOCO_GL=egl
tasks=${*:-insert_stick classify_fruits plan_path strike_ball}
for t in $tasks; do
  for split in dev test; do
    python benchmarks/ladder.py --task $t --rung 0 --episodes 200 --steps 6400 --tag long --set threads=1 --split $split
  done
done
