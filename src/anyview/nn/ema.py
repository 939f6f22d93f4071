"""Exponential moving average of a model's weights, with diffusion_policy's warm-up schedule.

The decay after ``step`` optimisation steps is ``1 - (1 + step / inv_gamma) ** -power``, clamped
to ``[min_decay, max_decay]``: early on the average follows the model closely (random initial
weights are forgotten fast), later it averages over ever longer windows. With diffusion_policy's
defaults (inv_gamma 1, power 2/3, max 0.9999) the decay is 0.99 near step 1,000 and reaches the
cap near step 1,000,000.
"""

from __future__ import annotations

import copy
from typing import Any

import torch
from torch import nn


class EMA:
    def __init__(
        self,
        model: nn.Module,
        update_after_step: int = 0,
        inv_gamma: float = 1.0,
        power: float = 2.0 / 3.0,
        min_decay: float = 0.0,
        max_decay: float = 0.9999,
    ):
        self.averaged_model = copy.deepcopy(model)
        self.averaged_model.eval()
        self.averaged_model.requires_grad_(False)
        self.update_after_step = int(update_after_step)
        self.inv_gamma = float(inv_gamma)
        self.power = float(power)
        self.min_decay = float(min_decay)
        self.max_decay = float(max_decay)
        self.optimization_step = 0
        self.decay = 0.0
        self._pair_cache: tuple | None = None  # see _pairs

    def get_decay(self, optimization_step: int) -> float:
        # diffusion_policy counts from update_after_step + 1, so the first updates copy outright.
        step = max(0, optimization_step - self.update_after_step - 1)
        if step <= 0:
            return 0.0
        value = 1.0 - (1.0 + step / self.inv_gamma) ** -self.power
        return max(self.min_decay, min(value, self.max_decay))

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        """Fold the model's current weights into the average; call once per optimiser step."""
        self.decay = self.get_decay(self.optimization_step)
        averaged, sources, cast, copied = self._pairs(model)
        # One foreach call instead of a Python loop over hundreds of tensors: the same lerp per
        # element, bit for bit.
        if averaged:
            torch._foreach_lerp_(averaged, sources, 1.0 - self.decay)
        for avg, p in cast:  # a model cast to another dtype than its average's
            avg.lerp_(p.detach().to(avg.dtype), 1.0 - self.decay)
        for avg, src in copied:
            avg.copy_(src)
        self.optimization_step += 1

    def _pairs(self, model: nn.Module) -> tuple[list, list, list, list]:
        """For ``model``: the averaged parameters and their sources (same dtype), the (average,
        parameter) pairs of another dtype, and the (average, source) pairs that are copied as
        they are; rebuilt whenever its parameters, buffers, their dtypes or requires_grad flags
        change."""
        params = list(model.named_parameters())
        buffers = list(model.named_buffers())
        key = (id(model), tuple((id(p), p.requires_grad, p.dtype) for _, p in params), tuple(id(b) for _, b in buffers))
        if self._pair_cache is not None and self._pair_cache[0] == key:
            return self._pair_cache[1]
        avg_params = dict(self.averaged_model.named_parameters())
        avg_buffers = dict(self.averaged_model.named_buffers())
        averaged, sources, cast, copied = [], [], [], []
        for name, p in params:
            avg = avg_params[name]
            if not p.requires_grad:
                # Frozen parameters (e.g. Cal. DP's shared encoder in stage 2) are copied, not
                # averaged, so that the average never mixes in stale values of something that is
                # not training.
                copied.append((avg, p))
            elif p.dtype != avg.dtype:
                cast.append((avg, p))
            else:
                averaged.append(avg)
                sources.append(p)  # the Parameter itself, so a later .to() is seen
        # Buffers (GroupNorm has none; anything else, e.g. step counters or norm stats) are not
        # weights to average: take the latest as they are.
        copied += [(avg_buffers[name], b) for name, b in buffers]
        self._pair_cache = (key, (averaged, sources, cast, copied))
        return self._pair_cache[1]

    @torch.no_grad()
    def copy_to(self, model: nn.Module) -> None:
        """Overwrite ``model``'s parameters and buffers with the averaged ones."""
        src = dict(self.averaged_model.named_parameters())
        src.update(self.averaged_model.named_buffers())
        for name, t in list(model.named_parameters()) + list(model.named_buffers()):
            t.copy_(src[name])

    def state_dict(self) -> dict[str, Any]:
        return {
            "averaged_model": self.averaged_model.state_dict(),
            "optimization_step": self.optimization_step,
            "decay": self.decay,
            "config": {
                "update_after_step": self.update_after_step,
                "inv_gamma": self.inv_gamma,
                "power": self.power,
                "min_decay": self.min_decay,
                "max_decay": self.max_decay,
            },
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.averaged_model.load_state_dict(state["averaged_model"])
        self.optimization_step = int(state["optimization_step"])
        self.decay = float(state["decay"])
        for key, value in state.get("config", {}).items():
            setattr(self, key, type(getattr(self, key))(value))

    def to(self, device: torch.device | str) -> EMA:
        self.averaged_model.to(device)
        return self
