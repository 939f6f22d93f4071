"""Data-parallel training under torchrun (2 CPU processes, gloo) and TensorBoard logging.

The process-group tests launch this file itself through ``python -m torch.distributed.run``;
its ``__main__`` part is the worker. What they show: the DDP-averaged gradient of a global
batch equals the single-process gradient of that batch (with the diffusion noise of each
sample fixed, since per-rank noise streams differ by design); a NaN on one rank stops all;
an interrupted 2-process Cal. DP run resumes to the same weights; the CLI run writes one run
folder that ``load_policy`` rebuilds.
"""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from store_cache import generate as cached_generate

import anyview  # noqa: F401  (headless GL before mujoco, in the worker too)

HERE = Path(__file__).resolve()
TINY_POLICY = {"image_size": 32, "encoder_dim": 16, "state_embed_dim": 16, "down_dims": [16, 32, 64],
               "diffusion_step_embed_dim": 16, "n_groups": 4, "num_inference_steps": 4}  # fmt: skip
GLOBAL_BATCH = 8


def tiny(**kw):
    from anyview.train import TrainConfig

    d = {"batch_size": GLOBAL_BATCH, "lr": 1e-3, "epochs": 2, "stage2_epochs": 1, "warmup_steps": 2, "log_every": 2,
         "checkpoint_every": 1000, "val_fraction": 0.0, "max_steps": 4, "threads": 1, "policy": TINY_POLICY}  # fmt: skip
    d.update(kw)
    return TrainConfig.from_dict(d)


def synthetic_samples(n: int = 16) -> list[dict[str, torch.Tensor]]:
    g = torch.Generator().manual_seed(123)
    return [
        {
            "rgb": torch.randint(0, 256, (8, 3, 32, 32), generator=g, dtype=torch.uint8),
            "depth": torch.rand(8, 1, 32, 32, generator=g) * 2,
            "state": torch.rand(8, 9, generator=g) * 2 - 1,
            "action": torch.rand(8, 9, generator=g) * 2 - 1,
            "calib": torch.rand(7, generator=g),
            "intrinsics": torch.rand(4, generator=g),
        }
        for _ in range(n)
    ]


def launch(args: list[str], tmp_path: Path, timeout: float = 240) -> subprocess.CompletedProcess:
    # --standalone: a rendezvous on a free local port, so parallel test runs do not collide.
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", *args]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    try:
        r = subprocess.run(cmd, check=False, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as e:
        pytest.fail(f"torchrun hung past {timeout} s: {e.stderr}")
    return r


# ---------------------------------------------------------------- in-process


def test_rank_slices_make_up_the_global_batch():
    from anyview.errors import BadConfigError
    from anyview.train import _batches, local_batch_size

    ds = [{"i": torch.tensor(i)} for i in range(20)]
    for epoch in (0, 1):
        whole = [b["i"] for b in _batches(ds, 8, 3, epoch)]
        parts = [[b["i"] for b in _batches(ds, 8, 3, epoch, rank, 2)] for rank in (0, 1)]
        assert len(whole) == len(parts[0]) == len(parts[1]) == 2
        for k, b in enumerate(whole):
            assert torch.equal(torch.cat([parts[0][k], parts[1][k]]), b)
    # A resume starts at a global batch: rank 1's slice of the epoch's second batch.
    later = [b["i"] for b in _batches(ds, 8, 3, 1, 1, 2, start=1)]
    assert len(later) == 1 and torch.equal(later[0], parts[1][1])
    with pytest.raises(BadConfigError, match="batch_size 6 does not divide over 4 processes"):
        local_batch_size(6, 4)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("ddp") / "t.zarr"
    cached_generate("lift_cube", 3, path, image_size=32, workers=1, progress=False)
    return path


def test_tensorboard_scalars_and_running_without_it(store, tmp_path, monkeypatch):
    pytest.importorskip("torch.utils.tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from anyview.train import train

    train("dp", store, tmp_path / "tb", tiny(), progress=False)
    acc = EventAccumulator(str(tmp_path / "tb/tb"))
    acc.Reload()
    assert {"train/loss", "train/lr"} <= set(acc.Tags()["scalars"])
    metrics = [json.loads(x) for x in (tmp_path / "tb/metrics.jsonl").read_text().splitlines()]
    assert [e.step for e in acc.Scalars("train/loss")] == [r["step"] for r in metrics] == [2, 4]
    assert np.allclose([e.value for e in acc.Scalars("train/loss")], [r["loss"] for r in metrics], rtol=1e-6)

    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # as if not installed
    r = train("dp", store, tmp_path / "plain", tiny(), progress=False)
    assert r["steps"] == 4 and not (tmp_path / "plain/tb").exists()


# ---------------------------------------------------------------- 2 processes


@pytest.mark.slow  # two torchrun processes, three runs: grad, NaN, an odd batch (~25 s): make test-slow, and CI, run it
def test_ddp_gradient_equals_single_process_gradient_and_nan_stops_all(tmp_path):
    r = launch([str(HERE), "grad", str(tmp_path)], tmp_path)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    ddp = [torch.load(tmp_path / f"grad_rank{k}.pt") for k in (0, 1)]
    ref = torch.load(tmp_path / "grad_ref.pt")
    half = torch.load(tmp_path / "grad_half.pt")
    assert ddp[0].keys() == ref.keys() and len(ref) > 100

    def rel(a: dict, b: dict) -> float:
        num = torch.sqrt(sum(((a[k] - b[k]) ** 2).sum() for k in b))
        return float(num / torch.sqrt(sum((b[k] ** 2).sum() for k in b)))

    assert rel(ddp[0], ref) < 1e-5, rel(ddp[0], ref)
    # Per tensor too, on the scale of the largest gradient: some are exactly 0 in theory (a bias
    # a softmax cancels), where a relative error of float noise means nothing.
    scale = max(float(g.abs().max()) for g in ref.values())
    assert max(float((ddp[0][k] - ref[k]).abs().max()) for k in ref) < 1e-5 * scale
    assert rel(ddp[1], ddp[0]) == 0.0  # both ranks hold the same averaged gradient
    # The check has teeth: one rank's half of the batch alone gives a clearly different gradient.
    assert rel(half, ref) > 1e-2
    for k in (0, 1):
        msg = (tmp_path / f"nan_rank{k}.txt").read_text()
        assert "loss became nan at step 2" in msg, msg
        assert "does not divide over 2 processes" in (tmp_path / f"odd_rank{k}.txt").read_text()


@pytest.mark.slow  # two torchrun processes, both stages, cut and resumed (~15 s): make test-slow, and CI, run it
def test_ddp_cal_dp_resumes_exactly(store, tmp_path):
    r = launch([str(HERE), "resume", str(tmp_path), str(store)], tmp_path)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    res = json.loads((tmp_path / "resume.json").read_text())
    assert res["cut_step"] == 2 and res["stage2_steps"] == 4
    assert res["same_weights"], "the resumed 2-process run ended with other weights than the uninterrupted one"
    assert res["rng_ranks"] == 2 and res["ranks_differ"]


@pytest.mark.slow  # `torchrun -m anyview train` for real (~12 s): make test-slow, and CI, run it
def test_torchrun_cli_run(store, tmp_path):
    from anyview.train import load_checkpoint, load_policy

    args = ["-m", "anyview", "train", "--policy", "dp", "--dataset", str(store), "--out", str(tmp_path / "run"),
            "--max-steps", "4", "batch_size=8", "log_every=2", "warmup_steps=2", "val_fraction=0"]  # fmt: skip
    args += [f"policy.{k}={json.dumps(v)}" for k, v in TINY_POLICY.items()] + ["policy.crop=null"]  # the preset's 56 px crop > 32
    r = launch(args, tmp_path)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert r.stdout.count("trained dp: 4 steps") == 2  # each rank returns the same result
    run = tmp_path / "run"
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["last.pt"]  # no stray temporaries
    recs = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [x["step"] for x in recs] == [2, 4]  # written once (by rank 0), not once per rank
    assert (run / "stats.json").exists() and (run / "config.yaml").exists() and (run / "loss_curve.png").exists()
    ck = load_checkpoint(run)
    assert ck["step"] == 4 and ck["world_size"] == 2 and len(ck["rng_ranks"]) == 2
    if (run / "tb").exists():  # tensorboard installed: rank 0's one event file
        assert len(list((run / "tb").glob("events.out.tfevents.*"))) == 1
    pol = load_policy(run)
    n = pol.config.n_obs  # the cpu preset's
    obs = {
        "rgb": torch.zeros(1, n, 3, 32, 32, dtype=torch.uint8),
        "depth": torch.ones(1, n, 1, 32, 32),
        "state": torch.tensor(pol.normalizer.lo["state"]).repeat(1, n, 1),
        "calib": torch.zeros(1, 7),
    }
    assert torch.isfinite(pol.predict_action(obs, generator=torch.Generator().manual_seed(0))).all()


# ---------------------------------------------------------------- the worker (one per rank)

_NOISE: dict[str, torch.Tensor] = {}


def _banked_loss(self, net_fn, x0, generator=None):
    """DiffusionObjective.loss with the noise and timestep of each sample of the global batch
    fixed in advance: a rank takes the rows of its own slice, the single process all of them."""
    from torch.nn.functional import mse_loss

    rows = _NOISE["rows"]
    noise, t = _NOISE["noise"][rows], _NOISE["t"][rows]
    assert noise.shape == x0.shape
    return mse_loss(net_fn(self.train_scheduler.add_noise(x0, noise, t), t), noise)


def _grads(policy) -> dict[str, torch.Tensor]:
    return {n: p.grad.detach().clone() for n, p in policy.named_parameters() if p.grad is not None}


def _worker_grad(out: Path) -> None:
    from anyview import distributed as D
    from anyview.data.dataset import Normalizer
    from anyview.policies import make_policy
    from anyview.policies.base import PolicyConfig
    from anyview.policies.objectives import DiffusionObjective
    from anyview.train import TrainingError, _batches, train, train_stage

    rank, local = D.rank(), GLOBAL_BATCH // D.world_size()
    ds = synthetic_samples()
    norm = Normalizer.fit({"state": np.zeros((2, 9)), "action": np.ones((2, 9))})
    torch.manual_seed(0)
    policy = make_policy(PolicyConfig.from_dict({**TINY_POLICY, "policy": "dp"}), norm)
    g = torch.Generator().manual_seed(7)
    _NOISE["noise"] = torch.randn(GLOBAL_BATCH, 8, 9, generator=g)
    _NOISE["t"] = torch.randint(0, 100, (GLOBAL_BATCH,), generator=g)
    DiffusionObjective.loss = _banked_loss
    if rank == 0:  # the single-process references, on the same initial weights
        ref = copy.deepcopy(policy)
        batch = next(iter(_batches(ds, GLOBAL_BATCH, 0, 0)))
        _NOISE["rows"] = slice(0, GLOBAL_BATCH)
        ref.compute_loss(batch).backward()
        torch.save(_grads(ref), out / "grad_ref.pt")
        ref.zero_grad(set_to_none=True)
        _NOISE["rows"] = slice(0, local)
        ref.compute_loss({k: v[:local] for k, v in batch.items()}).backward()
        torch.save(_grads(ref), out / "grad_half.pt")
    _NOISE["rows"] = slice(rank * local, (rank + 1) * local)
    got = {}
    train_stage(policy, ds, tiny(max_steps=1, ema=False), out / "grad_run", 1, progress=False,
                on_step=lambda step: got.update(_grads(policy)))  # fmt: skip
    torch.save(got, out / f"grad_rank{rank}.pt")

    # A NaN on rank 1 alone must stop rank 0 as well (no rank left waiting in a collective).
    calls = {"n": 0}

    def flaky(self, net_fn, x0, generator=None):
        calls["n"] += 1
        loss = _banked_loss(self, net_fn, x0, generator)
        return loss * float("nan") if rank == 1 and calls["n"] == 2 else loss

    DiffusionObjective.loss = flaky
    try:
        train_stage(policy, ds, tiny(), out / "nan_run", 1, progress=False)
        msg = "no error"
    except TrainingError as e:
        msg = str(e)
    (out / f"nan_rank{rank}.txt").write_text(msg)
    try:
        train("dp", out / "not_read.zarr", out / "odd", tiny(batch_size=7), progress=False)
        msg = "no error"
    except Exception as e:  # noqa: BLE001 (the file records what came)
        msg = f"{type(e).__name__}: {e}"
    (out / f"odd_rank{rank}.txt").write_text(msg)


def _worker_resume(out: Path, store: str) -> None:
    import anyview.train as T
    from anyview import distributed as D

    cfg = tiny()
    full = T.train("cal_dp", store, out / "full", cfg, progress=False)

    class Stop(Exception):
        pass

    real = T.train_stage

    def cut(*a, **kw):
        def stop(step):
            if step == 2:
                raise Stop

        if kw.get("desc", "").startswith("stage 2"):
            kw["on_step"] = stop
        return real(*a, **kw)

    T.train_stage = cut
    try:
        T.train("cal_dp", store, out / "cut", cfg, progress=False)
    except Stop:
        pass
    finally:
        T.train_stage = real
    D.barrier()
    cut_step = T.load_checkpoint(out / "cut/stage2/checkpoints/last.pt")["step"]
    D.barrier()  # everyone has read the cut checkpoint before the rerun overwrites it
    T.train("cal_dp", store, out / "cut", cfg, progress=False)
    if D.is_main():
        a, b = T.load_checkpoint(full["checkpoint"]), T.load_checkpoint(out / "cut")
        same = a["model"].keys() == b["model"].keys() and all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
        ranks = b["rng_ranks"]
        res = {"cut_step": cut_step, "stage2_steps": b["step"], "same_weights": same, "rng_ranks": len(ranks),
               "ranks_differ": not torch.equal(ranks[0]["torch"], ranks[1]["torch"])}  # fmt: skip
        (out / "resume.json").write_text(json.dumps(res))


if __name__ == "__main__":
    from anyview import distributed as D

    torch.set_num_threads(1)
    assert D.init_from_env() and D.world_size() == 2
    try:
        if sys.argv[1] == "grad":
            _worker_grad(Path(sys.argv[2]))
        else:
            _worker_resume(Path(sys.argv[2]), sys.argv[3])
    finally:
        D.cleanup()
    # Leave without the interpreter's teardown: one run (of ~10) aborted a rank with "terminate
    # called without an active exception", a libstdc++ message typical of threads (gloo's) still
    # joinable at teardown; the cause was not pinned down. The test checks the written files.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)
