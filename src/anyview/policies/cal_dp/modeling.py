"""Calibration Diffusion Policy (paper §4): DP plus a twin network U′ fed the camera calibration.

U′ shares U's encoder and owns a copy of U's decoder. Its input sequence is the calibration C
(7 numbers, zero-padded to action_dim and repeated over the horizon); each of its decoder-level
outputs is added to the matching level of U's decoder, and U's final block maps the sum to the
prediction. With ``cal_fusion="zero_gate"`` each twin level passes a zero-initialised 1x1 conv
first (ControlNet's zero convolution): at the start of stage 2 the policy is exactly the stage-1
DP, so training starts from its behaviour instead of from a perturbed one. ``"add"`` is the
paper's plain addition. With the flow objective the same module is Cal. FP.

Two levers of ours, both off by default (the paper's design): ``cal_input="rot6d"`` gives the
twin [t, R's first two columns] instead of [t, q], and ``cal_aux_weight`` trains a linear head
on the twin's last decoder level to say where the task objects are in the base frame.
"""

from __future__ import annotations

import copy

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from anyview.data.dataset import Normalizer
from anyview.errors import BadConfigError, UnknownNameError
from anyview.nn.pose import quat_to_mat
from anyview.nn.unet1d import FilmCache, UnetCondCache
from anyview.policies.base import PolicyConfig
from anyview.policies.dp.modeling import DiffusionPolicy
from anyview.policies.objectives import randn

NOISE_SCHEDULES = ("constant", "curriculum")
CAL_MODES = ("standard", "from_scratch", "no_freeze", "random_input")
CAL_FUSIONS = ("zero_gate", "add")
CAL_INPUTS = {"quat": 7, "rot6d": 9}  # the twin's input width per calibration representation


def _level_channels(down_dims: tuple[int, ...]) -> list[int]:
    # Mirrors UnetDecoder: each up level narrows to the next shallower width, the last stays at d0.
    rev = tuple(down_dims)[::-1]
    return [*rev[1:], down_dims[0]]


class CalibrationDiffusionPolicy(DiffusionPolicy):
    def __init__(self, config: PolicyConfig, normalizer: Normalizer | None = None) -> None:
        if config.cal_mode not in CAL_MODES:
            raise UnknownNameError("calibration mode", config.cal_mode, CAL_MODES)
        if config.cal_fusion not in CAL_FUSIONS:
            raise UnknownNameError("calibration fusion", config.cal_fusion, CAL_FUSIONS)
        if config.cal_input not in CAL_INPUTS:
            raise UnknownNameError("calibration input", config.cal_input, tuple(CAL_INPUTS))
        width = config.calib_dim if config.cal_input == "quat" else CAL_INPUTS[config.cal_input]
        if width > config.action_dim:
            raise BadConfigError(f"the {config.cal_input} calibration ({width} numbers) does not fit in action_dim {config.action_dim}")
        if config.cal_aux_weight < 0:
            raise BadConfigError(f"cal_aux_weight must be >= 0, got {config.cal_aux_weight}")
        if config.calib_noise < 0:
            raise BadConfigError(f"calib_noise must be >= 0, got {config.calib_noise}")
        if config.calib_noise_schedule not in NOISE_SCHEDULES:
            raise UnknownNameError("calibration noise schedule", config.calib_noise_schedule, NOISE_SCHEDULES)
        if not (0.0 <= config.calib_noise_clean < 1.0 and 0.0 <= config.calib_noise_ramp <= 1.0):
            raise BadConfigError(
                f"calib_noise_clean must be in [0, 1) and calib_noise_ramp in [0, 1], got {config.calib_noise_clean}, {config.calib_noise_ramp}"
            )
        self.progress = 1.0  # fraction of the stage done; the trainer sets it every step
        super().__init__(config, normalizer)
        self.cal_decoder = copy.deepcopy(self.unet.decoder_modules)
        self.cal_gates: nn.ModuleList | None = None
        if config.cal_fusion == "zero_gate":
            self.cal_gates = nn.ModuleList(nn.Conv1d(c, c, 1) for c in _level_channels(config.down_dims))
            self._zero_gates()
        self.cal_aux_head: nn.Linear | None = None
        if config.cal_aux_weight > 0:
            self.cal_aux_head = nn.Linear(config.down_dims[0], config.aux_object_dim)
        self._twin_last: Tensor | None = None  # the twin's last level of the latest training forward

    def _zero_gates(self) -> None:
        if self.cal_gates is not None:
            for gate in self.cal_gates:
                nn.init.zeros_(gate.weight)
                nn.init.zeros_(gate.bias)

    # --- two-stage curriculum -------------------------------------------------------------------

    @torch.no_grad()
    def load_stage1(self, dp_state_dict: dict[str, Tensor]) -> None:
        """Take a trained DP's weights; the twin decoder restarts as a copy of U's decoder."""
        result = self.load_state_dict(dp_state_dict, strict=False)
        # The twin's parts are new here; so is an auxiliary object head the stage-1 DP trained without.
        own = ("cal_decoder.", "cal_gates.", "cal_aux_head.", "aux_head.")
        missing = [k for k in result.missing_keys if not k.startswith(own)]
        if missing or result.unexpected_keys:
            raise BadConfigError(
                f"not a stage-1 DP state dict: missing {missing[:5]}, unexpected {result.unexpected_keys[:5]}"
            )
        self.cal_decoder.load_state_dict(self.unet.decoder_modules.state_dict())
        self._zero_gates()

    def _stage2_modules(self) -> list[nn.Module]:
        # The paper retrains U′'s decoder and U's final block; the gates belong to the twin.
        mods: list[nn.Module] = [self.cal_decoder, self.unet.final_modules]
        if self.cal_gates is not None:
            mods.append(self.cal_gates)
        if self.cal_aux_head is not None:
            mods.append(self.cal_aux_head)
        return mods

    def start_stage2(self) -> None:
        """Set ``requires_grad`` for stage 2 per ``cal_mode``; build the optimiser afterwards
        from :meth:`trainable_parameters`."""
        if self.config.cal_mode in ("no_freeze", "from_scratch"):
            self.requires_grad_(True)
            return
        self.requires_grad_(False)
        for module in self._stage2_modules():
            module.requires_grad_(True)

    # --- the twin's input and forward -------------------------------------------------------------

    def _context(self, batch: dict[str, Tensor], generator: torch.Generator | None, training: bool) -> Tensor:
        calib = batch["calib"].float()
        if self.config.cal_mode == "random_input":
            # The ablation withholds the calibration both in training and at test.
            calib = randn(tuple(calib.shape), generator, calib.device)
        elif training and self.config.calib_noise > 0:
            noise = randn(tuple(calib.shape), generator, calib.device)
            calib = calib + self.noise_std(calib.shape[0], generator, calib.device)[:, None] * noise
        if self.config.cal_input == "rot6d":
            rot = quat_to_mat(calib[:, 3:7])
            calib = torch.cat([calib[:, :3], rot[..., 0], rot[..., 1]], dim=-1)
        padded = F.pad(calib, (0, self.config.action_dim - calib.shape[-1]))
        return padded[:, None, :].expand(-1, self.config.horizon, -1)

    def set_progress(self, fraction: float) -> None:
        self.progress = float(fraction)

    def noise_std(self, n: int, generator: torch.Generator | None, device: torch.device) -> Tensor:
        """Per-sample std of the training calibration noise [n] (see ``calib_noise_schedule``)."""
        c = self.config
        if c.calib_noise_schedule == "constant":
            return torch.full((n,), c.calib_noise, device=device)
        top = c.calib_noise * (min(1.0, self.progress / c.calib_noise_ramp) if c.calib_noise_ramp > 0 else 1.0)
        dev = device if generator is None else generator.device
        u = torch.rand(2, n, generator=generator, device=dev).to(device)
        return torch.where(u[0] < c.calib_noise_clean, torch.zeros_like(u[1]), u[1] * top)

    def _film_cache(self, cond: Tensor) -> tuple[UnetCondCache, FilmCache]:
        # U's cache serves both encoder passes; the twin decoder has its own FiLM weights.
        return self.unet.precompute_cond(cond), self.cal_decoder.precompute(cond)

    def _twin_levels(self, context: Tensor, t: Tensor, cond: Tensor, cache: object) -> list[Tensor]:
        """The twin's decoder levels (before the gates): the calibration sequence through U's
        encoder and the twin's own decoder."""
        unet_cache, cal_cache = cache  # type: ignore[misc]
        _, levels = self.cal_decoder(self.unet.encode(context, t, cond, unet_cache), return_levels=True, cache=cal_cache)
        return levels

    def _net(self, x_t: Tensor, t: Tensor, cond: Tensor, context: Tensor | None, cache: object) -> Tensor:
        assert context is not None
        unet_cache, _ = cache  # type: ignore[misc]
        enc = self.unet.encode(x_t, t, cond, unet_cache)
        levels = self._twin_levels(context, t, cond, cache)
        if self.cal_aux_head is not None and self.training:
            self._twin_last = levels[-1]  # read by compute_loss; the diffusion loss calls _net once
        if self.cal_gates is not None:
            levels = [gate(level) for gate, level in zip(self.cal_gates, levels)]
        return self.unet.final(self.unet.decode(enc, residuals=levels, cache=unet_cache))

    @torch.no_grad()
    def twin_objects(self, batch: dict[str, Tensor], t: int = 0) -> Tensor:
        """The twin head's base-frame object estimate [B, aux_object_dim] (the dataset's
        ``object_base`` units) for a training-format batch (state normalised), at diffusion step t."""
        if self.cal_aux_head is None:
            raise BadConfigError("this Cal. DP has no twin object head (policy.cal_aux_weight=0)")
        batch = self._inputs(batch, False, None)
        cond = self.obs_encoder(batch)
        context = self._context(batch, None, training=False)
        step = torch.full((cond.shape[0],), int(t), device=cond.device)
        return self.cal_aux_head(self._twin_levels(context, step, cond, self._film_cache(cond))[-1].mean(-1))

    def compute_loss(self, batch: dict[str, Tensor], generator: torch.Generator | None = None) -> Tensor:
        self._twin_last = None
        loss = super().compute_loss(batch, generator)
        if self.cal_aux_head is not None and self._twin_last is not None:
            pred = self.cal_aux_head(self._twin_last.mean(-1))  # [B, C, T] -> [B, C]: over the horizon
            target = batch["object_base"][:, : pred.shape[1]].float()
            loss = loss + self.config.cal_aux_weight * F.mse_loss(pred, target)
            self._twin_last = None
        return loss
