"""Import anyview before anything imports mujoco, so the headless GL backend is chosen.

In the parallel run (`make test`: pytest-xdist, one worker per core, one file per worker at a
time) the test files run longest first (tests/durations.json, seconds per file, written by
`make test-durations`), so that no long file starts last and leaves the other core idle. The
Makefile passes --no-loadscope-reorder, which keeps this order instead of xdist's (by count).
With more than one worker each runs torch on one thread (its subprocesses too, through
OMP_NUM_THREADS): two workers of two spinning OpenMP threads each on two cores wait on each
other. Tiny stores are generated once per run and copied to each test that asks
(tests/store_cache.py).
"""

import json
import os
from collections import defaultdict
from pathlib import Path

import pytest
import store_cache
import torch

import anyview  # noqa: F401

if int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")) > 1:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    torch.set_num_threads(1)

DURATIONS = Path(__file__).with_name("durations.json")


def pytest_addoption(parser):
    parser.addoption("--record-durations", metavar="PATH", help="write each test file's total seconds to PATH (JSON)")


def _file(nodeid: str) -> str:
    return nodeid.split("::", 1)[0]


def pytest_collection_modifyitems(config, items):
    """Longest files first (a stable sort: within a file, the written order). A file not in
    durations.json counts as the longest, so a new file is never the one that runs alone at
    the end."""
    try:
        seconds = json.loads(DURATIONS.read_text())
    except (OSError, ValueError):
        return
    unknown = max(seconds.values(), default=0.0) + 1.0
    items.sort(key=lambda item: -seconds.get(_file(item.nodeid), unknown))


class _Recorder:
    def __init__(self, path: str):
        self.path = Path(path)
        self.seconds: dict[str, float] = defaultdict(float)

    def pytest_runtest_logreport(self, report):
        self.seconds[_file(report.nodeid)] += report.duration

    def pytest_sessionfinish(self, session):
        ranked = dict(sorted(((f, round(s, 1)) for f, s in self.seconds.items()), key=lambda kv: -kv[1]))
        self.path.write_text(json.dumps(ranked, indent=1) + "\n")


def pytest_configure(config):
    # The controller sees every worker's reports; a worker records nothing.
    path = config.getoption("--record-durations")
    if path and not hasattr(config, "workerinput"):
        config.pluginmanager.register(_Recorder(path), "anyview-durations")


@pytest.fixture(scope="module")
def one_thread():
    """One torch thread for a test module (``pytestmark = pytest.mark.usefixtures("one_thread")``).
    The test nets are tiny: with a second busy process on a 2-core box, torch's intra-op threads
    spin against each other (test_unet1d took ~40 s instead of ~3 s)."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


@pytest.fixture(scope="session", autouse=True)
def _store_cache(tmp_path_factory):
    """The cache of store_cache.generate: under xdist the workers' temporary folders share one
    parent, this run's own."""
    base = tmp_path_factory.getbasetemp()
    store_cache.set_root((base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "store-cache")
