"""Tables 9-11 on push_stick in one picture: success against the test noise sigma, one line per
method and training sigma, the paper's Cal. DP dashed. Reads results.csv beside this file.

    python docs/results/ablations_cpu/plot_calib_noise.py
"""

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

HERE = Path(__file__).parent
TEST = [0.0, 0.05, 0.1, 0.2, 0.5]
PAPER = {0.0: [80, 66, 52, 16, 0], 0.01: [78, 78, 66, 60, 16], 0.1: [72, None, 75, 72, 52]}  # its Tables 9-11
METHODS = {"pm_dp": "PM-DP", "cal_dp_lifted_scratch": "lifted Cal. DP", "cal_dp": "Cal. DP (cpu)"}
COLOURS = {0.0: "tab:blue", 0.01: "tab:orange", 0.1: "tab:green"}

with open(HERE / "results.csv") as f:
    rows = [r for r in csv.DictReader(f)
            if r["suite"].startswith("calib_noise") and r["cfg_task"] == "push_stick" and r["pc_success"]]  # fmt: skip
fig, axes = plt.subplots(1, 4, figsize=(16, 3.8), sharey=True)
for ax, (m, name) in zip(axes, [*METHODS.items(), ("paper", "the paper's Cal. DP")]):
    for tr, colour in COLOURS.items():
        if m == "paper":
            xs, ys = zip(*[(x, y) for x, y in zip(TEST, PAPER[tr]) if y is not None])
            ax.plot(xs, ys, "--o", color=colour, label=f"trained σ = {tr:g}")
            continue
        got = {float(r["cfg_test_noise"]): r for r in rows if r["cfg_method"] == m and float(r["cfg_train_noise"]) == tr}
        xs = [x for x in TEST if x in got]
        ys = [float(got[x]["pc_success"]) for x in xs]
        lo = [y - float(got[x]["ci95_low"]) for x, y in zip(xs, ys)]
        hi = [float(got[x]["ci95_high"]) - y for x, y in zip(xs, ys)]
        ax.errorbar(xs, ys, yerr=[lo, hi], fmt="-o", color=colour, capsize=3, label=f"trained σ = {tr:g}")
    ax.set_title(name)
    ax.set_xscale("symlog", linthresh=0.05)
    ax.set_xticks(TEST, [f"{x:g}" for x in TEST])
    ax.set_xlabel("test σ (calibration noise)")
    ax.set_ylim(-3, 103)
    ax.grid(alpha=0.3)
axes[0].set_ylabel("success, 50 test episodes (%)")
axes[0].legend(loc="upper right", fontsize=8)
fig.suptitle("push_stick from unseen views, told a noisy calibration (test seeds 200000+; 95% Wilson intervals)")
fig.tight_layout()
fig.savefig(HERE / "plots" / "tables9_11_push_stick.png", dpi=110)
