"""The training reader: windows of a store as torch tensors (diffusion_policy's sequence sampler).

Each sample is anchored at one frame t of an episode and holds
  - the last ``n_obs`` observations t-n_obs+1 .. t (rgb uint8 [n_obs,3,H,W], depth float32
    metres [n_obs,1,H,W], state [n_obs,9]), repeating the episode's first frame before it starts;
  - the next ``horizon`` actions t .. t+horizon-1, repeating the last action after it ends;
  - the episode's calibration (7) and intrinsics (4);
  - with ``canonical=True`` (stores from ``anyview generate --canonical-view``), the same
    ``n_obs`` frames seen from the store's fixed canonical camera: canonical_rgb uint8
    [n_obs,3,H,W] and canonical_depth float32 metres [n_obs,1,H,W] (the STN baselines' target).
With ``privileged=True`` (sim-only; ``policy.privileged``) every frame's state is the 9-D robot
state followed by the store's data/object_state [K] (the task objects' simulator poses), so
``state`` is [n_obs, 9+K] and the normaliser is fitted over all 9+K dimensions.
State and action are min-max normalised to [-1, 1] with statistics fitted once on the
training episodes (:class:`Normalizer`, saved as JSON with a run).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from anyview import geometry as geo
from anyview.data.store import has_canonical, has_object_state, open_store
from anyview.errors import BadConfigError

_CALIB_ERROR_STREAM = 13  # training's calibration errors: a stream of their own (the evaluator's are 11, 12)


def split_episodes(n: int, val_fraction: float = 0.1, seed: int = 0) -> tuple[list[int], list[int]]:
    """Disjoint train / validation episode indices, the same for the same (n, fraction, seed)."""
    if not 0.0 <= val_fraction < 1.0:
        raise BadConfigError(f"val_fraction must be in [0, 1), got {val_fraction}")
    order = np.random.default_rng(seed).permutation(n)
    n_val = int(round(n * val_fraction)) if n > 1 else 0
    return sorted(order[n_val:].tolist()), sorted(order[:n_val].tolist())


@dataclass
class Normalizer:
    """Per-dimension min-max to [-1, 1]; dimensions that never vary map to 0."""

    lo: dict[str, np.ndarray]
    hi: dict[str, np.ndarray]

    @classmethod
    def fit(cls, arrays: dict[str, np.ndarray]) -> Normalizer:
        return cls({k: v.min(0).astype(np.float32) for k, v in arrays.items()}, {k: v.max(0).astype(np.float32) for k, v in arrays.items()})

    def _scale(self, key):
        span = self.hi[key] - self.lo[key]
        return np.where(span > 1e-6, span, 1.0).astype(np.float32), (span > 1e-6)

    def normalize(self, key: str, x):
        span, varies = self._scale(key)
        lo = self.lo[key]
        if isinstance(x, torch.Tensor):
            span, lo, varies = (torch.as_tensor(a, device=x.device) for a in (span, lo, varies))
            return torch.where(varies, (x - lo) / span * 2 - 1, torch.zeros_like(x))
        return np.where(varies, (x - lo) / span * 2 - 1, 0.0).astype(np.float32)

    def unnormalize(self, key: str, y):
        # A dimension that never varied decodes to its constant whatever the network says: the
        # network was trained to say 0 there, and (0 + 1) / 2 * 1 + lo would be lo + 0.5 (a
        # gripper command half a metre open, a quaternion turned by ~70 degrees).
        span, varies = self._scale(key)
        lo = self.lo[key]
        if isinstance(y, torch.Tensor):
            span, lo, varies = (torch.as_tensor(a, device=y.device) for a in (span, lo, varies))
            return torch.where(varies, (y + 1) / 2 * span + lo, lo)
        return np.where(varies, (y + 1) / 2 * span + lo, lo).astype(np.float32)

    def to_json(self) -> dict:
        return {"lo": {k: v.tolist() for k, v in self.lo.items()}, "hi": {k: v.tolist() for k, v in self.hi.items()}}

    @classmethod
    def from_json(cls, d: dict) -> Normalizer:
        return cls({k: np.asarray(v, np.float32) for k, v in d["lo"].items()}, {k: np.asarray(v, np.float32) for k, v in d["hi"].items()})

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=1))

    @classmethod
    def load(cls, path: str | Path) -> Normalizer:
        return cls.from_json(json.loads(Path(path).read_text()))


def idle_frames(action: np.ndarray, starts: np.ndarray, ends: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """1 where a frame's action repeats the previous frame's of the same episode (within ``tol``
    on every component), else 0; an episode's first frame is never idle. [N] int8."""
    idle = np.zeros(len(action), np.int8)
    if len(action) > 1:
        idle[1:] = np.abs(np.diff(action.astype(np.float64), axis=0)).max(axis=1) < tol
    idle[np.asarray(starts, np.int64)[np.asarray(ends) > np.asarray(starts)]] = 0
    return idle


def _images(rgb: np.ndarray, depth: np.ndarray, idx) -> tuple[torch.Tensor, torch.Tensor]:
    """Stored frames ``idx`` ([..., H, W, 3] uint8 colour, [..., H, W] depth in mm) channels
    first: rgb uint8 [..., 3, H, W] and depth in metres float32 [..., 1, H, W]."""
    return (
        torch.from_numpy(np.ascontiguousarray(np.moveaxis(rgb[idx], -1, -3))),
        torch.from_numpy(geo.depth_from_mm(depth[idx])[..., None, :, :]),
    )


def _camera_and_base_dm(points: np.ndarray, ext: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Base-frame points [N, K, 3] (metres) in each frame's camera frame (extrinsics ``ext``
    [N, 4, 4]) and in the base frame, flattened to [N, 3K] float32 decimetres."""
    cam = np.einsum("nij,nkj->nki", ext[:, :3, :3], points) + ext[:, None, :3, 3]
    return (10.0 * cam).reshape(len(points), -1).astype(np.float32), (10.0 * points).reshape(len(points), -1).astype(np.float32)


class FreeViewDataset(torch.utils.data.Dataset):
    """Windows over the chosen episodes of a store, held in memory (cpu-scale stores are small)."""

    def __init__(
        self,
        path: str | Path,
        episodes: list[int] | None = None,
        n_obs: int = 8,
        horizon: int = 8,
        normalizer: Normalizer | None = None,
        task: str | None = None,
        canonical: bool = False,
        privileged: bool = False,
        object_target: bool = False,
        drop_idle: bool = False,
        demo_target: str | None = None,
        calib_error: tuple[float, float] | None = None,
        calib_error_seed: int = 0,
    ):
        """``drop_idle``: leave out every frame whose action repeats the previous one exactly (the
        expert holding still while the arm settles), as if the episode went on without the wait.
        A policy trained on the waits sees the same still scene for several steps with the same
        target, cannot tell how long it has waited, and may hold still for good.
        ``demo_target``: a spec of :mod:`anyview.data.demo_targets`; each sample then carries
        ``demo_base`` and ``demo_cam`` (its newest frame's target, decimetres), computed over the
        whole episodes before any frame is dropped, from the actions alone.
        ``calib_error`` (metres, degrees): each sample's ``calib`` is the one a camera off by a
        rigid error is told, sizes uniform in [0, T] and [0, R] and directions uniform, drawn
        from (``calib_error_seed``, epoch, sample): training with calibration error. One window
        is one episode's frames, so it is seen through one wrong calibration, as at test; the
        store's calibration and every target derived from it stay the true ones."""
        root = open_store(path)
        if task is not None and root.attrs.get("task") != task:
            raise BadConfigError(f"{path} holds task {root.attrs.get('task')!r}, not {task!r}")
        if canonical and not has_canonical(root):
            raise BadConfigError(
                f"{path} has no canonical-view frames (the STN policies need them): "
                "generate the store with `anyview generate ... --canonical-view`"
            )
        if (privileged or object_target) and not has_object_state(root):
            raise BadConfigError(
                f"{path} has no data/object_state (policy.privileged and policy.aux_object_weight need the "
                "simulator's object poses): "
                "regenerate the store with this anyview version (`anyview generate ...`)"
            )
        self.canonical = bool(canonical)
        self.privileged = bool(privileged)
        self.task = root.attrs.get("task")
        ends = np.asarray(root["meta/episode_ends"][:], dtype=np.int64)
        starts = np.concatenate([[0], ends[:-1]])
        episodes = list(range(len(ends))) if episodes is None else list(episodes)
        if any(not 0 <= e < len(ends) for e in episodes):
            raise BadConfigError(f"episode indices out of range for a store of {len(ends)} episodes")
        self.n_obs, self.horizon = int(n_obs), int(horizon)
        # Copy the chosen episodes into contiguous arrays once; samples index into them.
        keep = np.ones(int(ends[-1]) if len(ends) else 0, bool)
        actions = np.asarray(root["data/action"][:])  # the whole store's: idle frames and demo targets need every episode
        if drop_idle:
            keep = idle_frames(actions, starts, ends) == 0
        rows = np.concatenate([np.arange(starts[e], ends[e])[keep[starts[e] : ends[e]]] for e in episodes]) if episodes else np.zeros(0, np.int64)  # fmt: skip
        sel = slice(None) if len(episodes) == len(ends) and keep.all() else rows
        self.rgb = np.asarray(root["data/rgb"][:][sel])
        self.depth = np.asarray(root["data/depth"][:][sel])
        self.state = np.asarray(root["data/state"][:][sel], np.float32)
        # Read once for both of its uses: the privileged state and the auxiliary target.
        objects = np.asarray(root["data/object_state"][:][sel], np.float32) if privileged or object_target else None
        if self.privileged:  # [N, 9] robot state + [N, K] object poses
            self.state = np.concatenate([self.state, objects], axis=1)
        self.action = np.asarray(actions[sel], np.float32)
        if self.canonical:
            self.canonical_rgb = np.asarray(root["data/canonical_rgb"][:][sel])
            self.canonical_depth = np.asarray(root["data/canonical_depth"][:][sel])
        self.calib = np.asarray(root["meta/calib"][:], np.float32)[episodes]
        self.calib_error, self.calib_error_seed = calib_error, int(calib_error_seed)
        self.intrinsics = np.asarray(root["meta/intrinsics"][:], np.float32)[episodes]
        lengths = np.asarray([int(keep[starts[e] : ends[e]].sum()) for e in episodes], np.int64)
        self.ep_start = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        self.ep_end = self.ep_start + lengths
        self.frame_episode = np.repeat(np.arange(len(episodes)), lengths)
        # The auxiliary heads' targets: base-frame points [N, K, 3] of each frame, given in each
        # frame's camera frame and in the base frame, in decimetres (a 1 cm error costs 0.01, the
        # scale of the diffusion loss). [N, 3K] each.
        ext = None
        if demo_target is not None or object_target:
            ext = np.asarray(root["meta/extrinsics"][:], np.float64)[episodes][self.frame_episode]  # [N,4,4]
        self.demo_cam = self.demo_base = None
        if demo_target is not None:
            from anyview.data.demo_targets import demo_targets

            # Over the whole store (the gripper threshold is the store's), then this subset's rows.
            pts = demo_targets(actions, ends, demo_target)[sel]
            self.demo_cam, self.demo_base = _camera_and_base_dm(pts.reshape(len(pts), -1, 3), ext)
        self.object_cam = self.object_base = None
        if object_target:
            # Every task object's position (object_state holds position + quaternion per object),
            # in key-point order: the camera frame is what the image itself shows.
            p = objects.reshape(len(objects), -1, 7)[:, :, :3].astype(np.float64)  # [N, K, 3]
            self.object_cam, self.object_base = _camera_and_base_dm(p, ext)
        self.normalizer = normalizer or Normalizer.fit({"state": self.state, "action": self.action})
        self.state_n = self.normalizer.normalize("state", self.state)
        self.action_n = self.normalizer.normalize("action", self.action)
        self.frame_arrays: dict[str, np.ndarray] = {}

    def frames(self, idx) -> tuple[torch.Tensor, torch.Tensor]:
        """The frames ``idx`` (an index array of any shape, or a slice) as every sample carries
        them: rgb uint8 [..., 3, H, W] and depth in metres float32 [..., 1, H, W]."""
        return _images(self.rgb, self.depth, idx)

    def attach_frames(self, arrays: dict[str, np.ndarray]) -> None:
        """Per-frame arrays [N_frames, ...], one row per frame of this dataset in its order, that
        every sample then carries over its observation window as it carries rgb ([n_obs, ...]
        per sample): a policy's once-per-store preprocessing of its frames (pm_dp's views)."""
        for key, a in arrays.items():
            if len(a) != len(self.rgb):
                raise ValueError(f"{key} has {len(a)} rows for a dataset of {len(self.rgb)} frames")
            if key in ("rgb", "depth", "state", "action", "calib", "intrinsics"):
                raise ValueError(f"{key} is a sample's own key; per-frame arrays need names of their own")
        self.frame_arrays = {**self.frame_arrays, **arrays}

    def __len__(self) -> int:
        return len(self.state)

    def indices(self, t: int) -> tuple[np.ndarray, np.ndarray, int]:
        e = self.frame_episode[t]
        s, n = self.ep_start[e], self.ep_end[e]
        obs = np.clip(np.arange(t - self.n_obs + 1, t + 1), s, n - 1)
        act = np.clip(np.arange(t, t + self.horizon), s, n - 1)
        return obs, act, int(e)

    def told_calib(self, ts: np.ndarray, episodes: np.ndarray, epoch: int = 0) -> torch.Tensor:
        """The calibration samples ``ts`` (of ``episodes``) are told [B, 7]: the true one, or
        with ``calib_error`` one off by a fresh random rigid error per sample and epoch."""
        if self.calib_error is None:
            return torch.from_numpy(self.calib[episodes])
        shift, rotvec = np.zeros((len(ts), 3)), np.zeros((len(ts), 3))
        for i, t in enumerate(ts):
            rng = np.random.default_rng([self.calib_error_seed, int(epoch), int(t), _CALIB_ERROR_STREAM])
            d, u = geo.random_unit_vectors(rng, 2), rng.random(2)
            shift[i], rotvec[i] = d[0] * u[0] * self.calib_error[0], d[1] * np.radians(u[1] * self.calib_error[1])
        return torch.from_numpy(geo.calib_with_error(self.calib[episodes].astype(np.float64), shift, rotvec).astype(np.float32))

    def batch(self, ts, epoch: int = 0) -> dict[str, torch.Tensor]:
        """The samples ``ts`` stacked, as ``torch.stack`` of :meth:`__getitem__` would give them
        (the same values, bit for bit), gathered with one fancy index per array instead of a
        Python loop over samples: the training loop's reader. ``epoch`` draws the samples'
        calibration errors (with ``calib_error``; :meth:`__getitem__` is epoch 0's)."""
        ts = np.asarray(ts, np.int64)
        e = self.frame_episode[ts]
        s, n = self.ep_start[e][:, None], self.ep_end[e][:, None] - 1
        obs = np.clip(ts[:, None] + np.arange(1 - self.n_obs, 1), s, n)  # [B, n_obs]
        act = np.clip(ts[:, None] + np.arange(self.horizon), s, n)  # [B, horizon]
        rgb, depth = self.frames(obs)
        out = {
            "rgb": rgb,
            "depth": depth,
            "state": torch.from_numpy(self.state_n[obs]),
            "action": torch.from_numpy(self.action_n[act]),
            "calib": self.told_calib(ts, e, epoch),
            "intrinsics": torch.from_numpy(self.intrinsics[e]),
        }
        if self.calib_error is not None:  # the store's own: what the told one is off from (pm_anchor's target)
            out["calib_true"] = torch.from_numpy(self.calib[e])
        if self.object_cam is not None:
            out["object_cam"] = torch.from_numpy(self.object_cam[obs[:, -1]])
            out["object_base"] = torch.from_numpy(self.object_base[obs[:, -1]])
        if self.demo_cam is not None:
            out["demo_cam"] = torch.from_numpy(self.demo_cam[obs[:, -1]])
            out["demo_base"] = torch.from_numpy(self.demo_base[obs[:, -1]])
        if self.canonical:
            out["canonical_rgb"], out["canonical_depth"] = _images(self.canonical_rgb, self.canonical_depth, obs)
        for key, a in self.frame_arrays.items():
            out[key] = torch.from_numpy(a[obs])
        return out

    def __getitem__(self, t: int) -> dict[str, torch.Tensor]:
        obs, act, e = self.indices(int(t))
        rgb, depth = self.frames(obs)
        item = {
            "rgb": rgb,
            "depth": depth,
            "state": torch.from_numpy(self.state_n[obs]),
            "action": torch.from_numpy(self.action_n[act]),
            "calib": self.told_calib(np.asarray([t]), np.asarray([e]))[0],
            "intrinsics": torch.from_numpy(self.intrinsics[e]),
        }
        if self.calib_error is not None:
            item["calib_true"] = torch.from_numpy(self.calib[e])
        if self.object_cam is not None:  # the newest frame's (auxiliary target, sim only)
            item["object_cam"] = torch.from_numpy(self.object_cam[obs[-1]])
            item["object_base"] = torch.from_numpy(self.object_base[obs[-1]])
        if self.demo_cam is not None:  # the newest frame's (auxiliary target from the demonstrations)
            item["demo_cam"] = torch.from_numpy(self.demo_cam[obs[-1]])
            item["demo_base"] = torch.from_numpy(self.demo_base[obs[-1]])
        if self.canonical:
            item["canonical_rgb"], item["canonical_depth"] = _images(self.canonical_rgb, self.canonical_depth, obs)
        for key, a in self.frame_arrays.items():
            item[key] = torch.from_numpy(a[obs])
        return item
