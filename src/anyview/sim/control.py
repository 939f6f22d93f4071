"""The robot's 500 Hz control loop: robosuite's OSC pose controller and its gripper controller,
computed as robosuite computes them, without its per-substep bookkeeping.

A 10 Hz control step is 50 physics substeps, and robosuite runs its whole Python controller stack
on every one: the composite controller re-reads the arm's base pose by site name, the OSC
controller looks its sites up by name and allocates fresh Jacobian buffers, the robot rebuilds its
action limits, and each policy step pushes proprioceptive history that nothing here reads. On a
FreeViewEnv step that bookkeeping was about four fifths of the time (cProfile: mj_step1/2 ~13%).

:class:`FastControl` keeps what the torques depend on and nothing else. It calls the same
numerical functions (robosuite's ``opspace_matrices``, ``orientation_error`` and
``nullspace_torques``, scipy's rotation, ``mj_jacSite``, ``mj_fullM``) with the same inputs, in
the same order, so the motor commands, and therefore every trajectory, are the same bits
(``tests/test_fast_control.py`` replays expert episodes of every task through both and compares
the whole state after every step). It supports exactly the configuration anyview builds (the
Panda's OSC with absolute base-frame targets, fixed impedance, no interpolators, lite physics, and
its position-scaled gripper); :meth:`FastControl.supports` says whether an env is that one, and
:class:`~anyview.sim.env.FreeViewEnv` keeps robosuite's own path otherwise.
"""

from __future__ import annotations

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from anyview.sim import scene as _scene  # noqa: F401  (quiets robosuite's import-time warnings before its first import)

# robosuite's own OSC math, imported after anyview.sim.scene: a first import of robosuite from
# here would print its macro warnings on every CLI's stderr.
from robosuite.utils.control_utils import nullspace_torques, opspace_matrices, orientation_error  # isort: skip


class FastControl:
    """One robot's arm (OSC) and gripper torques from a robosuite env's own controllers' settings."""

    def __init__(self, rs_env) -> None:
        self.robot = robot = rs_env.robots[0]
        self._bind()
        sim = rs_env.sim
        self.model, self.data = sim.model._model, sim.data._data
        arm = self.arm
        self.ref_site = sim.model.site_name2id(arm.ref_name)
        self.centre_site = sim.model.site_name2id(f"{arm.naming_prefix}{arm.part_name}_center")
        idx = robot._ref_actuators_indexes_dict
        self.arm_act, self.grip_act = np.asarray(idx["right"]), np.asarray(idx["right_gripper"])
        rng = sim.model.actuator_ctrlrange
        self.arm_lo, self.arm_hi = rng[self.arm_act, 0], rng[self.arm_act, 1]
        self.grip_lo, self.grip_hi = rng[self.grip_act, 0], rng[self.grip_act, 1]
        self.split = dict(robot.composite_controller._action_split_indexes)
        self.goal_pos = self.goal_ori = None

    @staticmethod
    def supports(rs_env) -> bool:
        """Whether ``rs_env`` is the configuration this class computes (else: robosuite's path)."""
        if len(rs_env.robots) != 1:
            return False
        robot = rs_env.robots[0]
        parts = robot.composite_controller.part_controllers
        if type(robot.composite_controller).__name__ != "CompositeController" or set(parts) != {"right", "right_gripper"}:
            return False
        arm, grip = parts["right"], parts["right_gripper"]
        probe = np.array([0.25, -0.75])
        return bool(
            type(arm).__name__ == "OperationalSpaceController" and arm.impedance_mode == "fixed"
            and arm.input_type == "absolute" and arm.input_ref_frame == "base" and arm.use_ori is True
            and arm.interpolator_pos is None and arm.interpolator_ori is None and arm.lite_physics
            and arm.num_ref_sites == 1 and arm.position_limits is None and arm.orientation_limits is None
            and type(grip).__name__ == "SimpleGripController" and grip.interpolator is None and grip.use_action_scaling
            and np.array_equal(robot.gripper["right"].format_action(probe), probe)  # the Panda's: the command as is
        )  # fmt: skip

    def _bind(self) -> None:
        # robosuite builds new controllers at every reset (Robot.reset -> _load_controller), each
        # with that reset's initial joints: read the current ones, never a stale pair.
        parts = self.robot.composite_controller.part_controllers
        if parts["right"] is not getattr(self, "arm", None):
            # A new controller has read the state at its reset (update(force=True)) and not since:
            # robosuite's first substep after a reset runs on that reading, not the state after
            # the task placed its objects and the env set the arm's start. Kept, for the same bits.
            self._stale = not parts["right"].new_update
            # Index arrays instead of robosuite's lists: fancy indexing copies the same values.
            self.q_idx, self.v_idx = np.asarray(parts["right"].qpos_index), np.asarray(parts["right"].qvel_index)
        self.arm, self.gripper = parts["right"], parts["right_gripper"]

    def set_goal(self, action: np.ndarray) -> None:
        """A policy step's new targets: OSC.set_goal (absolute) and the gripper's scaled command."""
        self._bind()
        a0, a1 = self.split["right"]
        g0, g1 = self.split["right_gripper"]
        abs_action = action[a0:a1]
        self.goal_pos = abs_action[0:3]
        self.goal_ori = Rotation.from_rotvec(abs_action[3:6]).as_matrix()
        # SimpleGripController.set_goal and run_controller with action scaling: the command
        # depends on the goal and the actuators' ranges alone, so it is the same every substep.
        g = self.gripper
        goal_qvel = g.scale_action(action[g0:g1])
        ctrl_range = np.stack([g.actuator_min, g.actuator_max], axis=-1)
        bias = 0.5 * (ctrl_range[:, 1] + ctrl_range[:, 0])
        weight = 0.5 * (ctrl_range[:, 1] - ctrl_range[:, 0])
        self.grip_ctrl = np.clip(bias + weight * np.array(goal_qvel), self.grip_lo, self.grip_hi)
        self._origin = None  # the world-frame targets, computed at the next substep

    def apply(self) -> None:
        """The motor commands of one substep, written to ``data.ctrl`` (robot.control's clip)."""
        m, d, arm = self.model, self.data, self.arm
        nv, v_idx = m.nv, self.v_idx
        # CompositeController.update_state: the arm's origin is its centre site's pose. It stands
        # still on a fixed base, so the world-frame targets are computed again only if it moved.
        origin_pos = np.array(d.site_xpos[self.centre_site])
        origin_ori = np.array(d.site_xmat[self.centre_site].reshape([3, 3]))
        key = origin_pos.tobytes() + origin_ori.tobytes()
        if key != self._origin:
            self._origin = key
            self.desired_world_pos = origin_pos + np.dot(origin_ori, self.goal_pos)
            self.desired_world_ori = np.dot(origin_ori, self.goal_ori)
        if self._stale:  # the controller's own reading (see _bind), once
            self._stale = False
            joint_pos, joint_vel, mass_matrix = arm.joint_pos, arm.joint_vel, arm.mass_matrix
        else:  # Controller.update -> _update_single_reference, as robosuite reads the state
            # Into the controller's own buffers, in place as robosuite writes them: BLAS kernels
            # (np.dot of J_full.T) sum in an order that depends on the operands' alignment, so
            # the same values in another buffer can differ in the last bit.
            arm.ref_pos[:] = d.site_xpos[self.ref_site]
            arm.ref_ori_mat[:, :] = d.site_xmat[self.ref_site].reshape([3, 3])
            jacp, jacr = np.zeros((3, nv)), np.zeros((3, nv))
            mujoco.mj_jacSite(m, d, jacp, jacr, self.ref_site)
            arm.ref_pos_vel[:] = np.dot(jacp, d.qvel)
            arm.ref_ori_vel[:] = np.dot(jacr, d.qvel)
            arm.J_pos[:, :] = jacp[:, v_idx]
            arm.J_ori[:, :] = jacr[:, v_idx]
            arm.J_full[:, :] = np.vstack([arm.J_pos, arm.J_ori])
            joint_pos = d.qpos[self.q_idx]
            joint_vel = d.qvel[v_idx]
            full = np.ndarray(shape=(nv, nv), dtype=np.float64, order="C")
            mujoco.mj_fullM(m, full, d.qM)
            mass_matrix = full[v_idx, :][:, v_idx]
            arm.joint_pos, arm.joint_vel, arm.mass_matrix = joint_pos, joint_vel, mass_matrix
        J_pos, J_ori, J_full = arm.J_pos, arm.J_ori, arm.J_full

        # OperationalSpaceController.run_controller, absolute targets in the base frame.
        ori_error = orientation_error(self.desired_world_ori, arm.ref_ori_mat)
        position_error = self.desired_world_pos - arm.ref_pos
        cjacp, cjacr = np.zeros((3, nv)), np.zeros((3, nv))
        mujoco.mj_jacSite(m, d, cjacp, cjacr, self.centre_site)
        vel_pos_error = -(arm.ref_pos_vel - np.dot(cjacp, d.qvel))
        desired_force = np.multiply(position_error, arm.kp[0:3]) + np.multiply(vel_pos_error, arm.kd[0:3])
        vel_ori_error = -(arm.ref_ori_vel - np.dot(cjacr, d.qvel))
        desired_torque = np.multiply(ori_error, arm.kp[3:6]) + np.multiply(vel_ori_error, arm.kd[3:6])
        lambda_full, lambda_pos, lambda_ori, nullspace_matrix = opspace_matrices(mass_matrix, J_full, J_pos, J_ori)
        if arm.uncoupling:
            decoupled_wrench = np.concatenate([np.dot(lambda_pos, desired_force), np.dot(lambda_ori, desired_torque)])
        else:
            decoupled_wrench = np.dot(lambda_full, np.concatenate([desired_force, desired_torque]))
        torques = np.dot(J_full.T, decoupled_wrench) + d.qfrc_bias[v_idx]
        torques += nullspace_torques(mass_matrix, nullspace_matrix, arm.initial_joint, joint_pos, joint_vel)

        # FixedBaseRobot.control: clip into each actuator's range.
        d.ctrl[self.arm_act] = np.clip(torques, self.arm_lo, self.arm_hi)
        d.ctrl[self.grip_act] = self.grip_ctrl
