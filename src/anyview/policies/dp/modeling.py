"""Diffusion Policy (Chi et al. 2023) over RGB-D + state histories; with the flow objective, FP.

Observation features of the whole history form one global FiLM condition of a ConditionalUnet1D
that denoises the [B, horizon, action_dim] action chunk (SPEC §7). Which objective trains and
samples it (DDPM/DDIM or rectified flow) is the only difference between DP and FP.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from anyview.data.background import BackgroundRemoval
from anyview.data.dataset import Normalizer
from anyview.errors import BadConfigError, UnknownNameError
from anyview.nn.encoders import CropAugment, ObsEncoder, RgbdEncoder, StateMLP, resnet18_gn, small_cnn
from anyview.nn.unet1d import ConditionalUnet1D
from anyview.policies.base import Policy, PolicyConfig, aux_target_key
from anyview.policies.objectives import DiffusionObjective, FlowObjective, Objective

ENCODERS = {"small_cnn": small_cnn, "resnet18_gn": resnet18_gn}
# policy.encoder=none: no RGB-D encoder, a state-only DP / FP (rung 0 with policy.privileged).
NO_ENCODER = "none"
STATE_ONLY_POLICIES = ("dp", "fp")
# Which objective each policy name trains with; the calibration variants share DP's / FP's, and
# the point-map policy (policies/pm_dp) DP's.
OBJECTIVES = {"dp": "diffusion", "cal_dp": "diffusion", "fp": "flow", "cal_fp": "flow", "pm_dp": "diffusion"}


def make_objective(config: PolicyConfig) -> Objective:
    kind = OBJECTIVES.get(config.policy)
    if kind is None:
        raise UnknownNameError("policy", config.policy, OBJECTIVES)
    if kind == "flow":
        return FlowObjective(config.num_inference_steps)
    return DiffusionObjective(config.num_train_timesteps, config.num_inference_steps, config.sampler)


def make_obs_encoder(config: PolicyConfig) -> ObsEncoder:
    if config.encoder == NO_ENCODER:
        if config.policy not in STATE_ONLY_POLICIES:
            raise BadConfigError(
                f"encoder {NO_ENCODER} (a state-only policy) is for {' and '.join(STATE_ONLY_POLICIES)}, not {config.policy}"
            )
        if config.background_removal != "none":
            raise BadConfigError(
                f"encoder {NO_ENCODER} reads no images: background_removal must be none, got {config.background_removal}"
            )
        # crop and n_obs_images concern images only: ignored here.
        return ObsEncoder(None, StateMLP(config.state_dim, config.state_embed_dim, config.state_embed_dim), config.n_obs)
    if config.encoder not in ENCODERS:
        raise UnknownNameError("encoder", config.encoder, [*ENCODERS, NO_ENCODER])
    if config.crop is not None and config.crop > config.image_size:
        raise BadConfigError(f"crop {config.crop} is larger than image_size {config.image_size}")
    backbone = ENCODERS[config.encoder](4, config.encoder_dim)
    crop = CropAugment(config.crop) if config.crop else None
    state_mlp = StateMLP(config.state_dim, config.state_embed_dim, config.state_embed_dim)
    n_images = config.n_obs if config.n_obs_images is None else config.n_obs_images
    if not 1 <= n_images <= config.n_obs:
        raise BadConfigError(f"n_obs_images must be in 1..n_obs={config.n_obs}, got {config.n_obs_images}")
    return ObsEncoder(RgbdEncoder(backbone, crop), state_mlp, config.n_obs, n_images, BackgroundRemoval.from_config(config))


class DiffusionPolicy(Policy):
    def __init__(self, config: PolicyConfig, normalizer: Normalizer | None = None) -> None:
        super().__init__()
        self.config = config
        self.normalizer = normalizer
        self.objective = make_objective(config)
        self.obs_encoder = self._make_obs_encoder(config)
        self.unet = ConditionalUnet1D(
            input_dim=config.action_dim,
            global_cond_dim=self.obs_encoder.out_dim,
            diffusion_step_embed_dim=config.diffusion_step_embed_dim,
            down_dims=tuple(config.down_dims),
            kernel_size=config.kernel_size,
            n_groups=config.n_groups,
        )
        # Linear heads on the newest image's features: the sim-only object head, and the same
        # kind of head on the demonstrations' own target (anyview.data.demo_targets).
        self.aux_key = aux_target_key(config, self.AUX_AUTO_FRAME)
        self.aux_head = self._image_head("aux_object_weight", config.aux_object_dim)
        self.demo_key = aux_target_key(config, self.AUX_AUTO_FRAME, "demo")
        self.demo_head = self._image_head("aux_demo_weight", config.aux_demo_dim)

    def _image_head(self, weight: str, out_dim: int) -> nn.Linear | None:
        """The auxiliary head of ``policy.<weight>`` (None when that weight is 0)."""
        if getattr(self.config, weight) <= 0:
            return None
        dim = getattr(self.obs_encoder, "image_feature_dim", None)
        if dim is None:
            raise BadConfigError(f"policy.{weight} needs an image encoder (not encoder=none)")
        return nn.Linear(dim, out_dim)

    # --- hooks the calibration and point-map variants override ---------------------------------

    AUX_AUTO_FRAME = "camera"  # the auxiliary head's frame under aux_object_frame=auto

    def _make_obs_encoder(self, config: PolicyConfig) -> nn.Module:
        return make_obs_encoder(config)

    def _inputs(self, batch: dict[str, Tensor], training: bool, generator: torch.Generator | None) -> dict[str, Tensor]:
        """The batch the encoder sees: its state normalised in training, raw at inference."""
        return batch

    def _context(self, batch: dict[str, Tensor], generator: torch.Generator | None, training: bool) -> object:
        """Per-batch input besides the observations (the calibration sequence in Cal. DP)."""
        return None

    def _film_cache(self, cond: Tensor, context: object = None) -> object:
        """The global-condition half of every FiLM layer, computed once per batch (see unet1d);
        ``context`` is :meth:`_context`'s result (the twin's condition may depend on it)."""
        return self.unet.precompute_cond(cond)

    def _net(self, x_t: Tensor, t: Tensor, cond: Tensor, context: object, cache: object) -> Tensor:
        return self.unet(x_t, t, cond, cache)

    # --- the Policy contract ------------------------------------------------------------------

    def compute_loss(self, batch: dict[str, Tensor], generator: torch.Generator | None = None) -> Tensor:
        """``generator`` (optional) fixes noise and timesteps, e.g. to overfit one batch in tests."""
        batch = self._inputs(batch, True, generator)
        if self.aux_head is not None or self.demo_head is not None:
            cond, image_features = self.obs_encoder.encode(batch)
        else:
            cond = self.obs_encoder(batch)
        context = self._context(batch, generator, training=True)
        cache = self._film_cache(cond, context)
        loss = self.objective.loss(lambda x, t: self._net(x, t, cond, context, cache), batch["action"].float(), generator)
        if self.aux_head is not None:  # sim-only: the image features must say where the object is
            pred = self.aux_head(image_features)
            target = batch[self.aux_key][:, : pred.shape[1]].float()  # aux_objects=first: the first object's xyz
            loss = loss + self.config.aux_object_weight * F.mse_loss(pred, target)
        if self.demo_head is not None:  # where the demonstration goes next, from the images
            pred = self.demo_head(image_features)
            loss = loss + self.config.aux_demo_weight * F.mse_loss(pred, batch[self.demo_key].float())
        return loss

    @torch.no_grad()
    def predict_action(self, obs: dict[str, Tensor], generator: torch.Generator | None = None) -> Tensor:
        # The caller picks train/eval mode (eval gives the centre crop); sampling never needs grads.
        if self.normalizer is None:
            raise BadConfigError("predict_action needs the normaliser the policy was trained with")
        obs = self.encoder_inputs(obs, generator)
        cond = self.obs_encoder(obs)
        context = self._context(obs, generator, training=False)
        # The condition is fixed across the denoising steps: project it through FiLM only once.
        cache = self._film_cache(cond, context)
        shape = (cond.shape[0], self.config.horizon, self.config.action_dim)
        x = self.objective.sample(lambda x, t: self._net(x, t, cond, context, cache), shape, generator, cond.device)
        return self.normalizer.unnormalize("action", x)

    def encoder_inputs(self, obs: dict[str, Tensor], generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """An observation batch (raw state) as the observation encoder reads it at inference: the
        policy's inputs added, the state normalised."""
        obs = self._inputs(obs, False, generator)
        return dict(obs, state=self.normalizer.normalize("state", obs["state"].float()))

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]
