"""Dataset generation speed and size: `anyview generate` for one task, timed, and bytes per frame.

    python benchmarks/generate_speed.py --task pick_cube --episodes 300 --image-size 64 --workers 2

Target (issue: dataset): 300 pick_cube episodes at 64 px with 2 workers in <= 15 min on a
2-core machine. Writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import anyview  # noqa: F401


def dir_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="pick_cube")
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--image-size", type=int, default=64)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--keep", help="keep the store at this path (default: a temporary folder)")
    ap.add_argument("--out", default="outputs/bench/generate_speed.json", help="JSON output path")
    args = ap.parse_args(argv)

    from anyview.data.generate import generate
    from anyview.data.store import open_store

    tmp = Path(tempfile.mkdtemp())
    store = Path(args.keep) if args.keep else tmp / "bench.zarr"
    t0 = time.time()
    r = generate(args.task, args.episodes, store, image_size=args.image_size, workers=args.workers)
    wall = time.time() - t0
    root = open_store(store)
    frames = root["meta/episode_ends"][-1]
    size = dir_bytes(store)
    per_array = {k: dir_bytes(store / k) / frames for k in ("data/rgb", "data/depth", "data/state", "data/action")}
    raw = args.image_size**2 * (3 + 2) + 2 * 9 * 4
    result = {
        "benchmark": "generate_speed", "task": args.task, "episodes": int(r["episodes"]), "frames": int(frames),
        "image_size": args.image_size, "workers": args.workers, "cpus": os.cpu_count(), "wall_s": wall,
        "episodes_per_min": r["episodes"] / wall * 60, "frames_per_s": frames / wall, "failed_seeds": r["failed_seeds"],
        "bytes_total": size, "bytes_per_frame": size / frames, "bytes_per_frame_by_array": per_array,
        "uncompressed_bytes_per_frame": raw, "compression_ratio": raw / (size / frames),
        "target": "300 episodes at 64 px with 2 workers in <= 900 s",
    }  # fmt: skip
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))
    if not args.keep:
        shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
