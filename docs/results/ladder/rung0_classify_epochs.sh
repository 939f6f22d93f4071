#!/usr/bin/env bash
# Issue 36: is classify_fruits' rung-0 failure (0% on both seed sets at 6,400 steps, 16 epochs)
# the training length? The same rung-0 recipe (DP on the privileged object poses, 200 fixed-camera
# expert episodes, the cpu preset, 1 thread) trained for 48 epochs, 3x as many (the 6,400-step
# cap raised to 17,400 steps, which the 48 epochs end first). A diagnostic, not a choice: like
# rung0_hard_tasks.sh it is evaluated on the development seeds 100000-100049 and then once on the
# test seeds 200000-200049, whatever the first gives. Resumable.
set -euo pipefail
export MUJOCO_GL=egl
for split in dev test; do
  python benchmarks/ladder.py --task classify_fruits --rung 0 --episodes 200 --steps 17400 --tag 48ep \
    --set threads=1 --set epochs=48 --split $split
done
