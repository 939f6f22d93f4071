"""``anyview <command>``: the command line of SPEC §5.

Errors that are the input's fault print one line, ``anyview: error: ...``, and exit 2.
"""

from __future__ import annotations

import argparse
import sys

import anyview  # noqa: F401  (sets the headless GL backend before mujoco is imported)
from anyview.errors import AnyviewError

NOT_YET = {
    "generate": "generate a free-view dataset (zarr)",
    "info": "summarise a dataset",
    "view": "render a dataset episode to MP4/GIF/PNG",
    "train": "train a policy",
    "eval": "evaluate a checkpoint closed-loop",
    "calibrate": "checkerboard camera calibration",
    "benchmark": "run a benchmark suite",
}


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


def _not_implemented(name: str):
    def run(args: argparse.Namespace) -> int:
        print(f"anyview {name}: not implemented yet", file=sys.stderr)
        return 2

    return run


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
    s.add_argument("--view-space", default="default", help="the task's view space to draw cameras from (default: default)")
    s.add_argument("--n", type=int, default=16, help="number of viewpoints (default: 16)")
    s.add_argument("--cols", type=int, default=4, help="tiles per row (default: 4)")
    s.add_argument("--seed", type=int, default=0, help="first episode seed; seeds seed..seed+n-1 are drawn (default: 0)")
    s.add_argument("--image-size", type=int, default=128, help="rendered frame size in pixels (default: 128)")
    s.add_argument("--scale", type=int, default=2, help="integer upscaling of each tile in the PNG (default: 2)")
    s.add_argument("--no-axes", action="store_true", help="do not draw the calibration axes")
    s.set_defaults(func=cmd_gallery)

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
