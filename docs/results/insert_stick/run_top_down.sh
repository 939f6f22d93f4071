#!/usr/bin/env bash
# Issue 36, insert_stick: pm_dp with issue 35's top-down view and low box, for the grasp's
# precision. The store: 300 free-view `default` episodes (scene seeds 0-299, issue 33's scenes) at
# 128 px, through export and import (docs/results/wide/common.sh makes it), fed as a 64 px
# top-down view of the task's workspace box cut 10 cm above the table (pm_box_hi z -0.012, as
# pick_cube's low box); the cpu preset, 6,400 steps, the `next_event` head, as the published run
# (30% dev / 26% test from its 64 px camera input). The rule, fixed before the run: the test seeds
# 200000-200049 run once, only if the development seeds 100000-100049 give >= 20/50 (the
# baseline's 15/50 and 5 more). TASK, NEED (the rule's bar) and HI run the same on another task. Resumable.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
source .venv/bin/activate
export MUJOCO_GL=egl OMP_WAIT_POLICY=PASSIVE
source docs/results/wide/common.sh
task=${TASK:-insert_stick} need=${NEED:-20} hi=${HI:-[0.76,0.26,-0.012]}
label_free_store $task default 128
run=$O/pm_dp-$task-default-top_down-lowbox
anyview train --policy pm_dp --dataset $store --out $run --preset cpu --max-steps 6400 threads=${THREADS:-2} \
  policy.image_size=128 policy.aux_demo_target=next_event policy.extra.pm_view=top_down policy.extra.pm_view_size=64 \
  policy.extra.pm_box_hi=$hi
[ -f $run/eval-default-100000/eval_info.json ] || anyview eval --checkpoint $run --task $task --episodes 50 \
  --seed 100000 --workers 2 --videos 2 --out $run/eval-default-100000
n=$(python -c "import json,sys; print(sum(e['success'] for e in json.load(open(sys.argv[1]))['per_episode']))" $run/eval-default-100000/eval_info.json)
echo "dev successes: $n / 50 (the rule: >= $need)"
if [ "$n" -ge "$need" ] && [ ! -f $run/eval-default-200000/eval_info.json ]; then
  anyview eval --checkpoint $run --task $task --episodes 50 --seed 200000 --workers 2 --videos 2 --out $run/eval-default-200000
fi
