"""What every policy offers the trainer and the evaluator.

A policy is an ``nn.Module`` built from a plain dataclass config. The trainer feeds it
batches from :class:`anyview.data.dataset.FreeViewDataset` (state and action already
normalised to [-1, 1]); the evaluator feeds it observation histories and gets actions back
in the robot base frame, un-normalised. A checkpoint holds ``config`` (as a dict), the
normaliser statistics and the weights: enough to rebuild the policy with nothing else.
"""

from __future__ import annotations

import abc
from dataclasses import asdict, dataclass, field, fields

import torch
from torch import nn

from anyview.data.dataset import Normalizer


@dataclass
class PolicyConfig:
    """Fields shared by the diffusion/flow policies; presets in configs/*.yaml set them."""

    policy: str = "dp"  # dp | cal_dp | fp | cal_fp
    n_obs: int = 8  # past observations the policy sees (paper: 8)
    # Of those, how many of the latest frames go through the image encoder (None = all n_obs, as
    # the paper); the state MLP always sees all n_obs. Fewer images = faster training on CPU.
    n_obs_images: int | None = None
    horizon: int = 8  # future actions it predicts (paper: 8)
    state_dim: int = 9
    action_dim: int = 9
    calib_dim: int = 7
    image_size: int = 64
    encoder: str = "small_cnn"  # small_cnn (cpu preset) | resnet18_gn (paper preset)
    crop: int | None = None  # random-crop size in training, centre crop at test; None = no crop
    encoder_dim: int = 128  # RGB-D feature width per frame
    state_embed_dim: int = 64
    down_dims: tuple[int, ...] = (64, 128, 256)
    diffusion_step_embed_dim: int = 64
    kernel_size: int = 5
    n_groups: int = 8
    num_train_timesteps: int = 100  # DDPM steps (paper: 100); flow matching ignores it
    num_inference_steps: int = 10  # DDIM / Euler steps at test time
    sampler: str = "ddim"  # ddim | ddpm (diffusion); flow policies always integrate with Euler
    # Calibration network (cal_dp, cal_fp)
    cal_mode: str = "standard"  # standard | from_scratch | no_freeze | random_input (paper Table 3)
    cal_fusion: str = "zero_gate"  # zero_gate (ControlNet zero conv) | add (the paper's plain addition)
    calib_noise: float = 0.0  # std of Gaussian noise added to the calibration in training
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["down_dims"] = list(self.down_dims)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> PolicyConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown policy config keys: {sorted(unknown)}")
        d = dict(d)
        if "down_dims" in d:
            d["down_dims"] = tuple(d["down_dims"])
        return cls(**d)


class Policy(nn.Module, abc.ABC):
    """The contract between a policy and the trainer / evaluator."""

    config: PolicyConfig
    normalizer: Normalizer | None

    @abc.abstractmethod
    def compute_loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Scalar training loss of a batch (keys: rgb, depth, state, action, calib, intrinsics)."""

    @abc.abstractmethod
    def predict_action(self, obs: dict[str, torch.Tensor], generator: torch.Generator | None = None) -> torch.Tensor:
        """Action chunk [B, horizon, 9] in the robot base frame, un-normalised, from an
        observation history (rgb uint8 [B,n_obs,3,H,W], depth m [B,n_obs,1,H,W], state
        [B,n_obs,9] un-normalised, calib [B,7]). ``generator`` fixes the sampling noise."""
