#!/usr/bin/env bash
# Issue 35: pm_dp with the top-down view (policy.extra.pm_view=top_down) on a 128 px store of
# pick_cube (TASK=push_stick: another task) in the default space (SPACE=wide: the wide space), the
# network fed 64 px views (pm_view_size=64), no simulator labels (the store went through export
# and import); evaluated on every view space, development seeds 100000+ first,
# then the test seeds 200000+. SIZE=64: the ablation from a 64 px store (the view's share of the
# gain without the resolution's). EXTRA: more training overrides (with RUN naming the run), e.g.
# RUN=pm_dp-pick_cube-default-top_down-shadow EXTRA=policy.extra.pm_view_shadow=0.5. EPISODES (300):
# the store's size; STEPS (6400): the training's length.
# Resumable: a finished step is skipped, a training resumes.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
source .venv/bin/activate
export MUJOCO_GL=egl OMP_WAIT_POLICY=PASSIVE
source docs/results/wide/common.sh
SPACE=${SPACE:-default} TASK=${TASK:-pick_cube} SIZE=${SIZE:-128} EPISODES=${EPISODES:-300}
label_free_store $TASK $SPACE $SIZE $EPISODES
run=$O/${RUN:-pm_dp-$TASK-$SPACE-top_down$([ $SIZE = 128 ] || echo -$SIZE)}
anyview train --policy pm_dp --dataset $store --out $run --preset cpu --max-steps ${STEPS:-6400} threads=${THREADS:-2} policy.image_size=$SIZE \
  policy.aux_demo_target=next_event policy.extra.pm_view=${VIEW:-top_down} policy.extra.pm_view_size=64 ${EXTRA:-}
eval_spaces $run $TASK ${SEEDS:-100000 200000}
