"""Copy each cell of outputs/action_steps (eval_info.json, contact sheet) here and print the table:
per task and seed set, the successes at each n and, paired by seed against n = 8, the episodes
only one of the two solves.

    python docs/results/action_steps/publish.py [outputs/action_steps]
"""

import json
import shutil
import sys
from pathlib import Path

HERE = Path(__file__).parent
ORDER = ["plan_path", "insert_stick", "strike_ball", "arrange_bottle"]


def main(src: Path) -> None:
    print("| task | seeds | n = 8 | n = 4 | n = 2 | n = 1 | paired against n = 8: only n / only 8 |")
    print("|---|---|---|---|---|---|---|")
    for task in sorted((p.name for p in src.iterdir()), key=lambda t: ORDER.index(t) if t in ORDER else 99):
        for seed, name in ((100000, "development"), (200000, "test")):
            cells, outcomes = [], {}
            for n in (8, 4, 2, 1):
                cell = src / task / f"n{n}-{seed}"
                if not (cell / "eval_info.json").exists():
                    cells.append("—")
                    continue
                info = json.loads((cell / "eval_info.json").read_text())
                assert info["n_action_steps"] == n and info["seeds"][0] == seed, cell
                dst = HERE / task / cell.name
                dst.mkdir(parents=True, exist_ok=True)
                shutil.copy(cell / "eval_info.json", dst)
                if (cell / "contact_sheet.png").exists():
                    shutil.copy(cell / "contact_sheet.png", dst)
                a = info["aggregated"]
                outcomes[n] = {e["seed"]: e["success"] for e in info["per_episode"]}
                cells.append(f"[{a['pc_success']:.0f}%]({task}/{cell.name}/eval_info.json) "
                             f"({a['ci95_low']:.0f}–{a['ci95_high']:.0f})")  # fmt: skip
            if not outcomes:
                continue
            paired = []
            for n in (4, 2, 1):
                if n in outcomes and 8 in outcomes:
                    only_n = sum(outcomes[n][s] and not outcomes[8][s] for s in outcomes[8])
                    only_8 = sum(outcomes[8][s] and not outcomes[n][s] for s in outcomes[8])
                    paired.append(f"n={n}: {only_n} / {only_8}")
            print(f"| {task} | {name} {seed}–{seed + 49} | " + " | ".join(cells) + f" | {'; '.join(paired)} |")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "outputs/action_steps"))
