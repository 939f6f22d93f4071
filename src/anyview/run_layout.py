"""Where a training run keeps its weights, and where the presets it starts from live: one place
for the trainer that reads them and the benchmark runner that checks them (this module imports
nothing heavy, so the runner need not import torch to ask)."""

from __future__ import annotations

from pathlib import Path

# A run folder's final weights, in the order they are preferred: Cal. DP's stage 2, then its
# stage 1 (a stage-2 run interrupted before its first checkpoint), then a one-stage run's, then
# a release folder's (`anyview release`: the EMA weights alone).
RUN_CHECKPOINTS = ("stage2/checkpoints/last.pt", "stage1/checkpoints/last.pt", "checkpoints/last.pt", "policy.pt")


CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"  # the repo's configs/ (editable install)


def preset_path(name: str) -> Path:
    """The YAML file of the training preset ``name`` (it may not exist)."""
    return CONFIG_DIR / f"{name}.yaml"


def run_checkpoint(run: str | Path) -> Path | None:
    """The checkpoint a run folder's weights are in, or None if it has none yet."""
    for rel in RUN_CHECKPOINTS:
        cand = Path(run) / rel
        if cand.exists():
            return cand
    return None
