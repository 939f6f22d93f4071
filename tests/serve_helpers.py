"""Helpers of the serving tests: tiny checkpoints, a real `anyview serve` process on loopback,
and a client that runs in its own process (``python tests/serve_helpers.py URL TOKEN_FILE SEED
STEPS OUT.json``: one session of synthetic frames, its replies written to OUT.json)."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

SIZE, N_OBS = 32, 2  # the policy tests' tiny shape (policy_helpers.TINY_DIFFUSION)
INTRINSICS = np.array([40.0, 40.0, 15.5, 15.5], np.float32)
CALIB = np.array([0.1, -0.2, 1.5, 0.0, 1.0, 0.0, 0.0], np.float32)  # the camera 1.5 m above, looking down


def save_tiny_checkpoint(path: Path, policy: str = "cal_dp", data: dict | None = None) -> Path:
    """An untrained tiny policy (or calib_est) saved as `anyview train` would: the serving path
    does not care whether the weights are any good, only that they are the same everywhere."""
    import torch
    from policy_helpers import TINY_DIFFUSION, tiny_normalizer

    from anyview.policies import make_policy
    from anyview.train import export_checkpoint

    torch.manual_seed(0)
    extra = {"est_width": 8, "est_keypoints": 8, "est_hidden": 32} if policy == "calib_est" else {}
    cfg = dataclasses.replace(TINY_DIFFUSION, policy=policy, extra=extra)
    return export_checkpoint(make_policy(cfg, tiny_normalizer()).eval(), path, data)


@contextlib.contextmanager
def running_server(*args: str, timeout_s: float = 120.0):
    """`anyview serve ARGS --port 0` in its own process; yields (url, process). Killed on exit."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "anyview", "serve", "--port", "0", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)  # fmt: skip
    try:
        t0 = time.time()
        line = ""
        while time.time() - t0 < timeout_s:
            line = proc.stdout.readline()
            if line or proc.poll() is not None:
                break
        m = re.search(r"ws://[\d.]+:\d+", line)
        if not m:
            proc.kill()
            raise RuntimeError(f"server did not start: {line!r} {proc.stderr.read()[-2000:]}")
        proc.banner = line
        yield m.group(0), proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def frames(seed: int, steps: int, rng_offset: int = 0) -> list[dict]:
    """Synthetic observations of one client (each its own, so any mixing would show)."""
    rng = np.random.default_rng(seed + rng_offset)
    out = []
    for _ in range(steps):
        state = np.concatenate([rng.uniform(-0.3, 0.3, 3), [0.0, 1.0, 0.0, 0.0], rng.uniform(0, 0.04, 2)]).astype(np.float32)
        out.append({"state": state, "rgb": rng.integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8),
                    "depth": rng.integers(300, 2000, (SIZE, SIZE), dtype=np.uint16)})  # fmt: skip
    return out


def client_session(url: str, token_file: str, seed: int, steps: int, n_action_steps: int = 1, hold_s: float = 0.0) -> list[list[float]]:
    """One session's actions for ``frames(seed, steps)``; with ``hold_s``, says READY and waits
    with the session open (for a test to kill the process)."""
    from anyview.client import PolicyClient

    client = PolicyClient(url, token_file=token_file)
    client.reset(intrinsics=INTRINSICS, calib=CALIB, seed=seed, n_action_steps=n_action_steps)
    actions = [client.infer(**f).action.tolist() for f in frames(seed, steps)]
    if hold_s:
        print("READY", flush=True)
        time.sleep(hold_s)
    client.close()
    return actions


if __name__ == "__main__":
    url, token_file, seed, steps, out = sys.argv[1:6]
    hold = float(sys.argv[6]) if len(sys.argv) > 6 else 0.0
    Path(out).write_text(json.dumps(client_session(url, token_file, int(seed), int(steps), hold_s=hold)))
