"""1-D conditional U-Net (diffusion_policy style) split into encoder, decoder and final block.

The split exists for the Calibration Diffusion Policy (SPEC §7, paper §4): the twin U′ reuses
U's encoder, runs its own copy of U's decoder on the calibration sequence, and each of its
decoder-level outputs is added to the matching level of U's decoder before U's final block.

Shapes: ``sample`` is ``[B, T, input_dim]``; ``timestep`` is a scalar or ``[B]`` (int diffusion
steps or float flow times); ``global_cond`` is ``[B, global_cond_dim]``.

With ``down_dims = (d0, d1, d2)`` and ``T = 8`` the path is::

    down0: input->d0 @8  (skip0)  -> stride-2 conv -> 4
    down1: d0->d1    @4  (skip1)  -> stride-2 conv -> 2
    down2: d1->d2    @2  (skip2)
    mid:   d2->d2    @2
    up0:   [mid, skip2]   -> d1 @2 -> upsample -> 4   (level output 0: [B, d1, 4])
    up1:   [up0, skip1]   -> d0 @4 -> upsample -> 8   (level output 1: [B, d0, 8])
    up2:   [up1, skip0]   -> d0 @8                    (level output 2: [B, d0, 8])
    final: d0 -> input_dim @8

Unlike diffusion_policy (two up levels, first skip unused), the decoder has one level per down
level, since the paper's decoder has three levels whose outputs the twin feeds back.

FiLM cache: every FiLM layer is ``Linear(Mish(cat(step_emb, global_cond)))``, which splits
exactly into ``Mish(step_emb) @ W_s + Mish(global_cond) @ W_g + b``. The global half is most of
the work (the condition is ~1,600 wide) and does not change across the denoising steps of one
sample, so :meth:`ConditionalUnet1D.precompute_cond` computes it once; each step then costs one
small matmul per UNet part (all FiLM layers of the part at once). Results equal the plain path up
to float rounding.

Batch 1: closed-loop control predicts one observation at a time, where a UNet call is ~300 tiny
ops and fixed per-op costs dominate. Every conv then runs as two matmuls (:class:`Batch1Matmul`)
and the residual blocks call their convs without nn.Module's call machinery; training (batch > 1
or autograd) takes the native kernels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import Tensor, nn
from torch.nn import functional as F


@dataclass
class Encoded:
    """What the encoder hands to a decoder; a twin decoder consumes the same structure."""

    h: Tensor  # mid-block output, [B, down_dims[-1], T_last]
    skips: list[Tensor]  # one per down level, shallowest first
    step: Tensor  # step embedding [B, step_embed_dim]
    global_cond: Tensor  # [B, global_cond_dim]

    @property
    def cond(self) -> Tensor:
        """The plain FiLM condition [B, step_embed_dim + global_cond_dim]."""
        return torch.cat([self.step, self.global_cond], dim=-1)


class FilmCache:
    """The global-condition half of the FiLM layers of one UNet part, for one global condition.

    Build it with the part's ``precompute`` (``UnetEncoder`` / ``UnetDecoder``); it is only valid
    for that part's current weights and that ``global_cond``.
    """

    def __init__(self, blocks: list[ConditionalResidualBlock1D], global_cond: Tensor, step_dim: int) -> None:
        mish_g = F.mish(global_cond)  # once, not once per layer
        linears = [block.film[1] for block in blocks]
        # Column slices of the weights are strided views, which F.linear takes without a copy.
        self.global_part = torch.cat([F.linear(mish_g, lin.weight[:, step_dim:], lin.bias) for lin in linears], 1)
        self.step_weight_t = torch.cat([lin.weight[:, :step_dim] for lin in linears], 0).t()  # [step_dim, total]
        # Each layer's output is [scale, bias]: one split gives all halves, shaped [B, C, 1].
        self.halves = [lin.out_features // 2 for lin in linears for _ in range(2)]
        self.batch = global_cond.shape[0]

    def films(self, step: Tensor) -> list[tuple[Tensor, Tensor]]:
        """Per-layer FiLM (scale, bias), each [B, channels, 1], for step embeddings [B, step_dim]."""
        if step.shape[0] != self.batch:
            raise ValueError(f"FiLM cache built for batch {self.batch}, got step embeddings of batch {step.shape[0]}")
        out = torch.addmm(self.global_part, F.mish(step), self.step_weight_t).unsqueeze(-1).split(self.halves, dim=1)
        return list(zip(out[0::2], out[1::2]))


@dataclass
class UnetCondCache:
    """:meth:`ConditionalUnet1D.precompute_cond`'s result: one FilmCache per UNet part."""

    encoder: FilmCache
    decoder: FilmCache


class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        if dim % 2:
            raise ValueError(f"step embedding dim must be even, got {dim}")
        self.dim = dim

    def forward(self, t: Tensor) -> Tensor:
        half = self.dim // 2
        freqs = torch.exp(torch.arange(half, device=t.device, dtype=torch.float32) * (-math.log(10000.0) / (half - 1)))
        args = torch.outer(t.float(), freqs)
        return torch.cat([args.sin(), args.cos()], dim=-1)


class Batch1Matmul:
    """Mixin for ``nn.Conv1d`` / ``nn.ConvTranspose1d``: at batch 1 without autograd, two matmuls.

    At batch 1 (every closed-loop step of the evaluator) the native kernels of these tiny convs
    cost 20-120 us each, mostly fixed overhead, and a DDIM-10 prediction runs ~400 of them. A 1-D
    convolution is ``y = sum_j W_j x S_j``, with ``S_j`` the 0/1 matrix that moves input step
    ``i`` to output step ``o`` for tap ``j``; so one call is ``Z = x^T [W_0 ... W_k]`` (one matmul
    against the weight pre-arranged as [in, taps * out], the operand layout MKL runs fastest with
    a few rows) and ``y = Z^T S`` (a second, tiny matmul that also adds the bias). Taps that only
    ever meet padding are dropped from both. The arranged weight is cached; its key notices
    optimiser steps, EMA copies and ``load_state_dict`` (all in place, so they bump the version
    counter) and moves to another device. Exact up to float rounding (tests: 1e-5); 1.4-4x faster
    per conv, 2.4-2.7x per DDIM-10 prediction (``benchmarks/inference_speed.py``).
    """

    enabled: ClassVar[bool] = True  # False: the native kernels everywhere (benchmarks, tests)
    _plan_key: tuple | None = None
    _plan: tuple | None = None

    @staticmethod
    def _batch1_ok(x: Tensor) -> bool:
        return x.shape[0] == 1 and Batch1Matmul.enabled and not torch.is_grad_enabled()

    def _batch1(self, x: Tensor) -> Tensor:
        t_in = x.shape[-1]
        # _parameters, not self.weight: nn.Module's attribute fallback costs ~1 us a call here.
        w, b = self._parameters["weight"], self._parameters["bias"]
        try:
            key = (t_in, w.data_ptr(), w._version, -1 if b is None else b._version)
        except RuntimeError:  # weights made under inference_mode keep no version: never cache
            key = None
        if key is None or self._plan_key != key:
            self._plan = self._make_plan(t_in)
            self._plan_key = key
        wt, shift, bias = self._plan
        # Batched (bmm) forms keep the leading 1 without select / unsqueeze calls, which cost
        # as much as the arithmetic at this size.
        z = torch.bmm(x.mT, wt)  # [1, T_in, taps * out]
        if shift is None:  # a 1x1 convolution: no shifting to do
            return z.mT if bias is None else torch.add(z.mT, bias)
        zt = z.view(1, -1, self.out_channels).mT  # [1, out, T_in * taps]
        return torch.bmm(zt, shift) if bias is None else torch.baddbmm(bias, zt, shift)

    def _make_plan(self, t_in: int) -> tuple[Tensor, Tensor | None, Tensor | None]:
        if self.groups != 1 or self.dilation[0] != 1 or self.padding_mode != "zeros" or isinstance(self.padding, str):
            raise NotImplementedError("the batch-1 path covers groups=1, dilation=1, integer zero padding")
        k, s, p = self.kernel_size[0], self.stride[0], self.padding[0]
        transposed = isinstance(self, nn.ConvTranspose1d)
        if transposed:
            t_out = (t_in - 1) * s - 2 * p + k + self.output_padding[0]
            pairs = [(i, j, s * i + j - p) for i in range(t_in) for j in range(k)]
        else:
            t_out = (t_in + 2 * p - k) // s + 1
            pairs = [(s * o + j - p, j, o) for o in range(t_out) for j in range(k)]
        pairs = [(i, j, o) for i, j, o in pairs if 0 <= i < t_in and 0 <= o < t_out]
        taps = sorted({j for _, j, _ in pairs})
        w = self.weight.detach()
        # -> [in, taps, out]: Conv1d weights are [out, in, k], ConvTranspose1d ones [in, out, k].
        w = w[:, :, taps].permute(0, 2, 1) if transposed else w[:, :, taps].permute(1, 2, 0)
        wt = w.reshape(1, w.shape[0], -1).contiguous()  # [1, in, taps * out]
        bias = None if self.bias is None else self.bias.detach().view(1, -1, 1).clone()
        if k == 1 and s == 1 and p == 0:
            return wt, None, bias
        shift = torch.zeros(t_in, len(taps), t_out, dtype=wt.dtype, device=wt.device)
        for i, j, o in pairs:
            shift[i, taps.index(j), o] = 1.0
        return wt, shift.view(1, t_in * len(taps), t_out), bias


class Conv1d(Batch1Matmul, nn.Conv1d):
    """``nn.Conv1d`` (same parameters and state-dict keys) with the batch-1 matmul path."""

    def forward(self, x: Tensor) -> Tensor:
        return self._batch1(x) if self._batch1_ok(x) else super().forward(x)


class ConvTranspose1d(Batch1Matmul, nn.ConvTranspose1d):
    """``nn.ConvTranspose1d`` (same parameters and state-dict keys) with the batch-1 matmul path."""

    def forward(self, x: Tensor, output_size: list[int] | None = None) -> Tensor:
        if output_size is None and self._batch1_ok(x):
            return self._batch1(x)
        return super().forward(x, output_size)


class ShortConv1d(Conv1d):
    """A 'same'-padded stride-1 Conv1d that is also faster in training on the short deep levels.

    When the sequence is shorter than the kernel, taps farther than ``T - 1`` from the centre
    only ever see zero padding, so they are dropped (exact), and the rest runs as one unfold +
    matmul: at T = 2..4 that is 1.2-3x faster on 2 CPU cores than the native kernel. Longer
    sequences keep the native kernel, which wins there; batch 1 takes the matmul path.
    """

    def forward(self, x: Tensor) -> Tensor:
        t, k = x.shape[-1], self.kernel_size[0]
        if self._batch1_ok(x):
            return self._batch1(x)
        if t >= k:
            return nn.Conv1d.forward(self, x)
        half = min(k // 2, t - 1)
        b = x.shape[0]
        cols = F.pad(x, (half, half)).unfold(2, 2 * half + 1, 1)  # [B, C, T, taps]
        cols = cols.permute(0, 2, 1, 3).reshape(b * t, -1)
        w = self.weight[..., k // 2 - half : k // 2 + half + 1]
        out = torch.addmm(self.bias, cols, w.reshape(w.shape[0], -1).t())
        return out.view(b, t, -1).transpose(1, 2)


class Conv1dBlock(nn.Sequential):
    """Conv, GroupNorm, Mish. A Sequential for its state-dict keys (0.weight, 1.weight, ...)."""

    def __init__(self, in_ch: int, out_ch: int, kernel_size: int, n_groups: int) -> None:
        if kernel_size % 2 == 0:
            raise ValueError(f"kernel_size must be odd ('same' padding), got {kernel_size}")
        super().__init__(
            ShortConv1d(in_ch, out_ch, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, out_ch),
            nn.Mish(),
        )

    def forward(self, x: Tensor) -> Tensor:
        return _conv_norm_mish(self, x)


# At batch 1 a UNet call is ~300 tiny ops, and the Python around them (nn.Module.__call__,
# attribute lookups, F.group_norm's checks) cost ~30% of a residual block (measured). These two
# helpers let the UNet's own blocks skip that; anything else calls the modules as usual.
def _conv(conv: Batch1Matmul, x: Tensor) -> Tensor:
    """``conv(x)`` without the module-call machinery on the batch-1 path."""
    return conv._batch1(x) if conv._batch1_ok(x) else conv(x)


def _conv_norm_mish(block: Conv1dBlock, x: Tensor) -> Tensor:
    conv, norm, _ = block._modules.values()
    params = norm._parameters
    return F.mish(torch.group_norm(_conv(conv, x), norm.num_groups, params["weight"], params["bias"], norm.eps, False))


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks with FiLM (per-channel scale and bias from ``cond``) between them."""

    def __init__(self, in_ch: int, out_ch: int, cond_dim: int, kernel_size: int, n_groups: int) -> None:
        super().__init__()
        self.out_ch = out_ch
        self.block1 = Conv1dBlock(in_ch, out_ch, kernel_size, n_groups)
        self.block2 = Conv1dBlock(out_ch, out_ch, kernel_size, n_groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_ch))
        self.residual = Conv1d(in_ch, out_ch, 1) if in_ch != out_ch else nn.Identity()
        self._residual_conv = in_ch != out_ch

    def forward(self, x: Tensor, cond: Tensor) -> Tensor:
        return self.forward_film(x, self.split_film(self.film(cond)))

    @staticmethod
    def split_film(film: Tensor) -> tuple[Tensor, Tensor]:
        """A FiLM output [B, 2 * out_ch] as (scale, bias), each [B, out_ch, 1]."""
        scale, bias = film.unsqueeze(-1).chunk(2, dim=1)
        return scale, bias

    def forward_film(self, x: Tensor, film: tuple[Tensor, Tensor]) -> Tensor:
        """``film``: this layer's (scale, bias) (from :meth:`split_film` or a FilmCache)."""
        scale, bias = film
        out = torch.addcmul(bias, _conv_norm_mish(self.block1, x), scale)
        return _conv_norm_mish(self.block2, out) + (_conv(self.residual, x) if self._residual_conv else x)


class DownLevel(nn.Module):
    def __init__(
        self, in_ch: int, out_ch: int, cond_dim: int, kernel_size: int, n_groups: int, downsample: bool
    ) -> None:
        super().__init__()
        self.res1 = ConditionalResidualBlock1D(in_ch, out_ch, cond_dim, kernel_size, n_groups)
        self.res2 = ConditionalResidualBlock1D(out_ch, out_ch, cond_dim, kernel_size, n_groups)
        # padding=1 gives ceil(T/2), so odd lengths survive; the up path trims back exactly.
        self.down = Conv1d(out_ch, out_ch, 3, stride=2, padding=1) if downsample else nn.Identity()

    def forward(self, x: Tensor, films: list[tuple[Tensor, Tensor]]) -> tuple[Tensor, Tensor]:
        skip = self.res2.forward_film(self.res1.forward_film(x, films[0]), films[1])
        return self.down(skip), skip


class UpLevel(nn.Module):
    def __init__(self, in_ch: int, out_ch: int, cond_dim: int, kernel_size: int, n_groups: int, upsample: bool) -> None:
        super().__init__()
        self.res1 = ConditionalResidualBlock1D(in_ch, out_ch, cond_dim, kernel_size, n_groups)
        self.res2 = ConditionalResidualBlock1D(out_ch, out_ch, cond_dim, kernel_size, n_groups)
        self.up = ConvTranspose1d(out_ch, out_ch, 4, stride=2, padding=1) if upsample else None

    def forward(self, x: Tensor, skip: Tensor, films: list[tuple[Tensor, Tensor]], out_len: int) -> Tensor:
        x = self.res2.forward_film(self.res1.forward_film(torch.cat([x, skip], dim=1), films[0]), films[1])
        if self.up is not None:
            # The transposed conv doubles the length; trimming undoes ceil() from an odd downsample.
            x = self.up(x)[..., :out_len]
        return x


class UnetEncoder(nn.Module):
    """Step embedding, down path and mid blocks: the part U and U′ share (frozen in stage 2)."""

    def __init__(
        self,
        input_dim: int,
        global_cond_dim: int,
        step_embed_dim: int,
        down_dims: tuple[int, ...],
        kernel_size: int,
        n_groups: int,
    ) -> None:
        super().__init__()
        self.step_embed = nn.Sequential(
            SinusoidalPosEmb(step_embed_dim),
            nn.Linear(step_embed_dim, 4 * step_embed_dim),
            nn.Mish(),
            nn.Linear(4 * step_embed_dim, step_embed_dim),
        )
        cond_dim = step_embed_dim + global_cond_dim
        dims = (input_dim, *down_dims)
        self.down = nn.ModuleList(
            DownLevel(dims[i], dims[i + 1], cond_dim, kernel_size, n_groups, downsample=i < len(down_dims) - 1)
            for i in range(len(down_dims))
        )
        mid = down_dims[-1]
        self.mid = nn.ModuleList(
            ConditionalResidualBlock1D(mid, mid, cond_dim, kernel_size, n_groups) for _ in range(2)
        )
        self.step_dim = step_embed_dim

    def blocks(self) -> list[ConditionalResidualBlock1D]:
        """The FiLM blocks in the order :meth:`forward` uses them."""
        return [b for level in self.down for b in (level.res1, level.res2)] + list(self.mid)

    def precompute(self, global_cond: Tensor) -> FilmCache:
        return FilmCache(self.blocks(), global_cond, self.step_dim)

    def forward(
        self, sample: Tensor, timestep: Tensor | float, global_cond: Tensor, cache: FilmCache | None = None
    ) -> Encoded:
        batch = sample.shape[0]
        t = torch.as_tensor(timestep, device=sample.device)
        t = t.reshape(-1).expand(batch) if t.numel() == 1 else t.reshape(batch)
        enc = Encoded(h=sample, skips=[], step=self.step_embed(t), global_cond=global_cond)
        films = _films(self.blocks(), enc, cache)
        x = sample.transpose(1, 2)  # convs want [B, C, T]
        for i, level in enumerate(self.down):
            x, skip = level(x, films[2 * i : 2 * i + 2])
            enc.skips.append(skip)
        for i, block in enumerate(self.mid):
            x = block.forward_film(x, films[2 * len(self.down) + i])
        enc.h = x
        return enc


def _films(
    blocks: list[ConditionalResidualBlock1D], enc: Encoded, cache: FilmCache | None
) -> list[tuple[Tensor, Tensor]]:
    if cache is not None:
        return cache.films(enc.step)
    cond = enc.cond
    return [block.split_film(block.film(cond)) for block in blocks]


class UnetDecoder(nn.Module):
    """The up path; a ``copy.deepcopy`` of it is a ready twin decoder for the Calibration DP."""

    def __init__(self, cond_dim: int, down_dims: tuple[int, ...], kernel_size: int, n_groups: int) -> None:
        super().__init__()
        n = len(down_dims)
        rev = down_dims[::-1]
        # Level i sees the previous output (rev[i] channels; the mid output for i=0) and skip rev[i];
        # it narrows to the next shallower width, the last level staying at down_dims[0].
        out_dims = [*rev[1:], down_dims[0]]
        self.up = nn.ModuleList(
            UpLevel(2 * rev[i], out_dims[i], cond_dim, kernel_size, n_groups, upsample=i < n - 1) for i in range(n)
        )

    def blocks(self) -> list[ConditionalResidualBlock1D]:
        """The FiLM blocks in the order :meth:`forward` uses them."""
        return [b for level in self.up for b in (level.res1, level.res2)]

    def precompute(self, global_cond: Tensor) -> FilmCache:
        # The decoder is built from the total FiLM width only; the step part is what remains.
        step_dim = self.up[0].res1.film[1].in_features - global_cond.shape[-1]
        return FilmCache(self.blocks(), global_cond, step_dim)

    def forward(
        self,
        enc: Encoded,
        residuals: list[Tensor] | None = None,
        return_levels: bool = False,
        cache: FilmCache | None = None,
    ) -> Tensor | tuple[Tensor, list[Tensor]]:
        """``cache``: this decoder's own :meth:`precompute` of ``enc.global_cond`` (a twin has its own)."""
        if residuals is not None and len(residuals) != len(self.up):
            raise ValueError(f"expected {len(self.up)} residuals, got {len(residuals)}")
        films = _films(self.blocks(), enc, cache)
        skips = enc.skips[::-1]
        x = enc.h
        levels = []
        for i, level in enumerate(self.up):
            out_len = skips[i + 1].shape[-1] if i + 1 < len(skips) else skips[i].shape[-1]
            x = level(x, skips[i], films[2 * i : 2 * i + 2], out_len)
            if residuals is not None:
                x = x + residuals[i]
            levels.append(x)
        return (x, levels) if return_levels else x


class ConditionalUnet1D(nn.Module):
    def __init__(
        self,
        input_dim: int,
        global_cond_dim: int,
        diffusion_step_embed_dim: int = 128,
        down_dims: tuple[int, ...] = (256, 512, 1024),
        kernel_size: int = 5,
        n_groups: int = 8,
    ) -> None:
        super().__init__()
        down_dims = tuple(down_dims)
        cond_dim = diffusion_step_embed_dim + global_cond_dim
        self.encoder_modules = UnetEncoder(
            input_dim, global_cond_dim, diffusion_step_embed_dim, down_dims, kernel_size, n_groups
        )
        self.decoder_modules = UnetDecoder(cond_dim, down_dims, kernel_size, n_groups)
        self.final_modules = nn.Sequential(
            Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups),
            Conv1d(down_dims[0], input_dim, 1),
        )

    def precompute_cond(self, global_cond: Tensor) -> UnetCondCache:
        """FiLM caches of encoder and decoder for ``global_cond``: pass the result as ``cache`` to
        :meth:`encode` / :meth:`decode` / :meth:`forward` for every denoising step of that
        condition. Build it again after the weights change (e.g. per training step)."""
        return UnetCondCache(self.encoder_modules.precompute(global_cond), self.decoder_modules.precompute(global_cond))

    def encode(
        self, sample: Tensor, timestep: Tensor | float, global_cond: Tensor, cache: UnetCondCache | None = None
    ) -> Encoded:
        return self.encoder_modules(sample, timestep, global_cond, None if cache is None else cache.encoder)

    def decode(
        self,
        enc: Encoded,
        residuals: list[Tensor] | None = None,
        return_levels: bool = False,
        cache: UnetCondCache | None = None,
    ) -> Tensor | tuple[Tensor, list[Tensor]]:
        """Up path; ``residuals[i]`` is added to level i's output (the twin's level outputs)."""
        return self.decoder_modules(enc, residuals, return_levels, None if cache is None else cache.decoder)

    def final(self, h: Tensor) -> Tensor:
        """``[B, down_dims[0], T]`` decoder output -> ``[B, T, input_dim]``."""
        return self.final_modules(h).transpose(1, 2)

    def forward(
        self, sample: Tensor, timestep: Tensor | float, global_cond: Tensor, cache: UnetCondCache | None = None
    ) -> Tensor:
        return self.final(self.decode(self.encode(sample, timestep, global_cond, cache), cache=cache))
