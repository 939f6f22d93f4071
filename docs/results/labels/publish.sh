#!/usr/bin/env bash
# Copy each finished run's evaluations (eval_info.json, contact sheet), loss curve and config
# from outputs/labels into docs/results/labels/<run>/ (videos stay in outputs/).
set -euo pipefail
for run in outputs/labels/*/; do
  run=${run%/}; name=$(basename $run)
  ls $run/eval_*/eval_info.json >/dev/null 2>&1 || continue  # only runs with a finished evaluation
  dst=docs/results/labels/$name; mkdir -p $dst
  cp $run/config.yaml $dst/; [ -f $run/loss_curve.png ] && cp $run/loss_curve.png $dst/
  for ev in $run/eval_*/; do
    ev=${ev%/}; [ -f $ev/eval_info.json ] || continue
    mkdir -p $dst/$(basename $ev); cp $ev/eval_info.json $dst/$(basename $ev)/
    [ -f $ev/contact_sheet.png ] && cp $ev/contact_sheet.png $dst/$(basename $ev)/
  done
done
