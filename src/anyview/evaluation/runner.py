"""`anyview eval`: closed-loop success of a checkpoint from unseen viewpoints (SPEC §5, §8).

Episodes run in ``workers`` processes; each episode is a pure function of its seed (scene,
camera, sampling noise, calibration noise) and every process runs torch on one thread, so
``eval_info.json`` is the same for any number of workers (timings aside).

``checkpoint`` may also name a reference agent: ``expert`` (the task's scripted expert, which
checks the loop itself) or ``random`` (random targets in the workspace: the floor). With
``server`` (``anyview eval --server ws://HOST:PORT``) the simulator drives a policy served by
``anyview serve`` instead, as a robot would: one connection (one session) per worker.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

import anyview
from anyview.errors import BadConfigError, UnknownNameError
from anyview.evaluation.rollout import (
    PROTOCOLS,
    EpisodeSpec,
    episode_specs,
    fixed_views,
    run_episode,
    subgoal_rates,
    wilson_interval,
)
from anyview.worker_processes import worker_pool

REFERENCE_AGENTS = ("expert", "random")


@dataclass
class EvalConfig:
    checkpoint: str | None  # None with ``server``
    task: str
    episodes: int = 50
    seed: int = 100_000
    protocol: str = "free-view"
    n_views: int = 5  # multi-view: number of fixed viewpoints
    calib_noise: float = 0.0
    # "1cm,1deg": the policy is told a calibration off by a rigid error of exactly that size
    # (the camera's centre moved, its orientation turned), directions drawn per episode.
    calib_error: str | None = None
    view_space: str | None = None  # None: the training store's view space
    n_action_steps: int | None = None  # None: the policy's own (policy.n_action_steps; else 8, or its shorter horizon)
    workers: int = 2
    videos: int = 0
    image_size: int | None = None  # reference agents only (policies use their own)
    use_ema: bool = True
    sampler: str | None = None  # ddim | ddpm | euler: replaces the policy's sampler (None: as trained)
    inference_steps: int | None = None  # DDIM / Euler steps (None: as trained; DDPM always uses all)
    estimator: str | None = None  # a calib_est run: the policy is told its estimate, not the true calibration
    server: str | None = None  # ws://HOST:PORT of `anyview serve`: evaluate the served policy
    token_file: str | None = None  # the server's --token-file
    calib: str = "exact"  # exact | estimated | self; with ``server``, estimated uses the server's --estimator
    self_frames: int = 4  # calib "self": the markerless estimate is fitted to K of the episode's frames,
    self_every: int = 1  # one every this many control steps from the first (1: the first K)
    self_routine: int = 0  # calib "self": fit to a calibration routine of this many poses first (0: none)
    # Evaluate on the training store's own scenes (cameras and object placements) on purpose: the
    # in-sample half of a generalisation gap. Never a Table cell; eval_info.json says so.
    in_sample: bool = False
    extra: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- agent building
def _describe(cfg: EvalConfig) -> dict:
    """What the checkpoint is and what it was trained on, checked before anything runs."""
    if cfg.server is not None:
        return describe_server(cfg.server, cfg.token_file)
    if cfg.checkpoint is None:
        raise BadConfigError("evaluate what? pass --checkpoint (a run or .pt, expert, random) or --server ws://HOST:PORT")
    if cfg.checkpoint in REFERENCE_AGENTS:
        from anyview.policies.base import train_labels

        return {"policy": cfg.checkpoint, "n_obs": 2, "horizon": 8 if cfg.checkpoint == "random" else 1, "n_action_steps": 8,
                "image_size": cfg.image_size or 64, "data": {}, "checkpoint_file": None,
                "train_labels": train_labels(cfg.checkpoint, {})}  # fmt: skip
    return describe_checkpoint(cfg.checkpoint)


def describe_checkpoint(checkpoint: str) -> dict:
    """A trained checkpoint's policy, shape and training data (read without building the policy;
    `anyview serve` reports the same in its hello)."""
    from anyview.policies.base import train_labels
    from anyview.policies.loading import load_checkpoint

    ck = load_checkpoint(checkpoint)
    pc = ck.get("policy_config") or {}
    horizon = pc.get("horizon", 8)
    return {"policy": pc.get("policy"), "n_obs": pc.get("n_obs", 8), "horizon": horizon,
            "n_action_steps": pc.get("n_action_steps") or min(8, horizon),  # unset: 8, or a shorter horizon
            "image_size": pc.get("image_size", 64), "data": ck.get("data") or {}, "step": ck.get("step"),
            "background_removal": pc.get("background_removal", "none"),
            "privileged": bool(pc.get("privileged", False)), "train_labels": train_labels(pc.get("policy"), pc)}  # fmt: skip


def describe_server(url: str, token_file: str | None = None) -> dict:
    """:func:`describe_checkpoint`'s fields from a server's hello."""
    from anyview.client import PolicyClient

    client = PolicyClient(url, token_file=token_file, retries=1)
    try:
        h = client.hello
    finally:
        client.close()
    data = {k: v for k, v in (("task", h.get("task")), ("view_space", h.get("view_space")), ("seeds", h.get("train_seeds"))) if v}
    return {"policy": h["policy"], "n_obs": h["n_obs"], "horizon": h["horizon"], "image_size": h["image_size"],
            "n_action_steps": h.get("n_action_steps", 8),
            "data": data, "step": h.get("train_step"), "background_removal": h.get("background_removal", "none"),
            "privileged": bool(h.get("privileged")), "checkpoint_file": h.get("checkpoint"),
            "train_labels": h.get("train_labels"),  # None: a server older than the field
            "estimated_available": bool(h["calibration"]["estimated"])}  # fmt: skip


def _make_agent(cfg: EvalConfig, desc: dict):
    from anyview.evaluation.agents import ChunkAgent, ExpertPolicy, RandomPolicy

    if cfg.server is not None:
        from anyview.client import PolicyClient
        from anyview.evaluation.agents import ServedAgent

        client = PolicyClient(cfg.server, token_file=cfg.token_file)
        return ServedAgent(client, cfg.n_action_steps, cfg.calib_noise, estimated=cfg.calib == "estimated", calib_error=_error_size(cfg))
    if cfg.checkpoint == "expert":
        policy = ExpertPolicy()
    elif cfg.checkpoint == "random":
        policy = RandomPolicy()
    else:
        from anyview.policies.loading import load_policy

        policy = load_policy(cfg.checkpoint, use_ema=cfg.use_ema, sampler=cfg.sampler, inference_steps=cfg.inference_steps)
    estimator = None
    if cfg.estimator is not None:
        from anyview.policies.loading import load_policy

        estimator = load_policy(cfg.estimator)
    self_frames = cfg.self_frames if cfg.calib == "self" else 0
    return ChunkAgent(policy, desc["n_obs"], cfg.n_action_steps, cfg.calib_noise, estimator=estimator, self_calib_frames=self_frames,
                      calib_error=_error_size(cfg), self_calib_every=cfg.self_every,
                      self_calib_routine=cfg.self_routine if cfg.calib == "self" else 0)  # fmt: skip


def _error_size(cfg: EvalConfig) -> tuple[float, float] | None:
    """--calib-error's (metres, degrees); None without it."""
    from anyview.geometry import calib_error_size

    return calib_error_size(cfg.calib_error, "--calib-error")


def _validate_server(cfg: EvalConfig, desc: dict) -> None:
    """What a served policy's evaluation cannot change: the server's settings."""
    if cfg.checkpoint is not None:
        raise BadConfigError("--checkpoint and --server exclude each other: the server loaded its checkpoint")
    fixed = [name for name, v in (("--sampler", cfg.sampler), ("--inference-steps", cfg.inference_steps),
                                  ("--estimator", cfg.estimator), ("--no-ema", not cfg.use_ema)) if v]  # fmt: skip
    if fixed:
        raise BadConfigError(f"{', '.join(fixed)}: set by `anyview serve`, not with --server")
    if cfg.calib == "estimated" and not desc["estimated_available"]:
        raise BadConfigError(f"--calib estimated: the server at {cfg.server} has no estimator (start it with --estimator RUN)")


def _validate(cfg: EvalConfig, desc: dict, seeds: list[int]) -> str:
    from anyview.sim.tasks import TASKS, make_task

    if cfg.server is not None:
        _validate_server(cfg, desc)
    elif cfg.calib == "estimated" and cfg.estimator is None:
        raise BadConfigError("--calib estimated needs --estimator RUN (a run of `anyview train --policy calib_est`)")
    if cfg.calib not in ("exact", "estimated", "self"):
        raise UnknownNameError("calibration source", cfg.calib, ("exact", "estimated", "self"))
    if cfg.calib == "self":
        clash = [n for n, v in (("--server", cfg.server), ("--estimator", cfg.estimator), ("--calib-noise", cfg.calib_noise)) if v]
        if clash:
            raise BadConfigError(f"--calib self and {clash[0]} exclude each other: the policy is told the markerless estimate")
        if cfg.self_frames < 1 or cfg.self_every < 1:
            raise BadConfigError(f"--self-frames and --self-every must be >= 1, got {cfg.self_frames} and {cfg.self_every}")
        from anyview.sim.calibration_routine import MAX_POSES

        if not 0 <= cfg.self_routine <= MAX_POSES:
            raise BadConfigError(f"--self-routine takes 0-{MAX_POSES} poses, got {cfg.self_routine}")
        from anyview.markerless import registration

        registration()  # without small_gicp: one line now, not in every worker
    elif cfg.self_routine:
        raise BadConfigError("--self-routine belongs to --calib self (the routine's frames feed the markerless fit)")
    if cfg.task not in TASKS:
        raise UnknownNameError("task", cfg.task, TASKS)
    if cfg.protocol not in PROTOCOLS:
        raise UnknownNameError("protocol", cfg.protocol, PROTOCOLS)
    for name, v, lo in (("--episodes", cfg.episodes, 1), ("--workers", cfg.workers, 1), ("--n-action-steps", cfg.n_action_steps, 1), ("--n-views", cfg.n_views, 1)):
        if v < lo:
            raise BadConfigError(f"{name} must be >= {lo}, got {v}")
    if cfg.videos < 0:
        raise BadConfigError(f"--videos must be >= 0, got {cfg.videos}")
    if not np.isfinite(cfg.calib_noise) or cfg.calib_noise < 0:
        raise BadConfigError(f"--calib-noise must be a finite number >= 0, got {cfg.calib_noise}")
    if cfg.calib_error is not None:
        _error_size(cfg)
        told = [n for n, v in (("--calib-noise", cfg.calib_noise), ("--estimator", cfg.estimator), ("--calib estimated", cfg.calib == "estimated")) if v]
        if told:
            raise BadConfigError(f"--calib-error and {told[0]} exclude each other: --calib-error perturbs the exact calibration "
                                 "(with --calib self: the rough calibration the fit refines)")
    if cfg.sampler is not None or cfg.inference_steps is not None:
        if cfg.checkpoint in REFERENCE_AGENTS:
            raise BadConfigError(f"--sampler / --inference-steps apply to trained policies, not {cfg.checkpoint}")
        flow = desc["policy"] in ("fp", "cal_fp")
        valid = ("euler",) if flow else ("ddim", "ddpm")
        if desc["policy"] not in ("dp", "cal_dp", "fp", "cal_fp", "pm_dp", "dp3", "stn_dp"):
            raise BadConfigError(f"--sampler / --inference-steps apply to diffusion and flow policies, not {desc['policy']}")
        if cfg.sampler is not None and cfg.sampler not in valid:
            raise BadConfigError(f"--sampler {cfg.sampler} does not fit a {desc['policy']} policy; valid: {', '.join(valid)}")
        if cfg.inference_steps is not None and cfg.inference_steps < 1:
            raise BadConfigError(f"--inference-steps must be >= 1, got {cfg.inference_steps}")
    if desc["policy"] == "calib_est":
        raise BadConfigError(f"{cfg.checkpoint} is a calibration estimator: pass it as --estimator with a policy's --checkpoint")
    if cfg.estimator is not None:
        from anyview.policies.loading import load_checkpoint

        est = load_checkpoint(cfg.estimator)
        kind = (est.get("policy_config") or {}).get("policy")
        if kind != "calib_est":
            raise BadConfigError(f"--estimator {cfg.estimator} is a {kind} checkpoint, not a calib_est run")
        if cfg.calib_noise:
            raise BadConfigError("--calib-noise and --estimator exclude each other: the estimate is what the policy is told")
        est_task = (est.get("data") or {}).get("task")
        if est_task and est_task != cfg.task:
            raise BadConfigError(f"--estimator {cfg.estimator} was trained on task {est_task!r}, not {cfg.task!r}")
        est_seeds = sorted(set(seeds) & set((est.get("data") or {}).get("seeds", [])))
        if est_seeds:
            raise BadConfigError(f"evaluation seeds overlap the estimator's training store ({len(est_seeds)} shared); pick another --seed")
    if cfg.checkpoint not in REFERENCE_AGENTS and cfg.n_action_steps > desc["horizon"]:
        raise BadConfigError(f"--n-action-steps {cfg.n_action_steps} exceeds the policy's horizon of {desc['horizon']}")
    data = desc["data"]
    if data.get("task") and data["task"] != cfg.task:
        raise BadConfigError(f"{cfg.checkpoint} was trained on task {data['task']!r}, not {cfg.task!r}")
    overlap = sorted(set(seeds) & set(data.get("seeds", [])))
    if cfg.in_sample and len(overlap) < len(seeds):
        outside = sorted(set(seeds) - set(overlap))
        raise BadConfigError(
            f"--in-sample evaluates training scenes only, but {len(outside)} seeds are not in the store "
            f"(first {outside[0]}; the store used {min(data.get('seeds') or [0])}-{max(data.get('seeds') or [0])})"
        )
    if overlap and not cfg.in_sample:
        shown = ", ".join(map(str, overlap[:8])) + (" ..." if len(overlap) > 8 else "")
        raise BadConfigError(
            f"evaluation seeds overlap the training store's scene seeds ({len(overlap)} shared: {shown}); "
            f"pick another --seed (the store used {min(data['seeds'])}-{max(data['seeds'])})"
        )
    view_space = cfg.view_space or data.get("view_space") or "default"
    spaces = make_task(cfg.task).spaces()
    if view_space not in spaces:
        raise UnknownNameError("view space", view_space, spaces, f"for task {cfg.task}")
    return view_space


# --------------------------------------------------------------------------- workers
_W: dict = {}


def _init_worker(cfg: EvalConfig, desc: dict, view_space: str) -> None:
    from anyview.sim.env import FreeViewEnv

    torch.set_num_threads(1)  # the same arithmetic in every process, whatever the worker count
    env = FreeViewEnv(cfg.task, image_size=desc["image_size"], view_space=view_space)
    cams = fixed_views(env, cfg.seed, cfg.n_views) if cfg.protocol == "multi-view" else None
    _W.update(env=env, agent=_make_agent(cfg, desc), cams=cams, videos=cfg.videos)


def _run(spec: EpisodeSpec) -> dict:
    cam = _W["cams"][spec.view] if spec.view is not None else None
    with torch.inference_mode():
        return run_episode(_W["env"], _W["agent"], spec, camera=cam, record=spec.episode < _W["videos"])


def _results(cfg: EvalConfig, desc: dict, view_space: str, specs: list[EpisodeSpec]):
    if cfg.workers == 1 or len(specs) == 1:
        threads = torch.get_num_threads()
        try:
            _init_worker(cfg, desc, view_space)
            for s in specs:
                yield _run(s)
        finally:
            torch.set_num_threads(threads)
            if "env" in _W:
                _W.pop("env").close()
            if hasattr(_W.get("agent"), "close"):
                _W["agent"].close()
            _W.clear()
        return
    # Fresh GL contexts per process, without importing torch in each (anyview.worker_processes).
    init = (cfg, desc, view_space)
    with worker_pool(["anyview.evaluation.runner"], min(cfg.workers, len(specs)), _init_worker, init) as pool:
        yield from pool.imap_unordered(_run, specs)


# --------------------------------------------------------------------------- the command
def evaluate(cfg: EvalConfig, out: str | Path, progress: bool = True) -> dict:
    """Run the evaluation and write ``out/eval_info.json`` (+ videos, contact sheet)."""
    from anyview.sim.tasks import TASKS

    out = Path(out)
    desc = _describe(cfg)
    if cfg.n_action_steps is None:  # the policy's own
        cfg = replace(cfg, n_action_steps=int(desc["n_action_steps"]))
    stable = TASKS[cfg.task].stable_spread if cfg.task in TASKS else 1.0
    specs = episode_specs(cfg.protocol, cfg.episodes, cfg.seed, cfg.n_views, stable) if cfg.protocol in PROTOCOLS else []
    view_space = _validate(cfg, desc, [s.seed for s in specs])
    out.mkdir(parents=True, exist_ok=True)

    t0 = time.time()
    rows: dict[int, dict] = {}
    recorded: dict[int, list] = {}
    bar = tqdm(total=len(specs), desc=f"eval {cfg.task}", unit="ep", disable=not progress)
    for r in _results(cfg, desc, view_space, specs):
        row = r["row"]
        rows[row["episode"]] = row
        if r["frames"] is not None:
            recorded[row["episode"]] = r["frames"]
        k = sum(x["success"] for x in rows.values())
        bar.update(1)
        bar.set_postfix(success=f"{k}/{len(rows)} ({100 * k / len(rows):.0f}%)")
    bar.close()
    eval_s = time.time() - t0

    per_episode = [rows[i] for i in sorted(rows)]
    k, n = sum(r["success"] for r in per_episode), len(per_episode)
    lo, hi = wilson_interval(k, n)
    videos = []
    if recorded:
        from anyview.evaluation.video import contact_sheet, write_episode_video

        for i in sorted(recorded):
            videos.append(str(write_episode_video(recorded[i], rows[i], out / "videos" / f"episode_{i:03d}.mp4")))
        sheet = str(contact_sheet([(recorded[i], rows[i]) for i in sorted(recorded)], out / "contact_sheet.png"))
    info = {
        # What the policy's training read beyond the demonstrations (policies.base.train_labels):
        # "demonstrations" (images, depth, states, actions, calibration only) or a sim-only label.
        "train_labels": desc.get("train_labels"),
        "task": cfg.task,
        "checkpoint": str(cfg.checkpoint) if cfg.server is None else desc.get("checkpoint_file"),
        "server": cfg.server,  # None: evaluated in-process
        "policy": desc["policy"],
        "train_step": desc.get("step"),
        "protocol": cfg.protocol,
        "view_space": view_space,
        "n_views": cfg.n_views if cfg.protocol == "multi-view" else None,
        "calib_noise": cfg.calib_noise,
        # The rigid error the policy's calibration was told with (SPEC: physical units); None: none.
        "calib_error": None if cfg.calib_error is None else dict(zip(("translation_m", "rotation_deg"), _error_size(cfg))),
        "n_action_steps": cfg.n_action_steps,
        "sampler": cfg.sampler,  # None: the policy's trained setting
        "inference_steps": cfg.inference_steps,
        "calib_source": "self" if cfg.calib == "self" else "estimated" if cfg.estimator or cfg.calib == "estimated" else "exact",
        "self_frames": cfg.self_frames if cfg.calib == "self" else None,  # markerless fit from K frames,
        "self_every": cfg.self_every if cfg.calib == "self" else None,  # one every this many steps
        # Poses of the calibration routine shown before each episode (rendered on a copy of the state).
        "self_routine": cfg.self_routine if cfg.calib == "self" else None,
        # Where that fit started: the told calibration (--calib-error's rough one, refined) or the coarse search.
        "self_start": ("told" if cfg.calib_error else "coarse search") if cfg.calib == "self" else None,
        "in_sample": cfg.in_sample,  # True: the training scenes themselves, not unseen ones
        "background_removal": desc.get("background_removal", "none"),  # the checkpoint's setting
        "privileged": desc.get("privileged", False),  # sim-only object poses in the policy's state
        "estimator": cfg.estimator,
        "image_size": desc["image_size"],
        "seeds": [s.seed for s in specs],
        "anyview_version": anyview.__version__,
        "per_episode": per_episode,
        "aggregated": {
            "pc_success": 100.0 * k / n,
            "n_success": k,
            "n_episodes": n,
            "ci95_low": 100.0 * lo,
            "ci95_high": 100.0 * hi,
            "eval_s": eval_s,
            "episodes_per_min": 60.0 * n / max(eval_s, 1e-9),
            # How far the episodes got on a long task (Task.subgoals; {} for a task without them).
            "subgoal_pc": subgoal_rates(per_episode),
        },
        "run": {"workers": cfg.workers},
        "videos": videos,
        "contact_sheet": sheet if recorded else None,
    }
    tmp = out / ".eval_info.json.tmp"
    tmp.write_text(json.dumps(info, indent=1))
    tmp.replace(out / "eval_info.json")  # an interrupted run never leaves a half-written file
    return info
