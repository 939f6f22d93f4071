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

import os
import random
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
import yaml

from anyview import distributed as D
from anyview.data.dataset import Normalizer
from anyview.errors import BadConfigError, TrainingError
from anyview.policies.base import PolicyConfig

# Loading lives beside the policies (evaluation and serving need no trainer); re-exported here
# for the callers that knew it as anyview.train's.
from anyview.policies.loading import export_checkpoint, load_checkpoint, load_policy, save_checkpoint  # noqa: F401
from anyview.train.config import TrainConfig, apply_overrides, load_preset  # noqa: F401
from anyview.train.loop import (  # noqa: F401
    _batches,
    autocast,
    local_batch_size,
    prefetch,
    resolve_precision,
    train_stage,
    write_curves,
)
from anyview.train.store_config import (
    _aux_for,
    _data_meta,
    _datasets,
    _object_heads,
    _with_background_box,
    _with_point_map_box,
)

# The policies that take policy.privileged (the simulator's object poses in the state, rung 0 of
# the diagnostic ladder) and policy.encoder=none (no image encoder).
PRIVILEGED_POLICIES = ("dp", "fp")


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
    # config.yaml records the arithmetic the run used (bf16 or fp32), not "auto".
    resolved = resolve_precision(cfg.precision, D.device())
    if resolved != cfg.precision and D.is_main():
        print(f"note: precision=auto is {resolved} on this {D.device().type}", flush=True)
    cfg = replace(cfg, precision=resolved)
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
