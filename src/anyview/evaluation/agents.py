"""What acts in an evaluation rollout: a trained policy behind an observation history.

:class:`ChunkAgent` turns a policy's contract (observation history in, action chunk out; see
:class:`anyview.policies.base.Policy`) into one action per control step: it keeps the last
``n_obs`` observations (the first one repeated before the episode has that many, as the
training windows do), asks for a chunk when its queue is empty and executes the first
``n_action_steps`` actions of it. Everything random in an episode — the sampling noise and
the calibration noise — comes from the episode's seed, so an episode's result does not depend
on which process ran it or what ran before.

A policy trained with ``policy.privileged=true`` (sim-only, rung 0 of the diagnostic ladder) is
given, as its state, the robot state followed by the env's ``object_state`` (the task objects'
simulator poses), exactly as the training store's data/state and data/object_state were joined.

:class:`ExpertPolicy` and :class:`RandomPolicy` obey the same contract; the tests put them
through this same loop (the expert must succeed, a random policy must not).
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np
import torch

from anyview import geometry as geo
from anyview.errors import BadConfigError

# Streams of an episode's seed used here; the environment uses SeedSequence(seed).spawn(3).
_SAMPLING_STREAM = 11
_CALIB_STREAM = 12


def history_batch(history: list[dict], calib: np.ndarray, device: str | torch.device = "cpu") -> dict[str, torch.Tensor]:
    """Batch-of-one tensors of an observation history, in the layout policies train on:
    rgb uint8 [1,n,3,H,W], depth metres [1,n,1,H,W], state [1,n,9] (un-normalised; [1,n,9+K]
    for a privileged policy, see :func:`privileged_obs`),
    calib [1,7] (what the policy is told), intrinsics [1,4], extrinsics [1,4,4] (when the
    observation has them: no policy reads them, and a served session told "estimated" has none)."""
    last = history[-1]
    out = {"state": torch.from_numpy(np.stack([o["state"] for o in history]).astype(np.float32))[None]}
    if "rgb" in last:
        rgb = np.stack([o["rgb"] for o in history]).transpose(0, 3, 1, 2)
        out["rgb"] = torch.from_numpy(np.ascontiguousarray(rgb))[None]
        out["depth"] = torch.from_numpy(np.stack([o["depth"] for o in history]).astype(np.float32)[:, None] / 1000.0)[None]
    out["calib"] = torch.from_numpy(np.asarray(calib, np.float32))[None]
    out["intrinsics"] = torch.from_numpy(np.asarray(last["intrinsics"], np.float32))[None]
    if "extrinsics" in last:
        out["extrinsics"] = torch.from_numpy(np.asarray(last["extrinsics"], np.float32))[None]
    return {k: v.to(device) for k, v in out.items()}


def is_privileged(policy) -> bool:
    """Whether ``policy`` was trained with the simulator's object poses in its state."""
    return bool(getattr(getattr(policy, "config", None), "privileged", False))


def privileged_obs(obs: dict, state_dim: int | None = None) -> dict:
    """``obs`` with ``state`` = [robot state (9), object_state (K)]: what a privileged policy
    sees (the layout of its training windows). ``state_dim`` (9 + K) is checked when given."""
    if "object_state" not in obs:
        raise BadConfigError("a privileged policy needs the simulator's object_state in the observation (sim only)")
    state = np.concatenate([np.asarray(obs["state"], np.float32), np.asarray(obs["object_state"], np.float32)])
    if state_dim is not None and len(state) != state_dim:
        raise BadConfigError(
            f"the privileged policy was trained on a state of {state_dim} values, the env gives "
            f"{len(obs['state'])} + {len(obs['object_state'])} object-state values (another task?)"
        )
    return {**obs, "state": state}


class ChunkAgent:
    """Runs a chunk-predicting policy one control step at a time."""

    def __init__(self, policy, n_obs: int, n_action_steps: int, calib_noise: float = 0.0, device: str = "cpu",
                 estimator=None, self_calib_frames: int = 0, calib_error: tuple[float, float] | None = None,
                 self_calib_every: int = 1, self_calib_routine: int = 0):  # fmt: skip
        """``estimator``: a trained calibration estimator (issue 10); the policy is then told the
        running mean of its per-frame estimates over the episode instead of the true calibration.
        ``self_calib_frames`` K > 0: markerless self-calibration (issue 34, ``--calib self``); the
        policy is told the estimate fitted to the episode's own first K frames (depth and joint
        positions; refitted as each arrives, then kept), never the true calibration.
        ``calib_error`` (metres, degrees): the policy is told a calibration off by a rigid error of
        exactly that size, in directions drawn per episode (``--calib-error``); with
        ``self_calib_frames``, that rough calibration is what the markerless fit starts from and
        what the policy is told until a fit succeeds. ``self_calib_every`` N: the fit takes one
        frame every N control steps from the first (1: the first K frames), so that the frames see
        the arm in other poses; without a given calibration the robot holds until a first fit.
        ``self_calib_routine`` R > 0: before each episode the arm shows itself to the camera at R
        poses over the workspace (:mod:`anyview.sim.calibration_routine`, rendered on a copy of
        the state, so the episode is unchanged) and the fit uses those frames instead; the
        episode's own frames are fitted as above only when the routine's fit fails."""
        if n_action_steps < 1:
            raise ValueError(f"n_action_steps must be >= 1, got {n_action_steps}")
        self.policy = policy
        self.estimator = estimator
        self.n_obs = int(n_obs)
        self.n_action_steps = int(n_action_steps)
        self.calib_noise = float(calib_noise)
        self.calib_error = calib_error
        self.device = device
        self.plan: np.ndarray | None = None  # the last predicted chunk [horizon, 9], base frame
        self.predict_s: float | None = None  # seconds of the last act()'s prediction; None: it popped the queue
        # policy.privileged: the object poses join the state before it goes into the history.
        self.privileged = is_privileged(policy)
        self.state_dim = getattr(policy.config, "state_dim", None) if self.privileged else None
        self.self_calib_frames = int(self_calib_frames)
        self.self_calib_every = int(self_calib_every)  # control steps between the fit's frames
        self.self_calib_routine = int(self_calib_routine)  # poses of the calibration routine (0: none)
        self._robot_mesh = None  # built from the first episode's env, then reused

    def reset(self, seed: int, env=None) -> None:
        ss = np.random.SeedSequence([int(seed), _SAMPLING_STREAM])
        self.generator = torch.Generator(device=self.device).manual_seed(int(ss.generate_state(1, np.uint64)[0]) >> 1)
        # A miscalibrated camera is off by the same amount for the whole episode.
        self.calib_offset = np.random.default_rng([int(seed), _CALIB_STREAM]).normal(0.0, 1.0, 7) * self.calib_noise
        self.calib_shift = episode_calib_error(seed, self.calib_error)
        self.history: deque = deque(maxlen=self.n_obs)
        self.queue: deque = deque()
        self.plan = None
        self.estimate: np.ndarray | None = None
        self.estimate_errors: list[dict] = []
        if self.estimator is not None:
            from anyview.policies.calib_est.modeling import RunningCalibration

            self.running = RunningCalibration()
        if self.self_calib_frames:
            from anyview.markerless import RobotMesh

            if self._robot_mesh is None:
                self._robot_mesh = RobotMesh.from_scene(env.scene) if env is not None else RobotMesh.panda()
            self.self_frames: list = []
            self.steps = 0  # control steps of the episode so far
            self.self_fit = None  # the last FitResult
            self.self_failures: list[str] = []
            self.routine_fitted, self.routine_poses = False, 0
            if self.self_calib_routine:
                self._fit_routine(env)
        if hasattr(self.policy, "reset"):
            self.policy.reset(env)

    def told_calib(self, obs: dict) -> np.ndarray:
        """The calibration the policy is given: the true one plus this episode's noise, or the
        estimator's running estimate."""
        if self.estimator is not None or self.self_calib_frames:
            return self.estimate
        return told_calib(np.asarray(obs["calib"], np.float64) + self.calib_offset, self.calib_shift)

    def _fit_routine(self, env) -> None:
        """The markerless fit to the calibration routine's frames, from the given rough calibration
        if any, else (or when that fails) from the coarse search. The true calibration only scores
        it; a failed fit leaves the episode's own frames to do it."""
        from anyview.markerless import Frame, MarkerlessError, fit_episode
        from anyview.policies.calib_est.modeling import calib_errors
        from anyview.sim.calibration_routine import routine_frames

        if env is None or not hasattr(env, "scene"):
            raise BadConfigError("a calibration routine needs the simulator's env (not a served robot)")
        shown = routine_frames(env, self.self_calib_routine)
        self.routine_poses = len(shown)
        frames = [Frame(f.depth, f.joints, i) for i, f in enumerate(shown)]
        if not frames:
            self.self_failures.append("routine: no pose reachable clear of the scene")
            return
        # From the rough calibration the cell was given (--calib-error), then from the coarse search.
        given = None if self.calib_shift is None else told_calib(np.asarray(env.camera.calib, np.float64), self.calib_shift)
        for start in ([geo.calib_to_pose(given)] if given is not None else []) + [None]:
            try:
                r, _ = fit_episode(frames, env.camera.intrinsics, self._robot_mesh, start=start)
                break
            except MarkerlessError as e:
                self.self_failures.append(f"routine, {len(frames)} poses, from {'the given' if start is not None else 'nothing'}: {e}")
        else:
            return
        self.self_fit, self.estimate, self.routine_fitted = r, np.asarray(r.calib, np.float64), True
        err = calib_errors(self.estimate, np.asarray(env.camera.calib, np.float64))
        self.estimate_errors.append({**err, "frames": 0, "frames_used": r.frames, "residual_mm": r.residual_mm, "routine": True})

    def _update_self_calib(self, obs: dict) -> None:
        """Refit the markerless estimate with this frame while fewer than K were used. The fit reads
        the depth, the joint positions and the intrinsics; the true calibration only scores it."""
        from anyview.markerless import Frame, MarkerlessError, fit_episode
        from anyview.policies.calib_est.modeling import calib_errors

        step, self.steps = self.steps, self.steps + 1
        if self.routine_fitted or len(self.self_frames) >= self.self_calib_frames or step % self.self_calib_every:
            return
        self.self_frames.append(Frame(np.asarray(obs["depth"]), np.asarray(obs["joints"], np.float64), len(self.self_frames)))
        # From the last estimate once there is one (the first frames differ little, so the coarse
        # search has little motion to go on), else from the calibration the cell was given (with
        # --calib-error: a rough one to refine), else from the coarse search. A frame that does
        # not show the robot is left out, as `anyview calibrate --markerless` does.
        given = None if self.calib_shift is None else told_calib(np.asarray(obs["calib"], np.float64), self.calib_shift)
        first = self.estimate if self.estimate is not None else given
        start = None if first is None else geo.calib_to_pose(first)
        try:
            r, _ = fit_episode(self.self_frames, obs["intrinsics"], self._robot_mesh, start=start)
        except MarkerlessError as e:  # keep the last estimate (none yet: the given one, else the robot waits a step)
            self.self_failures.append(f"after {len(self.self_frames)} frames: {e}")
            if self.estimate is None and given is not None:
                self.estimate = given
            return
        self.self_fit, self.estimate = r, np.asarray(r.calib, np.float64)
        if "calib" in obs:
            err = calib_errors(self.estimate, np.asarray(obs["calib"], np.float64))
            self.estimate_errors.append({**err, "frames": len(self.self_frames), "frames_used": r.frames,
                                         "residual_mm": r.residual_mm})  # fmt: skip

    def _update_estimate(self, obs: dict) -> None:
        from anyview.policies.calib_est.modeling import calib_errors

        # The estimator sees only the frame, the state and the intrinsics; the true calibration
        # in ``obs`` is read only to score the estimate.
        batch = history_batch([obs], np.zeros(7), self.device)
        batch.pop("calib")
        batch.pop("extrinsics", None)
        c, r = self.estimator.estimate(batch)
        self.estimate = self.running.add(c[0].double().cpu().numpy(), r[0].double().cpu().numpy())
        if "calib" in obs:  # a served robot session has no true calibration to score against
            self.estimate_errors.append(calib_errors(self.estimate, np.asarray(obs["calib"], np.float64)))

    def episode_extras(self) -> dict:
        """Per-episode fields for eval_info.json: the estimate's error when it was first used and at the end."""
        if self.self_calib_frames:
            extras = estimate_extras(self.estimate_errors)
            extras["calib_self"] = {
                "frames": len(self.self_frames), "calib": None if self.estimate is None else [float(x) for x in self.estimate],
                "residual_mm": None if self.self_fit is None else self.self_fit.residual_mm,
                "cpu_s": None if self.self_fit is None else self.self_fit.cpu_s, "failures": self.self_failures,
                "routine_poses": self.routine_poses, "from_routine": self.routine_fitted,
            }  # fmt: skip
            return extras
        return estimate_extras(self.estimate_errors if self.estimator is not None else [])

    def act(self, obs: dict) -> np.ndarray:
        seen = privileged_obs(obs, self.state_dim) if self.privileged else obs
        if not self.history:
            self.history.extend([seen] * self.n_obs)
        else:
            self.history.append(seen)
        if self.estimator is not None:
            self._update_estimate(obs)  # the estimator sees the plain 9-D state
        if self.self_calib_frames:
            self._update_self_calib(obs)
            if self.estimate is None:  # no fit yet: hold the current pose, try again with the next frame
                self.predict_s = None
                return np.asarray(obs["state"], np.float64).copy()
        self.predict_s = None
        if not self.queue:
            t0 = time.perf_counter()
            batch = history_batch(list(self.history), self.told_calib(obs), self.device)
            chunk = self.policy.predict_action(batch, generator=self.generator)[0].detach().cpu().numpy().astype(np.float64)
            self.predict_s = time.perf_counter() - t0
            if not np.all(np.isfinite(chunk)):
                raise FloatingPointError("the policy predicted a non-finite action")
            self.plan = chunk
            self.queue.extend(chunk[: self.n_action_steps])
        return self.queue.popleft()


def episode_calib_error(seed: int, size: tuple[float, float] | None) -> tuple[np.ndarray, np.ndarray] | None:
    """The episode's rigid calibration error of ``size`` (metres, degrees): (the camera centre's
    shift, the rotation vector), directions uniform on the sphere from the episode's seed, the
    same stream as ``--calib-noise``'s (the two exclude each other). None: no error."""
    if size is None:
        return None
    rng = np.random.default_rng([int(seed), _CALIB_STREAM])
    d = geo.random_unit_vectors(rng, 2)
    return d[0] * size[0], d[1] * np.radians(size[1])


def told_calib(calib: np.ndarray, error: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
    """``calib`` as told under the episode's rigid ``error`` (None: unchanged)."""
    return calib if error is None else geo.calib_with_error(calib, *error)


def estimate_extras(errors: list[dict]) -> dict:
    """eval_info.json's per-episode calibration-estimate errors (first and last frame)."""
    if not errors:
        return {}
    return {"calib_estimate_error": {"first": errors[0], "last": errors[-1]}}


class ServedAgent:
    """The agent of ``anyview eval --server``: the simulator plays the robot of a served policy.

    An episode is one ``reset`` of the server's session (the episode's seed, calibration and
    calibration noise) and one ``infer`` per control step. The session runs a :class:`ChunkAgent`
    on the server, so the actions are the in-process evaluator's, bit for bit, when the server runs
    on the same device and thread count. A connection dropped mid-episode would restart the
    history, so it fails the evaluation instead of silently changing its result."""

    def __init__(self, client, n_action_steps: int, calib_noise: float = 0.0, estimated: bool = False,
                 calib_error: tuple[float, float] | None = None) -> None:  # fmt: skip
        self.client = client
        self.n_action_steps = int(n_action_steps)
        self.calib_noise = float(calib_noise)
        self.calib_error = calib_error  # applied here: the server is told the wrong camera, as a robot would tell it
        self.estimated = estimated
        self.privileged = "object_state" in client.hello["observations"]
        self.plan: np.ndarray | None = None

    def reset(self, seed: int, env=None) -> None:
        self.seed, self.started, self.plan = int(seed), False, None
        self.estimate_errors: list[dict] = []

    def act(self, obs: dict) -> np.ndarray:
        if not self.started:  # the camera is known from the first frame on (fixed for the episode)
            if self.estimated:
                cam = {"calib": "estimated"}
            elif self.calib_error is None:
                cam = {"calib": obs["calib"], "extrinsics": obs["extrinsics"]}
            else:
                told = told_calib(np.asarray(obs["calib"], np.float64), episode_calib_error(self.seed, self.calib_error))
                cam = {"calib": told, "extrinsics": geo.calib_to_pose(told)}
            self.client.reset(intrinsics=obs["intrinsics"], seed=self.seed, n_action_steps=self.n_action_steps,
                              calib_noise=self.calib_noise or None, **cam)  # fmt: skip
        step = self.client.infer(obs["state"], obs.get("rgb"), obs.get("depth"), obs["object_state"] if self.privileged else None)
        if step.reconnected and self.started:
            from anyview.client import ServerUnavailable

            raise ServerUnavailable(f"the connection to {self.client.url} dropped mid-episode (seed {self.seed}); the served history restarted")
        self.started = True
        self.plan = step.chunk
        if step.calib_estimate is not None:
            from anyview.policies.calib_est.modeling import calib_errors

            self.estimate_errors.append(calib_errors(step.calib_estimate, np.asarray(obs["calib"], np.float64)))
        return step.action

    def episode_extras(self) -> dict:
        return estimate_extras(self.estimate_errors)

    def close(self) -> None:
        self.client.close()


class ExpertPolicy:
    """The task's scripted expert behind the policy contract: a chunk of one action from the
    newest state of the history (so the history must end with the current frame)."""

    horizon = 1

    def reset(self, env) -> None:
        self.env = env
        # Planned now, from the start state: an agent may hold still for a few frames first
        # (self-calibration) and the env plans only when asked.
        env.expert  # noqa: B018

    def predict_action(self, obs: dict[str, torch.Tensor], generator=None) -> torch.Tensor:
        state = obs["state"][0, -1].cpu().numpy()
        a = self.env.expert.act({"state": state})
        return torch.from_numpy(np.asarray(a, np.float32))[None, None]


class RandomPolicy:
    """Uniformly random targets in the task's workspace, gripper pointing down with a random
    yaw, random finger openings: a floor any trained policy must beat."""

    horizon = 8

    def reset(self, env) -> None:
        self.workspace = env.task.workspace
        self.finger_range = env.scene.finger_range

    def predict_action(self, obs: dict[str, torch.Tensor], generator=None) -> torch.Tensor:
        g = generator
        u = torch.rand(self.horizon, 6, generator=g, dtype=torch.float64).numpy()
        lo, hi = np.asarray(self.workspace.lo), np.asarray(self.workspace.hi)
        chunk = []
        for k in range(self.horizon):
            pos = lo + u[k, :3] * (hi - lo)
            yaw = (u[k, 3] * 2 - 1) * np.pi
            quat = geo.quat_mul(geo.quat_from_rotvec([0.0, 0.0, yaw]), [0.0, 1.0, 0.0, 0.0])
            fr = self.finger_range
            fingers = fr[:, 0] + u[k, 4:6] * (fr[:, 1] - fr[:, 0])
            chunk.append(np.concatenate([pos, quat, fingers]))
        return torch.from_numpy(np.asarray(chunk, np.float32))[None]
