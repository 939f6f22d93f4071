#!/usr/bin/env bash
# Issue 32, the demonstrations-only runs of run_labels.sh, once on the test seeds 200000-200049
# after the choice on the development seeds. The rule, fixed before those figures were seen:
# for pm_dp, the cpu_fast candidate with the most development successes (a tie: fewer steps);
# for DP, the cpu_fast run beside the cpu recipe's own (both are evaluated: the pair is the result).
# PM=NAME picks the pm_dp run. Resumable: a finished evaluation is skipped.
set -euo pipefail
export MUJOCO_GL=egl
O=${O:-outputs/speed}
PM=${PM:?set PM to the chosen pm_dp run (pm_fast3200 or pm_fast4800)}
ev() {  # run view-space
  [ -f $O/$1/eval_test/eval_info.json ] || anyview eval --checkpoint $O/$1 --task pick_cube --episodes 50 \
    --seed 200000 --view-space $2 --workers 2 --videos 2 --out $O/$1/eval_test
}
ev $PM default
ev dp_fast4800 fixed
ev dp_cpu6400 fixed
