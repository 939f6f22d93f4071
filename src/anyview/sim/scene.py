"""The robosuite side of the simulator: one MuJoCo scene (table, Franka Panda, task objects).

:class:`TaskEnv` is a robosuite ``ManipulationEnv`` whose model comes from an anyview task (any
:class:`SceneContents`: :class:`~anyview.sim.tasks.base.Task` is one; the tasks import this
module, so it names them only by that shape). :class:`Scene` is the small view of that simulation the
tasks and the free-view environment use: poses read and written in the robot base frame.
"""

from __future__ import annotations

import sys
import types
from collections import OrderedDict
from typing import Protocol

import mujoco
import numpy as np

from anyview import geometry as geo
from anyview.sim.meshes import decimate_visual_meshes

FREE_CAMERA = "anyview_free"


def _quiet_robosuite() -> None:
    # robosuite warns on import that no private macro file exists and logs at INFO; a
    # macros_private module set up before the first import turns that into errors only.
    if "robosuite" in sys.modules or "robosuite.macros_private" in sys.modules:
        return
    private = types.ModuleType("robosuite.macros_private")
    private.CONSOLE_LOGGING_LEVEL = "ERROR"
    private.FILE_LOGGING_LEVEL = None
    sys.modules["robosuite.macros_private"] = private


_quiet_robosuite()

import robosuite
from robosuite.controllers import load_composite_controller_config
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import TableArena
from robosuite.models.grippers import GRIPPER_MAPPING, register_gripper
from robosuite.models.grippers.panda_gripper import PandaGripperBase
from robosuite.models.tasks import ManipulationTask

# PandaGripperBase drives each finger to a commanded position (2-D), unlike robosuite's
# default PandaGripper, which turns a sign into open/close increments. Our action carries
# absolute finger targets, so we need the former.
if "PandaGripperBase" not in GRIPPER_MAPPING:
    register_gripper(PandaGripperBase)

ROBOT = "Panda"
GRIPPER = "PandaGripperBase"
CONTROL_FREQ = 10  # Hz, SPEC §3


def osc_absolute_config() -> dict:
    """robosuite's Panda OSC pose controller, taking absolute targets in the robot base frame."""
    cfg = load_composite_controller_config(robot=ROBOT)
    arm = cfg["body_parts"]["right"]
    arm["input_type"] = "absolute"
    arm["input_ref_frame"] = "base"
    return cfg


class SceneContents(Protocol):
    """What :class:`TaskEnv` reads of a task: the table, and the objects it adds to the arena."""

    table_size: tuple[float, float, float]
    table_friction: tuple[float, float, float]
    table_height: float

    def build(self, arena) -> list: ...


class TaskEnv(ManipulationEnv):
    """robosuite environment assembled from an anyview task (no cameras, no observables)."""

    def __init__(self, task: SceneContents, mesh_max_faces: int | None = 2000):
        self.task = task
        self.mesh_max_faces = mesh_max_faces
        super().__init__(
            robots=ROBOT,
            gripper_types=GRIPPER,
            controller_configs=osc_absolute_config(),
            initialization_noise=None,
            use_camera_obs=False,
            has_renderer=False,
            has_offscreen_renderer=False,
            control_freq=CONTROL_FREQ,
            lite_physics=True,
            horizon=10**9,
            ignore_done=True,
            hard_reset=False,  # rebuilding the model every episode costs seconds
        )

    def _load_model(self) -> None:
        super()._load_model()
        t = self.task
        robot = self.robots[0]
        robot.robot_model.set_base_xpos(robot.robot_model.base_xpos_offset["table"](t.table_size[0]))
        arena = TableArena(
            table_full_size=t.table_size,
            table_friction=t.table_friction,
            table_offset=(0.0, 0.0, t.table_height),
        )
        arena.set_origin([0, 0, 0])
        arena.set_camera(camera_name=FREE_CAMERA, pos=[1.5, 0.0, 1.5], quat=[0.5, 0.5, 0.5, 0.5])
        objects = t.build(arena)
        self.model = ManipulationTask(
            mujoco_arena=arena,
            mujoco_robots=[robot.robot_model],
            mujoco_objects=objects,
        )

    def edit_model_xml(self, xml_str: str) -> str:
        xml_str = super().edit_model_xml(xml_str)
        if self.mesh_max_faces:
            xml_str = decimate_visual_meshes(xml_str, self.mesh_max_faces)
        return xml_str

    def _setup_observables(self) -> OrderedDict:
        return OrderedDict()  # FreeViewEnv builds its own observation

    def _reset_internal(self) -> None:
        super()._reset_internal()
        # The task places its objects in FreeViewEnv.reset, with the episode's own RNG.

    def reward(self, action=None) -> float:
        return 0.0

    def _check_success(self) -> bool:
        return False


class Scene:
    """Read and write the simulation in the robot base frame."""

    def __init__(self, env: TaskEnv):
        self.env = env
        self.model: mujoco.MjModel = env.sim.model._model
        self.data: mujoco.MjData = env.sim.data._data
        robot = env.robots[0]
        self.base_body = robot.robot_model.root_body
        base_id = self.model.body(self.base_body).id
        mujoco.mj_kinematics(self.model, self.data)
        self.world_from_base = geo.make_pose(
            self.data.xmat[base_id].reshape(3, 3).copy(), self.data.xpos[base_id].copy()
        )
        self.base_from_world = geo.pose_inv(self.world_from_base)
        # The arm's 7 joints, in the order of robosuite's robot model (joint1 ... joint7).
        self.arm_qpos_adr = np.array(robot._ref_joint_pos_indexes)
        gripper = robot.gripper["right"]
        self.grip_site = gripper.important_sites["grip_site"]
        self.finger_joints = list(gripper.joints)
        self.finger_qpos_adr = [self.model.joint(j).qposadr[0] for j in self.finger_joints]
        act = [self.model.actuator(a).id for a in gripper.actuators]
        rng = self.model.actuator_ctrlrange[act]
        self.finger_range = rng.copy()  # [2, 2]: (lo, hi) per finger, left then right
        self.camera_id = self.model.camera(FREE_CAMERA).id
        self._geom_cache: dict[tuple[str, bool], frozenset[int]] = {}

    # ---- reading
    def to_base(self, p_world: np.ndarray) -> np.ndarray:
        return geo.transform_points(self.base_from_world, p_world)

    def body_pos(self, name: str) -> np.ndarray:
        return self.to_base(self.data.body(name).xpos)

    def body_pose(self, name: str) -> np.ndarray:
        b = self.data.body(name)
        return self.base_from_world @ geo.make_pose(b.xmat.reshape(3, 3), b.xpos)

    def site_pose(self, name: str) -> np.ndarray:
        s = self.data.site(name)
        return self.base_from_world @ geo.make_pose(s.xmat.reshape(3, 3), s.xpos)

    def eef_pose(self) -> np.ndarray:
        """Pose of the gripper's tool point (between the finger pads) in the base frame."""
        return self.site_pose(self.grip_site)

    def finger_qpos(self) -> np.ndarray:
        return self.data.qpos[self.finger_qpos_adr].copy()

    def joint_positions(self) -> np.ndarray:
        """The robot's 9 joint positions: the arm's 7 angles (radians, joint1 first) and the two
        finger joints (metres, as the state's ``g_left, g_right``): SPEC §4's ``data/joints``."""
        return np.concatenate([self.data.qpos[self.arm_qpos_adr], self.finger_qpos()])

    def geom_ids_of_body(self, body: str, visual_only: bool = True) -> frozenset[int]:
        """Geoms attached to ``body`` and all bodies below it (cached: the model's tree is fixed)."""
        key = (body, visual_only)
        if key not in self._geom_cache:
            root = self.model.body(body).id
            ids = set()
            for g in range(self.model.ngeom):
                b = self.model.geom_bodyid[g]
                while b != 0 and b != root:
                    b = self.model.body_parentid[b]
                if b == root and (not visual_only or self.model.geom_group[g] != 0):
                    ids.add(g)
            self._geom_cache[key] = frozenset(ids)
        return self._geom_cache[key]

    # ---- writing
    def set_free_body(self, joint: str, pos_base: np.ndarray, quat_base: np.ndarray = (1, 0, 0, 0)) -> None:
        """Place a free-jointed object at a base-frame pose, at rest."""
        t = self.world_from_base @ geo.make_pose(geo.quat_to_mat(quat_base), pos_base)
        j = self.model.joint(joint)
        self.data.qpos[j.qposadr[0] : j.qposadr[0] + 7] = np.concatenate([t[:3, 3], geo.mat_to_quat(t[:3, :3])])
        self.data.qvel[j.dofadr[0] : j.dofadr[0] + 6] = 0.0

    def set_camera(self, base_from_cam: np.ndarray, fovy: float) -> None:
        """Put the free camera at an OpenCV-convention pose (base frame)."""
        world_from_cv = self.world_from_base @ base_from_cam
        # A MuJoCo camera looks along its -z with y up; OpenCV's looks along +z with y down.
        r_mj = world_from_cv[:3, :3] @ np.diag([1.0, -1.0, -1.0])
        self.model.cam_pos[self.camera_id] = world_from_cv[:3, 3]
        self.model.cam_quat[self.camera_id] = geo.mat_to_quat(r_mj)
        self.model.cam_fovy[self.camera_id] = fovy

    def forward(self) -> None:
        mujoco.mj_forward(self.model, self.data)


__all__ = ["CONTROL_FREQ", "FREE_CAMERA", "Scene", "TaskEnv", "robosuite"]
