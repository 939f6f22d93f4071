"""What the training store decides of a run's config: the datasets it is read into, the
auxiliary heads it can supervise (or must refuse), the workspace boxes of its task, and the
description of the data every checkpoint keeps for the evaluator."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from anyview import distributed as D
from anyview.data.dataset import FreeViewDataset, Normalizer, split_episodes
from anyview.errors import BadConfigError
from anyview.geometry import calib_error_size
from anyview.policies.base import PolicyConfig
from anyview.train.config import TrainConfig


def _datasets(
    dataset: str | Path, cfg: TrainConfig, task: str | None = None, canonical: bool = False, normalizer: Normalizer | None = None
):
    from anyview.data.store import open_store

    n = open_store(dataset)["meta/episode_ends"].shape[0]
    train_eps, val_eps = split_episodes(n, cfg.val_fraction, cfg.seed)
    p = cfg.policy
    ds = FreeViewDataset(
        dataset, episodes=train_eps, n_obs=p.n_obs, horizon=p.horizon, task=task, canonical=canonical, privileged=p.privileged,
        object_target=_object_heads(p), drop_idle=cfg.drop_idle_frames, normalizer=normalizer,
        demo_target=p.aux_demo_target if p.aux_demo_weight > 0 else None,
        calib_error=calib_error_size(cfg.calib_error, "calib_error"), calib_error_seed=cfg.seed,
    )
    if ds.rgb.shape[1] != p.image_size:
        raise BadConfigError(f"{dataset} has {ds.rgb.shape[1]} px images; the policy expects image_size={p.image_size}")
    return ds, train_eps, val_eps


def _object_heads(p: PolicyConfig) -> bool:
    """Whether the policy trains a head on the objects' positions (its own or Cal. DP's twin's),
    so the dataset must carry them."""
    return p.aux_object_weight > 0 or p.cal_aux_weight > 0


AUX_POLICIES = ("dp", "cal_dp", "fp", "cal_fp", "pm_dp", "dp3")  # the policies with auxiliary heads on their images


def _image_head_missing(cfg: TrainConfig, policy_name: str) -> str | None:
    """Why the policy has no image features for an auxiliary head to read (None: it has)."""
    if policy_name not in AUX_POLICIES:
        return f"it applies to {', '.join(AUX_POLICIES)}, not {policy_name}"
    if cfg.policy.encoder == "none":
        return "the policy has no image encoder (encoder=none)"
    return None


def _head_off(cfg: TrainConfig, weight: str, why: str) -> TrainConfig:
    """``cfg`` with the head of ``policy.<weight>`` off, and a note saying why."""
    if D.is_main():
        print(f"note: policy.{weight}={getattr(cfg.policy, weight):g} is off for this run: {why}", flush=True)
    return replace(cfg, policy=replace(cfg.policy, **{weight: 0.0}))


def _aux_for(cfg: TrainConfig, policy_name: str, dataset: str | Path) -> TrainConfig:
    """The auxiliary heads where they apply. The cpu preset's head on the demonstrations' target
    (policy.aux_demo_weight) is off, with a note, for policies without an image head; so is the
    sim-only object head (policy.aux_object_weight), which a store without the simulator's
    object poses (a real recording) refuses."""
    from anyview.data.demo_targets import target_dim
    from anyview.data.store import has_object_state, open_store

    dw = cfg.policy.aux_demo_weight
    if dw < 0:
        raise BadConfigError(f"policy.aux_demo_weight must be >= 0, got {dw}")
    if dw > 0:
        dim = target_dim(cfg.policy.aux_demo_target)  # checks the spec before anything is read
        why = _image_head_missing(cfg, policy_name)
        cfg = _head_off(cfg, "aux_demo_weight", why) if why else replace(cfg, policy=replace(cfg.policy, aux_demo_dim=dim))
    w = cfg.policy.aux_object_weight
    if w < 0:
        raise BadConfigError(f"policy.aux_object_weight must be >= 0, got {w}")
    if cfg.policy.aux_objects not in ("all", "first"):
        raise BadConfigError(f"policy.aux_objects must be all or first, got {cfg.policy.aux_objects!r}")
    cw = cfg.policy.cal_aux_weight
    if cw < 0 or (cw > 0 and policy_name not in ("cal_dp", "cal_fp")):
        raise BadConfigError(f"policy.cal_aux_weight={cw:g}: it must be >= 0, and it is the twin's head of cal_dp / cal_fp")
    if cw > 0 and not has_object_state(open_store(dataset, check_values=False)):
        raise BadConfigError(f"policy.cal_aux_weight needs the simulator's object poses; {dataset} has no data/object_state")
    if w == 0:
        return cfg
    why = _image_head_missing(cfg, policy_name)
    if why is not None:
        return _head_off(cfg, "aux_object_weight", why)
    if not has_object_state(open_store(dataset, check_values=False)):
        # Asked for by name (no preset sets it): a refusal, not a quiet fallback.
        raise BadConfigError(
            f"policy.aux_object_weight={w:g} is the simulator-only object head, and {dataset} has no "
            "simulator object poses (data/object_state; a real recording or an older store): leave it at 0; "
            "the demonstrations' head (policy.aux_demo_weight) needs no simulator label"
        )
    return cfg


def _data_meta(dataset: str | Path) -> dict:
    """What the evaluator checks against: the task, the camera setup and every scene seed of
    the store (validation episodes included; evaluation seeds must avoid them all)."""
    from anyview.data.store import open_store

    root = open_store(dataset, check_values=False)
    attrs = dict(root.attrs)
    return {
        "dataset": str(dataset),
        "task": attrs.get("task"),
        "view_space": attrs.get("view_space"),
        "image_size": attrs.get("image_size"),
        "seeds": [int(s) for s in root["meta/seed"][:]],
    }


def _task_workspace(task: str | None, what: str, lo_key: str, hi_key: str):
    """The registered workspace box of the store's task, which fills ``what``'s unset box."""
    from anyview.sim.tasks import TASKS

    if task not in TASKS:
        raise BadConfigError(
            f"{what}: the store's task {task!r} has no registered workspace; "
            f"set {lo_key}=[x,y,z] and {hi_key}=[x,y,z] (robot base frame, metres)"
        )
    return TASKS[task].workspace


def _with_background_box(cfg: TrainConfig, policy_name: str, task: str | None) -> TrainConfig:
    """``cfg`` with the background-removal box set to the store's task workspace where it is
    unset (so the checkpoint alone carries it to evaluation), checked as the policy will check it."""
    from anyview.data.background import check_config

    p = cfg.policy
    if p.background_removal != "none" and (p.bg_box_lo is None or p.bg_box_hi is None):
        ws = _task_workspace(task, "background removal", "policy.bg_box_lo", "policy.bg_box_hi")
        p = replace(p, bg_box_lo=list(p.bg_box_lo or ws.lo), bg_box_hi=list(p.bg_box_hi or ws.hi))
        cfg = replace(cfg, policy=p)
    check_config(replace(p, policy=policy_name))
    return cfg


def _with_point_map_box(cfg: TrainConfig, policy_name: str, task: str | None) -> TrainConfig:
    """pm_dp (and Cal. DP with cal_input=lifted): ``cfg`` with the box that scales its point maps
    (policy.extra.pm_box_lo/hi) set to the store's task workspace where it is unset, so the
    checkpoint alone carries it."""
    lifted = policy_name in ("cal_dp", "cal_fp") and cfg.policy.cal_input == "lifted"
    if policy_name != "pm_dp" and not lifted:
        return cfg
    from anyview.nn.point_maps import with_box

    p = cfg.policy
    extra = dict(p.extra or {})
    if extra.get("pm_box_lo") is None or extra.get("pm_box_hi") is None:
        ws = _task_workspace(task, policy_name, "policy.extra.pm_box_lo", "policy.extra.pm_box_hi")
        cfg = replace(cfg, policy=replace(p, extra=with_box(extra, ws.lo, ws.hi)))
    return cfg
