"""How anyview starts the worker processes of generation and evaluation.

Each worker needs a GL context and a simulator of its own, so none may be forked from a process
that has rendered (its contexts would be shared). ``spawn`` gives that, but every spawned worker
imports torch, MuJoCo and robosuite again: 5-9 s each on a 2-core CPU, longer than a short
evaluation's episodes. ``forkserver`` forks workers from a server process that imported them once
and never rendered nor ran a torch operation (so no OpenMP pool is forked either); the server stays
for the process's later pools. Where the platform has no forkserver, ``spawn``.

The server starts with the environment of the first pool's moment; each worker of
:func:`worker_pool` sets its environment to the parent's of its own pool before its initializer
runs, so a variable changed in between reaches the workers as it would with ``spawn`` (modules the
server imported have read theirs).
"""

from __future__ import annotations

import multiprocessing as mp
import os


def worker_context(preload: list[str]):
    """The multiprocessing context for simulator workers: forkserver where there is one, its
    server importing ``preload`` (the module of the workers' functions: what each imports anyway).
    A process has one server: the first pool's list is the one it imported; a later pool's
    workers import what else they need after the fork."""
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(list(preload))
    return ctx


def worker_pool(preload: list[str], processes: int, initializer=None, initargs: tuple = ()):
    """A pool of ``processes`` simulator workers (:func:`worker_context`), each with this
    process's environment of now, then ``initializer(*initargs)``."""
    return worker_context(preload).Pool(processes, initializer=_start_worker, initargs=(dict(os.environ), initializer, initargs))


def _start_worker(environ: dict[str, str], initializer, initargs: tuple) -> None:
    if environ != dict(os.environ):
        os.environ.clear()
        os.environ.update(environ)
    if initializer is not None:
        initializer(*initargs)
