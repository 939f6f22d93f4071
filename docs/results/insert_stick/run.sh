#!/usr/bin/env bash
# Issue 36, insert_stick: the demonstrations' head told the gripper's turn as well as its place.
# The store is issue 33's (300 free-view episodes, seeds 0-299, through export and import; built
# here as labels/run_more.sh builds it), the recipe the cpu preset's at 6,400 steps, beside the
# published `next_event` run (30% dev / 26% test). Candidate: next_event+next_event@x, the tool
# point at the next gripper event and the point 5 cm along the commanded fingers' axis there.
# Chosen on the development seeds 100000-100049; the test seeds 200000-200049 run once, only if
# it beats the baseline's 15/50 there (the rule fixed before the run). Resumable.
# TASK and BASELINE (its published run's development successes) run the same on another task
# (strike_ball/run.sh).
set -euo pipefail
export MUJOCO_GL=egl
L=outputs/labels
task=${TASK:-insert_stick}
base=${BASELINE:-15}
s=$L/${task}_default_300.zarr
T=${TARGET:-next_event+next_event@x}
run=$L/pm_dp-$task-$T
anyview train --policy pm_dp --dataset $s --out $run --preset cpu --max-steps 6400 threads=${THREADS:-2} \
  policy.aux_demo_target=$T
[ -f $run/eval_dev/eval_info.json ] || anyview eval --checkpoint $run --task $task --episodes 50 \
  --seed 100000 --workers 2 --videos 2 --out $run/eval_dev
n=$(python -c "import json,sys; print(sum(e['success'] for e in json.load(open(sys.argv[1]))['per_episode']))" $run/eval_dev/eval_info.json)
echo "dev successes: $n / 50 (baseline $base)"
if [ "$n" -gt "$base" ] && [ ! -f $run/eval_test/eval_info.json ]; then
  anyview eval --checkpoint $run --task $task --episodes 50 --seed 200000 --workers 2 --videos 2 --out $run/eval_test
fi
