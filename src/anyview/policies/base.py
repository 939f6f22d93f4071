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

    policy: str = "dp"  # dp | cal_dp | fp | cal_fp | bct | act | dp3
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
    # constant: every sample gets noise of std calib_noise (the paper, Tables 10-11). curriculum:
    # a calib_noise_clean fraction of samples stays exact; the others get a std drawn uniformly in
    # [0, s], with s ramped from 0 to calib_noise over the first calib_noise_ramp of stage 2.
    calib_noise_schedule: str = "constant"
    calib_noise_clean: float = 0.5
    calib_noise_ramp: float = 0.5
    # BC-T (robomimic BC-Transformer). Defaults are cpu-sized; robomimic's / paper size: width 512,
    # 6 layers, 8 heads (a smaller 256 / 4 / 4 also fits a GPU well).
    bct_width: int = 128  # transformer token width
    bct_layers: int = 2
    bct_heads: int = 4
    bct_dropout: float = 0.1
    bct_gmm_modes: int = 5  # Gaussian-mixture components of the action head (robomimic: 5)
    bct_min_std: float = 1e-4  # floor of each component's std (robomimic: 1e-4)
    # ACT (Zhao et al. 2023). Paper size: width 512, 8 heads, 4 encoder / 7 decoder layers,
    # feed-forward 3200, CVAE encoder 4 layers, latent 32, KL weight 10, dropout 0.1.
    act_width: int = 128
    act_heads: int = 4
    act_enc_layers: int = 2
    act_dec_layers: int = 2
    act_cvae_layers: int = 2  # layers of the CVAE's (training-only) action encoder
    act_ff_dim: int = 512
    act_dropout: float = 0.1
    act_latent_dim: int = 32
    act_kl_weight: float = 10.0
    # DP3 (Ze et al. 2024). Workspace crop in the robot base frame (metres; the table top is
    # z = -0.112): a generous box around the table, so no background segmentation is needed.
    dp3_crop_lo: list[float] = field(default_factory=lambda: [0.2, -0.4, -0.12])
    dp3_crop_hi: list[float] = field(default_factory=lambda: [0.9, 0.4, 0.5])
    dp3_n_points: int = 512  # farthest-point samples per frame (DP3: 512 or 1024)
    dp3_point_dim: int = 64  # point-cloud feature per frame (DP3: 64)
    # Background removal of every frame before the RGB-D encoder (paper Table 13;
    # anyview.data.background): none | workspace | workspace+colour. The box is in the robot base
    # frame; `anyview train` fills it from the store's task workspace when left unset, so the
    # checkpoint alone carries it to evaluation. The margin grows it on every side (the table top
    # lies on the workspace's lower face, and depth is stored to the millimetre).
    background_removal: str = "none"
    bg_box_lo: list[float] | None = None
    bg_box_hi: list[float] | None = None
    bg_margin: float = 0.01
    # workspace+colour: pixels whose RGB (0-255) lies inside [lo, hi] on every channel are removed.
    bg_colour_lo: list[int] | None = None
    bg_colour_hi: list[int] | None = None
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
