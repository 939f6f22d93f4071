"""The policy `anyview serve` loads once, and the sessions that share it.

A session is one connected robot. It owns exactly what an evaluation episode owns — the
observation history, the action queue, the random stream of the sampling noise and the camera
calibration — by owning a :class:`anyview.evaluation.agents.ChunkAgent`, the very object that
runs in-process evaluation. Nothing of it is shared with another session: two robots on one
server never see each other's frames or noise, and the same seed and frames give the same
actions, bit for bit, as ``anyview eval`` on the same device with the same thread count.
"""

from __future__ import annotations

import secrets
from dataclasses import dataclass

import numpy as np
import torch

from anyview.errors import BadConfigError
from anyview.evaluation.agents import ChunkAgent
from anyview.serve.protocol import PROTOCOL_VERSION, ProtocolError
from anyview.serve.validation import Frame, ObservationSpec, Reset

ROBOT_STATE_DIM = 9  # SPEC §3: what a robot sends as ``state``; privileged object poses come apart


@dataclass
class ServedPolicy:
    """A loaded checkpoint and what every session of the server shares (read-only)."""

    policy: torch.nn.Module
    spec: ObservationSpec
    n_obs: int
    horizon: int
    n_action_steps: int  # default per session; a reset may ask for fewer
    device: str
    describe: dict  # anyview.evaluation.runner.describe_checkpoint of the checkpoint
    checkpoint: str
    estimator: torch.nn.Module | None = None

    def hello(self) -> dict:
        """The hello reply, less what the server adds (sessions, limits)."""
        d = self.describe
        data = d.get("data") or {}
        import anyview

        return {
            "type": "hello", "server": "anyview", "version": anyview.__version__, "protocol": PROTOCOL_VERSION,
            "policy": d["policy"], "checkpoint": self.checkpoint, "train_step": d.get("step"),
            "task": data.get("task"), "view_space": data.get("view_space"), "train_seeds": list(data.get("seeds", [])),
            "n_obs": self.n_obs, "horizon": self.horizon, "n_action_steps": self.n_action_steps,
            "image_size": self.spec.image_size, "observations": self.spec.describe(),
            "privileged": bool(self.spec.object_state_dim), "background_removal": d.get("background_removal", "none"),
            "train_labels": d.get("train_labels"),
            "calibration": {"required": True, "estimated": self.estimator is not None},
            "action": {"shape": [self.horizon, 9], "frame": "robot base", "layout": "x y z qw qx qy qz g_left g_right (absolute targets)"},
            "fps": data.get("fps", 10), "device": self.device,  # the control rate it was trained at
        }  # fmt: skip


def load_served(checkpoint: str, estimator: str | None = None, device: str = "cpu", n_action_steps: int | None = None,
                use_ema: bool = True) -> ServedPolicy:  # fmt: skip
    """Load a policy checkpoint (and an optional calibration estimator) for serving; refuses a
    checkpoint that cannot be served before anything listens."""
    from anyview.evaluation.runner import describe_checkpoint
    from anyview.policies.loading import load_policy

    desc = describe_checkpoint(checkpoint)
    if desc["policy"] == "calib_est":
        raise BadConfigError(f"{checkpoint} is a calibration estimator: serve a policy with --checkpoint and pass it as --estimator")
    if n_action_steps is None:  # the policy's own (policy.n_action_steps)
        n_action_steps = int(desc["n_action_steps"])
    if not 1 <= n_action_steps <= desc["horizon"]:
        raise BadConfigError(f"--n-action-steps must be in [1, {desc['horizon']}] (the policy's horizon), got {n_action_steps}")
    policy = load_policy(checkpoint, use_ema=use_ema).to(device)
    pc = policy.config
    spec = ObservationSpec(
        image_size=int(desc["image_size"]),
        images=pc.encoder != "none",  # a state-only DP / FP (policies' NO_ENCODER) reads no images
        state_dim=ROBOT_STATE_DIM,
        object_state_dim=int(pc.state_dim) - ROBOT_STATE_DIM if desc["privileged"] else 0,
    )
    est = None
    if estimator is not None:
        ed = describe_checkpoint(estimator)
        if ed["policy"] != "calib_est":
            raise BadConfigError(f"--estimator {estimator} is a {ed['policy']} checkpoint, not a calib_est run")
        if int(ed["image_size"]) != spec.image_size:
            raise BadConfigError(f"--estimator {estimator} takes {ed['image_size']} px images, the policy {spec.image_size} px")
        est = load_policy(estimator).to(device)
    return ServedPolicy(policy, spec, int(desc["n_obs"]), int(desc["horizon"]), int(n_action_steps), device, desc,
                        str(checkpoint), est)  # fmt: skip


class Session:
    """One connection's episode state. ``reset`` and ``infer`` are called one at a time (the
    server handles a connection's messages in order); ``infer`` runs in the model thread."""

    def __init__(self, served: ServedPolicy, session_id: int) -> None:
        self.served = served
        self.id = session_id
        self.agent: ChunkAgent | None = None
        self.reset_request: Reset | None = None
        self.steps = 0

    def reset(self, r: Reset) -> dict:
        s = self.served
        if r.estimated and s.estimator is None:
            raise ProtocolError("calib 'estimated' needs a server started with --estimator RUN (a calib_est run); send the calibration instead")
        # A robot that sends no seed gets a fresh random stream, reported so the episode can be replayed.
        seed = r.seed if r.seed is not None else secrets.randbits(63)
        agent = ChunkAgent(s.policy, s.n_obs, r.n_action_steps or s.n_action_steps, r.calib_noise, device=s.device,
                           estimator=s.estimator if r.estimated else None)  # fmt: skip
        agent.reset(seed)
        self.agent, self.reset_request, self.steps = agent, r, 0
        return {"type": "reset", "session": self.id, "seed": seed, "n_action_steps": agent.n_action_steps,
                "calib": "estimated" if r.estimated else "given"}  # fmt: skip

    def observation(self, f: Frame) -> dict:
        """The evaluator's observation dict (FreeViewEnv.observe's keys) of a frame."""
        r = self.reset_request
        obs: dict = {"state": f.state, "intrinsics": r.intrinsics}
        if not r.estimated:  # estimated: the agent tells the policy its estimate, there is no true pose
            obs["calib"], obs["extrinsics"] = r.calib, r.extrinsics
        if self.served.spec.images:
            obs["rgb"], obs["depth"] = f.rgb, f.depth
        if f.object_state is not None:
            obs["object_state"] = f.object_state
        return obs

    def infer(self, f: Frame) -> dict:
        if self.agent is None:
            raise ProtocolError("no calibration yet: send reset (intrinsics with extrinsics and/or calib, or "
                                "calib='estimated') before infer")  # fmt: skip
        a = self.agent
        with torch.inference_mode():
            action = a.act(self.observation(f))
        self.steps += 1
        reply = {
            "type": "infer", "action": np.asarray(action, np.float64), "chunk": a.plan,
            "chunk_index": a.n_action_steps - 1 - len(a.queue),  # which of chunk's rows ``action`` is
            "new_chunk": a.predict_s is not None, "step": self.steps - 1,
            "policy_ms": 0.0 if a.predict_s is None else 1000.0 * a.predict_s,
        }  # fmt: skip
        if a.estimator is not None:
            reply["calib_estimate"] = np.asarray(a.estimate, np.float64)
        return reply
