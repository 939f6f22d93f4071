#!/usr/bin/env bash
# Issue 36: is classify_fruits' rung-0 failure (0% on both seed sets at 6,400 steps, 16 epochs)
# the training length? The same rung-0 recipe (DP on the privileged object poses, 200 fixed-camera
# expert episodes, the cpu preset, 1 thread) trained longer. A diagnostic, not a choice: like
# rung0_hard_tasks.sh each run is evaluated on the development seeds 100000-100049 and then once
# on the test seeds 200000-200049, whatever the first gives. Resumable.
#   bash docs/results/ladder/rung0_classify_epochs.sh          # 48 epochs (3x; 17,376 steps of 64)
#   RUN=90ep bash docs/results/ladder/rung0_classify_epochs.sh # the preset's own 90 epochs, at
#       cpu_fast's batch 128 and lr 7e-4 (16,290 steps) so that it fits a session
set -euo pipefail
export MUJOCO_GL=egl
case ${RUN:-48ep} in
  48ep) args=(--steps 17400 --tag 48ep --set epochs=48) ;;
  90ep) args=(--steps 16300 --tag 90ep_b128 --set epochs=90 --set batch_size=128 --set lr=7e-4 --set fused_adamw=true --set prefetch=true) ;;
  *) echo "RUN must be 48ep or 90ep" >&2; exit 2 ;;
esac
for split in dev test; do
  python benchmarks/ladder.py --task classify_fruits --rung 0 --episodes 200 "${args[@]}" --set threads=1 --split $split
done
