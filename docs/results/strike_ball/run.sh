#!/usr/bin/env bash
# Issue 36, strike_ball: the demonstrations' head told the strike line. The fingers never open
# in strike_ball, so `next_event` is the end pose, which says where the ball was but only weakly
# which way it is struck (the tool ends 2 cm behind the ball's start, 7 cm up). The expert turns
# the fingers across the strike line, so `next_event@x`, 5 cm along the fingers' axis at that
# pose, names the line. Store: issue 33's protocol (300 free-view episodes through export and
# import), the cpu preset at 6,400 steps, beside the published `next_event` run (76% dev / 68%
# test). Chosen on the development seeds 100000-100049; the test seeds 200000-200049 run once,
# only if it beats the baseline's 38/50 there (the rule fixed before the run). Resumable.
set -euo pipefail
export MUJOCO_GL=egl
L=outputs/labels
s=$L/strike_ball_default_300.zarr
T=${TARGET:-next_event+next_event@x}
run=$L/pm_dp-strike_ball-$T
anyview train --policy pm_dp --dataset $s --out $run --preset cpu --max-steps 6400 threads=${THREADS:-2} \
  policy.aux_demo_target=$T
[ -f $run/eval_dev/eval_info.json ] || anyview eval --checkpoint $run --task strike_ball --episodes 50 \
  --seed 100000 --workers 2 --videos 2 --out $run/eval_dev
n=$(python -c "import json,sys; print(sum(e['success'] for e in json.load(open(sys.argv[1]))['per_episode']))" $run/eval_dev/eval_info.json)
echo "dev successes: $n / 50 (baseline 38)"
if [ "$n" -gt 38 ] && [ ! -f $run/eval_test/eval_info.json ]; then
  anyview eval --checkpoint $run --task strike_ball --episodes 50 --seed 200000 --workers 2 --videos 2 --out $run/eval_test
fi
