#!/usr/bin/env bash
# publish_tasks.sh RUN: copy run_tasks.sh's finished cells of outputs/labels/RUN (each
# calib-<cell>-200000/ eval_info.json, and the contact sheet where it has one) and the run's config and
# loss curve into docs/results/calib_error/RUN/, and print the table row (test seeds, Wilson 95%).
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
run=$1 src=outputs/labels/$1 dst=docs/results/calib_error/$1
cells="exact err1cm err3cm routine5-1cm routine5-3cm"  # run_tasks.sh's, in its table's order
mkdir -p $dst
cp $src/config.yaml $src/loss_curve.png $dst/
for c in $cells; do
  e=$src/calib-$c-200000
  [ -f $e/eval_info.json ] || continue
  mkdir -p $dst/calib-$c-200000
  cp $e/eval_info.json $dst/calib-$c-200000/
  [ -f $e/contact_sheet.png ] && cp $e/contact_sheet.png $dst/calib-$c-200000/
done
.venv/bin/python - "$dst" $cells <<'PY'
import json, sys
from pathlib import Path
d = Path(sys.argv[1])
cells = []
for c in sys.argv[2:]:
    p = d / f"calib-{c}-200000" / "eval_info.json"
    if not p.exists():
        cells.append("—"); continue
    a = json.loads(p.read_text())["aggregated"]
    cells.append(f"[{a['pc_success']:.0f}%]({p.relative_to(d.parent)}) ({a['ci95_low']:.0f}–{a['ci95_high']:.0f})")
print(f"| {d.name} | " + " | ".join(cells) + " |")
PY
