"""The faster step parts change no bit: the CPU crop equals the gather, the cached foreach EMA
equals a per-tensor lerp (frozen parameters and buffers copied, a requires_grad change seen)."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from anyview.nn.ema import EMA
from anyview.nn.encoders import crop_windows, gather_windows


@pytest.mark.parametrize("dtype", [torch.uint8, torch.float32])
def test_cpu_crop_is_the_gather(dtype):
    g = torch.Generator().manual_seed(0)
    x = (torch.rand(12, 4, 20, 24, generator=g) * 255).to(dtype)
    top = torch.randint(0, 20 - 13 + 1, (12,), generator=g)
    left = torch.randint(0, 24 - 15 + 1, (12,), generator=g)
    out = crop_windows(x, top, left, 13, 15)
    assert out.shape == (12, 4, 13, 15) and out.is_contiguous()
    assert torch.equal(out, gather_windows(x, top, left, 13, 15))
    assert torch.equal(out[5], x[5, :, top[5] : top[5] + 13, left[5] : left[5] + 15])
    empty = crop_windows(x[:0], top[:0], left[:0], 13, 15)
    assert empty.shape == (0, 4, 13, 15)


class Net(nn.Module):
    def __init__(self):
        super().__init__()
        self.a = nn.Linear(4, 8)
        self.frozen = nn.Linear(8, 8)
        self.frozen.requires_grad_(False)
        self.b = nn.Linear(8, 2)
        self.register_buffer("count", torch.zeros(()))


def reference_update(avg: nn.Module, model: nn.Module, decay: float) -> None:
    with torch.no_grad():
        ap = dict(avg.named_parameters())
        for name, p in model.named_parameters():
            if p.requires_grad:
                ap[name].lerp_(p.detach(), 1.0 - decay)
            else:
                ap[name].copy_(p)
        ab = dict(avg.named_buffers())
        for name, b in model.named_buffers():
            ab[name].copy_(b)


def nudge(model: nn.Module, step: int) -> None:
    g = torch.Generator().manual_seed(step)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn(p.shape, generator=g) * 0.1)
        model.count += 1


def test_cached_foreach_ema_is_the_per_tensor_lerp():
    torch.manual_seed(0)
    model = Net()
    ema = EMA(model, power=0.75)
    ref = copy.deepcopy(model)
    for step in range(12):
        if step == 6:  # stage 2 style: freeze one module, unfreeze another; the cache must follow
            model.a.requires_grad_(False)
            model.frozen.requires_grad_(True)
        nudge(model, step)
        decay = ema.get_decay(ema.optimization_step)
        ema.update(model)
        reference_update(ref, model, decay)
        for (name, got), want in zip(ema.averaged_model.state_dict().items(), ref.state_dict().values(), strict=True):
            assert torch.equal(got, want), (step, name)
    assert ema.averaged_model.count.item() == 12
    # the frozen module's average is a plain copy of the latest weights, not an average
    assert torch.equal(ema.averaged_model.a.weight, model.a.weight)


def test_ema_survives_a_reloaded_model_and_its_state_dict():
    model = Net()
    ema = EMA(model)
    nudge(model, 0)
    ema.update(model)
    other = EMA(Net())
    other.load_state_dict(ema.state_dict())
    model.load_state_dict(copy.deepcopy(model.state_dict()))  # in place: same Parameter objects
    nudge(model, 1)
    decay = ema.get_decay(ema.optimization_step)
    ema.update(model)
    other.update(model)
    assert ema.decay == decay == other.decay
    mine, theirs = ema.averaged_model.state_dict(), other.averaged_model.state_dict()
    for got, want in zip(mine.values(), theirs.values(), strict=True):
        assert torch.equal(got, want)
