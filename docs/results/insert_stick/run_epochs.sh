#!/usr/bin/env bash
# Issue 36, insert_stick: the training length. 6,400 steps of 64 are 31 epochs of the store's
# 14,433 frames (arrange_bottle went from 72% to 88% on the test seeds with its 90 epochs, the
# cpu scale's per-task budget there). The same `cpu_fast` 90 epochs here, with the target of
# run.sh (TARGET, default next_event+next_event@x). Chosen on the development seeds; the test
# seeds run once, only if it beats the best development figure so far (BEST, successes of 50).
set -euo pipefail
export MUJOCO_GL=egl
L=outputs/labels
s=$L/insert_stick_default_300.zarr
T=${TARGET:-next_event+next_event@x}
run=$L/pm_dp-insert_stick-$T-fast90ep
anyview train --policy pm_dp --dataset $s --out $run --preset cpu_fast --epochs 90 threads=${THREADS:-2} \
  policy.aux_demo_target=$T
[ -f $run/eval_dev/eval_info.json ] || anyview eval --checkpoint $run --task insert_stick --episodes 50 \
  --seed 100000 --workers 2 --videos 2 --out $run/eval_dev
n=$(python -c "import json,sys; print(sum(e['success'] for e in json.load(open(sys.argv[1]))['per_episode']))" $run/eval_dev/eval_info.json)
echo "dev successes: $n / 50 (best so far ${BEST:-15})"
if [ "$n" -gt "${BEST:-15}" ] && [ ! -f $run/eval_test/eval_info.json ]; then
  anyview eval --checkpoint $run --task insert_stick --episodes 50 --seed 200000 --workers 2 --videos 2 --out $run/eval_test
fi
