"""Calibration Diffusion Policy (paper §4): DP plus a twin network U′ fed the camera calibration.

U′ shares U's encoder and owns a copy of U's decoder. Its input sequence is the calibration C
(7 numbers, zero-padded to action_dim and repeated over the horizon); each of its decoder-level
outputs is added to the matching level of U's decoder, and U's final block maps the sum to the
prediction. With ``cal_fusion="zero_gate"`` each twin level passes a zero-initialised 1x1 conv
first (ControlNet's zero convolution): at the start of stage 2 the policy is exactly the stage-1
DP, so training starts from its behaviour instead of from a perturbed one. ``"add"`` is the
paper's plain addition. With the flow objective the same module is Cal. FP.

Levers of ours, all off by default (the paper's design): ``cal_input="rot6d"`` gives the
twin [t, R's first two columns] instead of [t, q]; ``cal_aux_weight`` trains a linear head on the
twin's last decoder level to say where the task objects are in the base frame; and
``cal_input="lifted"`` hands the twin the calibration *applied* to what the frozen image encoder
attends to. Seven numbers are a poor input for a decoder that must work out, from them and the
image features, where in the robot's frame an image position lies: a ray-plane intersection no
FiLM layer learns from 300 viewpoints. So each of the frozen small CNN's spatial-softmax
attention maps yields the expected base-frame point under it, each pixel placed where its ray
(the told intrinsics and calibration) meets the table plane, as pm_dp's ``pm_depth: plane``
does; the points, scaled by the workspace box (``policy.extra.pm_box_lo/hi``, ``pm_plane_z``),
enter the twin's condition through a linear layer (added to the shared condition, so the twin
starts as before). With ``cal_lift_encoder="frozen"`` the keypoints are the stage-1 DP's and
only the twin learns to read them; with ``"copy"`` they come from a trainable copy of DP's
backbone (ControlNet's trainable encoder copy), which can learn where to attend. One crop window
per sample serves the image and the plane map (``_inputs``).
"""

from __future__ import annotations

import copy
import math

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from anyview.data.dataset import Normalizer
from anyview.errors import BadConfigError, UnknownNameError
from anyview.geometry import plane_depth
from anyview.nn.encoders import SmallCNN, crop_windows
from anyview.nn.point_maps import (
    POINT_MAP_DEFAULTS,
    expected_points,
    number,
    point_map,
    pool_point_map,
    scale_points,
    workspace_box,
)
from anyview.nn.pose import quat_to_mat
from anyview.nn.unet1d import FilmCache, UnetCondCache
from anyview.policies.base import PolicyConfig
from anyview.policies.dp.modeling import DiffusionPolicy
from anyview.policies.objectives import randn

NOISE_SCHEDULES = ("constant", "curriculum")
CAL_MODES = ("standard", "from_scratch", "no_freeze", "random_input")
CAL_FUSIONS = ("zero_gate", "add")
LIFT_ENCODERS = ("frozen", "copy")
CAL_INPUTS = {"quat": 7, "rot6d": 9, "lifted": 7}  # the twin's input width per calibration representation


def lift_box(config: PolicyConfig) -> tuple[tuple[float, ...], tuple[float, ...], float, float]:
    """(box lo, box hi, plane z, clip) of ``cal_input="lifted"`` from ``policy.extra``, checked."""
    extra = {**POINT_MAP_DEFAULTS, **dict(config.extra or {})}
    lo, hi = workspace_box(extra, "cal_input=lifted")
    plane_z = lo[2] if extra["pm_plane_z"] is None else number(extra["pm_plane_z"])
    clip = number(extra["pm_clip"])
    if not math.isfinite(plane_z) or not clip > 0:
        raise BadConfigError(
            f"policy.extra.pm_plane_z must be a number and pm_clip a number > 0, got {extra['pm_plane_z']!r}, {extra['pm_clip']!r}"
        )
    return lo, hi, float(plane_z), float(clip)


def crop_frames(batch: dict[str, Tensor], crop: int, random: bool) -> dict[str, Tensor]:
    """``batch`` with its rgb and depth [B,T,C,H,W] cropped to ``crop`` x ``crop``, one window per
    sample for all its frames (random if ``random``, from torch's global RNG as CropAugment; else
    the centre), and its intrinsics' principal point moved with the window. Frames already no
    larger than ``crop`` pass unchanged."""
    b, _, _, h, w = batch["rgb"].shape
    if h <= crop and w <= crop:
        return batch
    if crop > h or crop > w:
        raise ValueError(f"crop {crop} is larger than the image {h}x{w}")
    if random:
        top, left = torch.randint(0, h - crop + 1, (b,)), torch.randint(0, w - crop + 1, (b,))
    else:
        top, left = torch.full((b,), (h - crop) // 2), torch.full((b,), (w - crop) // 2)
    out = dict(batch)
    for key in ("rgb", "depth"):
        x = batch[key]  # every frame and channel of a sample shares its window
        out[key] = crop_windows(x.flatten(1, 2), top, left, crop, crop).view(*x.shape[:3], crop, crop)
    intr = batch["intrinsics"].float().clone()
    intr[:, 2] -= left.to(intr)
    intr[:, 3] -= top.to(intr)
    out["intrinsics"] = intr
    return out


def lifted_keypoints(
    obs_encoder: nn.Module,
    batch: dict[str, Tensor],
    calib: Tensor,
    lo: Tensor,
    hi: Tensor,
    plane_z: float,
    clip: float,
    backbone: nn.Module | None = None,
) -> Tensor:
    """A small-CNN ObsEncoder's keypoints of the newest frames, each the expected table-plane
    point (base frame, scaled by the box ``lo..hi``) under its attention map, each pixel placed
    where its ray, through ``batch["intrinsics"]`` and ``calib`` [B,7], meets z = ``plane_z``:
    [B, n_images * K * 3]. The frames must be cropped already (:func:`crop_frames`). ``backbone``
    (a SmallCNN; default: the encoder's own) gives the attention maps."""
    rgbd = obs_encoder.rgbd_encoder
    k = obs_encoder.n_images
    x = rgbd.preprocess(*obs_encoder.images(batch))
    backbone = rgbd.backbone if backbone is None else backbone
    logits = backbone.pool.to_maps(backbone.features(x.contiguous(memory_format=torch.channels_last)))
    n, _, h, w = x.shape
    intr = batch["intrinsics"].float().repeat_interleave(k, dim=0)
    cam = calib.float().repeat_interleave(k, dim=0)
    xyz, valid = point_map(plane_depth(intr, cam, h, w, plane_z)[:, None], intr, cam)
    xyz = scale_points(xyz, valid, lo, hi, clip)
    cells, ok = pool_point_map(xyz, valid, tuple(logits.shape[-2:]))
    return expected_points(logits.float(), cells, ok).reshape(n // k, -1)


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
            raise BadConfigError(
                f"the {config.cal_input} calibration ({width} numbers) does not fit in action_dim {config.action_dim}"
            )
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
        self.lifted = config.cal_input == "lifted"
        if self.lifted and config.encoder != "small_cnn":
            raise BadConfigError(
                f"cal_input=lifted reads the small CNN's keypoints: encoder must be small_cnn, got {config.encoder!r}"
            )
        if config.cal_lift_encoder not in LIFT_ENCODERS:
            raise UnknownNameError("lifted-keypoint encoder", config.cal_lift_encoder, LIFT_ENCODERS)
        lift = lift_box(config) if self.lifted else None
        super().__init__(config, normalizer)
        self.cal_lift_proj: nn.Linear | None = None
        self.cal_backbone: nn.Module | None = None  # cal_lift_encoder=copy: the twin's own encoder
        self.cal_lift_aux: nn.Linear | None = None  # ... and its base-frame object head (sim-only)
        self.cal_lift_demo: nn.Linear | None = None  # ... and its demonstrations' head
        self._lifted_last: Tensor | None = None  # the lifted keypoints of the latest training forward
        if lift is not None:
            lo, hi, self.lift_plane_z, self.lift_clip = lift
            self.register_buffer("lift_lo", torch.tensor(lo, dtype=torch.float32), persistent=False)
            self.register_buffer("lift_hi", torch.tensor(hi, dtype=torch.float32), persistent=False)
            backbone = self.obs_encoder.rgbd_encoder.backbone
            assert isinstance(backbone, SmallCNN)
            n_kp = backbone.pool.to_maps.out_channels
            self.cal_lift_proj = nn.Linear(self.obs_encoder.n_images * n_kp * 3, self.obs_encoder.out_dim)
            if config.cal_lift_encoder == "copy":
                self.cal_backbone = copy.deepcopy(backbone)
                if config.aux_object_weight > 0:
                    # The preset's sim-only object loss, on the copy's own keypoints: pm_dp's base-frame
                    # head (6% -> 98% on pick_cube) is what teaches attention to sit on the object.
                    self.cal_lift_aux = nn.Linear(n_kp * 3, config.aux_object_dim)
                if config.aux_demo_weight > 0:  # ... and the demonstrations' head, the same way
                    self.cal_lift_demo = nn.Linear(n_kp * 3, config.aux_demo_dim)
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
        own = (
            "cal_decoder.",
            "cal_gates.",
            "cal_aux_head.",
            "cal_lift_proj.",
            "cal_backbone.",
            "cal_lift_aux.",
            "cal_lift_demo.",
            "aux_head.",
            "demo_head.",
        )
        missing = [k for k in result.missing_keys if not k.startswith(own)]
        if missing or result.unexpected_keys:
            raise BadConfigError(
                f"not a stage-1 DP state dict: missing {missing[:5]}, unexpected {result.unexpected_keys[:5]}"
            )
        self.cal_decoder.load_state_dict(self.unet.decoder_modules.state_dict())
        if self.cal_backbone is not None:
            self.cal_backbone.load_state_dict(self.obs_encoder.rgbd_encoder.backbone.state_dict())
        self._zero_gates()

    def _stage2_modules(self) -> list[nn.Module]:
        # The paper retrains U′'s decoder and U's final block; the gates belong to the twin.
        mods: list[nn.Module] = [self.cal_decoder, self.unet.final_modules]
        if self.cal_gates is not None:
            mods.append(self.cal_gates)
        if self.cal_lift_proj is not None:
            mods.append(self.cal_lift_proj)
        if self.cal_backbone is not None:
            mods.append(self.cal_backbone)
        if self.cal_lift_aux is not None:
            mods.append(self.cal_lift_aux)
        if self.cal_lift_demo is not None:
            mods.append(self.cal_lift_demo)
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

    def _inputs(self, batch: dict[str, Tensor], training: bool, generator: torch.Generator | None) -> dict[str, Tensor]:
        # cal_input=lifted: crop here (see crop_frames), so the keypoints' plane map is the one of
        # the pixels the encoder sees; its own crop then takes the whole, already cropped frame.
        if not self.lifted or not self.config.crop:
            return batch
        return crop_frames(batch, self.config.crop, self.training)

    def _lift(self, batch: dict[str, Tensor], calib: Tensor) -> Tensor:
        return lifted_keypoints(self.obs_encoder, batch, calib, self.lift_lo, self.lift_hi, self.lift_plane_z,
                                self.lift_clip, self.cal_backbone)  # fmt: skip

    def _context(
        self, batch: dict[str, Tensor], generator: torch.Generator | None, training: bool
    ) -> tuple[Tensor, Tensor | None]:
        """The twin's input sequence [B, horizon, action_dim] and, with cal_input=lifted, the
        lifted keypoints [B, n_images*K*3] (else None); both from the same told calibration."""
        calib = batch["calib"].float()
        if self.config.cal_mode == "random_input":
            # The ablation withholds the calibration both in training and at test.
            calib = randn(tuple(calib.shape), generator, calib.device)
        elif training and self.config.calib_noise > 0:
            noise = randn(tuple(calib.shape), generator, calib.device)
            calib = calib + self.noise_std(calib.shape[0], generator, calib.device)[:, None] * noise
        lifted = self._lift(batch, calib) if self.lifted else None
        if self.config.cal_input == "rot6d":
            rot = quat_to_mat(calib[:, 3:7])
            calib = torch.cat([calib[:, :3], rot[..., 0], rot[..., 1]], dim=-1)
        padded = F.pad(calib, (0, self.config.action_dim - calib.shape[-1]))
        return padded[:, None, :].expand(-1, self.config.horizon, -1), lifted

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

    def _film_cache(
        self, cond: Tensor, context: object = None
    ) -> tuple[UnetCondCache, Tensor, UnetCondCache, FilmCache]:
        """(U's cache, the twin's condition, the caches of U's encoder and of the twin decoder for
        it). Without lifted keypoints the twin's condition is U's and U's cache serves both
        encoder passes; the twin decoder always has its own FiLM weights."""
        lifted = context[1] if isinstance(context, tuple) else None
        unet_cache = self.unet.precompute_cond(cond)
        if lifted is None or self.cal_lift_proj is None:
            return unet_cache, cond, unet_cache, self.cal_decoder.precompute(cond)
        twin_cond = cond + self.cal_lift_proj(lifted)
        return unet_cache, twin_cond, self.unet.precompute_cond(twin_cond), self.cal_decoder.precompute(twin_cond)

    def _twin_levels(self, context: tuple[Tensor, Tensor | None], t: Tensor, cache: object) -> list[Tensor]:
        """The twin's decoder levels (before the gates): the calibration sequence through U's
        encoder and the twin's own decoder, under the twin's condition."""
        _, twin_cond, twin_unet_cache, cal_cache = cache  # type: ignore[misc]
        enc = self.unet.encode(context[0], t, twin_cond, twin_unet_cache)
        _, levels = self.cal_decoder(enc, return_levels=True, cache=cal_cache)
        return levels

    def _net(self, x_t: Tensor, t: Tensor, cond: Tensor, context: object, cache: object) -> Tensor:
        assert isinstance(context, tuple)
        unet_cache = cache[0]  # type: ignore[index]
        enc = self.unet.encode(x_t, t, cond, unet_cache)
        levels = self._twin_levels(context, t, cache)
        if self.cal_aux_head is not None and self.training:
            self._twin_last = levels[-1]  # read by compute_loss; the diffusion loss calls _net once
        if (self.cal_lift_aux is not None or self.cal_lift_demo is not None) and self.training:
            self._lifted_last = context[1]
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
        return self.cal_aux_head(self._twin_levels(context, step, self._film_cache(cond, context))[-1].mean(-1))

    def compute_loss(self, batch: dict[str, Tensor], generator: torch.Generator | None = None) -> Tensor:
        self._twin_last = self._lifted_last = None
        loss = super().compute_loss(batch, generator)
        if self._lifted_last is not None:
            newest = self._lifted_last.view(self._lifted_last.shape[0], self.obs_encoder.n_images, -1)[:, -1]
            if self.cal_lift_aux is not None:
                pred = self.cal_lift_aux(newest)
                target = batch["object_base"][:, : pred.shape[1]].float()
                loss = loss + self.config.aux_object_weight * F.mse_loss(pred, target)
            if self.cal_lift_demo is not None:
                loss = loss + self.config.aux_demo_weight * F.mse_loss(self.cal_lift_demo(newest), batch["demo_base"].float())
            self._lifted_last = None
        if self.cal_aux_head is not None and self._twin_last is not None:
            pred = self.cal_aux_head(self._twin_last.mean(-1))  # [B, C, T] -> [B, C]: over the horizon
            target = batch["object_base"][:, : pred.shape[1]].float()
            loss = loss + self.config.cal_aux_weight * F.mse_loss(pred, target)
            self._twin_last = None
        return loss
