#!/usr/bin/env bash
# Issue 36: the sampler as an evaluation-only lever on the tasks pm_dp leaves under 90%, screened
# like the executed actions (README.md#the-sampler-screened-the-same-way): DDPM with its 100 steps
# against the preset's DDIM-10, on the development seeds 100000-100049, each run's published
# recipe and its chosen n (8 here). Only if DDPM gains 5 or more episodes do the test seeds
# 200000-200049 run, once, with DDPM (the DDIM-10 test cell is the published one where there is
# one, else it runs too). Resumable.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
source .venv/bin/activate
export MUJOCO_GL=egl OMP_WAIT_POLICY=PASSIVE
P=outputs/action_steps
for what in strike_ball:outputs/labels/pm_dp-strike_ball-next_event insert_stick:outputs/views/pm_dp-insert_stick-default-top_down-lowbox \
            arrange_bottle:outputs/labels/pm_dp-arrange_bottle-next_event-fast90ep; do
  task=${what%%:*} run=${what#*:}
  n() { python -c "import json,sys; print(json.load(open(sys.argv[1]))['aggregated']['n_success'])" $1/eval_info.json; }
  ddpm() {  # seed
    local out=$P/$task/ddpm-$1
    [ -f $out/eval_info.json ] || anyview eval --checkpoint $run --task $task --episodes 50 --seed $1 \
      --sampler ddpm --workers 1 --videos 2 --out $out >&2
    echo $out
  }
  base=$(n docs/results/action_steps/$task/n8-100000)  # the published DDIM-10 cell
  s=$(n $(ddpm 100000))
  echo "$task: DDIM-10 $base/50, DDPM-100 $s/50 (development seeds)"
  if [ $((s - base)) -ge 5 ]; then
    t=$(n $(ddpm 200000))
    ref=$P/$task/n8-200000
    [ -f $ref/eval_info.json ] || anyview eval --checkpoint $run --task $task --episodes 50 --seed 200000 \
      --workers 1 --videos 2 --out $ref >&2
    echo "$task: test seeds, DDIM-10 $(n $ref)/50, DDPM-100 $t/50"
  fi
done
