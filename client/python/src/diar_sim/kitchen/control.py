"""Task-space control of the kitchen's Franka through D4RL's joint-velocity action.

A scripted demonstrator for the data tools (:mod:`.skills`, :mod:`.generate`), not part of the
evaluated policy. It reads the simulator's true state (as a human teleoperator sees the scene)
and turns an end-effector target into the 9-d action:

1. the end-effector twist: a proportional pull toward the target position (and orientation),
   capped in speed;
2. joint velocities by damped least squares on the end-effector site's Jacobian (``mj_jacSite``),
   plus a null-space pull toward the reset posture so the redundant arm stays in one shape;
3. the joint targets the position actuators should hold: q + dq dt, plus the offset tau / kp that
   holds the arm against gravity and the bias forces (a position actuator's force is
   kp (target - q));
4. the action that makes D4RL's integration (last *observed* position + 2 a dt) land on those
   targets: a = (target - q_obs) / (2 dt), clipped to [-1, 1].

Fingers: "open" drives both to 0.04 m, "close" saturates toward 0 (the actuators' full squeeze).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from . import model as km

EE_SITE = "end_effector"
N_ARM = 7


@dataclass(frozen=True)
class Gains:
    """Controller gains and caps (per demonstration, they set its speed and stiffness)."""

    kp_pos: float = 6.0  # 1/s on position error (m)
    kp_rot: float = 3.0  # 1/s on orientation error (rad)
    v_max: float = 0.35  # m/s, end-effector speed cap
    w_max: float = 1.5  # rad/s, angular speed cap
    damping: float = 0.05  # damped least squares lambda
    k_null: float = 1.0  # 1/s, null-space pull toward the reset posture


@dataclass(frozen=True)
class Align:
    """An orientation target that fixes one end-effector axis (0 = x, 1 = y, 2 = z; columns of
    the site's frame) to a world direction and leaves the rotation about it free."""

    axis: int
    direction: tuple[float, float, float]


def ee_pos(data: mujoco.MjData) -> np.ndarray:
    return data.site(EE_SITE).xpos.copy()


def ee_rot(data: mujoco.MjData) -> np.ndarray:
    return data.site(EE_SITE).xmat.reshape(3, 3).copy()


def rot_z(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_axis(axis, theta: float) -> np.ndarray:
    """Rotation by ``theta`` about the unit ``axis`` (Rodrigues)."""
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx


def rotation_error(r_cur: np.ndarray, r_des: np.ndarray) -> np.ndarray:
    """The rotation vector (world frame, rad) that takes ``r_cur`` to ``r_des``."""
    r = r_des @ r_cur.T
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    s = np.linalg.norm(w) / 2.0
    c = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    if s < 1e-8:
        return 0.5 * w
    return np.arctan2(s, c) / (2.0 * s) * w


def hold_offset(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """tau_bias / kp per arm joint: how far past q a position actuator's target must sit to hold
    the arm against gravity and the velocity-dependent forces."""
    kp = model.actuator_gainprm[:N_ARM, 0]
    return data.qfrc_bias[:N_ARM] / kp


#: The null-space posture: the reset posture with the shoulder (joint 2, at its lower limit at
#: reset) pulled 0.3 rad off its limit, so the arm keeps room to reach down and forward.
POSTURE = km.INIT_QPOS[:N_ARM] + np.array([0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
#: Joints this close (rad) to a limit, and driven further into it, are taken out of the solve.
LIMIT_MARGIN = 0.02


def _solve(jac, twist, damping, null_vel, q, ranges):
    """Damped least squares with a null-space velocity; a joint at its limit whose solution would
    drive it further in is frozen and the rest re-solved (at most once per joint)."""
    free = np.ones(N_ARM, dtype=bool)
    for _ in range(N_ARM):
        j = jac * free
        pinv = j.T @ np.linalg.inv(j @ j.T + damping ** 2 * np.eye(j.shape[0]))
        dq = pinv @ twist + (np.eye(N_ARM) - pinv @ j) @ (null_vel * free)
        low = (q <= ranges[:, 0] + LIMIT_MARGIN) & (dq < 0)
        high = (q >= ranges[:, 1] - LIMIT_MARGIN) & (dq > 0)
        stuck = (low | high) & free
        if not stuck.any():
            return dq * free
        free &= ~stuck
    return dq * free


def action_for(model: mujoco.MjModel, data: mujoco.MjData, obs_robot_qpos: np.ndarray, target_pos,
               target_rot=None, gripper: str = "open", gains: Gains = Gains(), lead: float = 1.0) -> np.ndarray:
    """The (9,) action that moves the end effector toward ``target_pos`` (m, world) and, if given,
    ``target_rot`` (3x3, world, or an :class:`Align`), with the fingers ``"open"`` or ``"close"``. ``obs_robot_qpos`` is
    the robot part (9,) of the env's last observation, the base D4RL's integration adds to."""
    q = data.qpos[:N_ARM].copy()
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jacp, jacr, data.site(EE_SITE).id)
    v = gains.kp_pos * (np.asarray(target_pos, dtype=np.float64) - ee_pos(data))
    n = np.linalg.norm(v)
    if n > gains.v_max:
        v *= gains.v_max / n
    if target_rot is None:
        jac, twist = jacp[:, :N_ARM], v
    elif isinstance(target_rot, Align):
        # Only the chosen end-effector axis is steered onto the world direction: the two angular
        # rows perpendicular to that direction, so the rotation about it stays free.
        cur = ee_rot(data)[:, target_rot.axis]
        want = np.asarray(target_rot.direction, dtype=np.float64)
        want = want / np.linalg.norm(want)
        w = gains.kp_rot * np.cross(cur, want)
        basis = np.linalg.svd(np.eye(3) - np.outer(want, want))[0][:, :2]
        jac = np.vstack([jacp[:, :N_ARM], basis.T @ jacr[:, :N_ARM]])
        twist = np.concatenate([v, np.clip(basis.T @ w, -gains.w_max, gains.w_max)])
    else:
        w = gains.kp_rot * rotation_error(ee_rot(data), np.asarray(target_rot))
        nw = np.linalg.norm(w)
        if nw > gains.w_max:
            w *= gains.w_max / nw
        jac, twist = np.vstack([jacp[:, :N_ARM], jacr[:, :N_ARM]]), np.concatenate([v, w])
    dq = _solve(jac, twist, gains.damping, gains.k_null * (POSTURE - q),
                q, model.jnt_range[:N_ARM])
    arm_target = q + lead * dq * km.DT + hold_offset(model, data)
    finger_target = np.full(2, 0.04 if gripper == "open" else -1.0)
    target = np.concatenate([arm_target, finger_target])
    return np.clip((target - np.asarray(obs_robot_qpos)[: km.N_ROBOT]) / (km.ACT_AMP * km.DT), -1.0, 1.0)
