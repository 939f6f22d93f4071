"""Fast offline probes: does a trained policy use its images? Minutes, not rollouts.

Closed-loop success is the result; these probes screen a recipe before paying for rollouts.
All run on the validation episodes of the policy's own run (never trained on; in a free-view
store they are also unseen viewpoints), with fixed sampling noise:

- **swap**: the held-out action-chunk position error with the true images, with the images of
  *another* episode (same time step, so the same arm pose but another cube and viewpoint),
  and with the history frozen (the current frame repeated, as at an episode's start). A policy
  that reads the scene from its images must lose accuracy when they are swapped (ratio >> 1);
  one that replays the motion in its state history does not (the "copycat" failure). For a
  policy told the calibration (cal_dp, cal_fp), also with only the *calibration* of the other
  episode: a twin that reads its calibration must lose accuracy then (calib_swap_ratio >> 1).
- **grasp**: the error of the chunk predicted at the grasp step (the first action that closes
  the fingers): where a pick succeeds or fails.
- **linear**: ridge regression from the frozen image features of each episode's first frame to
  the grasp position (the cube's), 5-fold over episodes; its error against the spread of the
  target (a probe that cannot beat predicting the mean means the features do not localise).
  On a task without a grasp (fewer than 10 episodes close the fingers) the target is the first
  task object's starting position instead (``linear_probe_target`` says which).
- **keypoints**: how far the spatial-softmax keypoints move across episodes' first frames.
- **lifted** (small-CNN encoders): the same ridge regression from the first frames' features
  *and their calibration* (what the paper's twin is given), and from the keypoints lifted
  through the calibration onto the table plane (what Cal. DP's ``cal_input=lifted`` twin is
  given): whether the calibration, in either form, tells where the cube is better than the
  image features alone.
- **demo head**: for a policy with the demonstrations' auxiliary head (``aux_demo_weight``),
  that head's error on its own target against predicting the target's mean.
- **twin**: for a Cal. DP with the twin's object head (``cal_aux_weight``), that head's error on
  the objects' base-frame positions, with the true and with another episode's calibration.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
import yaml

from anyview.errors import BadConfigError


def run_meta(checkpoint: str | Path) -> dict:
    """The config.yaml of the run a checkpoint belongs to (stage folders: the parent's)."""
    run = Path(checkpoint)
    for cand in (run, run.parent, run.parent.parent, run.parent.parent.parent):
        if (cand / "config.yaml").exists():
            return yaml.safe_load((cand / "config.yaml").read_text())
    raise BadConfigError(f"no config.yaml next to {checkpoint}: not an anyview run")


def _batch(ds, idx: list[int]) -> dict[str, torch.Tensor]:
    items = [ds[j] for j in idx]
    return {k: torch.stack([it[k] for it in items]) for k in items[0]}


def grasp_steps(ds) -> np.ndarray:
    """Per episode of ``ds``: the dataset index of its first action that closes the fingers
    (fingers' commanded opening falls below half of the first action's), or -1."""
    out = []
    for s, e in zip(ds.ep_start, ds.ep_end):
        width = np.abs(ds.action[s:e, 7] - ds.action[s:e, 8])
        closing = np.nonzero(width < 0.5 * width[0])[0] if width[0] > 1e-4 else []
        out.append(int(s + closing[0]) if len(closing) else -1)
    return np.asarray(out)


def _predict(policy, batch: dict, g: torch.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Predicted and expert chunks [B, horizon, 9], un-normalised."""
    obs = dict(batch, state=policy.normalizer.unnormalize("state", batch["state"]))
    pred = policy.predict_action(obs, generator=g).numpy()
    return pred, policy.normalizer.unnormalize("action", batch["action"]).numpy()


def _pos_err(policy, batch: dict, g: torch.Generator) -> np.ndarray:
    pred, true = _predict(policy, batch, g)
    return np.linalg.norm(pred[..., :3] - true[..., :3], axis=-1)  # [B, horizon] metres


def _other_episode_frames(ds) -> np.ndarray:
    """Per window of ``ds``: the frame at the same time step of the next episode (clipped to its
    length), the swap partner of the swap and twin probes."""
    idx = np.arange(len(ds))
    e = ds.frame_episode[idx]
    other = (e + 1) % len(ds.ep_start)
    return np.minimum(ds.ep_start[other] + idx - ds.ep_start[e], ds.ep_end[other] - 1)


def swap_probe(policy, ds, seed: int = 0, batch: int = 64) -> dict:
    """Chunk position error (mm) with true / swapped / frozen-history observations."""
    n_ep = len(ds.ep_start)
    if n_ep < 2:
        raise BadConfigError("the swap probe needs at least 2 validation episodes")
    swap_idx = _other_episode_frames(ds)
    errs = {"true": [], "swapped": [], "frozen": []}
    pc = getattr(policy, "config", None)
    reads_calib = pc is not None and pc.policy in ("cal_dp", "cal_fp") and pc.cal_mode != "random_input"
    if reads_calib:
        errs["calib_swapped"] = []
    gs = {k: torch.Generator().manual_seed(seed) for k in errs}  # the same noise for each variant
    for i in range(0, len(ds), batch):
        sl = list(range(i, min(len(ds), i + batch)))
        b = _batch(ds, sl)
        errs["true"].append(_pos_err(policy, b, gs["true"]))
        sw = _batch(ds, [int(swap_idx[j]) for j in sl])
        bs = dict(b, rgb=sw["rgb"], depth=sw["depth"])
        errs["swapped"].append(_pos_err(policy, bs, gs["swapped"]))
        bf = {k: (v[:, -1:].expand_as(v).contiguous() if k in ("rgb", "depth", "state") else v) for k, v in b.items()}
        errs["frozen"].append(_pos_err(policy, bf, gs["frozen"]))
        if reads_calib:
            errs["calib_swapped"].append(_pos_err(policy, dict(b, calib=sw["calib"]), gs["calib_swapped"]))
    out = {}
    for k, v in errs.items():
        d = np.concatenate(v).mean(1) * 1000
        out[f"{k}_median_mm"], out[f"{k}_mean_mm"] = float(np.median(d)), float(d.mean())
    out["swap_ratio_median"] = out["swapped_median_mm"] / max(out["true_median_mm"], 1e-9)
    if reads_calib:
        out["calib_swap_ratio_median"] = out["calib_swapped_median_mm"] / max(out["true_median_mm"], 1e-9)
    out["windows"] = len(ds)
    return out


def grasp_probe(policy, ds, seed: int = 0) -> dict:
    """Error of the chunk predicted at each episode's grasp step (mm): first action and mean."""
    gi = [int(i) for i in grasp_steps(ds) if i >= 0]
    if not gi:
        return {"grasp_windows": 0}
    pred, true = _predict(policy, _batch(ds, gi), torch.Generator().manual_seed(seed))
    d = np.linalg.norm(pred[..., :3] - true[..., :3], axis=-1) * 1000
    qp = pred[:, 0, 3:7] / np.linalg.norm(pred[:, 0, 3:7], axis=-1, keepdims=True)
    rot = np.degrees(2 * np.arccos(np.abs((qp * true[:, 0, 3:7]).sum(-1)).clip(0, 1)))
    # Fingers: the commanded opening (left - right) over the chunk, predicted against the expert's.
    grip = np.abs((pred[..., 7] - pred[..., 8]) - (true[..., 7] - true[..., 8])).mean(1) * 1000
    return {"grasp_windows": len(gi), "grasp_first_median_mm": float(np.median(d[:, 0])), "grasp_first_mean_mm": float(d[:, 0].mean()),
            "grasp_chunk_mean_mm": float(d.mean()), "grasp_rot_median_deg": float(np.median(rot)),
            "grasp_rot_mean_deg": float(rot.mean()), "grasp_opening_err_mm": float(grip.mean())}  # fmt: skip


@torch.no_grad()
def demo_head_probe(policy, ds, batch: int = 64) -> dict:
    """The demonstrations' head (``policy.aux_demo_weight``) on held-out windows: its error (cm)
    on its own target, against predicting the targets' mean (a head that cannot beat the mean
    does not localise what the demonstration goes to), as the policy sees the images at test
    (eval mode: the centre crop)."""
    head = getattr(policy, "demo_head", None)
    if head is None or ds.demo_base is None or not hasattr(policy, "encoder_inputs"):  # DP3: no image encoder to read
        return {}
    key = policy.demo_key
    was = policy.training
    policy.eval()
    preds, targets = [], []
    for i in range(0, len(ds), batch):
        b = ds.batch(np.arange(i, min(i + batch, len(ds))))
        obs = policy.encoder_inputs(dict(b, state=policy.normalizer.unnormalize("state", b["state"])))
        preds.append(head(policy.obs_encoder.encode(obs)[1]).numpy())
        targets.append(b[key].numpy())
    policy.train(was)
    pred, target = (np.concatenate(x).reshape(len(ds), -1, 3) / 10.0 for x in (preds, targets))  # decimetres -> m
    err = np.linalg.norm(pred - target, axis=-1).mean(1) * 100
    spread = np.linalg.norm(target - target.mean(0), axis=-1).mean(1) * 100
    return {"demo_head_target": policy.config.aux_demo_target, "demo_head_frame": key.split("_")[1],
            "demo_head_err_cm": float(err.mean()), "demo_head_mean_baseline_cm": float(spread.mean())}  # fmt: skip


@torch.no_grad()
def twin_probe(policy, ds, seed: int = 0, batch: int = 64) -> dict:
    """Cal. DP's twin object head on the objects' base-frame positions (mm, mean over objects):
    true calibration, another episode's, and predicting the mean."""
    other = _other_episode_frames(ds)
    g = torch.Generator().manual_seed(seed)
    steps = torch.randint(0, policy.config.num_train_timesteps, (len(ds),), generator=g)
    errs: dict[str, list[np.ndarray]] = {"true": [], "calib_swapped": []}
    targets = []
    for i in range(0, len(ds), batch):
        sl = list(range(i, min(len(ds), i + batch)))
        b = _batch(ds, sl)
        target = b["object_base"].numpy().reshape(len(sl), -1, 3)
        targets.append(target)
        t = int(steps[i])  # one diffusion step per batch: the head sees the step it was trained at
        for k, calib in (("true", b["calib"]), ("calib_swapped", _batch(ds, [int(other[j]) for j in sl])["calib"])):
            pred = policy.twin_objects(dict(b, calib=calib), t).numpy().reshape(len(sl), -1, 3)
            errs[k].append(np.linalg.norm(pred - target, axis=-1).mean(1) * 100)  # object_base is 10 x metres
    tgt = np.concatenate(targets)
    mean_err = np.linalg.norm(tgt - tgt.mean(0), axis=-1).mean(1) * 100
    out = {f"twin_{k}_median_mm": float(np.median(np.concatenate(v))) for k, v in errs.items()}
    out["twin_predict_mean_median_mm"] = float(np.median(mean_err))
    return out


@torch.no_grad()
def first_frame_features(policy, ds) -> tuple[np.ndarray, np.ndarray | None]:
    """Image features [E, D] of every episode's first frame, and spatial-softmax keypoints [E, 2K]
    when the encoder has them (None otherwise)."""
    enc = policy.obs_encoder
    if getattr(enc, "rgbd_encoder", None) is None:
        raise BadConfigError("this policy has no image encoder to probe")
    b = _batch(ds, [int(s) for s in ds.ep_start])
    from anyview.nn.encoders import newest_frames

    rgb, depth = newest_frames(b, 1, enc.background)
    r = enc.rgbd_encoder
    x = r.preprocess(rgb, depth)
    bb = r.backbone
    kps = None
    if hasattr(bb, "pool") and hasattr(bb, "features"):
        if getattr(bb, "channels_last", False):
            x = x.contiguous(memory_format=torch.channels_last)
        kp = bb.pool(bb.features(x))
        kps, feats = kp.numpy(), bb.proj(kp).numpy()
    else:
        feats = bb(x).numpy()
    return feats, kps


def linear_probe(feats: np.ndarray, target: np.ndarray, folds: int = 5, ridge: float = 1e-2) -> dict:
    """5-fold ridge regression ``feats -> target``; errors in the target's units (metres -> mm)."""
    n = len(feats)
    if n < folds * 2:
        raise BadConfigError(f"the linear probe needs at least {folds * 2} episodes, got {n}")
    order = np.random.default_rng(0).permutation(n)
    pred = np.zeros_like(target)
    for k in range(folds):
        test = order[k::folds]
        train = np.setdiff1d(order, test)
        mu, sd = feats[train].mean(0), feats[train].std(0) + 1e-6
        X = np.hstack([(feats[train] - mu) / sd, np.ones((len(train), 1))])
        ym = target[train].mean(0)
        w = np.linalg.solve(X.T @ X + ridge * len(train) * np.eye(X.shape[1]), X.T @ (target[train] - ym))
        Xt = np.hstack([(feats[test] - mu) / sd, np.ones((len(test), 1))])
        pred[test] = Xt @ w + ym
    err = np.linalg.norm(pred - target, axis=-1) * 1000
    base = np.linalg.norm(target - target.mean(0), axis=-1) * 1000
    return {"linear_probe_mean_mm": float(err.mean()), "linear_probe_median_mm": float(np.median(err)),
            "predict_mean_mm": float(base.mean()), "linear_probe_r2": float(1 - (err**2).sum() / max((base**2).sum(), 1e-12)),
            "episodes": n}  # fmt: skip


def probe(checkpoint: str | Path, seed: int = 0, dataset: str | Path | None = None) -> dict:
    """Every probe on the validation episodes of ``checkpoint``'s run (the linear probe on all
    episodes of the store, 5-fold, since it trains its own regressor)."""
    from anyview.data.dataset import FreeViewDataset
    from anyview.data.store import has_object_state, open_store
    from anyview.policies.loading import load_policy

    meta = run_meta(checkpoint)
    val = meta.get("val_episodes") or []
    if len(val) < 2:
        raise BadConfigError(f"{checkpoint}: the run has fewer than 2 validation episodes")
    policy = load_policy(checkpoint)
    pc = policy.config
    store = dataset or meta["dataset"]
    kw = {"privileged": True} if getattr(pc, "privileged", False) else {}
    twin = getattr(policy, "cal_aux_head", None) is not None
    demo = pc.aux_demo_target if getattr(policy, "demo_head", None) is not None else None
    ds = FreeViewDataset(store, episodes=val, n_obs=pc.n_obs, horizon=pc.horizon, normalizer=policy.normalizer,
                         object_target=twin, demo_target=demo, **kw)  # fmt: skip
    out = {"checkpoint": str(checkpoint), "policy": pc.policy, "dataset": str(store), "val_episodes": len(val), "seed": seed}
    out.update(swap_probe(policy, ds, seed))
    out.update(grasp_probe(policy, ds, seed))
    out.update(demo_head_probe(policy, ds))
    if twin:
        out.update(twin_probe(policy, ds, seed))
    if getattr(policy.obs_encoder, "rgbd_encoder", None) is not None:
        full = FreeViewDataset(store, n_obs=pc.n_obs, horizon=pc.horizon, normalizer=policy.normalizer, **kw)
        gi = grasp_steps(full)
        keep = gi >= 0
        feats, kps = first_frame_features(policy, full)
        target = full.action[gi[keep], :3]
        out["linear_probe_target"] = "grasp"
        if keep.sum() < 10 and has_object_state(open_store(store)):
            # A task without a grasp (push_stick: the fingers never close): probe the first task
            # object's starting position in the base frame instead, what the image must show.
            objs = FreeViewDataset(store, n_obs=pc.n_obs, horizon=pc.horizon, normalizer=policy.normalizer,
                                   object_target=True, **kw)  # fmt: skip
            keep = np.ones(len(objs.ep_start), bool)
            target = objs.object_base[objs.ep_start, :3] / 10.0  # decimetres -> metres
            out["linear_probe_target"] = "first object"
        out.update(linear_probe(feats[keep], target))
        if kps is not None:
            out["keypoint_std"] = float(kps.std(0).mean())  # in the [-1, 1] image frame
            out.update(lifted_probe(policy, full, feats[keep], keep, target))
    return out


@torch.no_grad()
def lifted_probe(policy, ds, feats: np.ndarray, keep: np.ndarray, target: np.ndarray) -> dict:
    """Linear probes of the grasp position from [image features, calibration] and from the
    keypoints of the newest first frame lifted onto the table plane (the store's task
    workspace box scales them; policy.extra's box when set)."""
    from anyview.nn.point_maps import with_box
    from anyview.policies.cal_dp.modeling import crop_frames, lift_box, lifted_keypoints
    from anyview.sim.tasks import TASKS

    pc = policy.config
    extra = dict(pc.extra or {})
    if extra.get("pm_box_lo") is None or extra.get("pm_box_hi") is None:
        task = getattr(ds, "task", None)
        if task not in TASKS:
            return {}
        extra = with_box(extra, TASKS[task].workspace.lo, TASKS[task].workspace.hi)
    lo, hi, plane_z, clip = lift_box(replace(pc, extra=extra))
    b = _batch(ds, [int(s) for s in ds.ep_start])
    if pc.crop:
        b = crop_frames(b, pc.crop, random=False)
    enc = policy.obs_encoder
    lifted = lifted_keypoints(enc, b, b["calib"], torch.tensor(lo), torch.tensor(hi), plane_z, clip)
    newest = lifted.view(len(lifted), enc.n_images, -1)[:, -1].numpy()
    calib = b["calib"].numpy()
    with_calib = linear_probe(np.hstack([feats, calib[keep]]), target)
    on_table = linear_probe(newest[keep], target)
    out = {"features_calib_probe_mean_mm": with_calib["linear_probe_mean_mm"],
           "lifted_probe_mean_mm": on_table["linear_probe_mean_mm"],
           "lifted_probe_median_mm": on_table["linear_probe_median_mm"]}  # fmt: skip
    own = getattr(policy, "cal_backbone", None)
    if own is not None:  # cal_lift_encoder=copy: the keypoints the twin is actually told
        twin = lifted_keypoints(enc, b, b["calib"], torch.tensor(lo), torch.tensor(hi), plane_z, clip, own)
        probe = linear_probe(twin.view(len(twin), enc.n_images, -1)[:, -1].numpy()[keep], target)
        out.update(twin_lifted_probe_mean_mm=probe["linear_probe_mean_mm"], twin_lifted_probe_median_mm=probe["linear_probe_median_mm"])
    return out
