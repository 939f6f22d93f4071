#!/usr/bin/env bash
# publish_run.sh RUN [SEED]: copy a finished run of run_baselines.sh / run_top_down.sh from
# outputs/views/RUN into docs/results/wide/RUN (its config, loss curve, and each evaluated
# cell's eval_info.json and contact sheet for SEED, 200000 unless told), and plot its cells by
# camera (views.png / views.json). The checkpoints stay in outputs/ (tens of MB each).
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
source .venv/bin/activate
source docs/results/wide/common.sh
run=$1 seed=${2:-200000} src=$O/$1 dst=docs/results/wide/$1
mkdir -p $dst
cp $src/config.yaml $src/loss_curve.png $dst/
evals=()
for sp in $SPACES; do
  e=$src/eval-$sp-$seed
  [ -f $e/eval_info.json ] || continue
  mkdir -p $dst/eval-$sp-$seed
  cp $e/eval_info.json $e/contact_sheet.png $dst/eval-$sp-$seed/
  evals+=("$e=$sp")
done
if [ ${#evals[@]} -gt 0 ]; then
  anyview plot-views "${evals[@]}" --out $dst/views.png
fi
