"""Worker processes of generation and evaluation: forked from a forkserver (no torch import in
each), yet with their own pool's environment, as spawned workers would have."""

import multiprocessing as mp
import os

from anyview.worker_processes import worker_context, worker_pool


def test_forkserver_workers_see_the_environment_of_their_own_pool(monkeypatch):
    ctx = worker_context(["anyview.worker_processes"])
    if "forkserver" in mp.get_all_start_methods():
        assert ctx.get_start_method() == "forkserver"
    for value in ("first", "second"):
        monkeypatch.setenv("ANYVIEW_WORKER_TEST", value)
        with worker_pool(["anyview.worker_processes"], 1) as pool:
            assert pool.apply(os.getenv, ("ANYVIEW_WORKER_TEST",)) == value
            pid = pool.apply(os.getpid)
        assert pid != os.getpid()
    if ctx.get_start_method() == "forkserver":
        # Without it a worker has the server's environment, from before the change: why it exists.
        with ctx.Pool(1) as pool:
            assert pool.apply(os.getenv, ("ANYVIEW_WORKER_TEST",)) != "second"
