"""An offline probe of pm_dp's gripper anchor (policy.extra.pm_anchor=gripper): on the run's own
validation episodes, told a calibration off by up to 3 cm, 3 deg (a fixed seed), how far the
anchor keypoint sits from where the frame shows the gripper (its training target), beside how
far the error moves the gripper's lifted points (what the anchor is there to measure).

    python docs/results/calib_error/anchor_probe.py outputs/calib_error/fast-err3cm-anchor
"""

import json
import sys

import numpy as np
import torch
import yaml

from anyview.data.dataset import FreeViewDataset
from anyview.policies.loading import load_policy

torch.set_num_threads(1)
run = sys.argv[1]
with open(f"{run}/config.yaml") as f:
    cfg = yaml.safe_load(f)
pol = load_policy(run).eval()
ds = FreeViewDataset(cfg["dataset"], episodes=cfg["val_episodes"][:10], n_obs=pol.config.n_obs, horizon=pol.config.horizon,
                     normalizer=pol.normalizer, calib_error=(0.03, 3.0), calib_error_seed=5,
                     demo_target=pol.config.aux_demo_target)  # fmt: skip
b = ds.batch(np.arange(0, len(ds), 5))
with torch.no_grad():
    pol.obs_encoder.encode(pol._inputs(b, True, None))
    anchor, target = pol.obs_encoder.frame_encoder.backbone.head.anchor_points, pol.anchor_target(b)
enc = pol.obs_encoder.frame_encoder
half, centre = (enc.box_hi - enc.box_lo) / 2, (enc.box_hi + enc.box_lo) / 2
err = ((anchor - target) * half).norm(dim=-1).numpy() * 1000
g = pol._true_state(b)[:, -pol.obs_encoder.n_images :, :3].flatten(0, 1)
shift = ((target * half + centre) - g).norm(dim=-1).numpy() * 1000
out = {"run": run, "samples": len(err), "anchor_error_mm": {"median": float(np.median(err)), "p90": float(np.percentile(err, 90))},
       "calibration_shift_at_gripper_mm": {"median": float(np.median(shift)), "p90": float(np.percentile(shift, 90))}}  # fmt: skip
print(json.dumps(out, indent=1))
