"""Publish extra evaluations of a ladder run (ones made with plain `anyview eval --out RUN/NAME`,
e.g. other calibration noises or view spaces) to docs/results/ladder/<task>/ and ladder.json,
beside the rows `benchmarks/ladder.py` wrote.

    python benchmarks/ladder_publish.py outputs/ladder/pick_cube/rung2_pm_dp_aux 2 pm_dp 6400 eval_noise0.01 eval_space_paper
    # arguments: RUN RUNG METHOD TRAIN_STEPS EVAL_NAME [EVAL_NAME ...]
"""

import json
import sys
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parent))
import ladder as L  # noqa: E402
run = Path(sys.argv[1]); rung = int(sys.argv[2]); method = sys.argv[3]; steps = int(sys.argv[4]); evals = sys.argv[5:]
task = run.parent.name
dest = Path("docs/results/ladder") / task
L.publish(run, dest / run.name, evals)
pr = json.loads((run / "probes.json").read_text()) if (run / "probes.json").exists() else {}
steps = L.trained_steps(run, method, steps)
rows = [L.row(rung, run, method, json.loads((run / e / "eval_info.json").read_text()), pr, steps, e) for e in evals]
p = dest / "ladder.json"
old = json.loads(p.read_text()) if p.exists() else []
keep = [r for r in old if (r["run"], r["eval"]) not in {(x["run"], x["eval"]) for x in rows}]
p.write_text(json.dumps(keep + rows, indent=1))
for r in rows: print(r["run"], r["eval"], r["view_space"], r["calib_noise"], r["success"])
