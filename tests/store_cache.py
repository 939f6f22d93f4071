"""One tiny store per setting per pytest run, shared by every test file that asks for it.

Generating even a two-episode store costs seconds (building the task's MuJoCo model, the expert,
rendering), and a dozen test files each generated the same few. :func:`generate` here has
:func:`anyview.data.generate.generate`'s signature: the first call with a setting generates into
a cache folder under the run's temporary root (one per ``pytest`` run, shared by the xdist
workers, one lock per setting so only one of them generates it), every call gets its own copy
at ``out``. Generation is the same bits for any number of workers, so a copy is exactly the store
the test would have generated itself, and a test that changes its copy changes no other test's.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import shutil
from pathlib import Path

from anyview.data import generate as G

_root: Path | None = None


def set_root(path: Path) -> None:
    global _root
    _root = Path(path)


def generate(task: str, episodes: int, out: str | Path, **kw) -> None:
    out = Path(out)
    if out.exists():
        raise FileExistsError(out)
    kw.pop("progress", None)
    kw.pop("workers", None)  # the same bytes for any number (test_dataset checks it)
    if _root is None:  # imported outside a pytest run: no cache
        G.generate(task, episodes, out, workers=1, progress=False, **kw)
        return
    key = hashlib.sha1(json.dumps([task, episodes, sorted(kw.items())], default=str).encode()).hexdigest()[:12]
    cached = _root / f"{task}-{episodes}-{key}.zarr"
    _root.mkdir(parents=True, exist_ok=True)
    with open(_root / f"{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not cached.exists():
            tmp = _root / f"{key}.partial.zarr"
            shutil.rmtree(tmp, ignore_errors=True)  # a worker killed mid-generation left it
            G.generate(task, episodes, tmp, workers=1, progress=False, **kw)
            tmp.rename(cached)
    out.parent.mkdir(parents=True, exist_ok=True)
    shutil.copytree(cached, out)
