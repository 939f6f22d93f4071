#!/usr/bin/env bash
# Issue 36: how many actions of each predicted chunk pm_dp executes before it predicts again
# (`anyview eval --n-action-steps`, 8 of the 8-step chunk by default). Evaluation only: the
# trainings are the published recipes. The rule (README.md, written before the choice): per task,
# on the development seeds 100000-100049, n = 8, 4, 2, 1; the most successes wins, a tie to the
# larger n; only if it beats n = 8 by 5 or more episodes do the test seeds 200000-200049 run, once,
# with it and with n = 8. WHAT: task:run pairs; a run that is not there is trained from its
# published recipe first (docs/results/labels/run_more.sh). THREADS=1 beside another job. Resumable.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
source .venv/bin/activate
export MUJOCO_GL=egl OMP_WAIT_POLICY=PASSIVE
L=outputs/labels P=outputs/action_steps
for what in ${WHAT:-plan_path:pm_dp-plan_path-next_turn arrange_bottle:pm_dp-arrange_bottle-next_event-fast90ep strike_ball:pm_dp-strike_ball-next_event}; do
  task=${what%%:*} run=${what#*:}
  [[ $run == */* ]] || run=$L/$run  # a bare name is a run of docs/results/labels
  [ -d $run/checkpoints ] || JOBS=pm_dp:$task bash docs/results/labels/run_more.sh
  ev() {  # n seed -> successes of 50
    local out=$P/$task/n$1-$2
    [ -f $out/eval_info.json ] || anyview eval --checkpoint $run --task $task --episodes 50 --seed $2 \
      --n-action-steps $1 --workers ${WORKERS:-1} --videos 2 --out $out >&2
    python -c "import json,sys; print(json.load(open(sys.argv[1]))['aggregated']['n_success'])" $out/eval_info.json
  }
  best=8 top=$(ev 8 100000) base=$top
  for n in 4 2 1; do s=$(ev $n 100000); [ "$s" -gt "$top" ] && best=$n top=$s; done
  echo "$task: n=8 $base/50, best n=$best $top/50 (development seeds)"
  if [ "$best" != 8 ] && [ $((top - base)) -ge 5 ]; then
    echo "$task: test seeds, n=8 $(ev 8 200000)/50, n=$best $(ev $best 200000)/50"
  fi
done
