"""Pictures of what pm_dp sees: one frame's point map, and its keypoints drawn into a rollout.

    python -m anyview.evaluation.point_map_picture --checkpoint RUN --seed 100000 --out DIR

writes ``DIR/point_map.png`` (the frame, its base-frame point map as colour — x red, y green,
z blue, each scaled by the policy's workspace box — and the validity mask) and
``DIR/keypoints.mp4`` + ``DIR/keypoints.png`` (a closed-loop episode from the seed's new
camera: each of the 32 xyz keypoints of the newest frame projected back into the image in
cyan, the auxiliary head's object estimate as a red cross when the policy has one, the
predicted chunk as the evaluator's yellow-to-magenta path). The keypoints are 3-D points in
the robot base frame; drawing them through the episode's calibration shows where in the
scene each attention map sits.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import torch

from anyview.evaluation.agents import ChunkAgent, history_batch
from anyview.evaluation.video import annotate, draw_plan, to_pixels
from anyview.gallery import save_png

CYAN, RED = (0, 230, 255), (255, 40, 40)


def point_map_image(policy, obs: dict) -> np.ndarray:
    """[frame | point map as colour | validity], each upscaled to 256 px wide, uint8 HxWx3."""
    from anyview.nn.point_maps import point_map

    enc = policy.obs_encoder.frame_encoder
    batch = history_batch([obs], obs["calib"])
    xyz, valid = point_map(batch["depth"][:, 0], batch["intrinsics"], batch["calib"])
    lo, hi = enc.box_lo.view(1, 3, 1, 1), enc.box_hi.view(1, 3, 1, 1)
    colour = ((xyz - lo) / (hi - lo)).clamp(0, 1).masked_fill(~valid, 0.0)[0].permute(1, 2, 0).numpy()
    scale = max(1, 256 // obs["rgb"].shape[1])
    up = lambda a: np.kron(a, np.ones((scale, scale, 1), a.dtype))
    tiles = [
        annotate(np.ascontiguousarray(up(obs["rgb"])), "rgb"),
        annotate(np.ascontiguousarray(up((colour * 255).astype(np.uint8))), "xyz (base frame)"),
        annotate(np.ascontiguousarray(up(np.repeat(valid[0].permute(1, 2, 0).numpy().astype(np.uint8) * 255, 3, 2))), "valid"),
    ]
    return np.hstack([np.pad(t, ((3, 3), (3, 3), (0, 0)), constant_values=0) for t in tiles])


@torch.no_grad()
def keypoints_and_estimate(policy, agent: ChunkAgent, obs: dict) -> tuple[np.ndarray, np.ndarray | None]:
    """The newest frame's xyz keypoints [K,3] and the auxiliary head's object estimates [M,3] (or
    None), in metres in the base frame, as the policy computes them (eval mode: centre crop)."""
    enc = policy.obs_encoder.frame_encoder
    batch = history_batch([obs], agent.told_calib(obs))
    rgb, depth = batch["rgb"][:, -1], batch["depth"][:, -1]
    kp = enc.keypoints(rgb, depth, batch["intrinsics"], batch["calib"])[0]
    lo, hi = enc.box_lo, enc.box_hi
    metres = (kp * (hi - lo) / 2 + (lo + hi) / 2).numpy() if not enc.relative else None
    est = None
    # The sim-only object head if the policy has a base-frame one, else the demonstrations' head
    # (a row per component of policy.aux_demo_target).
    head = None
    if policy.aux_head is not None and policy.aux_key == "object_base":
        head = policy.aux_head
    elif policy.demo_head is not None and policy.demo_key == "demo_base":
        head = policy.demo_head
    if head is not None:
        feats = enc(rgb, depth, batch["intrinsics"], batch["calib"])
        est = head(feats)[0].numpy().reshape(-1, 3) / 10.0  # decimetres; one row per point
    return (metres if metres is not None else np.zeros((0, 3))), est


def draw_points(img: np.ndarray, points: np.ndarray, frame: dict, scale: int, colour, radius: int, cross: bool = False) -> None:
    if len(points) == 0:
        return
    px, ok = to_pixels(points, frame["extrinsics"], frame["intrinsics"], scale)
    for (u, v), front in zip(px, ok):
        if not front:
            continue
        if cross:
            cv2.drawMarker(img, (int(u), int(v)), colour, cv2.MARKER_CROSS, 4 * radius, 2, cv2.LINE_AA)
        else:
            cv2.circle(img, (int(u), int(v)), radius, colour, -1, cv2.LINE_AA)


class Watching:
    """A :class:`ChunkAgent` that also notes, before each action, what pm_dp sees in the newest
    frame (its keypoints and object estimate), so the evaluator's own episode loop
    (:func:`anyview.evaluation.rollout.run_episode`) can record the rollout."""

    def __init__(self, policy, n_action_steps: int = 8) -> None:
        self.policy = policy
        self.agent = ChunkAgent(policy, policy.config.n_obs, n_action_steps)

    @property
    def plan(self) -> np.ndarray | None:
        return self.agent.plan

    def reset(self, seed: int, env=None) -> None:
        self.agent.reset(seed, env)
        self.first: dict | None = None
        self.seen: list[tuple[np.ndarray, np.ndarray | None]] = []

    def act(self, obs: dict) -> np.ndarray:
        if self.first is None:
            self.first = obs
        self.seen.append(keypoints_and_estimate(self.policy, self.agent, obs))
        return self.agent.act(obs)


def rollout_frames(policy, task: str, seed: int, view_space: str | None, image_size: int) -> tuple[list[np.ndarray], bool, dict]:
    """One closed-loop episode with the keypoints drawn: (frames, success, the first observation)."""
    from anyview.evaluation.rollout import EpisodeSpec, run_episode
    from anyview.sim.env import FreeViewEnv

    env = FreeViewEnv(task, image_size=image_size, **({"view_space": view_space} if view_space else {}))
    watch = Watching(policy)
    try:
        ep = run_episode(env, watch, EpisodeSpec(0, seed), record=True)
    finally:
        env.close()
    scale = max(1, 256 // image_size)
    out = []
    for t, (f, (kp, est)) in enumerate(zip(ep["frames"], watch.seen)):  # the frames the agent acted on
        img = draw_plan(f["rgb"], f["plan"], f["extrinsics"], f["intrinsics"], scale)
        draw_points(img, kp, f, scale, CYAN, max(2, scale // 2))
        if est is not None:
            draw_points(img, est, f, scale, RED, max(2, scale // 2), cross=True)
        out.append(annotate(img, f"seed {seed} t={t}"))
    return out, ep["row"]["success"], watch.first


def main(argv: list[str] | None = None) -> int:
    from anyview.data.view import write_video
    from anyview.policies.loading import load_policy

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True, help="a pm_dp run folder or checkpoint")
    ap.add_argument("--task", default="pick_cube", help="task (default: pick_cube)")
    ap.add_argument("--seed", type=int, default=100000, help="the episode's scene seed (default: 100000)")
    ap.add_argument("--view-space", default=None, help="view space (default: the env's default)")
    ap.add_argument("--out", required=True, help="output folder")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    policy = load_policy(a.checkpoint).eval()
    if getattr(policy.config, "policy", None) != "pm_dp":
        raise SystemExit(f"{a.checkpoint} is a {policy.config.policy} policy, not pm_dp")
    out = Path(a.out)
    frames, ok, first = rollout_frames(policy, a.task, a.seed, a.view_space, policy.config.image_size)
    save_png(out / "point_map.png", point_map_image(policy, first))
    write_video(frames + [frames[-1]] * 5, out / "keypoints.mp4", 10)
    idx = np.linspace(0, len(frames) - 1, 5).round().astype(int)
    save_png(out / "keypoints.png", np.hstack([np.pad(frames[i], ((3, 3), (3, 3), (0, 0))) for i in idx]))
    print(f"wrote {out}/point_map.png, keypoints.mp4, keypoints.png ({'success' if ok else 'failure'}, {len(frames)} steps)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
