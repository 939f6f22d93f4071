"""One training stage: the optimiser loop, its checkpoints and its exact resume.

A checkpoint holds the weights, the EMA weights, the optimiser, the learning-rate schedule,
every RNG state and the step; the batch order is a pure function of the seed and the epoch, so a
resumed stage continues bit for bit where the last one stopped. Under torchrun every rank runs
the loop on its slice of each global batch; rank 0 alone writes."""

from __future__ import annotations

import contextlib
import copy
import csv
import inspect
import json
import math
import random
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from anyview import distributed as D
from anyview.data.dataset import FreeViewDataset
from anyview.errors import BadConfigError, TrainingError
from anyview.policies.loading import load_checkpoint, save_checkpoint
from anyview.train.config import TrainConfig

# ---------------------------------------------------------------- RNG state (in every checkpoint)


def _rng_state(device: torch.device | None = None) -> dict:
    s = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}
    if device is not None and device.type == "cuda":  # noise drawn on a GPU comes from its own RNG
        s["cuda"] = torch.cuda.get_rng_state(device)
    return s


def _set_rng_state(s: dict, device: torch.device | None = None) -> None:
    torch.set_rng_state(s["torch"])
    np.random.set_state(s["numpy"])
    random.setstate(s["python"])
    if "cuda" in s and device is not None and device.type == "cuda":
        torch.cuda.set_rng_state(s["cuda"], device)


def _seed_rank(rank: int) -> None:
    """Give each rank its own random stream. The base is drawn from the rank's current stream,
    which at the start of a run is the same on every rank (same seed, same model construction),
    so every stream is fixed by (seed, rank)."""
    base = int(torch.randint(0, 2**31 - 1, (1,)))
    s = base + 1_000_003 * (rank + 1)
    torch.manual_seed(s)
    np.random.seed(s % 2**32)
    random.seed(s)


# ---------------------------------------------------------------- the loop


def _lr_lambda(warmup: int, total: int):
    def f(step: int) -> float:  # linear warm-up, then cosine decay (diffusion_policy's schedule)
        if step < warmup:
            return (step + 1) / warmup
        return 0.5 * (1 + math.cos(math.pi * min(1.0, (step - warmup) / max(1, total - warmup))))

    return f


def local_batch_size(batch_size: int, world: int) -> int:
    """Each rank's share of the global batch."""
    if batch_size % world:
        raise BadConfigError(f"batch_size {batch_size} does not divide over {world} processes; use a multiple of {world}")
    return batch_size // world


def _batches(ds, batch_size: int, seed: int, epoch: int, rank: int = 0, world: int = 1, start: int = 0):
    """The epoch's batches from the ``start``-th on, a pure function of (seed, epoch): resuming
    mid-epoch replays it. With ``world`` ranks each yields only its contiguous slice of every
    global batch of ``batch_size``, so the slices of all ranks put together are the batch."""
    g = torch.Generator().manual_seed(seed * 100003 + epoch)
    order = torch.randperm(len(ds), generator=g).tolist()
    local = local_batch_size(batch_size, world)
    gather = getattr(ds, "batch", None)  # FreeViewDataset gathers a batch at once; a list of samples stacks
    for i in range(start * batch_size, len(order) - batch_size + 1, batch_size):
        idx = order[i + rank * local : i + (rank + 1) * local]
        if gather is not None:
            yield gather(idx, epoch=epoch)
            continue
        items = [ds[j] for j in idx]
        yield {k: torch.stack([it[k] for it in items]) for k in items[0]}


def prefetch(batches, depth: int = 2):
    """``batches`` produced in a background thread, ``depth`` ahead of the consumer, in order.

    The reader's gathers (NumPy copies that release the GIL) then run on the core the training
    step leaves idle between its small ops, instead of in front of every step. The batches and
    their order are those of ``batches``; an error in the reader is raised in the consumer; a
    consumer that stops early (the last step falls mid-epoch) stops the thread."""
    import queue
    import threading

    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    done = object()

    def produce() -> None:
        try:
            for b in batches:
                while not stop.is_set():
                    try:
                        q.put(("ok", b), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            q.put(("ok", done))
        except BaseException as e:  # noqa: BLE001 (handed to the consumer, raised there)
            q.put(("error", e))

    thread = threading.Thread(target=produce, name="anyview-prefetch", daemon=True)
    thread.start()
    try:
        while True:
            kind, item = q.get()
            if kind == "error":
                raise item
            if item is done:
                return
            yield item
    finally:
        stop.set()
        while thread.is_alive():  # unblock a producer waiting on a full queue
            try:
                q.get_nowait()
            except queue.Empty:
                pass
            thread.join(timeout=0.05)


PRECISIONS = ("fp32", "bf16", "auto")


def native_bf16(device: torch.device) -> bool:
    """Whether ``device`` computes bfloat16 in hardware. A CPU without AVX-512 BF16 / AMX (an
    AVX2 EPYC, most laptops) emulates it: pm_dp's cpu_fast step measured 3.5 s in bf16 there
    against ~0.25 s in fp32 on the same AVX2 host, so bf16 is a speed lever only where it is native."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def resolve_precision(precision: str, device: torch.device) -> str:
    """``auto`` is bf16 where the device has it natively, else fp32 (train() records the result
    in the run's config.yaml). An explicit ``bf16`` on a device that emulates it is kept, with a
    printed note: it is exact but very slow."""
    if precision not in PRECISIONS:
        raise BadConfigError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    if precision == "bf16" and not native_bf16(device) and D.is_main():
        print(f"note: precision=bf16 on a {device.type} without native bfloat16 is emulated, many times slower "
              "than fp32 (precision=auto picks fp32 here)", flush=True)
    return precision


def autocast(device: torch.device, precision: str):
    """The context a training forward runs in: bf16 autocast, or nothing for fp32."""
    if precision == "bf16":
        return torch.autocast(device_type=device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


class _LossModule(nn.Module):
    """DDP synchronises through ``forward``; the policies train through ``compute_loss``."""

    def __init__(self, policy: nn.Module) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, batch: dict, generator: torch.Generator | None = None) -> torch.Tensor:
        if generator is None:  # compute_loss(batch) is the whole contract; generator is DP's extra
            return self.policy.compute_loss(batch)
        return self.policy.compute_loss(batch, generator=generator)


def _loss_module(policy: nn.Module, device: torch.device) -> nn.Module:
    module = _LossModule(policy)
    if not D.is_distributed():
        return module
    from torch.nn.parallel import DistributedDataParallel as DDP

    # DDP syncs only parameters that require grad, so stage 2's frozen ones are left out. Every
    # trainable parameter of every policy and cal_mode reaches the loss (checked), so no
    # find_unused_parameters pass. The buffers are constants (pixel scales): synced once at
    # construction, not before every forward (newer torch renamed the switch).
    sig = inspect.signature(DDP.__init__).parameters
    no_sync = {"forward_sync_buffers": False} if "forward_sync_buffers" in sig else {"broadcast_buffers": False}
    return DDP(
        module,
        device_ids=[device.index] if device.type == "cuda" else None,
        find_unused_parameters=False,
        **no_sync,
    )


def _tensorboard(path: Path):
    """A SummaryWriter, or None where tensorboard is not installed: it is optional."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except Exception:  # noqa: BLE001 (missing, or an install whose protobuf does not fit)
        return None
    return SummaryWriter(log_dir=str(path))


def _with_view_cache(policy, ds, cfg: TrainConfig, dev: torch.device):
    """``ds`` as it is, or a shallow copy carrying the policy's once-per-store views of its
    frames (``cfg.view_cache`` and a policy that draws them: pm_dp with a pm_view)."""
    draw = getattr(policy, "view_cache", None)
    if not cfg.view_cache or draw is None or not hasattr(ds, "attach_frames"):
        return ds
    t = time.perf_counter()
    with autocast(dev, cfg.precision):  # as the step draws them
        arrays = draw(ds)
    if not arrays:
        return ds
    if D.is_main():
        mb = sum(a.nbytes for a in arrays.values()) / 2**20
        print(f"note: drew the views of {len(ds.rgb)} frames once ({time.perf_counter() - t:.1f} s, {mb:.0f} MB)", flush=True)
    ds = copy.copy(ds)  # the caller's dataset stays as it was (another stage, another policy)
    ds.attach_frames(arrays)
    return ds


def planned_steps(samples: int, batch_size: int, epochs: int, max_steps: int | None) -> tuple[int, int]:
    """(steps per epoch, total steps) of a training over ``samples`` windows: whole batches per
    epoch, ``epochs`` of them, capped by ``max_steps``. The learning-rate schedule spans the total."""
    steps_per_epoch = samples // batch_size
    if steps_per_epoch == 0:
        raise BadConfigError(f"batch size {batch_size} is larger than the dataset ({samples} samples)")
    return steps_per_epoch, epochs * steps_per_epoch if max_steps is None else min(max_steps, epochs * steps_per_epoch)


def train_stage(
    policy,
    ds: FreeViewDataset,
    cfg: TrainConfig,
    run: Path,
    epochs: int,
    params=None,
    resume: bool = True,
    progress: bool = True,
    desc: str = "train",
    on_step=None,
    data_meta: dict | None = None,
    tb_dir: Path | None = None,
) -> dict:
    """Train ``policy`` (its ``params`` only) for ``epochs`` on ``ds``; resumes from ``run``.
    ``on_step(step)`` is called after every optimiser step (hooks, tests). ``data_meta``
    (task, store seeds, ...) is kept in every checkpoint so the evaluator can check its seeds.
    TensorBoard scalars go to ``tb_dir`` (default ``run/tb``) where tensorboard is installed.
    In a torchrun group every rank calls this; rank 0 alone writes."""
    from anyview.nn.ema import EMA

    rank, world, main = D.rank(), D.world_size(), D.is_main()
    local_batch_size(cfg.batch_size, world)
    dev = D.device()
    policy.to(dev)
    params = [p for p in (params if params is not None else policy.parameters()) if p.requires_grad]
    if cfg.precision not in ("fp32", "bf16"):  # train() resolves auto before the run folder records the config
        raise BadConfigError(f"precision must be fp32 or bf16 here (auto is resolved by train()), got {cfg.precision!r}")
    if cfg.last_every is not None and cfg.last_every < 1:
        raise BadConfigError(f"last_every must be >= 1 (or null: every log step), got {cfg.last_every}")
    if cfg.checkpoint_every < 0:
        raise BadConfigError(f"checkpoint_every must be >= 0 (0: no step_N.pt, last.pt alone), got {cfg.checkpoint_every}")
    opt = torch.optim.AdamW(params, lr=cfg.lr, betas=cfg.betas, weight_decay=cfg.weight_decay, fused=True if cfg.fused_adamw else None)
    steps_per_epoch, total = planned_steps(len(ds), cfg.batch_size, epochs, cfg.max_steps)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, _lr_lambda(cfg.warmup_steps, total))
    model = _loss_module(policy, dev)  # under DDP its construction copies rank 0's weights to all
    ds = _with_view_cache(policy, ds, cfg, dev)
    ema = EMA(policy) if cfg.ema and main else None  # only rank 0 saves it, so only rank 0 keeps it
    step = 0
    ckdir = run / "checkpoints"
    last = ckdir / "last.pt"
    D.barrier()  # every rank decides on resuming from the same files, whatever rank 0 just wrote
    if resume and last.exists():
        ck = load_checkpoint(last)
        policy.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        sched.load_state_dict(ck["scheduler"])
        if ema is not None and ck.get("ema") is not None:
            ema.load_state_dict(ck["ema"])
        ranks = ck.get("rng_ranks")
        if world > 1 and ranks is not None and len(ranks) == world:
            _set_rng_state(ranks[rank], dev)
        else:
            _set_rng_state(ck["rng"], dev)
            if world > 1:  # written by another number of processes: fresh per-rank streams
                _seed_rank(rank)
        step = ck["step"]
    elif world > 1:
        _seed_rank(rank)
    if main:
        run.mkdir(parents=True, exist_ok=True)

    def state(rngs: list[dict]) -> dict:
        s = {
            "model": policy.state_dict(),
            "ema": ema.state_dict() if ema is not None else None,
            "optimizer": opt.state_dict(),
            "scheduler": sched.state_dict(),
            "rng": rngs[0],
            "step": step,
            "world_size": world,
            "config": cfg.to_dict(),
            "policy_config": policy.config.to_dict(),
            "normalizer": policy.normalizer.to_json(),
            "data": data_meta or {},
        }
        if world > 1:
            s["rng_ranks"] = rngs  # each rank's stream, so that a resumed run repeats them all
        return s

    def checkpoint(path: Path) -> None:
        rngs = D.all_gather_object(_rng_state(dev))  # a collective: every rank, at the same steps
        if main:
            save_checkpoint(path, state(rngs))

    # A run starting from step 0 replaces whatever metrics a folder holds without weights (an
    # attempt killed before its first checkpoint, a published copy's restored metrics).
    if main and step > 0:
        _truncate_metrics(run / "metrics.jsonl", step)
    log = (run / "metrics.jsonl").open("a" if step > 0 else "w") if main else None
    tb = _tensorboard(tb_dir if tb_dir is not None else run / "tb") if main else None
    policy.train()
    bar = tqdm(total=total, initial=step, desc=desc, unit="step", disable=not (progress and main))
    losses: list[float] = []
    saved = None  # the step of the last checkpoint this call wrote
    try:
        while step < total:
            epoch, skip = divmod(step, steps_per_epoch)
            batches = _batches(ds, cfg.batch_size, cfg.seed, epoch, rank, world, start=skip)
            for batch in prefetch(batches) if cfg.prefetch else batches:
                if dev.type != "cpu":
                    batch = {k: v.to(dev, non_blocking=True) for k, v in batch.items()}
                if hasattr(policy, "set_progress"):  # schedules inside the loss (Cal. DP's noise curriculum)
                    policy.set_progress(step / total)
                with autocast(dev, cfg.precision):
                    loss = model(batch)
                # The mean over ranks, before backward: a NaN on any rank stops every rank here.
                mean = D.all_reduce_mean(loss.detach())
                if not torch.isfinite(mean):
                    raise TrainingError(
                        f"loss became {mean.item()} at step {step + 1}; stopped. The last good checkpoint is {last}"
                        + ("" if last.exists() else " (none written yet)")
                    )
                opt.zero_grad(set_to_none=True)
                loss.backward()  # under DDP: the gradient averaged over ranks
                opt.step()
                sched.step()
                if ema is not None:
                    ema.update(policy)
                step += 1
                losses.append(mean.item())
                bar.update(1)
                if step % cfg.log_every == 0 or step == total:
                    rec = {"step": step, "epoch": epoch, "loss": float(np.mean(losses)), "lr": sched.get_last_lr()[0]}
                    if log is not None:
                        log.write(json.dumps(rec) + "\n")
                        log.flush()
                    if tb is not None:
                        tb.add_scalar("train/loss", rec["loss"], step)
                        tb.add_scalar("train/lr", rec["lr"], step)
                    bar.set_postfix(loss=f"{rec['loss']:.4f}")
                    losses = []
                if step % (cfg.last_every or cfg.log_every) == 0 or step == total:
                    checkpoint(last)
                    saved = step
                if cfg.checkpoint_every and step % cfg.checkpoint_every == 0:
                    checkpoint(ckdir / f"step_{step}.pt")
                if on_step is not None:
                    on_step(step)
                if step >= total:
                    break
    finally:
        bar.close()
        if log is not None:
            log.close()
        if tb is not None:
            tb.close()
    if saved != step:  # the loop wrote the last step's checkpoint already, unless it ran no step
        checkpoint(last)
    if main:
        write_curves(run)
    D.barrier()  # what rank 0 wrote is there before any rank returns (a next stage, a caller's load)
    return {"steps": step, "checkpoint": str(last)}


def _truncate_metrics(path: Path, step: int) -> None:
    """Drop the records logged after ``step`` (the checkpoint a run resumes from): with
    ``last_every`` a killed run logged steps that it repeats after resuming, and its log must
    hold each step once."""
    if not path.exists():
        return
    lines = [line for line in path.read_text().splitlines() if line.strip()]
    keep = [line for line in lines if json.loads(line)["step"] <= step]
    if len(keep) != len(lines):
        path.write_text("".join(line + "\n" for line in keep))


def write_curves(run: Path) -> None:
    """metrics.csv and loss_curve.png from metrics.jsonl (rewritten, so resumed runs are whole)."""
    recs = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]
    if not recs:
        return
    with (run / "metrics.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(recs[0]))
        w.writeheader()
        w.writerows(recs)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([r["step"] for r in recs], [r["loss"] for r in recs])
    ax.set_xlabel("step")
    ax.set_ylabel("training loss")
    ax.set_yscale("log")
    ax.set_title(run.name)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(run / "loss_curve.png", dpi=110)
    plt.close(fig)
