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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn


@dataclass
class Encoded:
    """What the encoder hands to a decoder; a twin decoder consumes the same structure."""

    h: Tensor  # mid-block output, [B, down_dims[-1], T_last]
    skips: list[Tensor]  # one per down level, shallowest first
    cond: Tensor  # FiLM condition [B, step_embed_dim + global_cond_dim]


class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        if dim % 2:
            raise ValueError(f"step embedding dim must be even, got {dim}")
        self.dim = dim

    def forward(self, t: Tensor) -> Tensor:
        half = self.dim // 2
        freqs = torch.exp(torch.arange(half, device=t.device, dtype=torch.float32) * (-math.log(10000.0) / (half - 1)))
        args = t.float()[:, None] * freqs[None, :]
        return torch.cat([args.sin(), args.cos()], dim=-1)


class Conv1dBlock(nn.Sequential):
    def __init__(self, in_ch: int, out_ch: int, kernel_size: int, n_groups: int) -> None:
        super().__init__(
            nn.Conv1d(in_ch, out_ch, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, out_ch),
            nn.Mish(),
        )


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks with FiLM (per-channel scale and bias from ``cond``) between them."""

    def __init__(self, in_ch: int, out_ch: int, cond_dim: int, kernel_size: int, n_groups: int) -> None:
        super().__init__()
        self.out_ch = out_ch
        self.block1 = Conv1dBlock(in_ch, out_ch, kernel_size, n_groups)
        self.block2 = Conv1dBlock(out_ch, out_ch, kernel_size, n_groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_ch))
        self.residual = nn.Conv1d(in_ch, out_ch, 1) if in_ch != out_ch else nn.Identity()

    def forward(self, x: Tensor, cond: Tensor) -> Tensor:
        scale, bias = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        out = self.block1(x) * scale + bias
        return self.block2(out) + self.residual(x)


class DownLevel(nn.Module):
    def __init__(
        self, in_ch: int, out_ch: int, cond_dim: int, kernel_size: int, n_groups: int, downsample: bool
    ) -> None:
        super().__init__()
        self.res1 = ConditionalResidualBlock1D(in_ch, out_ch, cond_dim, kernel_size, n_groups)
        self.res2 = ConditionalResidualBlock1D(out_ch, out_ch, cond_dim, kernel_size, n_groups)
        # padding=1 gives ceil(T/2), so odd lengths survive; the up path trims back exactly.
        self.down = nn.Conv1d(out_ch, out_ch, 3, stride=2, padding=1) if downsample else nn.Identity()

    def forward(self, x: Tensor, cond: Tensor) -> tuple[Tensor, Tensor]:
        skip = self.res2(self.res1(x, cond), cond)
        return self.down(skip), skip


class UpLevel(nn.Module):
    def __init__(self, in_ch: int, out_ch: int, cond_dim: int, kernel_size: int, n_groups: int, upsample: bool) -> None:
        super().__init__()
        self.res1 = ConditionalResidualBlock1D(in_ch, out_ch, cond_dim, kernel_size, n_groups)
        self.res2 = ConditionalResidualBlock1D(out_ch, out_ch, cond_dim, kernel_size, n_groups)
        self.up = nn.ConvTranspose1d(out_ch, out_ch, 4, stride=2, padding=1) if upsample else None

    def forward(self, x: Tensor, skip: Tensor, cond: Tensor, out_len: int) -> Tensor:
        x = self.res2(self.res1(torch.cat([x, skip], dim=1), cond), cond)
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

    def forward(self, sample: Tensor, timestep: Tensor | float, global_cond: Tensor) -> Encoded:
        batch = sample.shape[0]
        t = torch.as_tensor(timestep, device=sample.device)
        t = t.reshape(-1).expand(batch) if t.numel() == 1 else t.reshape(batch)
        cond = torch.cat([self.step_embed(t), global_cond], dim=-1)
        x = sample.transpose(1, 2)  # convs want [B, C, T]
        skips = []
        for level in self.down:
            x, skip = level(x, cond)
            skips.append(skip)
        for block in self.mid:
            x = block(x, cond)
        return Encoded(h=x, skips=skips, cond=cond)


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

    def forward(
        self, enc: Encoded, residuals: list[Tensor] | None = None, return_levels: bool = False
    ) -> Tensor | tuple[Tensor, list[Tensor]]:
        if residuals is not None and len(residuals) != len(self.up):
            raise ValueError(f"expected {len(self.up)} residuals, got {len(residuals)}")
        skips = enc.skips[::-1]
        x = enc.h
        levels = []
        for i, level in enumerate(self.up):
            out_len = skips[i + 1].shape[-1] if i + 1 < len(skips) else skips[i].shape[-1]
            x = level(x, skips[i], enc.cond, out_len)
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
            nn.Conv1d(down_dims[0], input_dim, 1),
        )

    def encode(self, sample: Tensor, timestep: Tensor | float, global_cond: Tensor) -> Encoded:
        return self.encoder_modules(sample, timestep, global_cond)

    def decode(
        self, enc: Encoded, residuals: list[Tensor] | None = None, return_levels: bool = False
    ) -> Tensor | tuple[Tensor, list[Tensor]]:
        """Up path; ``residuals[i]`` is added to level i's output (the twin's level outputs)."""
        return self.decoder_modules(enc, residuals, return_levels)

    def final(self, h: Tensor) -> Tensor:
        """``[B, down_dims[0], T]`` decoder output -> ``[B, T, input_dim]``."""
        return self.final_modules(h).transpose(1, 2)

    def forward(self, sample: Tensor, timestep: Tensor | float, global_cond: Tensor) -> Tensor:
        return self.final(self.decode(self.encode(sample, timestep, global_cond)))
