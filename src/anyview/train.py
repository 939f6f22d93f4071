"""`anyview train`: fit a policy on a free-view store, checkpointed and exactly resumable.

One run folder holds ``config.yaml``, ``stats.json`` (the normaliser), ``metrics.jsonl`` /
``metrics.csv``, ``loss_curve.png`` and ``checkpoints/{last,step_N}.pt``. A checkpoint holds
the weights, the EMA weights, the optimiser, the learning-rate schedule, every RNG state and
the step, so a resumed run continues bit for bit where the last one stopped (the batch order
is a pure function of the seed and the epoch).

The Calibration policies train in two stages (paper §4.3): stage 1 fits the plain policy
(``RUN/stage1``), stage 2 copies it into the calibration network, freezes what the paper
freezes and trains the rest (``RUN/stage2``). ``--init`` starts from a trained stage 1.

Under ``torchrun --nproc_per_node N`` (WORLD_SIZE > 1) the policy trains data-parallel
(DistributedDataParallel; gloo on CPU, nccl with one GPU per rank). ``batch_size`` stays the
global batch: every rank walks the same batch order and takes its own contiguous slice of each
batch, so N processes step through exactly the batches one process would. Only rank 0 writes
files. The per-rank randomness (diffusion noise and timesteps, crop windows) is a stream of
its own per rank, fixed by (seed, rank): a run on N processes is reproducible, but its losses
are not bit-identical to the single-process run's. With the same noise the averaged gradient
equals the single-process gradient of the global batch (tests/test_ddp.py).
"""

from __future__ import annotations

import contextlib
import csv
import inspect
import json
import math
import os
import random
import re
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import torch
import yaml
from torch import nn
from tqdm import tqdm

from anyview import distributed as D
from anyview.config_types import check_types
from anyview.data.dataset import FreeViewDataset, Normalizer, split_episodes
from anyview.errors import BadConfigError, TrainingError
from anyview.policies.base import PolicyConfig

# Loading lives beside the policies (evaluation and serving need no trainer); re-exported here
# for the callers that knew it as anyview.train's.
from anyview.policies.loading import export_checkpoint, load_checkpoint, load_policy, save_checkpoint  # noqa: F401
from anyview.run_layout import CONFIG_DIR, preset_path

# The policies that take policy.privileged (the simulator's object poses in the state, rung 0 of
# the diagnostic ladder) and policy.encoder=none (no image encoder).
PRIVILEGED_POLICIES = ("dp", "fp")




@dataclass
class TrainConfig:
    """Everything a run needs besides the data; YAML presets set these, key=value overrides."""

    batch_size: int = 64
    lr: float = 5e-4  # paper: 5e-4
    weight_decay: float = 1e-6
    betas: tuple[float, float] = (0.95, 0.999)
    warmup_steps: int = 50
    epochs: int = 10  # stage 1 (or the only stage)
    stage2_epochs: int = 3  # calibration policies: stage 2
    max_steps: int | None = None  # stop each stage after this many steps (smoke runs)
    val_fraction: float = 0.1
    ema: bool = True
    checkpoint_every: int = 500  # steps between periodic checkpoints step_N.pt
    log_every: int = 20
    # Steps between writes of checkpoints/last.pt (None: every log_every steps), and at the last
    # step. A resume is exact from any step; this only sets how many steps a killed run repeats.
    last_every: int | None = None
    # "bf16": the loss and its backward under CPU/GPU autocast to bfloat16 (weights, optimiser
    # and EMA stay float32; the convolutions and matmuls run in bf16). "fp32": plain float32.
    precision: str = "fp32"
    # AdamW as one fused kernel over all parameters (torch's fused=True) instead of a loop over
    # tensors: faster, the same update up to float rounding.
    fused_adamw: bool = False
    # Gather the next batches in a background thread while the step runs (the same batches).
    prefetch: bool = False
    seed: int = 0
    threads: int | None = None  # torch CPU threads; None = torch's default
    # Train without the frames whose action repeats the previous one (the expert's settle waits;
    # see FreeViewDataset's drop_idle). Off by default: it changes what the policy imitates.
    drop_idle_frames: bool = False
    policy: PolicyConfig = field(default_factory=PolicyConfig)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["betas"] = list(self.betas)
        d["policy"] = self.policy.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        d = dict(d)
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise BadConfigError(f"unknown training config keys: {sorted(unknown)}")
        check_types(cls, {k: v for k, v in d.items() if k != "policy"})
        pol = PolicyConfig.from_dict(d.pop("policy", {}))
        if "betas" in d:
            d["betas"] = tuple(d["betas"])
        return cls(policy=pol, **d)


# Preset keys that are augmentation for action policies but break a policy's own contract: the
# estimator regresses the pose through the principal point, which a random crop moves.
_PRESET_KEYS_NOT_FOR = {"calib_est": ("crop",)}


def load_preset(name: str, policy: str | None = None) -> dict:
    """The preset's config dict; for ``policy``, without the preset keys that do not apply to it
    (dropped with a note; the same key set as an explicit override still reaches the policy's check)."""
    d = _read_preset(name)
    pol = d.get("policy") or {}
    for key in _PRESET_KEYS_NOT_FOR.get(policy or "", ()):
        if pol.get(key) is not None:
            if D.is_main():
                print(f"note: the {name} preset's policy.{key}={pol[key]} is off for {policy}", flush=True)
            pol[key] = None
    return d


def _read_preset(name: str, seen: tuple[str, ...] = ()) -> dict:
    """A preset file's dict; one with ``base: OTHER`` is OTHER's dict with its own keys on top
    (``policy`` merged key by key), so a variant preset states only what it changes."""
    if name in seen:
        raise BadConfigError(f"preset {name!r} is its own base ({' -> '.join((*seen, name))})")
    path = preset_path(name)
    if not path.exists():
        valid = sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))
        raise BadConfigError(f"unknown preset {name!r}; valid presets: {', '.join(valid)}")
    d = yaml.safe_load(path.read_text()) or {}
    base = d.pop("base", None)
    if base is None:
        return d
    merged = _read_preset(str(base), (*seen, name))
    policy = {**(merged.get("policy") or {}), **(d.pop("policy", None) or {})}
    return {**merged, **d, "policy": policy}


_FLOAT_RE = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def apply_overrides(d: dict, overrides: list[str]) -> dict:
    """``key=value`` and ``policy.key=value`` (YAML-parsed values) onto a config dict."""
    d = json.loads(json.dumps(d))
    for item in overrides:
        if "=" not in item:
            raise BadConfigError(f"override {item!r} is not key=value")
        key, raw = item.split("=", 1)
        value = yaml.safe_load(raw)
        if isinstance(value, str) and _FLOAT_RE.fullmatch(value):
            value = float(value)  # YAML 1.1 reads 1e-4 (no dot) as a string
        target = d
        parts = key.split(".")
        for p in parts[:-1]:
            target = target.setdefault(p, {})
        if parts[-1] not in target and not (len(parts) == 1 and parts[0] in {f.name for f in fields(TrainConfig)}) and parts[0] != "policy":
            raise BadConfigError(f"unknown config key {key!r}")
        target[parts[-1]] = value
    return d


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
            yield gather(idx)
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


PRECISIONS = ("fp32", "bf16")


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
    if cfg.precision not in PRECISIONS:
        raise BadConfigError(f"precision must be one of {', '.join(PRECISIONS)}, got {cfg.precision!r}")
    if cfg.last_every is not None and cfg.last_every < 1:
        raise BadConfigError(f"last_every must be >= 1 (or null: every log step), got {cfg.last_every}")
    opt = torch.optim.AdamW(params, lr=cfg.lr, betas=cfg.betas, weight_decay=cfg.weight_decay, fused=True if cfg.fused_adamw else None)
    steps_per_epoch = len(ds) // cfg.batch_size
    if steps_per_epoch == 0:
        raise BadConfigError(f"batch size {cfg.batch_size} is larger than the dataset ({len(ds)} samples)")
    total = epochs * steps_per_epoch if cfg.max_steps is None else min(cfg.max_steps, epochs * steps_per_epoch)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, _lr_lambda(cfg.warmup_steps, total))
    model = _loss_module(policy, dev)  # under DDP its construction copies rank 0's weights to all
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
                if step % cfg.checkpoint_every == 0:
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


def _datasets(
    dataset: str | Path, cfg: TrainConfig, task: str | None = None, canonical: bool = False, normalizer: Normalizer | None = None
):
    from anyview.data.store import open_store

    n = open_store(dataset)["meta/episode_ends"].shape[0]
    train_eps, val_eps = split_episodes(n, cfg.val_fraction, cfg.seed)
    p = cfg.policy
    ds = FreeViewDataset(
        dataset, episodes=train_eps, n_obs=p.n_obs, horizon=p.horizon, task=task, canonical=canonical, privileged=p.privileged,
        object_target=_object_heads(p), drop_idle=cfg.drop_idle_frames, normalizer=normalizer,
        demo_target=p.aux_demo_target if p.aux_demo_weight > 0 else None,
    )
    if ds.rgb.shape[1] != p.image_size:
        raise BadConfigError(f"{dataset} has {ds.rgb.shape[1]} px images; the policy expects image_size={p.image_size}")
    return ds, train_eps, val_eps


def _object_heads(p: PolicyConfig) -> bool:
    """Whether the policy trains a head on the objects' positions (its own or Cal. DP's twin's),
    so the dataset must carry them."""
    return p.aux_object_weight > 0 or p.cal_aux_weight > 0


AUX_POLICIES = ("dp", "cal_dp", "fp", "cal_fp", "pm_dp", "dp3")  # the policies with auxiliary heads on their images


def _image_head_missing(cfg: TrainConfig, policy_name: str) -> str | None:
    """Why the policy has no image features for an auxiliary head to read (None: it has)."""
    if policy_name not in AUX_POLICIES:
        return f"it applies to {', '.join(AUX_POLICIES)}, not {policy_name}"
    if cfg.policy.encoder == "none":
        return "the policy has no image encoder (encoder=none)"
    return None


def _head_off(cfg: TrainConfig, weight: str, why: str) -> TrainConfig:
    """``cfg`` with the head of ``policy.<weight>`` off, and a note saying why."""
    if D.is_main():
        print(f"note: policy.{weight}={getattr(cfg.policy, weight):g} is off for this run: {why}", flush=True)
    return replace(cfg, policy=replace(cfg.policy, **{weight: 0.0}))


def _aux_for(cfg: TrainConfig, policy_name: str, dataset: str | Path) -> TrainConfig:
    """The auxiliary heads where they apply. The cpu preset's head on the demonstrations' target
    (policy.aux_demo_weight) is off, with a note, for policies without an image head; so is the
    sim-only object head (policy.aux_object_weight), which a store without the simulator's
    object poses (a real recording) refuses."""
    from anyview.data.demo_targets import target_dim
    from anyview.data.store import has_object_state, open_store

    dw = cfg.policy.aux_demo_weight
    if dw < 0:
        raise BadConfigError(f"policy.aux_demo_weight must be >= 0, got {dw}")
    if dw > 0:
        dim = target_dim(cfg.policy.aux_demo_target)  # checks the spec before anything is read
        why = _image_head_missing(cfg, policy_name)
        cfg = _head_off(cfg, "aux_demo_weight", why) if why else replace(cfg, policy=replace(cfg.policy, aux_demo_dim=dim))
    w = cfg.policy.aux_object_weight
    if w < 0:
        raise BadConfigError(f"policy.aux_object_weight must be >= 0, got {w}")
    if cfg.policy.aux_objects not in ("all", "first"):
        raise BadConfigError(f"policy.aux_objects must be all or first, got {cfg.policy.aux_objects!r}")
    cw = cfg.policy.cal_aux_weight
    if cw < 0 or (cw > 0 and policy_name not in ("cal_dp", "cal_fp")):
        raise BadConfigError(f"policy.cal_aux_weight={cw:g}: it must be >= 0, and it is the twin's head of cal_dp / cal_fp")
    if cw > 0 and not has_object_state(open_store(dataset, check_values=False)):
        raise BadConfigError(f"policy.cal_aux_weight needs the simulator's object poses; {dataset} has no data/object_state")
    if w == 0:
        return cfg
    why = _image_head_missing(cfg, policy_name)
    if why is not None:
        return _head_off(cfg, "aux_object_weight", why)
    if not has_object_state(open_store(dataset, check_values=False)):
        # Asked for by name (no preset sets it): a refusal, not a quiet fallback.
        raise BadConfigError(
            f"policy.aux_object_weight={w:g} is the simulator-only object head, and {dataset} has no "
            "simulator object poses (data/object_state; a real recording or an older store): leave it at 0; "
            "the demonstrations' head (policy.aux_demo_weight) needs no simulator label"
        )
    return cfg


def _data_meta(dataset: str | Path) -> dict:
    """What the evaluator checks against: the task, the camera setup and every scene seed of
    the store (validation episodes included; evaluation seeds must avoid them all)."""
    from anyview.data.store import open_store

    root = open_store(dataset, check_values=False)
    attrs = dict(root.attrs)
    return {
        "dataset": str(dataset),
        "task": attrs.get("task"),
        "view_space": attrs.get("view_space"),
        "image_size": attrs.get("image_size"),
        "seeds": [int(s) for s in root["meta/seed"][:]],
    }


def _task_workspace(task: str | None, what: str, lo_key: str, hi_key: str):
    """The registered workspace box of the store's task, which fills ``what``'s unset box."""
    from anyview.sim.tasks import TASKS

    if task not in TASKS:
        raise BadConfigError(
            f"{what}: the store's task {task!r} has no registered workspace; "
            f"set {lo_key}=[x,y,z] and {hi_key}=[x,y,z] (robot base frame, metres)"
        )
    return TASKS[task].workspace


def _with_background_box(cfg: TrainConfig, policy_name: str, task: str | None) -> TrainConfig:
    """``cfg`` with the background-removal box set to the store's task workspace where it is
    unset (so the checkpoint alone carries it to evaluation), checked as the policy will check it."""
    from anyview.data.background import check_config

    p = cfg.policy
    if p.background_removal != "none" and (p.bg_box_lo is None or p.bg_box_hi is None):
        ws = _task_workspace(task, "background removal", "policy.bg_box_lo", "policy.bg_box_hi")
        p = replace(p, bg_box_lo=list(p.bg_box_lo or ws.lo), bg_box_hi=list(p.bg_box_hi or ws.hi))
        cfg = replace(cfg, policy=p)
    check_config(replace(p, policy=policy_name))
    return cfg


def _with_point_map_box(cfg: TrainConfig, policy_name: str, task: str | None) -> TrainConfig:
    """pm_dp (and Cal. DP with cal_input=lifted): ``cfg`` with the box that scales its point maps
    (policy.extra.pm_box_lo/hi) set to the store's task workspace where it is unset, so the
    checkpoint alone carries it."""
    lifted = policy_name in ("cal_dp", "cal_fp") and cfg.policy.cal_input == "lifted"
    if policy_name != "pm_dp" and not lifted:
        return cfg
    from anyview.nn.point_maps import with_box

    p = cfg.policy
    extra = dict(p.extra or {})
    if extra.get("pm_box_lo") is None or extra.get("pm_box_hi") is None:
        ws = _task_workspace(task, policy_name, "policy.extra.pm_box_lo", "policy.extra.pm_box_hi")
        cfg = replace(cfg, policy=replace(p, extra=with_box(extra, ws.lo, ws.hi)))
    return cfg


def train(
    policy_name: str,
    dataset: str | Path,
    out: str | Path,
    cfg: TrainConfig,
    init: str | Path | None = None,
    progress: bool = True,
) -> dict:
    """Train ``policy_name`` on ``dataset`` into the run folder ``out`` (resuming what is there).
    Under torchrun (WORLD_SIZE > 1) every process calls this and they train as one."""
    created = D.init_from_env()
    try:
        return _train(policy_name, dataset, out, cfg, init, progress)
    finally:
        if created:
            D.cleanup()


def _train(policy_name: str, dataset: str | Path, out: str | Path, cfg: TrainConfig, init, progress: bool) -> dict:
    from anyview.errors import UnknownNameError
    from anyview.policies import TRAINABLE, make_policy

    if policy_name not in TRAINABLE:
        raise UnknownNameError("policy", policy_name, TRAINABLE)
    from anyview.data.background import check_mode

    check_mode(cfg.policy.background_removal)  # before the store is even read
    allowed = " and ".join(PRIVILEGED_POLICIES)
    if cfg.policy.privileged and policy_name not in PRIVILEGED_POLICIES:
        raise BadConfigError(f"policy.privileged (the simulator's object poses in the state) is for {allowed}, not {policy_name}")
    if cfg.policy.encoder == "none" and policy_name not in PRIVILEGED_POLICIES:
        raise BadConfigError(f"policy.encoder=none (a state-only policy) is for {allowed}, not {policy_name}")
    cfg = _aux_for(cfg, policy_name, dataset)
    world, main = D.world_size(), D.is_main()
    local_batch_size(cfg.batch_size, world)
    # The ranks share the machine's cores: N processes of ``threads`` threads each would
    # oversubscribe them. Without ``threads``, torchrun's OMP_NUM_THREADS (1) applies, or else
    # an even share of the cores.
    if cfg.threads:
        torch.set_num_threads(max(1, cfg.threads // world))
    elif world > 1 and "OMP_NUM_THREADS" not in os.environ:
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // world))
    torch.manual_seed(cfg.seed)  # the same on every rank: the model is built identically everywhere
    np.random.seed(cfg.seed)
    random.seed(cfg.seed)
    out = Path(out)
    # Everything that can be refused is checked before the run folder is touched.
    if init is not None and policy_name not in ("cal_dp", "cal_fp"):
        raise BadConfigError(f"--init starts stage 2 of cal_dp / cal_fp; {policy_name} has no stage 2")
    init_ck = load_checkpoint(init) if init is not None else None
    base_name = "dp" if policy_name == "cal_dp" else "fp"
    if init_ck is not None and init_ck["policy_config"]["policy"] != base_name:
        raise TrainingError(f"--init {init} is a {init_ck['policy_config']['policy']} checkpoint; {policy_name} needs a trained {base_name}")
    # Stage 2 keeps its stage 1's normaliser: the frozen DP reads states and writes actions in the
    # units it was trained in, whichever store stage 2 trains on.
    init_norm = Normalizer.from_json(init_ck["normalizer"]) if init_ck is not None else None
    ds, train_eps, val_eps = _datasets(dataset, cfg, canonical=policy_name.startswith("stn_"), normalizer=init_norm)  # STN: canonical frames
    init_task = init_ck.get("data", {}).get("task") if init_ck is not None else None
    if init_task is not None and init_task != ds.task:
        raise BadConfigError(f"--init {init} was trained on task {init_task!r}; {dataset} holds {ds.task!r}")
    if cfg.policy.privileged:  # state = 9-D robot state + the store's K object-pose values
        cfg = replace(cfg, policy=replace(cfg.policy, state_dim=int(ds.state.shape[1])))
    if _object_heads(cfg.policy):  # the heads' width: 3 per object
        n = int(ds.object_cam.shape[1]) if cfg.policy.aux_objects == "all" else 3
        cfg = replace(cfg, policy=replace(cfg.policy, aux_object_dim=n))
    normalizer: Normalizer = ds.normalizer
    cfg = _with_background_box(cfg, policy_name, ds.task)
    cfg = _with_point_map_box(cfg, policy_name, ds.task)
    meta = {"dataset": str(dataset), "task": ds.task, "train_episodes": train_eps, "val_episodes": val_eps}
    data_meta = _data_meta(dataset)
    if init_ck is not None and "seeds" in init_ck.get("data", {}):
        # A stage 2 on other episodes than its stage 1's (cross-fitting) says how disjoint they are.
        meta["init_shared_seeds"] = len(set(init_ck["data"]["seeds"]) & set(data_meta["seeds"]))
    if main:
        out.mkdir(parents=True, exist_ok=True)
        normalizer.save(out / "stats.json")
        (out / "config.yaml").write_text(yaml.safe_dump({"policy_name": policy_name, **meta, **cfg.to_dict()}, sort_keys=False))

    cal = policy_name in ("cal_dp", "cal_fp")
    pcfg = PolicyConfig.from_dict({**cfg.policy.to_dict(), "policy": policy_name})
    if not cal or pcfg.cal_mode == "from_scratch":
        policy = make_policy(pcfg, normalizer)
        if cal:
            policy.start_stage2()  # from_scratch: the whole calibration policy, one stage
        r = train_stage(policy, ds, cfg, out, cfg.epochs, progress=progress, desc=policy_name, data_meta=data_meta)
        return {"run": str(out), **r}

    if init is None:
        base = make_policy(PolicyConfig.from_dict({**pcfg.to_dict(), "policy": base_name}), normalizer)
        train_stage(base, ds, cfg, out / "stage1", cfg.epochs, progress=progress, desc=f"stage 1 ({base_name})",
                    data_meta=data_meta, tb_dir=out / "tb" / "stage1")  # fmt: skip
        stage1 = base.state_dict()
    else:
        stage1 = init_ck["model"]
    policy = make_policy(pcfg, normalizer)
    policy.load_stage1(stage1)
    policy.start_stage2()
    r = train_stage(policy, ds, cfg, out / "stage2", cfg.stage2_epochs, params=policy.trainable_parameters(), progress=progress,
                    desc=f"stage 2 ({policy_name})", data_meta=data_meta, tb_dir=out / "tb" / "stage2")  # fmt: skip
    return {"run": str(out), **r}
