"""Run inside the LeRobot venv (`make lerobot-env`) by tests/test_lerobot_env.py.

    python lerobot_env_client.py match DIR REPO_ID EXPECT.json FRAME0.npy

``match`` builds the plug-in's env exactly as ``lerobot-eval --env.type=anyview`` does (LeRobot's
``make_env``, its ``preprocess_observation`` and ``add_envs_task``), resets it to the seed of the
export's first episode, and compares what a policy would see with what ``lerobot-train`` fed it
from the export ``LeRobotDataset(REPO_ID, root=DIR)``: the same keys and shapes (LeRobot's own
``env_to_policy_features`` / ``dataset_to_policy_features``), the same state, the same task
string, and the same frame (bit for bit against the store's, within the codec against the
decoded video). Prints one ``RESULT {json}`` line.
"""

from __future__ import annotations

import json
import math
import sys
from importlib.metadata import version

import numpy as np


def match(root: str, repo_id: str, expect_path: str, frame0_path: str) -> dict:
    import lerobot_env_anyview  # noqa: F401  (what --env.discover_packages_path imports)
    from lerobot.configs.types import FeatureType
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.datasets.utils import dataset_to_policy_features
    from lerobot.envs.configs import EnvConfig
    from lerobot.envs.factory import make_env
    from lerobot.envs.utils import add_envs_task, env_to_policy_features, preprocess_observation

    with open(expect_path) as f:
        exp = json.load(f)
    frame0 = np.load(frame0_path)  # the store's first frame [H, W, 3] uint8
    problems: list[str] = []

    cfg = EnvConfig.get_choice_class("anyview")(task=exp["task"], image_size=exp["image_size"])
    ds = LeRobotDataset(repo_id, root=root, video_backend="pyav")
    env_features = env_to_policy_features(cfg)
    ds_features = {k: ft for k, ft in dataset_to_policy_features(ds.meta.features).items()
                   if ft.type in (FeatureType.VISUAL, FeatureType.ACTION) or k == "observation.state"}  # fmt: skip
    if env_features != ds_features:
        problems.append(f"features: env {env_features} != dataset {ds_features}")

    vec = make_env(cfg, n_envs=1)["anyview"][0]
    obs, _ = vec.reset(seed=[exp["seed0"]])
    raw = obs["pixels"]["free_view"][0]
    if not np.array_equal(raw, frame0):
        problems.append(
            f"env frame differs from the store's first frame (max |diff| {np.abs(raw.astype(int) - frame0).max()})"
        )
    batch = add_envs_task(vec, preprocess_observation(obs))
    item = ds[0]
    keys = sorted(k for k in batch if k != "task")
    for k in keys:
        if k not in item:
            problems.append(f"{k} is what the env gives but the dataset has no such key")
        elif tuple(batch[k].shape[1:]) != tuple(item[k].shape):
            problems.append(f"{k}: env {tuple(batch[k].shape[1:])} != dataset {tuple(item[k].shape)}")
    if not np.array_equal(batch["observation.state"][0].numpy(), item["observation.state"].numpy()):
        problems.append("observation.state differs from the dataset's first frame")
    img_env = batch["observation.images.free_view"][0].numpy()  # (3, H, W) float in [0, 1]
    img_ds = item["observation.images.free_view"].numpy()
    mse = float(np.mean((img_env * 255.0 - img_ds * 255.0) ** 2))
    psnr = math.inf if mse == 0 else 10 * math.log10(255.0**2 / mse)
    if batch["task"] != [item["task"]]:
        problems.append(f"task: env {batch['task']} != dataset {item['task']!r}")
    limit = vec.call("_max_episode_steps")[0]
    vec.close()
    return {"lerobot": version("lerobot"), "problems": problems, "keys": keys, "psnr_db": round(psnr, 2),
            "max_episode_steps": int(limit), "task": batch["task"][0]}  # fmt: skip


if __name__ == "__main__":
    cmd, *args = sys.argv[1:]
    if cmd != "match":
        sys.exit(f"unknown command {cmd!r}; valid: match")
    print("RESULT " + json.dumps(match(*args)))
