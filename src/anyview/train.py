"""`anyview train`: fit a policy on a free-view store, checkpointed and exactly resumable.

One run folder holds ``config.yaml``, ``stats.json`` (the normaliser), ``metrics.jsonl`` /
``metrics.csv``, ``loss_curve.png`` and ``checkpoints/{last,step_N}.pt``. A checkpoint holds
the weights, the EMA weights, the optimiser, the learning-rate schedule, every RNG state and
the step, so a resumed run continues bit for bit where the last one stopped (the batch order
is a pure function of the seed and the epoch).

The Calibration policies train in two stages (paper §4.3): stage 1 fits the plain policy
(``RUN/stage1``), stage 2 copies it into the calibration network, freezes what the paper
freezes and trains the rest (``RUN/stage2``). ``--init`` starts from a trained stage 1.
"""

from __future__ import annotations

import csv
import json
import math
import os
import random
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
import yaml
from tqdm import tqdm

from anyview.data.dataset import FreeViewDataset, Normalizer, split_episodes
from anyview.errors import AnyviewError, BadConfigError
from anyview.policies.base import PolicyConfig

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"  # the repo's configs/ (editable install)


class TrainingError(AnyviewError):
    """Training cannot go on (a NaN loss, a checkpoint that does not fit)."""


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
    checkpoint_every: int = 500  # steps between periodic checkpoints (``last`` every log step too)
    log_every: int = 20
    seed: int = 0
    threads: int | None = None  # torch CPU threads; None = torch's default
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
        pol = PolicyConfig.from_dict(d.pop("policy", {}))
        if "betas" in d:
            d["betas"] = tuple(d["betas"])
        return cls(policy=pol, **d)


def load_preset(name: str) -> dict:
    path = CONFIG_DIR / f"{name}.yaml"
    if not path.exists():
        valid = sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))
        raise BadConfigError(f"unknown preset {name!r}; valid presets: {', '.join(valid)}")
    return yaml.safe_load(path.read_text()) or {}


def apply_overrides(d: dict, overrides: list[str]) -> dict:
    """``key=value`` and ``policy.key=value`` (YAML-parsed values) onto a config dict."""
    d = json.loads(json.dumps(d))
    for item in overrides:
        if "=" not in item:
            raise BadConfigError(f"override {item!r} is not key=value")
        key, raw = item.split("=", 1)
        value = yaml.safe_load(raw)
        target = d
        parts = key.split(".")
        for p in parts[:-1]:
            target = target.setdefault(p, {})
        if parts[-1] not in target and not (len(parts) == 1 and parts[0] in {f.name for f in fields(TrainConfig)}) and parts[0] != "policy":
            raise BadConfigError(f"unknown config key {key!r}")
        target[parts[-1]] = value
    return d


# ---------------------------------------------------------------- checkpoints


def save_checkpoint(path: Path, state: dict) -> None:
    """Write atomically: a crash mid-write never replaces a good checkpoint."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    torch.save(state, tmp)
    tmp.replace(path)


def load_checkpoint(path: str | Path) -> dict:
    path = Path(path)
    if path.is_dir():  # a run folder: its stage 2, else stage 1, else its own last checkpoint
        for cand in (path / "stage2/checkpoints/last.pt", path / "stage1/checkpoints/last.pt", path / "checkpoints/last.pt"):
            if cand.exists():
                path = cand
                break
    if not path.is_file():
        raise TrainingError(f"no checkpoint at {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 (torch raises many kinds for a bad file)
        raise TrainingError(f"{path}: not a readable checkpoint ({type(e).__name__})") from None


def _rng_state() -> dict:
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}


def _set_rng_state(s: dict) -> None:
    torch.set_rng_state(s["torch"])
    np.random.set_state(s["numpy"])
    random.setstate(s["python"])


# ---------------------------------------------------------------- the loop


def _lr_lambda(warmup: int, total: int):
    def f(step: int) -> float:  # linear warm-up, then cosine decay (diffusion_policy's schedule)
        if step < warmup:
            return (step + 1) / warmup
        return 0.5 * (1 + math.cos(math.pi * min(1.0, (step - warmup) / max(1, total - warmup))))

    return f


def _batches(ds, batch_size: int, seed: int, epoch: int):
    """The epoch's batches, a pure function of (seed, epoch): resuming mid-epoch replays it."""
    g = torch.Generator().manual_seed(seed * 100003 + epoch)
    order = torch.randperm(len(ds), generator=g).tolist()
    for i in range(0, len(order) - batch_size + 1, batch_size):
        items = [ds[j] for j in order[i : i + batch_size]]
        yield {k: torch.stack([it[k] for it in items]) for k in items[0]}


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
) -> dict:
    """Train ``policy`` (its ``params`` only) for ``epochs`` on ``ds``; resumes from ``run``.
    ``on_step(step)`` is called after every optimiser step (hooks, tests). ``data_meta``
    (task, store seeds, ...) is kept in every checkpoint so the evaluator can check its seeds."""
    from anyview.nn.ema import EMA

    params = [p for p in (params if params is not None else policy.parameters()) if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=cfg.lr, betas=cfg.betas, weight_decay=cfg.weight_decay)
    steps_per_epoch = len(ds) // cfg.batch_size
    if steps_per_epoch == 0:
        raise BadConfigError(f"batch size {cfg.batch_size} is larger than the dataset ({len(ds)} samples)")
    total = epochs * steps_per_epoch if cfg.max_steps is None else min(cfg.max_steps, epochs * steps_per_epoch)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, _lr_lambda(cfg.warmup_steps, total))
    ema = EMA(policy) if cfg.ema else None
    step = 0
    ckdir = run / "checkpoints"
    last = ckdir / "last.pt"
    if resume and last.exists():
        ck = load_checkpoint(last)
        policy.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        sched.load_state_dict(ck["scheduler"])
        if ema is not None and ck.get("ema") is not None:
            ema.load_state_dict(ck["ema"])
        _set_rng_state(ck["rng"])
        step = ck["step"]
    run.mkdir(parents=True, exist_ok=True)

    def state() -> dict:
        return {
            "model": policy.state_dict(),
            "ema": ema.state_dict() if ema is not None else None,
            "optimizer": opt.state_dict(),
            "scheduler": sched.state_dict(),
            "rng": _rng_state(),
            "step": step,
            "config": cfg.to_dict(),
            "policy_config": policy.config.to_dict(),
            "normalizer": policy.normalizer.to_json(),
            "data": data_meta or {},
        }

    log = (run / "metrics.jsonl").open("a")
    policy.train()
    bar = tqdm(total=total, initial=step, desc=desc, unit="step", disable=not progress)
    losses: list[float] = []
    while step < total:
        epoch, skip = divmod(step, steps_per_epoch)
        for batch in _batches(ds, cfg.batch_size, cfg.seed, epoch):
            if skip:
                skip -= 1
                continue
            loss = policy.compute_loss(batch)
            if not torch.isfinite(loss):
                log.close()
                bar.close()
                raise TrainingError(
                    f"loss became {loss.item()} at step {step + 1}; stopped. The last good checkpoint is {last}"
                    + ("" if last.exists() else " (none written yet)")
                )
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            if ema is not None:
                ema.update(policy)
            step += 1
            losses.append(loss.item())
            bar.update(1)
            if step % cfg.log_every == 0 or step == total:
                rec = {"step": step, "epoch": epoch, "loss": float(np.mean(losses)), "lr": sched.get_last_lr()[0]}
                log.write(json.dumps(rec) + "\n")
                log.flush()
                bar.set_postfix(loss=f"{rec['loss']:.4f}")
                losses = []
                save_checkpoint(last, state())
            if step % cfg.checkpoint_every == 0:
                save_checkpoint(ckdir / f"step_{step}.pt", state())
            if on_step is not None:
                on_step(step)
            if step >= total:
                break
    bar.close()
    log.close()
    save_checkpoint(last, state())
    write_curves(run)
    return {"steps": step, "checkpoint": str(last)}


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


def _datasets(dataset: str | Path, cfg: TrainConfig, task: str | None = None):
    from anyview.data.store import open_store

    n = open_store(dataset)["meta/episode_ends"].shape[0]
    train_eps, val_eps = split_episodes(n, cfg.val_fraction, cfg.seed)
    p = cfg.policy
    ds = FreeViewDataset(dataset, episodes=train_eps, n_obs=p.n_obs, horizon=p.horizon, task=task)
    if ds.rgb.shape[1] != p.image_size:
        raise BadConfigError(f"{dataset} has {ds.rgb.shape[1]} px images; the policy expects image_size={p.image_size}")
    return ds, train_eps, val_eps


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


def train(
    policy_name: str,
    dataset: str | Path,
    out: str | Path,
    cfg: TrainConfig,
    init: str | Path | None = None,
    progress: bool = True,
) -> dict:
    """Train ``policy_name`` on ``dataset`` into the run folder ``out`` (resuming what is there)."""
    from anyview.policies import POLICIES, make_policy
    from anyview.errors import UnknownNameError

    if policy_name not in POLICIES:
        raise UnknownNameError("policy", policy_name, POLICIES)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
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
    ds, train_eps, val_eps = _datasets(dataset, cfg)
    out.mkdir(parents=True, exist_ok=True)
    normalizer: Normalizer = ds.normalizer
    normalizer.save(out / "stats.json")
    meta = {"dataset": str(dataset), "task": ds.task, "train_episodes": train_eps, "val_episodes": val_eps}
    data_meta = _data_meta(dataset)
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
        train_stage(base, ds, cfg, out / "stage1", cfg.epochs, progress=progress, desc=f"stage 1 ({base_name})", data_meta=data_meta)
        stage1 = base.state_dict()
    else:
        stage1 = init_ck["model"]
    policy = make_policy(pcfg, normalizer)
    policy.load_stage1(stage1)
    policy.start_stage2()
    r = train_stage(policy, ds, cfg, out / "stage2", cfg.stage2_epochs, params=policy.trainable_parameters(), progress=progress, desc=f"stage 2 ({policy_name})", data_meta=data_meta)
    return {"run": str(out), **r}


def load_policy(checkpoint: str | Path, use_ema: bool = True):
    """Rebuild a trained policy from a checkpoint (or run folder) alone."""
    from anyview.policies import make_policy

    ck = load_checkpoint(checkpoint)
    policy = make_policy(PolicyConfig.from_dict(ck["policy_config"]), Normalizer.from_json(ck["normalizer"]))
    policy.load_state_dict(ck["model"])
    if use_ema and ck.get("ema") is not None:
        from anyview.nn.ema import EMA

        ema = EMA(policy)
        ema.load_state_dict(ck["ema"])
        ema.copy_to(policy)
    policy.eval()
    return policy
