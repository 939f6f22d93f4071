"""``anyview ARGS`` run in the test's own process: the same ``anyview.cli.main`` that
``python -m anyview`` calls, its exit status, stdout and stderr, without a new interpreter.

A fresh interpreter costs a test seconds (torch, robosuite and MuJoCo imported again) before the
command does anything; most CLI tests check a refusal that takes milliseconds. test_cli keeps
real ``python -m anyview`` subprocesses for the entry point itself, and the tests that kill,
serve or time a process keep theirs.

What a command changes in the process is put back: torch's thread count (the evaluator sets
it), the root logger (``basicConfig`` binds to the stderr it finds, here the capture) and the
environment.
"""

from __future__ import annotations

import io
import logging
import os
import subprocess
from contextlib import redirect_stderr, redirect_stdout

import torch

from anyview.cli import main


def anyview(*args, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """``env``: variables set for this command only, as a subprocess's ``env={**os.environ, ...}``."""
    argv = [str(a) for a in args]
    out, err = io.StringIO(), io.StringIO()
    threads, saved_env = torch.get_num_threads(), dict(os.environ)
    os.environ.update(env or {})
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    root.handlers = []
    try:
        with redirect_stdout(out), redirect_stderr(err):
            try:
                rc = main(argv)
            except SystemExit as e:  # argparse: --help (0) and usage errors (2)
                rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    finally:
        for h in root.handlers:
            h.close()
        root.handlers, root.level = handlers, level
        torch.set_num_threads(threads)
        os.environ.clear()
        os.environ.update(saved_env)
    return subprocess.CompletedProcess(["anyview", *argv], rc, out.getvalue(), err.getvalue())
