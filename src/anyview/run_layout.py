"""Where a training run keeps its weights: one list for the trainer that loads them and the
benchmark runner that checks for them (this module imports nothing heavy, so the runner need
not import torch to ask)."""

from __future__ import annotations

from pathlib import Path

# A run folder's final weights, in the order they are preferred: Cal. DP's stage 2, then its
# stage 1 (a stage-2 run interrupted before its first checkpoint), then a one-stage run's.
RUN_CHECKPOINTS = ("stage2/checkpoints/last.pt", "stage1/checkpoints/last.pt", "checkpoints/last.pt")


def run_checkpoint(run: str | Path) -> Path | None:
    """The checkpoint a run folder's weights are in, or None if it has none yet."""
    for rel in RUN_CHECKPOINTS:
        cand = Path(run) / rel
        if cand.exists():
            return cand
    return None
