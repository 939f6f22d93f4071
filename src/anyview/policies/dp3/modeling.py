"""DP3 (Ze et al. 2024): Diffusion Policy conditioned on point clouds in the robot base frame.

Per frame: the depth image is back-projected with the intrinsics (``u = fx x / z + cx``,
SPEC §3) into the camera frame, moved into the robot base frame with the inverse of the
calibration's ``T_cam_from_base``, cropped to the workspace box (``dp3_crop_lo/hi``; no
background segmentation) and reduced to ``dp3_n_points`` points by farthest-point sampling.
A PointNet-style encoder (per-point MLP 3->64->128->256 with LayerNorm, max-pool, Linear to
``dp3_point_dim`` + LayerNorm, as DP3's ``DP3Encoder``) embeds the newest ``n_obs_images``
frames; with the state MLP's features of all ``n_obs`` states they are the global condition of
DP's ConditionalUnet1D. As in DP3 the network predicts the clean chunk (``prediction_type
sample``), trained with DDPM and sampled with DDIM (or DDPM, ``sampler``).
DP3 pre-computes the clouds offline; our stores hold depth only, so the policy memoises each
frame's cloud by the frame's content (depth, intrinsics, calibration): from the second epoch on a
training step samples no cloud it has sampled before. The cloud is a deterministic function of
those inputs, so the cache changes no result, only the time (and costs ~6 KB per frame).

The point cloud uses the calibration the policy is *told* (``calib``), not the true extrinsics,
so calibration noise at evaluation moves the cloud as it would on a real robot. Farthest-point
sampling is a loop of ``dp3_n_points`` steps over the frame's in-box pixels: the largest part of
a cpu-preset training step on CPU (a few ms per step on a GPU).
"""

from __future__ import annotations

import hashlib

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from anyview.data.background import check_config as check_background
from anyview.data.dataset import Normalizer
from anyview.errors import BadConfigError
from anyview.geometry import depth_to_base_points
from anyview.nn.encoders import StateMLP
from anyview.nn.unet1d import ConditionalUnet1D
from anyview.policies.base import Policy, PolicyConfig, aux_target_key
from anyview.policies.objectives import DiffusionObjective, NetFn, randn

# ---------------------------------------------------------------- geometry (torch, batched)
# The back-projection itself is anyview.geometry's (shared with background removal and pm_dp);
# it stays importable from here.


def in_box(points: Tensor, lo: Tensor, hi: Tensor) -> Tensor:
    return ((points >= lo) & (points <= hi)).all(dim=-1)


@torch.no_grad()
def farthest_point_sample(points: Tensor, valid: Tensor, k: int) -> Tensor:
    """Indices [N, k] of ``k`` farthest-point samples of each cloud's valid points.

    Deterministic: it starts at the first valid point. A cloud with fewer than ``k`` valid
    points yields all of them and then repeats them (every left point is at distance 0, and the
    first of those wins), so shapes stay fixed. A cloud with no valid point yields index 0."""
    n, p, _ = points.shape
    dev = points.device
    points = points.float()
    # Invalid points sit at -1, below every distance, so they are never picked while a valid one is left.
    dist = torch.where(valid, torch.full((n, p), float("inf"), device=dev), torch.full((n, p), -1.0, device=dev))
    idx = torch.empty(n, k, dtype=torch.long, device=dev)
    cur = valid.to(torch.int8).argmax(dim=1)  # the first valid point (0 when none)
    rows = torch.arange(n, device=dev)
    # |p - s|^2 = |p|^2 - 2 p.s + |s|^2 as one batched matmul into a reused buffer: a loop of k
    # steps over every pixel is memory-bound, and this form makes the fewest passes over it.
    sq = points.pow(2).sum(-1)[:, None]  # [N, 1, P]
    pt = points.transpose(1, 2).contiguous()  # [N, 3, P]
    d = torch.empty(n, 1, p, device=dev)
    for i in range(k):
        idx[:, i] = cur
        sel = points[rows, cur][:, None]  # [N, 1, 3]
        torch.baddbmm(sq, sel, pt, alpha=-2.0, out=d)
        d.add_(sel.pow(2).sum(-1, keepdim=True)).clamp_(min=0.0)  # clamp: rounding must not go below -1
        torch.minimum(dist, d[:, 0], out=dist)
        cur = dist.argmax(dim=1)
    return idx


def compact(points: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """The valid points of each cloud first (in their original order), cut to the largest valid
    count of the batch: farthest-point sampling then skips most of what the crop removed."""
    order = torch.sort((~valid).to(torch.int8), dim=1, stable=True).indices
    keep = max(1, int(valid.sum(dim=1).max()))
    order = order[:, :keep]
    return torch.gather(points, 1, order[..., None].expand(-1, -1, 3)), torch.gather(valid, 1, order)


def sample_cloud(
    depth: Tensor, intrinsics: Tensor, calib: Tensor, lo: Tensor, hi: Tensor, k: int
) -> tuple[Tensor, Tensor]:
    """Cropped, farthest-point-sampled base-frame clouds [N, k, 3] and whether each had a point
    in the box [N]; empty clouds are all zeros."""
    pts, valid = depth_to_base_points(depth, intrinsics, calib)
    pts, valid = compact(pts, valid & in_box(pts, lo, hi))
    idx = farthest_point_sample(pts, valid, k)
    cloud = torch.gather(pts, 1, idx[..., None].expand(-1, -1, 3))
    nonempty = valid.any(dim=1)
    return torch.where(nonempty[:, None, None], cloud, torch.zeros_like(cloud)), nonempty


def _frame_key(depth: Tensor, intrinsics: Tensor, calib: Tensor) -> bytes:
    h = hashlib.blake2b(digest_size=16)
    for t in (depth, intrinsics, calib):
        t = t.detach().float().contiguous().cpu()
        h.update(str(tuple(t.shape)).encode())
        h.update(t.numpy().tobytes())
    return h.digest()


# ---------------------------------------------------------------- networks


class PointEncoder(nn.Module):
    """DP3's encoder: shared per-point MLP with LayerNorm, max-pool, projection. [N,P,3] -> [N,out]."""

    def __init__(self, out_dim: int = 64, widths: tuple[int, ...] = (64, 128, 256)) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c_in = 3
        for c in widths:
            layers += [nn.Linear(c_in, c), nn.LayerNorm(c), nn.ReLU()]
            c_in = c
        self.mlp = nn.Sequential(*layers)
        self.proj = nn.Sequential(nn.Linear(c_in, out_dim), nn.LayerNorm(out_dim))
        self.out_dim = int(out_dim)

    def forward(self, points: Tensor) -> Tensor:
        return self.proj(self.mlp(points).amax(dim=1))


class SampleDiffusionObjective(DiffusionObjective):
    """DP's DDPM/DDIM objective with the network predicting the clean sample x0 (DP3's choice)."""

    prediction_type = "sample"  # the parent's schedules, only what the network predicts differs

    def loss(self, net_fn: NetFn, x0: Tensor, generator: torch.Generator | None = None) -> Tensor:
        noise = randn(tuple(x0.shape), generator, x0.device)
        dev = x0.device if generator is None else generator.device
        t = torch.randint(0, self.num_train_timesteps, (x0.shape[0],), generator=generator, device=dev).to(x0.device)
        return F.mse_loss(net_fn(self.train_scheduler.add_noise(x0, noise, t), t), x0)


class DP3Policy(Policy):
    def __init__(self, config: PolicyConfig, normalizer: Normalizer | None = None) -> None:
        super().__init__()
        self.config = config
        self.normalizer = normalizer
        c = config
        check_background(c)  # refuses any removal: the crop below is DP3's own
        self.n_images = c.n_obs if c.n_obs_images is None else c.n_obs_images
        if not 1 <= self.n_images <= c.n_obs:
            raise BadConfigError(f"n_obs_images must be in 1..n_obs={c.n_obs}, got {c.n_obs_images}")
        if c.dp3_n_points < 1:
            raise BadConfigError(f"dp3_n_points must be >= 1, got {c.dp3_n_points}")
        lo, hi = torch.tensor(c.dp3_crop_lo, dtype=torch.float32), torch.tensor(c.dp3_crop_hi, dtype=torch.float32)
        if lo.shape != (3,) or hi.shape != (3,) or not bool((lo < hi).all()):
            raise BadConfigError(
                f"dp3_crop_lo/hi must be 3 numbers each with lo < hi, got {c.dp3_crop_lo}, {c.dp3_crop_hi}"
            )
        self.register_buffer("crop_lo", lo, persistent=False)
        self._cloud_cache: dict[bytes, Tensor] = {}
        self.cloud_cache_limit = 200_000  # frames; beyond it new clouds are computed, not stored
        self.register_buffer("crop_hi", hi, persistent=False)
        self.objective = SampleDiffusionObjective(c.num_train_timesteps, c.num_inference_steps, c.sampler)
        self.point_encoder = PointEncoder(c.dp3_point_dim)
        self.state_mlp = StateMLP(c.state_dim, c.state_embed_dim, c.state_embed_dim)
        cond_dim = self.n_images * self.point_encoder.out_dim + c.n_obs * self.state_mlp.out_dim
        self.unet = ConditionalUnet1D(
            input_dim=c.action_dim,
            global_cond_dim=cond_dim,
            diffusion_step_embed_dim=c.diffusion_step_embed_dim,
            down_dims=tuple(c.down_dims),
            kernel_size=c.kernel_size,
            n_groups=c.n_groups,
        )
        # Sim-only auxiliary loss (policy.aux_object_weight): the newest cloud's feature predicts the
        # task objects. The cloud is in the base frame, so auto means base, as for pm_dp.
        self.aux_key = aux_target_key(c, "base")
        self.aux_head = nn.Linear(self.point_encoder.out_dim, c.aux_object_dim) if c.aux_object_weight > 0 else None
        # The demonstrations' head (policy.aux_demo_weight, anyview.data.demo_targets), the same way.
        self.demo_key = aux_target_key(c, "base", "demo")
        self.demo_head = nn.Linear(self.point_encoder.out_dim, c.aux_demo_dim) if c.aux_demo_weight > 0 else None

    def point_clouds(self, batch: dict[str, Tensor]) -> Tensor:
        """The sampled base-frame clouds [B, n_images, dp3_n_points, 3] of the newest frames."""
        depth = batch["depth"]
        b, k = depth.shape[0], self.n_images
        d = depth[:, -k:, 0].flatten(0, 1)
        intr = batch["intrinsics"].repeat_interleave(k, dim=0)
        calib = batch["calib"].repeat_interleave(k, dim=0)
        keys = [_frame_key(d[i], intr[i], calib[i]) for i in range(d.shape[0])]
        todo = [i for i, key in enumerate(keys) if key not in self._cloud_cache]
        clouds: dict[int, Tensor] = {}
        if todo:
            sel = torch.tensor(todo, device=d.device)
            new, _ = sample_cloud(d[sel], intr[sel], calib[sel], self.crop_lo, self.crop_hi, self.config.dp3_n_points)
            for j, i in enumerate(todo):
                clouds[i] = new[j]
                if len(self._cloud_cache) < self.cloud_cache_limit:
                    self._cloud_cache[keys[i]] = new[j].clone()
        out = torch.stack([clouds[i] if i in clouds else self._cloud_cache[key] for i, key in enumerate(keys)])
        return out.to(d.device).view(b, k, -1, 3)

    def encode(self, batch: dict[str, Tensor]) -> Tensor:
        return self._encode(batch)[0]

    def _encode(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """The global condition and the newest cloud's point feature."""
        state = batch["state"].float()
        b, t = state.shape[:2]
        if t != self.config.n_obs or batch["depth"].shape[:2] != (b, t):
            raise ValueError(
                f"expected {self.config.n_obs} observation frames, got depth {tuple(batch['depth'].shape)}, state {tuple(state.shape)}"
            )
        cloud = self.point_clouds(batch)
        pts = self.point_encoder(cloud.flatten(0, 1)).view(b, self.n_images, -1)
        return torch.cat([pts.flatten(1), self.state_mlp(state).view(b, -1)], dim=-1), pts[:, -1]

    def compute_loss(self, batch: dict[str, Tensor], generator: torch.Generator | None = None) -> Tensor:
        cond, newest = self._encode(batch)
        cache = self.unet.precompute_cond(cond)
        loss = self.objective.loss(lambda x, t: self.unet(x, t, cond, cache), batch["action"].float(), generator)
        if self.aux_head is not None:
            pred = self.aux_head(newest)
            loss = loss + self.config.aux_object_weight * F.mse_loss(pred, batch[self.aux_key][:, : pred.shape[1]].float())
        if self.demo_head is not None:
            loss = loss + self.config.aux_demo_weight * F.mse_loss(self.demo_head(newest), batch[self.demo_key].float())
        return loss

    @torch.no_grad()
    def predict_action(self, obs: dict[str, Tensor], generator: torch.Generator | None = None) -> Tensor:
        if self.normalizer is None:
            raise BadConfigError("predict_action needs the normaliser the policy was trained with")
        obs = dict(obs, state=self.normalizer.normalize("state", obs["state"].float()))
        cond = self.encode(obs)
        cache = self.unet.precompute_cond(cond)
        shape = (cond.shape[0], self.config.horizon, self.config.action_dim)
        x = self.objective.sample(lambda x, t: self.unet(x, t, cond, cache), shape, generator, cond.device)
        return self.normalizer.unnormalize("action", x)

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]
