"""Training configs: :class:`TrainConfig`, the YAML presets (``configs/<name>.yaml``, one may
extend another with ``base:``) and ``key=value`` overrides on top of them."""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass, field, fields

import yaml

from anyview import distributed as D
from anyview.config_types import check_types
from anyview.errors import BadConfigError
from anyview.policies.base import PolicyConfig
from anyview.run_layout import CONFIG_DIR, preset_path


@dataclass
class TrainConfig:
    """Everything a run needs besides the data; YAML presets set these, key=value overrides."""

    batch_size: int = 64
    lr: float = 5e-4  # paper: 5e-4
    weight_decay: float = 1e-6
    betas: tuple[float, float] = (0.95, 0.999)
    warmup_steps: int = 50
    epochs: int = 10  # stage 1 (or the only stage)
    stage2_epochs: int = 3  # calibration policies: stage 2
    max_steps: int | None = None  # stop each stage after this many steps (smoke runs)
    val_fraction: float = 0.1
    ema: bool = True
    checkpoint_every: int = 500  # steps between periodic checkpoints step_N.pt; 0: none (a resume reads last.pt)
    log_every: int = 20
    # Steps between writes of checkpoints/last.pt (None: every log_every steps), and at the last
    # step. A resume is exact from any step; this only sets how many steps a killed run repeats.
    last_every: int | None = None
    # "bf16": the loss and its backward under CPU/GPU autocast to bfloat16 (weights, optimiser
    # and EMA stay float32; the convolutions and matmuls run in bf16). "fp32": plain float32.
    # "auto": bf16 where the device computes it natively (AVX-512 BF16 / AMX CPUs, recent GPUs),
    # else fp32 -- an AVX2 CPU emulates bf16 and runs it many times slower (loop.native_bf16).
    precision: str = "fp32"
    # AdamW as one fused kernel over all parameters (torch's fused=True) instead of a loop over
    # tensors: faster, the same update up to float rounding.
    fused_adamw: bool = False
    # Gather the next batches in a background thread while the step runs (the same batches).
    prefetch: bool = False
    # Draw every frame's pm_view (workspace / top_down) once before the first step and hand the
    # steps those views instead of lifting and splatting each frame again (the same bits; see
    # PointMapDiffusionPolicy.view_cache, which declines where a view is not the frame's alone).
    # It holds the views in memory: ~64 KB per frame at pm_view_size 64.
    view_cache: bool = True
    seed: int = 0
    threads: int | None = None  # torch CPU threads; None = torch's default
    # Train without the frames whose action repeats the previous one (the expert's settle waits;
    # see FreeViewDataset's drop_idle). Off by default: it changes what the policy imitates.
    drop_idle_frames: bool = False
    # "3cm,3deg": train with calibration error. Each sample's told calibration is off by a rigid
    # error up to this size (FreeViewDataset's calib_error), for every policy that reads the
    # calibration; the camera's true pose and the targets stay exact. None: the store's own.
    # (policy.calib_noise is the paper's sigma on the 7 numbers, for its twin's Tables 9-11.)
    calib_error: str | None = None
    policy: PolicyConfig = field(default_factory=PolicyConfig)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["betas"] = list(self.betas)
        d["policy"] = self.policy.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        d = dict(d)
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise BadConfigError(f"unknown training config keys: {sorted(unknown)}")
        check_types(cls, {k: v for k, v in d.items() if k != "policy"})
        pol = PolicyConfig.from_dict(d.pop("policy", {}))
        if "betas" in d:
            d["betas"] = tuple(d["betas"])
        return cls(policy=pol, **d)


# Preset keys that are augmentation for action policies but break a policy's own contract: the
# estimator regresses the pose through the principal point, which a random crop moves.
_PRESET_KEYS_NOT_FOR = {"calib_est": ("crop",)}


def load_preset(name: str, policy: str | None = None) -> dict:
    """The preset's config dict; for ``policy``, without the preset keys that do not apply to it
    (dropped with a note; the same key set as an explicit override still reaches the policy's check)."""
    d = _read_preset(name)
    pol = d.get("policy") or {}
    for key in _PRESET_KEYS_NOT_FOR.get(policy or "", ()):
        if pol.get(key) is not None:
            if D.is_main():
                print(f"note: the {name} preset's policy.{key}={pol[key]} is off for {policy}", flush=True)
            pol[key] = None
    return d


def _read_preset(name: str, seen: tuple[str, ...] = ()) -> dict:
    """A preset file's dict; one with ``base: OTHER`` is OTHER's dict with its own keys on top
    (``policy`` merged key by key), so a variant preset states only what it changes."""
    if name in seen:
        raise BadConfigError(f"preset {name!r} is its own base ({' -> '.join((*seen, name))})")
    path = preset_path(name)
    if not path.exists():
        valid = sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))
        raise BadConfigError(f"unknown preset {name!r}; valid presets: {', '.join(valid)}")
    d = yaml.safe_load(path.read_text()) or {}
    base = d.pop("base", None)
    if base is None:
        return d
    merged = _read_preset(str(base), (*seen, name))
    policy = {**(merged.get("policy") or {}), **(d.pop("policy", None) or {})}
    return {**merged, **d, "policy": policy}


_FLOAT_RE = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def apply_overrides(d: dict, overrides: list[str]) -> dict:
    """``key=value`` and ``policy.key=value`` (YAML-parsed values) onto a config dict."""
    d = json.loads(json.dumps(d))
    for item in overrides:
        if "=" not in item:
            raise BadConfigError(f"override {item!r} is not key=value")
        key, raw = item.split("=", 1)
        value = yaml.safe_load(raw)
        if isinstance(value, str) and _FLOAT_RE.fullmatch(value):
            value = float(value)  # YAML 1.1 reads 1e-4 (no dot) as a string
        target = d
        parts = key.split(".")
        for p in parts[:-1]:
            target = target.setdefault(p, {})
        if parts[-1] not in target and not (len(parts) == 1 and parts[0] in {f.name for f in fields(TrainConfig)}) and parts[0] != "policy":
            raise BadConfigError(f"unknown config key {key!r}")
        target[parts[-1]] = value
    return d
