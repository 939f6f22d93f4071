"""Multi-process training under ``torchrun``: the process group, rank, world size, collectives.

torchrun gives every process RANK, LOCAL_RANK, WORLD_SIZE, MASTER_ADDR and MASTER_PORT. With
WORLD_SIZE > 1, :func:`init_from_env` joins the group: nccl when CUDA is available (one GPU per
local rank), gloo on CPU. Every other helper works in a single process too (rank 0 of 1, the
collectives do nothing), so the trainer calls them without asking which case it is in.
"""

from __future__ import annotations

import os
from typing import Any

import torch
import torch.distributed as dist


def env_world_size() -> int:
    """The world size torchrun announced (1 without torchrun), before any group exists."""
    return int(os.environ.get("WORLD_SIZE", "1"))


def init_from_env() -> bool:
    """Join the process group torchrun describes. True only if this call created it, so that
    the caller knows to :func:`cleanup`; a group someone else set up is left to them."""
    if env_world_size() <= 1 or (dist.is_available() and dist.is_initialized()):
        return False
    if not dist.is_available():
        raise RuntimeError("WORLD_SIZE > 1 but this torch build has no torch.distributed")
    if torch.cuda.is_available():
        # Before the group exists: nccl's collectives run on the current device.
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
        backend = "nccl"
    else:
        backend = "gloo"
    dist.init_process_group(backend=backend)  # env:// reads RANK, WORLD_SIZE, MASTER_*
    return True


def cleanup() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def is_distributed() -> bool:
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def rank() -> int:
    return dist.get_rank() if is_distributed() else 0


def world_size() -> int:
    return dist.get_world_size() if is_distributed() else 1


def is_main() -> bool:
    """Rank 0: the one process that writes files and shows progress."""
    return rank() == 0


def _nccl() -> bool:
    return is_distributed() and dist.get_backend() == "nccl"


def local_rank() -> int:
    return int(os.environ.get("LOCAL_RANK", "0")) if is_distributed() else 0


def device() -> torch.device:
    """Where this rank trains: its own GPU under nccl, else the CPU (single-process training
    stays on the CPU, as it always has)."""
    return torch.device("cuda", local_rank()) if _nccl() else torch.device("cpu")


def barrier() -> None:
    if is_distributed():
        # nccl wants to know the device, or it guesses (and warns).
        dist.barrier(device_ids=[local_rank()] if _nccl() else None)


def all_reduce_mean(t: torch.Tensor) -> torch.Tensor:
    """The mean of ``t`` over ranks, as a new tensor (``t`` itself is left alone)."""
    if not is_distributed():
        return t
    out = t.detach().clone()
    dist.all_reduce(out, op=dist.ReduceOp.SUM)
    return out / dist.get_world_size()


def all_gather_object(obj: Any) -> list[Any]:
    """Every rank's ``obj`` (picklable), in rank order; ``[obj]`` in a single process."""
    if not is_distributed():
        return [obj]
    out: list[Any] = [None] * dist.get_world_size()
    dist.all_gather_object(out, obj)
    return out
