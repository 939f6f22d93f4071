#!/usr/bin/env bash
# Issue 33: once the pick_cube candidates are evaluated on the development seeds, take the best
# (a tie goes to the earlier, simpler one), evaluate it once on the test seeds 200000-200049, and
# run the other tasks and methods with it (run_more.sh).
set -euo pipefail
export MUJOCO_GL=egl
L=outputs/labels
best=$(python - <<'PY'
import json, pathlib
best = None
for spec in ["next_event", "ahead16", "end"]:
    f = pathlib.Path(f"outputs/labels/pm_dp-pick_cube-{spec}/eval_dev/eval_info.json")
    k = json.loads(f.read_text())["aggregated"]["n_success"]
    if best is None or k > best[1]:
        best = (spec, k)
print(best[0])
PY
)
echo "chosen on seeds 100000-100049: $best"
run=$L/pm_dp-pick_cube-$best
[ -f $run/eval_test/eval_info.json ] || anyview eval --checkpoint $run --task pick_cube --episodes 50 \
  --seed 200000 --workers 2 --videos 4 --out $run/eval_test
TARGET=$best docs/results/labels/run_more.sh
