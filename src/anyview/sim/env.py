"""FreeViewEnv: a task seen from a new, calibrated camera every episode.

    env = FreeViewEnv("lift_cube", image_size=96)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(action)   # action: 9-D, SPEC §3

Observations follow SPEC §3: ``rgb`` uint8 [H,W,3], ``depth`` uint16 mm [H,W], ``state``
float32 [9], and the camera's ``intrinsics`` [4], ``extrinsics`` (T_cam_from_base) [4,4] and
``calib`` [7], ``joints`` float32 [9] (the arm's 7 joint angles and the 2 finger joints), plus
``object_state`` [K] (privileged, sim-only: the task objects' poses,
:meth:`anyview.sim.tasks.base.Task.object_state`). One seed fixes the whole episode: object
placement, initial arm pose and camera come from independent streams of it, so a different
view space leaves the objects where they were.
"""

from __future__ import annotations

import numpy as np

from anyview import geometry as geo
from anyview.errors import BadConfigError, UnknownNameError
from anyview.sim.camera import Camera, ViewSpace
from anyview.sim.control import FastControl
from anyview.sim.placement import CentredRng
from anyview.sim.render import RenderSettings, RgbdRenderer
from anyview.sim.scene import CONTROL_FREQ, Scene, TaskEnv
from anyview.sim.tasks import Task, make_task

STATE_DIM = 9
ACTION_DIM = 9
CALIB_DIM = 7

# The gripper works pointing down, where q and -q of its quaternion both have w near 0.
# States take the sign nearest this reference so they stay continuous there.
STATE_QUAT_REF = np.array([0.0, 1.0, 0.0, 0.0])


def episode_streams(seed: int) -> list[np.random.SeedSequence]:
    """The independent streams of an episode's seed: scene, robot start, camera."""
    return np.random.SeedSequence(int(seed)).spawn(3)


def episode_camera(view_space: ViewSpace, seed: int, width: int, height: int) -> Camera:
    """The camera :meth:`FreeViewEnv.reset` draws for ``seed`` from ``view_space``, without a
    simulator: a view space can be scored on many seeds' cameras at the cost of a projection."""
    return view_space.sample(np.random.default_rng(episode_streams(seed)[2]), width, height)


class FreeViewEnv:
    """A robosuite task with a free-view RGB-D camera and SPEC §3 observations and actions."""

    def __init__(
        self,
        task: str | Task,
        image_size: int | tuple[int, int] = 96,
        view_space: str | ViewSpace = "default",
        render: RenderSettings | None = None,
        init_joint_noise: float = 0.02,
        mesh_max_faces: int | None = 2000,
        images: bool = True,
    ):
        self.task = make_task(task) if isinstance(task, str) else task
        if isinstance(image_size, int):
            image_size = (image_size, image_size)
        self.height, self.width = (int(s) for s in image_size)
        if not (8 <= self.width <= 2048 and 8 <= self.height <= 2048):
            raise BadConfigError(f"image size must be 8-2048 px, got {self.height}x{self.width}")
        self.view_spaces = self.task.spaces()
        self.view_space = self._resolve_view_space(view_space)
        self.init_joint_noise = float(init_joint_noise)
        self.images = images  # False: observations without rgb/depth (scripted experts, checks)

        self._rs = TaskEnv(self.task, mesh_max_faces)
        self._rs.reset()
        self.scene = Scene(self._rs)
        self._render_settings = render
        self._renderer: RgbdRenderer | None = None
        self._substeps = int(round(self._rs.control_timestep / self._rs.model_timestep))
        # robosuite's controllers computed without their per-substep bookkeeping (the same bits,
        # anyview.sim.control); its own path where the configuration is not the one supported.
        self._control = FastControl(self._rs) if FastControl.supports(self._rs) else None
        self._arm_qpos_adr = self.scene.arm_qpos_adr
        self._init_qpos = self.scene.data.qpos[self._arm_qpos_adr].copy()
        self.camera: Camera | None = None
        self._expert = None
        self._expert_rng: np.random.Generator | None = None
        self.t = 0
        self._failed_in_substep = False

    # ------------------------------------------------------------------ setup
    def _resolve_view_space(self, view_space: str | ViewSpace) -> ViewSpace:
        if isinstance(view_space, ViewSpace):
            vs = view_space
        elif view_space in self.view_spaces:
            vs = self.view_spaces[view_space]
        else:
            raise UnknownNameError("view space", view_space, self.view_spaces, f"for task {self.task.name}")
        vs.validate(self.task.workspace, self.width, self.height)
        return vs

    @property
    def renderer(self) -> RgbdRenderer:
        # Made on first use: its GL context uploads every texture and mesh (1-2 s on a CPU
        # rasteriser), which an env that never renders (images=False: experts, checks, the
        # generator's probe) need not pay. It sets only visual fields of the model, so physics
        # is the same bits either way.
        if self._renderer is None:
            self._renderer = RgbdRenderer(self.scene.model, self.width, self.height, self._render_settings)
        return self._renderer

    @property
    def expert(self):
        """The task's scripted expert for this episode, planned from its start state."""
        if self._expert is None:
            if self._expert_rng is None:
                return None  # no episode yet
            if self.t != 0:
                raise RuntimeError("the expert is planned from the episode's start: ask for env.expert before the first step")
            self._expert = self.task.expert(self.scene, self._expert_rng)
        return self._expert

    @property
    def max_steps(self) -> int:
        return self.task.max_steps

    @property
    def fps(self) -> int:
        return CONTROL_FREQ

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int, camera: Camera | None = None, object_spread: float = 1.0) -> tuple[dict, dict]:
        """Start the episode of ``seed``; ``camera`` overrides the sampled viewpoint;
        ``object_spread`` < 1 places the objects within that central fraction of the task's
        ranges (see :mod:`anyview.sim.placement`)."""
        scene_ss, robot_ss, camera_ss = episode_streams(seed)
        self._rs.reset()  # mj_resetData + robot to its home pose + controller reset
        s = self.scene
        q0 = self._init_qpos + np.random.default_rng(robot_ss).uniform(-1, 1, len(self._init_qpos)) * self.init_joint_noise
        s.data.qpos[self._arm_qpos_adr] = q0
        scene_rng = np.random.default_rng(scene_ss)
        self.task.reset(s, scene_rng if object_spread >= 1.0 else CentredRng(scene_rng, object_spread))
        s.forward()
        self._rs.robots[0].composite_controller.reset()
        self.camera = camera or self.view_space.sample(np.random.default_rng(camera_ss), self.width, self.height)
        s.set_camera(self.camera.base_from_cam, self.camera.fovy)
        s.forward()
        self.seed, self.t = int(seed), 0
        self._failed_in_substep = False
        # The expert is planned from this start state when first asked for (before the first
        # step): a policy's episode never asks, and planning is half the cost of a reset.
        self._expert, self._expert_rng = None, np.random.default_rng(scene_ss.spawn(1)[0])
        return self.observe(), {"seed": self.seed, "success": False, "failure": False}

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (ACTION_DIM,):
            raise BadConfigError(f"action must have shape ({ACTION_DIM},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise BadConfigError(f"action contains NaN or inf: {a}")
        self.simulate(a)
        success = self.task.success(self.scene)
        failure = (not success) and (self._failed_in_substep or self.task.failure(self.scene))
        truncated = self.t >= self.task.max_steps and not (success or failure)
        info = {"seed": self.seed, "success": success, "failure": failure, "t": self.t,
                "subgoals": self.task.subgoals(self.scene)}  # fmt: skip
        return self.observe(), float(success), success or failure, truncated, info

    def simulate(self, action: np.ndarray) -> None:
        """Physics of one 10 Hz control step (no observation, no checks)."""
        rs_action = self._to_robosuite(action)
        policy_step = True  # the controller takes a new goal on the first substep only
        sim, control = self._rs.sim, self._control
        watch = self.task.failure_every_substep
        for _ in range(self._substeps):
            sim.step1()
            if control is None:
                self._rs._pre_action(rs_action, policy_step)
            else:
                if policy_step:
                    control.set_goal(rs_action)
                control.apply()
            sim.step2()
            policy_step = False
            if watch and not self._failed_in_substep:
                self._failed_in_substep = self.task.failure(self.scene)
        self.scene.forward()  # make positions, sites and contacts agree with the new state
        self.t += 1

    def _to_robosuite(self, a: np.ndarray) -> np.ndarray:
        # OSC in absolute mode takes [pos, axis-angle] in the base frame; each finger's
        # position actuator takes a command in [-1, 1] mapped linearly onto its ctrl range.
        quat = geo.quat_normalize(a[3:7])
        lo, hi = self.scene.finger_range[:, 0], self.scene.finger_range[:, 1]
        fingers = np.clip(2.0 * (a[7:9] - lo) / (hi - lo) - 1.0, -1.0, 1.0)
        return np.concatenate([a[:3], geo.quat_to_rotvec(quat), fingers])

    # ------------------------------------------------------------------ observation
    def state(self) -> np.ndarray:
        eef = self.scene.eef_pose()
        q = geo.mat_to_quat(eef[:3, :3])
        if np.dot(q, STATE_QUAT_REF) < 0:
            q = -q
        return np.concatenate([eef[:3, 3], q, self.scene.finger_qpos()]).astype(np.float32)

    def observe(self) -> dict:
        cam = self.camera
        obs = {
            "state": self.state(),
            "intrinsics": cam.intrinsics.astype(np.float32),
            "extrinsics": cam.extrinsics.astype(np.float32),
            "calib": cam.calib.astype(np.float32),
            # Privileged, sim-only: the task objects' poses (Task.object_state). Only policies
            # trained with policy.privileged=true read it; stores record it as data/object_state.
            "object_state": self.task.object_state(self.scene),
            # The robot's joint positions (7 arm angles, 2 finger joints): what a real robot reports
            # too; markerless self-calibration poses the robot's meshes from them (SPEC §4 data/joints).
            "joints": self.scene.joint_positions().astype(np.float32),
        }
        if self.images:
            rgb, depth_m = self.renderer.render(self.scene.data, self.scene.camera_id)
            obs["rgb"], obs["depth"] = rgb, geo.depth_to_mm(depth_m)
        return obs

    def segmentation(self) -> np.ndarray:
        """Geom id per pixel of the current frame (for tests and framing checks)."""
        return self.renderer.render_segmentation(self.scene.data, self.scene.camera_id)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
        self._rs.close()

    def __enter__(self) -> FreeViewEnv:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
