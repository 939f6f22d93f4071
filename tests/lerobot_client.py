"""Run inside the LeRobot venv (`make lerobot-env`) by tests/test_lerobot.py; imports no anyview.

    python lerobot_client.py check DIR REPO_ID EXPECT.json RGB.npy   load an anyview export
    python lerobot_client.py record DIR REPO_ID EPISODES.npz          record a dataset with LeRobot

``check`` loads DIR with ``LeRobotDataset(repo_id, root=DIR)`` (no network), iterates a
DataLoader over it with each video backend that works here, and prints one JSON line: what it
found (frame counts, episode boundaries, fps, calibration, decoded RGB PSNR) and what did not
match. ``record`` writes the episodes of an npz with LeRobot's own writer (add_frame /
save_episode), with per-frame calibration features, for anyview to import.
"""

from __future__ import annotations

import json
import math
import sys
from importlib.metadata import version

import numpy as np
import torch


def backends() -> list[str]:
    """LeRobot's default decoder (torchcodec) where its FFmpeg libraries load, and pyav."""
    try:
        from torchcodec.decoders import VideoDecoder  # noqa: F401

        return ["torchcodec", "pyav"]
    except Exception:  # noqa: BLE001 (RuntimeError / OSError when FFmpeg's libraries are missing)
        return ["pyav"]


def check(root: str, repo_id: str, expect_path: str, rgb_path: str) -> dict:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    with open(expect_path) as f:
        exp = json.load(f)
    rgb = np.load(rgb_path)  # the store's frames [N, H, W, 3]
    cam = exp["camera"]
    img, depth = f"observation.images.{cam}", f"observation.depth.{cam}"
    problems: list[str] = []
    out: dict = {"lerobot": version("lerobot"), "backends": {}}
    for backend in backends():
        ds = LeRobotDataset(repo_id, root=root, video_backend=backend)
        meta = ds.meta
        got = {"fps": ds.fps, "frames": len(ds), "episodes": ds.num_episodes, "tasks": list(meta.tasks.index)}
        for k in ("fps", "frames", "episodes"):
            if got[k] != exp[k]:
                problems.append(f"{backend}: {k} {got[k]} != {exp[k]}")
        if got["tasks"] != [exp["task"]]:
            problems.append(f"{backend}: tasks {got['tasks']}")
        eps = meta.episodes
        for e, want in enumerate(exp["per_episode"]):
            row = eps[e]
            if [row["dataset_from_index"], row["dataset_to_index"], row["length"]] != [
                want["from"],
                want["to"],
                want["to"] - want["from"],
            ]:
                problems.append(
                    f"{backend}: episode {e} boundaries {row['dataset_from_index']}..{row['dataset_to_index']}"
                )
            for what in ("calib", "extrinsics", "intrinsics"):
                if not np.array_equal(
                    np.asarray(row[f"camera/{cam}/{what}"], np.float32), np.asarray(want[what], np.float32)
                ):
                    problems.append(f"{backend}: episode {e} camera/{cam}/{what} differs from the store")
        loader = torch.utils.data.DataLoader(ds, batch_size=8, shuffle=False, num_workers=0)
        n, sq, last = 0, 0.0, (-1, -1)
        for batch in loader:
            for i in range(len(batch["index"])):
                e, t = int(batch["episode_index"][i]), int(batch["frame_index"][i])
                g = int(batch["index"][i])
                want = exp["per_episode"][e]
                if g != n or not want["from"] <= g < want["to"] or t != g - want["from"]:
                    problems.append(f"{backend}: frame {n} is episode {e} frame {t} index {g}")
                if (e, t) <= last:
                    problems.append(f"{backend}: frames out of order at {n}")
                last = (e, t)
                for what in ("calib", "extrinsics", "intrinsics"):
                    v = batch[f"camera.{cam}.{what}"][i].numpy()
                    if not np.array_equal(v, np.asarray(want[what], np.float32)):
                        problems.append(f"{backend}: frame {g} camera.{cam}.{what} is not episode {e}'s")
                if int(batch[depth][i].sum()) != exp["depth_sums"][g]:
                    problems.append(f"{backend}: frame {g} depth differs from the store")
                frame = batch[img][i].permute(1, 2, 0).numpy() * 255.0
                sq += float(((frame - rgb[g].astype(np.float64)) ** 2).sum())
                n += 1
        if n != exp["frames"]:
            problems.append(f"{backend}: the DataLoader gave {n} frames, expected {exp['frames']}")
        mse = sq / max(1, n * rgb[0].size)
        got["psnr_db"] = math.inf if mse == 0 else 10 * math.log10(255.0**2 / mse)
        # A policy's view of it: 2 past frames and 8 future actions, padded at the episode ends.
        ds = LeRobotDataset(repo_id, root=root, video_backend=backend,
                            delta_timestamps={img: [-0.1, 0.0], "action": [k / ds.fps for k in range(8)]})  # fmt: skip
        first, end = ds[0], ds[exp["per_episode"][0]["to"] - 1]
        got["delta"] = {"image": list(first[img].shape), "action": list(first["action"].shape),
                        "image_pad_first": first[f"{img}_is_pad"].tolist(), "action_pad_last": end["action_is_pad"].tolist()}  # fmt: skip
        out["backends"][backend] = got
    out["problems"] = problems[:20]
    return out


def record(root: str, repo_id: str, npz_path: str, kind: str = "video") -> dict:
    """Record the npz's episodes as a LeRobot user would, camera "front" as a ``kind`` feature
    (video: MP4, LeRobot's default; image: PNGs in the parquet), calibration per frame."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    d = np.load(npz_path)
    h, w = d["rgb"].shape[1:3]
    names = ["eef_x", "eef_y", "eef_z", "q_w", "q_x", "q_y", "q_z", "g_left", "g_right"]
    features = {
        "observation.images.front": {"dtype": kind, "shape": (h, w, 3), "names": ["height", "width", "channels"]},
        "observation.depth.front": {"dtype": "uint16", "shape": (h, w), "names": ["height", "width"]},
        "observation.state": {"dtype": "float32", "shape": (9,), "names": names},
        "action": {"dtype": "float32", "shape": (9,), "names": names},
        "camera.front.extrinsics": {"dtype": "float32", "shape": (4, 4), "names": None},
        "camera.front.intrinsics": {"dtype": "float32", "shape": (4,), "names": None},
    }
    ds = LeRobotDataset.create(repo_id, fps=10, features=features, root=root, use_videos=kind == "video")
    start = 0
    for e, end in enumerate(d["episode_ends"]):
        for t in range(start, int(end)):
            ds.add_frame({
                "observation.images.front": d["rgb"][t], "observation.depth.front": d["depth"][t],
                "observation.state": d["state"][t], "action": d["action"][t],
                "camera.front.extrinsics": d["extrinsics"][e], "camera.front.intrinsics": d["intrinsics"][e],
                "task": "pick up the cube",
            })  # fmt: skip
        ds.save_episode()
        start = int(end)
    ds.finalize()
    info = ds.meta.features["observation.images.front"].get("info") or {}
    return {"lerobot": version("lerobot"), "frames": start, "codec": info.get("video.codec")}


if __name__ == "__main__":
    cmd, *args = sys.argv[1:]
    result = check(*args) if cmd == "check" else record(*args)
    print("RESULT " + json.dumps(result))
