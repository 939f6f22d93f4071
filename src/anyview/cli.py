"""``anyview <command>``: the command line of SPEC §5.

Errors that are the input's fault print one line, ``anyview: error: ...``, and exit 2.
"""

from __future__ import annotations

import argparse
import sys

import anyview
from anyview.errors import AnyviewError

NOT_YET: dict[str, str] = {}


def _lazy(module: str, func: str = "run_cli"):
    """A command whose implementation (and its imports) load only when it runs."""

    def run(args: argparse.Namespace) -> int:
        import importlib

        return int(getattr(importlib.import_module(module), func)(args) or 0)

    return run


def cmd_tasks(args: argparse.Namespace) -> int:
    from anyview.sim.tasks import TASKS, task_names

    width = max(len(n) for n in task_names())
    for name in task_names():
        print(f"{name:<{width}}  {TASKS[name].description}")
    return 0


def cmd_gallery(args: argparse.Namespace) -> int:
    import numpy as np

    from anyview.gallery import gallery, save_png
    from anyview.sim.env import FreeViewEnv
    from anyview.sim.tasks import task_names

    if args.n < 1:
        raise AnyviewError(f"--n must be at least 1, got {args.n}")
    if not str(args.out).lower().endswith(".png"):
        raise AnyviewError(f"--out must be a .png file, got {args.out}")
    tasks = [t for t in task_names() if t != "lift_cube"] if args.task == "all" else [args.task]
    n = args.n if args.task != "all" or args.n != 16 else args.cols  # all: one row per task
    rows = []
    for task in tasks:
        env = FreeViewEnv(task, image_size=args.image_size, view_space=args.view_space)
        try:
            label = task if args.task == "all" else "seed"
            rows.append(gallery(env, list(range(args.seed, args.seed + n)), cols=args.cols, scale=args.scale, axes=not args.no_axes, label=label))
        finally:
            env.close()
    path = save_png(args.out, np.vstack(rows))
    print(f"wrote {path} ({n} viewpoints of {', '.join(tasks)}, view space {args.view_space})")
    return 0


def _parse_shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise AnyviewError(f"--shard takes i/N (e.g. 0/4), got {text!r}") from None
    if n < 1 or not 0 <= i < n:
        raise AnyviewError(f"--shard {text}: need 0 <= i < N")
    return i, n


def cmd_generate(args: argparse.Namespace) -> int:
    import logging
    from pathlib import Path

    from anyview.data.generate import PAPER_COUNTS, generate

    logging.basicConfig(level=logging.INFO if args.verbose else logging.ERROR, format="%(message)s")
    shard = _parse_shard(args.shard) if args.shard else (0, 1)
    if args.all_tasks:
        if not args.paper_counts and args.episodes is None:
            raise AnyviewError("--all-tasks needs --episodes N or --paper-counts")
        jobs = [(t, PAPER_COUNTS[t] if args.paper_counts else args.episodes, Path(args.out) / f"{t}.zarr") for t in PAPER_COUNTS]
        Path(args.out).mkdir(parents=True, exist_ok=True)
    else:
        if args.task is None or args.episodes is None:
            raise AnyviewError("generate needs --task and --episodes (or --all-tasks)")
        if not str(args.out).rstrip("/").endswith(".zarr"):
            raise AnyviewError(f"--out must be a .zarr path, got {args.out}")
        jobs = [(args.task, args.episodes, Path(args.out))]
    for task, episodes, out in jobs:
        if episodes < 1:
            raise AnyviewError(f"--episodes must be at least 1, got {episodes}")
        if args.all_tasks and out.exists() and not args.resume:
            print(f"skip {out}: exists (use --resume to continue it)")
            continue
        r = generate(task, episodes, out, image_size=args.image_size, workers=args.workers, seed=args.seed,
                     view_space=args.view_space, resume=args.resume or (args.all_tasks and out.exists()), shard=shard,
                     canonical_view=args.canonical_view)  # fmt: skip
        fails = f", expert failed on seeds {r['failed_seeds'][:20]}" if r["failed_seeds"] else ""
        print(f"wrote {out}: {r['episodes']} episodes, {r['frames']} frames in {r['wall_s']:.0f} s{fails}")
    return 0


def cmd_merge(args: argparse.Namespace) -> int:
    from anyview.data.merge import merge

    r = merge(args.shards, args.out, args.episodes)
    print(f"wrote {args.out}: {r['episodes']} episodes, {r['frames']} frames (all seeds up to {r['frontier_seed']} covered)")
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    import json

    from anyview.data.store import open_store, store_summary

    s = store_summary(open_store(args.dataset))
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    print(f"{args.dataset}: task {s['task']}, {s['episodes']} episodes, {s['frames']} frames "
          f"(length {s['episode_length']['mean']:.1f} mean, {s['episode_length']['min']}-{s['episode_length']['max']})")  # fmt: skip
    print(f"  images {s['image_size'][0]}x{s['image_size'][1]} at {s['fps']} Hz, view space {s['view_space']}, "
          f"seeds {s['seeds'][0]}-{s['seeds'][1]}, success rate {100 * s['success_rate']:.0f}%")  # fmt: skip
    for k, shape in s["shapes"].items():
        print(f"  {k:<18} {shape}")
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    from anyview.data.view import view

    path = view(args.dataset, args.episode, args.out, grid=args.grid)
    print(f"wrote {path}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from anyview.train import TrainConfig, apply_overrides, load_preset, train

    d = apply_overrides(load_preset(args.preset, args.policy), args.overrides)
    if args.epochs is not None:
        d["epochs"] = args.epochs
    if args.max_steps is not None:
        d["max_steps"] = args.max_steps
    if getattr(args, "background_removal", None) is not None:
        d.setdefault("policy", {})["background_removal"] = args.background_removal
    try:
        cfg = TrainConfig.from_dict(d)
    except (TypeError, ValueError) as e:
        raise AnyviewError(f"bad training config: {e}") from None
    r = train(args.policy, args.dataset, args.out, cfg, init=args.init)
    print(f"trained {args.policy}: {r['steps']} steps, checkpoint {r['checkpoint']}")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from anyview.evaluation import EvalConfig, evaluate

    cfg = EvalConfig(
        checkpoint=args.checkpoint, task=args.task, episodes=args.episodes, seed=args.seed, protocol=args.protocol,
        n_views=args.n_views, calib_noise=args.calib_noise, calib_error=args.calib_error, view_space=args.view_space,
        n_action_steps=args.n_action_steps, workers=args.workers, videos=args.videos, image_size=args.image_size,
        use_ema=not args.no_ema, sampler=args.sampler, inference_steps=args.inference_steps,
        estimator=args.estimator if args.server else _estimator(args),
        server=args.server, token_file=args.token_file, calib=args.calib, in_sample=args.in_sample,
        self_frames=args.self_frames, self_every=args.self_every, self_routine=args.self_routine,
    )  # fmt: skip
    info = evaluate(cfg, args.out)
    a = info["aggregated"]
    print(
        f"{info['task']} {info['policy']} ({info['protocol']}, view space {info['view_space']}, calib noise {info['calib_noise']}"
        f"{', calib error ' + args.calib_error if args.calib_error else ''}): "
        f"success {a['pc_success']:.1f}% ({a['n_success']}/{a['n_episodes']}, 95% CI {a['ci95_low']:.1f}-{a['ci95_high']:.1f}%) "
        f"in {a['eval_s']:.0f} s; wrote {args.out}/eval_info.json"
    )
    return 0


def _estimator(args: argparse.Namespace) -> str | None:
    if args.calib == "estimated" and not args.estimator:
        raise AnyviewError("--calib estimated needs --estimator RUN (a run of `anyview train --policy calib_est`)")
    if args.calib == "exact" and args.estimator:
        raise AnyviewError("--estimator is used with --calib estimated")
    return args.estimator


def cmd_import(args: argparse.Namespace) -> int:
    if args.format != "lerobot" and (args.camera or args.calibration or args.policy):
        raise AnyviewError("--camera, --calibration and --policy are for --format lerobot")
    return _lazy("anyview.data.lerobot_import" if args.format == "lerobot" else "anyview.data.importer")(args)


def cmd_demo(args: argparse.Namespace) -> int:
    from anyview.demo import DemoConfig, run_demo

    cfg = DemoConfig(task=args.task, free_episodes=args.free_episodes, fixed_episodes=args.fixed_episodes, pm_steps=args.pm_steps,
                     dp_steps=args.dp_steps, eval_episodes=args.eval_episodes, videos=args.videos, workers=args.workers,
                     train_overrides=list(args.overrides))  # fmt: skip
    run_demo(args.out, cfg)
    return 0


def _not_implemented(name: str):
    def run(args: argparse.Namespace) -> int:
        print(f"anyview {name}: not implemented yet", file=sys.stderr)
        return 2

    return run


# The arguments several commands take with one meaning, defined once: `_add(s, "--workers", ...)`
# adds one, and keyword arguments replace the shared ones (a command's own default, say).
SHARED: dict[str, dict] = {
    "dataset": {"help": "a .zarr store"},
    "--view-space": {"default": "default", "help": "the task's view space to draw cameras from (default: %(default)s)"},
    "--image-size": {"type": int, "default": 64, "help": "square image size in pixels (default: %(default)s)"},
    "--workers": {
        "type": int,
        "default": 2,
        "help": "simulation processes, one torch thread each; results are the same for any number (default: %(default)s)",
    },
    "--checkpoint": {"required": True, "help": "a run folder or checkpoint (.pt) from `anyview train`"},
    "--estimator": {
        "help": "a calibration-estimator run (`anyview train --policy calib_est`) that estimates the calibration from "
        "the frames and the robot state (eval: with --calib estimated; serve: for sessions that reset with calib "
        "'estimated')"
    },
    "--n-action-steps": {
        "type": int,
        "default": None,
        "help": "actions of each predicted chunk executed before predicting again (default: the policy's own, "
        "policy.n_action_steps of its training: 8, or its horizon if shorter, unless its recipe set another)",
    },
    "--no-ema": {"action": "store_true", "help": "run the raw weights instead of the EMA weights"},
}


def _add(s: argparse.ArgumentParser, name: str, **kw) -> None:
    s.add_argument(name, **{**SHARED[name], **kw})


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="anyview", description="Free-view robot manipulation: benchmark, policies, evaluation.")
    p.add_argument("--version", action="version", version=f"anyview {anyview.__version__}")
    sub = p.add_subparsers(dest="command", metavar="<command>", required=True)

    s = sub.add_parser("tasks", help="list the registered tasks", description="List the tasks, one per line: name and description.")
    s.set_defaults(func=cmd_tasks)

    s = sub.add_parser(
        "gallery",
        help="grid of first frames from random viewpoints",
        description="Render the first frame of N episodes (each a new random viewpoint) into one PNG. "
        "The robot base frame's axes are drawn at the gripper through each frame's calibration.",
    )
    s.add_argument("--task", required=True, help="task name (see `anyview tasks`), or all: one row of --cols views per task")
    s.add_argument("--out", required=True, help="output PNG path")
    _add(s, "--view-space")
    s.add_argument("--n", type=int, default=16, help="number of viewpoints (default: 16)")
    s.add_argument("--cols", type=int, default=4, help="tiles per row (default: 4)")
    s.add_argument("--seed", type=int, default=0, help="first episode seed; seeds seed..seed+n-1 are drawn (default: 0)")
    _add(s, "--image-size", default=128)
    s.add_argument("--scale", type=int, default=2, help="integer upscaling of each tile in the PNG (default: 2)")
    s.add_argument("--no-axes", action="store_true", help="do not draw the calibration axes")
    s.set_defaults(func=cmd_gallery)

    s = sub.add_parser(
        "generate",
        help="generate a free-view dataset (zarr) from the task's scripted expert",
        description="Run the scripted expert from a new random camera per episode and store the successful "
        "episodes (RGB, depth, state, action, calibration) in a zarr store, in seed order.",
    )
    s.add_argument("--task", help="task name (see `anyview tasks`)")
    s.add_argument("--episodes", type=int, help="number of successful episodes to store")
    s.add_argument("--out", required=True, help="output store, a path ending in .zarr (a folder with --all-tasks)")
    _add(s, "--image-size")
    _add(s, "--workers")
    s.add_argument("--seed", type=int, default=0, help="first scene seed; seeds are tried in order from it (default: 0)")
    _add(s, "--view-space")
    s.add_argument("--resume", action="store_true", help="continue an interrupted store made with the same arguments")
    s.add_argument("--shard", help="i/N: try only seeds seed+i+k*N, for cluster jobs; join with `anyview merge`")
    s.add_argument("--canonical-view", action="store_true",
                   help="also record every frame from the task's fixed canonical camera (data/canonical_rgb, "
                   "data/canonical_depth), as the STN baselines stn_dp / stn_bct need")  # fmt: skip
    s.add_argument("--all-tasks", action="store_true", help="every paper task, one store each in the --out folder")
    s.add_argument("--paper-counts", action="store_true", help="with --all-tasks: the paper's episode counts (5,185 episodes)")
    s.add_argument("--verbose", action="store_true", help="log each skipped (failed) seed")
    s.set_defaults(func=cmd_generate)

    s = sub.add_parser("merge", help="merge the shards of a generation into one store",
                       description="Join the stores of `anyview generate --shard i/N` (all N of them) into the store an "
                       "unsharded run would have written: the first --episodes successful seeds, in seed order.")  # fmt: skip
    s.add_argument("shards", nargs="+", help="the shard stores")
    s.add_argument("--out", required=True, help="output store (.zarr)")
    s.add_argument("--episodes", type=int, required=True, help="episodes the unsharded run would have stored")
    s.set_defaults(func=cmd_merge)

    s = sub.add_parser("info", help="summarise a dataset", description="Episodes, frames, shapes, success rate and view space of a store (validated on open).")
    _add(s, "dataset")
    s.add_argument("--json", action="store_true", help="print the summary as JSON")
    s.set_defaults(func=cmd_info)

    s = sub.add_parser("view", help="render a dataset episode to MP4/GIF, or first frames to PNG",
                       description="MP4/GIF: the episode's RGB (with the base frame's axes drawn at the gripper through the "
                       "stored calibration) beside its depth. PNG: a grid of the first frames of --grid episodes from --episode on.")  # fmt: skip
    _add(s, "dataset")
    s.add_argument("--episode", type=int, default=0, help="episode index (default: 0)")
    s.add_argument("--out", required=True, help="output .mp4, .gif or .png")
    s.add_argument("--grid", type=int, default=16, help="PNG only: number of episodes in the grid (default: 16)")
    s.set_defaults(func=cmd_view)

    s = sub.add_parser(
        "train",
        help="train a policy (dp, cal_dp, fp, cal_fp, pm_dp, bct, act, dp3) on a dataset",
        description="Train a policy on a free-view store into a run folder (checkpoints, metrics, loss curve). "
        "cal_dp / cal_fp train in two stages (the plain policy, then the calibration network) unless --init "
        "gives a trained stage 1. Rerunning the same command resumes from the last checkpoint.",
    )
    s.add_argument("--policy", required=True, help="dp | cal_dp | fp | cal_fp | pm_dp (DP on calibrated point maps) | bct | act | dp3 | "
                   "stn_dp | stn_bct (stn_*: a store made with --canonical-view) | "
                   "calib_est (the calibration estimator for `anyview eval --estimator`)")  # fmt: skip
    s.add_argument("--dataset", required=True, help="a .zarr store from `anyview generate`")
    s.add_argument("--out", required=True, help="run folder (created; resumed if it holds checkpoints)")
    s.add_argument("--preset", default="cpu", help="configs/<preset>.yaml: cpu (default), cpu_fast (cpu at batch 128 in bf16: ~2x the samples/s, lower success at the same samples) or paper")
    s.add_argument("--init", help="cal_dp/cal_fp: a trained dp/fp run or checkpoint to start stage 2 from; stage 2 keeps "
                   "its normaliser, so --dataset may be another store of the same task (e.g. episodes stage 1 never saw)")
    s.add_argument("--epochs", type=int, help="epochs of stage 1 (or of the only stage)")
    s.add_argument("--max-steps", type=int, help="stop each stage after this many optimiser steps")
    s.add_argument("--background-removal", metavar="MODE",
                   help="none | workspace | workspace+colour: blank every frame's pixels outside the task's workspace "
                   "box (from depth and calibration), and with +colour those in policy.bg_colour_lo..hi, before the "
                   "image encoder, in training and evaluation (paper Table 13; same as policy.background_removal=MODE)")  # fmt: skip
    s.add_argument("overrides", nargs="*", help="key=value settings, e.g. lr=1e-4 policy.cal_mode=no_freeze policy.calib_noise=0.1")
    s.set_defaults(func=cmd_train)

    s = sub.add_parser(
        "eval",
        help="evaluate a checkpoint closed-loop from unseen viewpoints",
        description="Roll a trained policy out in the simulator: it sees the last n_obs observations and executes "
        "--n-action-steps of each predicted chunk; an episode ends on success, failure or the task's step limit. "
        "Writes OUT/eval_info.json (per-episode results, success rate with a 95% Wilson interval), videos of the "
        "first --videos episodes with the predicted end-effector path drawn in, and OUT/contact_sheet.png. "
        "Results are identical for any --workers. Background removal (`anyview train --background-removal`) "
        "is part of the checkpoint: evaluation applies the checkpoint's setting, there is no flag for it here.",
    )
    s.add_argument("--checkpoint", help="a checkpoint (.pt) or run folder from `anyview train`; "
                   "or `expert` / `random`: the scripted expert or random targets, as references (or use --server)")  # fmt: skip
    s.add_argument("--server", metavar="ws://HOST:PORT", help="instead of --checkpoint: evaluate the policy served by "
                   "`anyview serve` there, the simulator acting as the robot (one session per worker; the same actions "
                   "as in-process on the same device)")  # fmt: skip
    s.add_argument("--token-file", help="with --server: the file holding the server's token")
    s.add_argument("--task", required=True, help="task name (must be the task the checkpoint was trained on)")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--episodes", type=int, default=50, help="number of episodes (default: 50, as the paper)")
    s.add_argument("--seed", type=int, default=100000, help="first episode seed; episode i uses seed+i; must not "
                   "overlap the training store's seeds (default: 100000)")  # fmt: skip
    s.add_argument("--protocol", default="free-view", help="free-view: a new viewpoint and object placement each "
                   "episode (paper Table 2, default); multi-view: --n-views fixed viewpoints, objects near the centre (Table 12)")  # fmt: skip
    s.add_argument("--n-views", type=int, default=5, help="multi-view: number of fixed viewpoints (default: 5)")
    s.add_argument("--calib-noise", type=float, default=0.0, help="std of Gaussian noise added to the 7-D calibration the "
                   "policy is given, fixed per episode (paper Tables 9-11; default: 0)")  # fmt: skip
    s.add_argument("--calib-error", metavar="T,R", help="tell the policy a calibration off by a rigid error of exactly "
                   "this size, e.g. 1cm,1deg: the camera's centre moved by T and its orientation turned by R, in "
                   "directions drawn per episode (units mm/cm/m and deg/rad; default: none)")  # fmt: skip
    s.add_argument("--view-space", help="evaluate in this view space of the task (default: the training store's)")
    _add(s, "--n-action-steps")
    _add(s, "--workers")
    s.add_argument("--videos", type=int, default=0, help="write MP4s of the first K episodes (default: 0)")
    s.add_argument("--image-size", type=int, help="expert/random only: image size (policies use their own)")
    _add(s, "--no-ema")
    s.add_argument("--sampler", choices=("ddim", "ddpm", "euler"), help="sample with this instead of the trained "
                   "setting: ddim or ddpm for diffusion policies, euler for flow policies (default: as trained)")  # fmt: skip
    s.add_argument("--inference-steps", type=int, help="DDIM or Euler integration steps (default: as trained; DDPM "
                   "always runs all training steps)")  # fmt: skip
    s.add_argument("--calib", default="exact", choices=("exact", "estimated", "self"), help="what calibration the policy is "
                   "told: the simulator's exact one (plus --calib-noise), --estimator's estimate from the frames and "
                   "the robot state, or self: the markerless estimate fitted to the episode's own first --self-frames "
                   "frames (depth and joint positions), with no calibration given (default: exact)")  # fmt: skip
    s.add_argument("--self-frames", type=int, default=4, help="--calib self: frames of the episode the markerless "
                   "fit uses, refitted as each arrives (default: %(default)s)")  # fmt: skip
    s.add_argument("--self-every", type=int, default=1, help="--calib self: take one of those frames every this many "
                   "control steps from the first, so the arm has moved between them (default: %(default)s, the first "
                   "frames); with --calib-error the policy acts on that rough calibration meanwhile")  # fmt: skip
    s.add_argument("--self-routine", type=int, default=0, metavar="POSES", help="--calib self: before each episode the "
                   "arm shows itself to the camera at this many poses over the workspace (0-5; pull_drawer's stand in "
                   "front of its cabinet; a calibration routine, "
                   "rendered on a copy of the state so the episode is unchanged) and the fit uses those frames; the "
                   "episode's own frames only if that fit fails (default: %(default)s, no routine)")  # fmt: skip
    _add(s, "--estimator")
    s.add_argument("--in-sample", action="store_true", help="diagnostic: evaluate on the training store's own scenes, its validation episodes among them "
                   "(every seed must be one of its seeds, e.g. --seed 0); the generalisation gap against unseen seeds. "
                   "eval_info.json records in_sample: true")  # fmt: skip
    s.set_defaults(func=cmd_eval)

    s = sub.add_parser(
        "demo",
        help="the problem and the answer at laptop scale: DP from one camera vs pm_dp from random cameras, on the same unseen views",
        description="Generate a free-view store and a fixed-camera store of the task, train pm_dp on the first and DP on the "
        "second with the cpu preset, evaluate pm_dp and DP from the same new viewpoints (and DP from its own camera), and "
        "write OUT/report.md with OUT/story.png. About 18 minutes on 2 cores. Rerunning resumes what is done.",
    )
    from anyview.demo import DemoConfig

    d = DemoConfig()
    s.add_argument("--out", default="outputs/demo", help="output folder (default: outputs/demo)")
    s.add_argument("--task", default=d.task, help=f"task (default: {d.task})")
    s.add_argument("--free-episodes", type=int, default=d.free_episodes, help=f"free-view expert episodes for pm_dp (default: {d.free_episodes})")
    s.add_argument("--fixed-episodes", type=int, default=d.fixed_episodes, help=f"fixed-camera expert episodes for DP (default: {d.fixed_episodes})")
    s.add_argument("--pm-steps", type=int, default=d.pm_steps, help=f"pm_dp training steps (default: {d.pm_steps})")
    s.add_argument("--dp-steps", type=int, default=d.dp_steps, help=f"DP training steps (default: {d.dp_steps})")
    s.add_argument("--eval-episodes", type=int, default=d.eval_episodes, help=f"evaluation episodes per row (default: {d.eval_episodes})")
    s.add_argument("--videos", type=int, default=d.videos, help=f"videos of the first K evaluation episodes per row (default: {d.videos})")
    _add(s, "--workers", default=d.workers)
    s.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="training overrides for both policies, after the cpu preset")
    s.set_defaults(func=cmd_demo)

    s = sub.add_parser(
        "calibrate",
        help="camera calibration from checkerboard images, or markerless from a store's depth and joint positions",
        description="Detect a checkerboard in every image of --images and estimate the camera's pose in the robot "
        "base frame: with --board-pose the board lies at a known pose in the base frame; with --hand-eye the board "
        "is fixed to the gripper (or the world) and the robot's recorded poses are solved with OpenCV's hand-eye "
        "calibration. Images where the board is not found are listed and skipped. Writes the calibration JSON "
        "(intrinsics, extrinsics, 7-D calib, reprojection error) that `anyview import` reads. With --markerless the "
        "robot is the target instead: its meshes, posed from each frame's joint positions (data/joints), are "
        "registered to the depth frames of each episode of --dataset (multi-frame point-to-plane ICP from a coarse "
        "search); writes OUT.json (per episode: calib, residual_mm, frames, wall_s) and OUT.png.",
    )
    s.add_argument("--images", help="folder of board images (.png / .jpg)")
    s.add_argument("--board", help="inner corners COLSxROWS, e.g. 9x6 for a board of 10x7 squares")
    s.add_argument("--square", type=float, help="side of one square in metres")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--board-pose", help='JSON {"T_base_from_board": 4x4}: the board\'s pose in the robot base frame')
    g.add_argument("--hand-eye", help="JSON of the robot's poses per image (board on the gripper or in the world)")
    s.add_argument("--intrinsics", help='JSON {"fx","fy","cx","cy","width","height","dist":[k1,k2,p1,p2,k3]}; '
                   "estimated from the images when absent")  # fmt: skip
    s.add_argument("--markerless", action="store_true", help="no board: register the robot's posed meshes to the "
                   "depth frames of --dataset (needs data/joints)")  # fmt: skip
    s.add_argument("--dataset", help="--markerless: the store whose episodes to calibrate")
    s.add_argument("--recording", help="--markerless: a recordings folder (docs/real_robot.md) with joints.npy per "
                   "episode, instead of --dataset")  # fmt: skip
    s.add_argument("--episodes", help="--markerless: which episodes, e.g. 0,3,5-9 (default: all)")
    s.add_argument("--frames", type=int, default=4, help="--markerless: frames per episode, spread evenly over it "
                   "(default: %(default)s)")  # fmt: skip
    s.add_argument("--out", required=True, help="output calibration JSON")
    s.set_defaults(func=_lazy("anyview.calibrate"))

    s = sub.add_parser(
        "import",
        help="turn recorded real-robot episodes (or a LeRobot dataset) into a dataset store",
        description="Convert a folder of recorded episodes (RGB frames, 16-bit depth PNGs in mm, 9-D states and "
        "actions, a calibration JSON from `anyview calibrate`; layout in docs/real_robot.md) into a store of "
        "SPEC section 4. --format lerobot: a LeRobotDataset v3.0 folder instead (docs/lerobot.md). Every "
        "malformed input stops with one line naming the file; nothing is written then.",
    )
    s.add_argument("src", help="the recordings folder, or the LeRobot dataset folder")
    s.add_argument("--format", default="folder", choices=("folder", "lerobot"),
                   help="input layout: folder (default) or lerobot (LeRobotDataset v3.0)")  # fmt: skip
    s.add_argument("--out", required=True, help="output store, a path ending in .zarr")
    s.add_argument("--task", help="task name stored with the data (default: the folder's meta.json, else 'real'; "
                   "lerobot: the exported store's task, else 'real')")  # fmt: skip
    s.add_argument("--image-size", type=int, help="centre-crop to square and resize to this size, adjusting the "
                   "intrinsics (default: keep the recorded size, which must be square)")  # fmt: skip
    s.add_argument("--camera", help="lerobot: which observation.images.<camera> to import (default: the only one)")
    s.add_argument("--calibration", help="lerobot: a calibration JSON (`anyview calibrate`) for every episode, "
                   "instead of the dataset's camera/<camera>/ columns")  # fmt: skip
    s.add_argument("--policy", help="lerobot: the policy the store is for; a dataset without depth or calibration is "
                   "refused only if it needs them (default: refused if any policy does)")  # fmt: skip
    s.set_defaults(func=cmd_import)

    s = sub.add_parser(
        "export",
        help="write a store as a LeRobotDataset v3.0 folder (calibration kept), or as a recordings folder",
        description="Write every episode of a store as a LeRobotDataset v3.0 folder that LeRobot loads with "
        "LeRobotDataset(repo_id, root=OUT): RGB as MP4 video, depth as uint16 millimetres, state and action, and each "
        "episode's calibration, extrinsics and intrinsics (per episode in meta/episodes and per frame). The videos "
        "are decoded again and compared with the store before OUT gets its name; their PSNR is printed. "
        "docs/lerobot.md describes the layout.",
    )
    _add(s, "dataset")
    s.add_argument("--format", default="lerobot", choices=("lerobot", "folder"), help="lerobot (default): "
                   "LeRobotDataset v3.0; folder: the recordings layout `anyview import` reads (docs/real_robot.md)")  # fmt: skip
    s.add_argument("--out", required=True, help="output folder (must not exist)")
    s.add_argument("--repo-id", help="lerobot: the dataset's name for LeRobotDataset(repo_id, ...) and the Hub "
                   "(default: anyview/<store name>)")  # fmt: skip
    s.add_argument("--vcodec", default="libsvtav1", choices=("libsvtav1", "h264"), help="lerobot: RGB video codec "
                   "(default: libsvtav1, AV1 as LeRobot records)")  # fmt: skip
    s.add_argument("--pix-fmt", default="yuv420p", choices=("yuv420p", "yuv444p"), help="lerobot: pixel format; "
                   "yuv444p (with --vcodec h264) keeps full colour resolution, which small images need (default: yuv420p)")  # fmt: skip
    s.add_argument("--crf", type=int, default=30, help="lerobot: constant rate factor, lower = closer to the store and "
                   "larger files (default: 30, as LeRobot)")  # fmt: skip
    s.set_defaults(func=_lazy("anyview.data.lerobot_export"))

    s = sub.add_parser(
        "benchmark",
        help="run a paper table end to end: generate, train, evaluate, report",
        description="Orchestrate generate -> train -> evaluate for a suite of the paper's experiments and write "
        "OUT/results.md (the paper's table layout, every cell linked to its eval_info.json and the commands that "
        "made it), OUT/results.csv and plots. Datasets, runs and evaluations are kept under OUT keyed by a hash of "
        "their configuration: rerunning reuses what is unchanged and resumes what was interrupted.",
    )
    s.add_argument("--suite", required=True, help="table2 | structure | view_space | any_view | data_size | lr | calib_noise | "
                   "sampler | multi_view | background | crossfit | calib_free (see docs/benchmark.md)")  # fmt: skip
    s.add_argument("--scale", default="cpu", help="cpu (laptop: 64 px, small CNN, 300 episodes, 6,400 steps) or paper (256 px, "
                   "ResNet-18, the paper's episode counts) (default: cpu)")  # fmt: skip
    s.add_argument("--out", required=True, help="benchmark folder (shared by suites: their common jobs run once)")
    s.add_argument("--tasks", help="comma-separated subset of the suite's tasks (default: all of the suite's)")
    s.add_argument("--methods", help="comma-separated subset of the suite's methods (default: all of the suite's)")
    _add(s, "--workers")
    s.add_argument("--threads", type=int, default=None, help="torch threads per training, passed as threads=N (how a "
                   "job runs, not part of its hash; e.g. 1 for each of two benchmarks side by side on 2 cores) "
                   "(default: the preset's)")  # fmt: skip
    s.add_argument("--eval-seed", type=int, default=None, help="first seed of every evaluation (default: the scale's, "
                   "100000: the development seeds; 200000 for the test seeds, run once the choice is made). The "
                   "stores and trainings are the same; the report shows these evaluations as a suite of their own")  # fmt: skip
    s.add_argument("--dry-run", action="store_true", help="print the commands that would run, one per line "
                   "(for a cluster scheduler), and run nothing")  # fmt: skip
    s.add_argument("--report-only", action="store_true", help="rewrite results.md/csv/plots from what is done")
    s.set_defaults(func=_lazy("anyview.benchmark"))

    s = sub.add_parser(
        "serve",
        help="serve a trained policy to robots over a websocket",
        description="Load a checkpoint once and serve it over a websocket (msgpack messages: hello, reset, infer, "
        "close; see docs/real_robot.md). Every connection is its own session with its own observation history, "
        "action queue, random stream and calibration. Binds to 127.0.0.1 unless --host says otherwise; with "
        "--token-file a connection without the token is refused in the handshake. Off loopback without "
        "--token-file a random token is made, printed and written to a 0600 file (under $ANYVIEW_HOME, default "
        "~/.anyview) unless --no-auth. Stop with Ctrl-C.",
    )
    _add(s, "--checkpoint")
    s.add_argument("--host", default="127.0.0.1", help="address to bind (default: 127.0.0.1, this machine only; "
                   "0.0.0.0 for every interface: a token is then required, --token-file's or a generated one)")  # fmt: skip
    s.add_argument("--port", type=int, default=8000, help="TCP port (default: 8000; 0 picks a free one, printed at start)")
    s.add_argument("--token-file", help="file holding a secret token (one word, >= 16 characters); clients must send "
                   "it as `Authorization: Bearer <token>`")  # fmt: skip
    s.add_argument("--no-auth", action="store_true", help="off loopback without --token-file, serve anyone who "
                   "reaches the port (default: generate a token; loopback never needs one)")  # fmt: skip
    _add(s, "--estimator")
    s.add_argument("--device", default="auto", help="torch device of the policy: auto (cuda if present, default), cpu, cuda, cuda:N")
    s.add_argument("--threads", type=int, default=1, help="torch CPU threads of the model (default: 1, as `anyview eval`: "
                   "the same actions bit for bit)")  # fmt: skip
    _add(s, "--n-action-steps", help="actions of each chunk executed before predicting again; a reset may ask for "
         "another (default: the policy's own, policy.n_action_steps: 8, or its horizon if shorter, unless its "
         "recipe set another)")  # fmt: skip
    s.add_argument("--max-message-bytes", type=int, help="larger messages get an error reply, frames over 4x this "
                   "close the connection (default: 4x the largest valid infer, at least 1 MiB)")  # fmt: skip
    s.add_argument("--max-sessions", type=int, default=32, help="connections served at once; more are refused (default: 32)")
    _add(s, "--no-ema")
    s.add_argument("--quiet", action="store_true", help="log warnings only (default: every session opened and closed)")
    s.set_defaults(func=_lazy("anyview.serve.server"))

    s = sub.add_parser(
        "release",
        help="pack a trained run into a small folder to ship (EMA weights, config, provenance)",
        description="Write OUT/policy.pt (the policy's config, normaliser, training-data description and EMA weights in "
        "--dtype, no optimiser state), OUT/config.yaml, OUT/loss_curve.png and OUT/release.json (source checkpoint, step, "
        "git commit). `anyview eval --checkpoint OUT` and `anyview serve --checkpoint OUT` read the folder in float32.",
    )
    _add(s, "--checkpoint")
    s.add_argument("--out", required=True, help="the release folder, e.g. releases/pm_dp-pick_cube")
    s.add_argument("--dtype", default="float16", help="weights' storage type: float16 (default, half the size), bfloat16 or float32")
    s.set_defaults(func=_lazy("anyview.release"))

    s = sub.add_parser(
        "plot-views",
        help="plot success against the camera's distance, azimuth, elevation and field of view",
        description="Bin the episodes of one or more evaluations by where their camera stood (relative to the "
        "workspace centre, as recorded in each episode row of eval_info.json) and plot the success rate per bin with "
        "its 95% interval, one line per evaluation; the numbers go to OUT.json beside OUT.",
    )
    s.add_argument("evals", nargs="+", metavar="EVAL[=LABEL]", help="an eval folder (or its eval_info.json), optionally "
                   "with a label for the legend, e.g. outputs/eval_wide=pm_dp")  # fmt: skip
    s.add_argument("--out", required=True, help="the picture to write (PNG)")
    s.add_argument("--bins", type=int, default=5, help="bins per axis, equal width over all episodes (default: 5)")
    s.set_defaults(func=_lazy("anyview.evaluation.view_plot"))

    for name, help_text in NOT_YET.items():
        s = sub.add_parser(name, help=f"{help_text} (not implemented yet)", description=f"{help_text} (not implemented yet)")
        s.set_defaults(func=_not_implemented(name))
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra and args.command not in NOT_YET:
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        return int(args.func(args) or 0)
    except AnyviewError as e:
        print(f"anyview: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("anyview: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
