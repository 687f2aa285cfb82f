"""Scripted subtask skills for the kitchen demonstrations (a data tool, see :mod:`.generate`).

Each skill is a generator of end-effector commands ``(position, rotation, gripper, speed)``, one
per env step (``speed`` scales the controller's speed cap: below 1 in careful phases), that reads the simulator's true state as it goes: approach points are taken from the
handle sites of the scene, and motions that follow a joint (a door's arc, a knob's turn) are
computed from the joint's current angle. :class:`Style` carries one demonstration's variation
(offsets, speeds, timing), so no two demonstrations move alike.

The end-effector frame at the reset posture: its z axis (the approach) points along world +y,
the fingers open along world x; ``HOME_ROT`` is that orientation.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from . import control as kc
from . import model as km

#: End-effector pose at D4RL's reset (measured: position in metres, orientation as a matrix whose
#: columns are the end effector's axes in world coordinates).
HOME_POS = np.array([-0.432, 0.119, 2.025])
HOME_ROT = np.array([[-0.036, 0.997, 0.073], [-0.049, -0.075, 0.996], [0.998, 0.032, 0.052]])


#: An orientation target that keeps only the hand's x axis pointing up (the fingers level), the
#: heading left free: for pushes low and far forward, where the full reset orientation is out of
#: the arm's reach.
UPRIGHT = kc.Align(0, (0.0, 0.0, 1.0))


def _orthonormal(r: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(r)
    return u @ vt


HOME_ROT = _orthonormal(HOME_ROT)


@dataclass
class Style:
    """One demonstration's variation: a random offset per waypoint (metres, std) and a speed scale
    for the controller."""

    rng: np.random.Generator
    jitter: float = 0.01
    speed: float = 1.0

    def offset(self, scale: float = 1.0) -> np.ndarray:
        return self.rng.normal(0.0, self.jitter * scale, size=3)

    def gains(self, scale: float = 1.0) -> kc.Gains:
        """The controller's gains, the speed cap scaled by ``scale`` (a skill's careful phases)."""
        return kc.Gains(v_max=0.8 * self.speed * scale, kp_pos=9.0 * min(1.3, max(0.7, self.speed)))


@dataclass
class Scene:
    """What a skill reads: the model, the live data and the demonstration's style."""

    model: mujoco.MjModel
    data: mujoco.MjData
    style: Style

    def site(self, name: str) -> np.ndarray:
        return self.data.site(name).xpos.copy()

    def qpos(self, i: int) -> float:
        return float(self.data.qpos[i])

    def ee(self) -> np.ndarray:
        return kc.ee_pos(self.data)

    def joint_frame(self, name: str):
        j = self.model.joint(name).id
        return self.data.xanchor[j].copy(), self.data.xaxis[j].copy()

    # -- motion primitives (generators of commands) --
    def move(self, target, rot, grip="open", tol=0.015, max_steps=60, settle=0.05, speed=1.0):
        """Toward ``target`` until within ``tol`` m, or stalled within ``settle`` m of it (a contact
        holds the hand back), or ``max_steps``."""
        last = self.ee()
        for _ in range(max_steps):
            ee = self.ee()
            err = np.linalg.norm(target - ee)
            if err < tol or (err < settle and np.linalg.norm(ee - last) < 0.003):
                return
            last = ee
            yield target, rot, grip, speed

    def approach(self, pre, rot, grip, clear_y=0.35):
        """To the pre-grasp point ``pre``; a hand deep in the scene (world y beyond ``clear_y``)
        that must move far first backs out halfway, so it does not sweep across the handles."""
        ee = self.ee()
        if ee[1] > clear_y and np.linalg.norm(ee - pre) > 0.3:
            via = 0.5 * (ee + pre)
            via[1] = min(via[1], clear_y)
            yield from self.move(via, rot, grip, tol=0.08, max_steps=20, settle=0.1)
        yield from self.move(pre, rot, grip, tol=0.03, max_steps=40)

    def hold(self, target, rot, grip, steps):
        for _ in range(steps):
            yield target, rot, grip, 1.0

    def drive_joint(self, joint: int, goal: float, min_progress: float, max_steps: int, command):
        """Commands ``command(angle)`` (a ``(position, rotation)`` pair for the joint's current
        angle) with the fingers closed, until joint ``joint`` (a qpos index, driven toward negative
        angles) reaches ``goal``, or has gained less than ``min_progress`` rad over 6 steps (it
        stalled), or ``max_steps``."""
        history = [self.qpos(joint)]
        for _ in range(max_steps):
            a = self.qpos(joint)
            history.append(a)
            if a <= goal or (len(history) > 8 and history[-7] - a < min_progress):
                return
            pos, rot = command(a)
            yield pos, rot, "close", 1.0


def _yaw(rot: np.ndarray, theta: float) -> np.ndarray:
    return kc.rot_z(theta) @ rot


#: The microwave door's drawn end angle (rad, qpos 22). The arc stalls around -0.48 to -0.57
#: (measured), so a goal beyond that is only ever ended by the stall detector, which looks at the
#: door's recent history: a decision a Markov policy cannot see. Inside this range the release is
#: decided by the door's angle; the task counts from -0.45 (0.3 from D4RL's -0.75).
MICROWAVE_GOAL = (-0.50, -0.47)


def microwave(s: Scene):
    """Open the microwave: grasp the vertical handle bar from the front, then walk the grasp along
    the door's arc (the end effector turning with the door) to a drawn angle in ``MICROWAVE_GOAL``
    or until the door stops, release, back off."""
    o = s.style.offset
    bar = s.site("microhandle_site") + np.array([0.0, 0.0, 0.02]) + o(0.5) * np.array([0.3, 0, 1])
    yield from s.approach(bar + np.array([0.0, -0.15, 0.0]), HOME_ROT, "open")
    yield from s.move(bar + np.array([0.0, 0.01, 0.0]), HOME_ROT, "open", tol=0.012, max_steps=25)
    yield from s.hold(bar + np.array([0.0, 0.01, 0.0]), HOME_ROT, "close", 4)
    hinge, _ = s.joint_frame("microwave")
    arm = bar - hinge  # handle relative to the hinge at the current angle
    a0 = s.qpos(22)
    goal = s.style.rng.uniform(*MICROWAVE_GOAL)

    def along_arc(a):  # the handle 0.1 rad ahead of the door, the hand turned with it
        lead = a - 0.1
        return hinge + kc.rot_z(lead - a0) @ arm, _yaw(HOME_ROT, lead - a0)

    yield from s.drive_joint(22, goal, 0.015, 90, along_arc)
    a = s.qpos(22)
    p = hinge + kc.rot_z(a - a0) @ arm
    yield from s.hold(p, _yaw(HOME_ROT, a - a0), "open", 3)
    back = p + kc.rot_z(a - a0) @ np.array([0.0, -0.12, 0.0])
    yield from s.move(back, _yaw(HOME_ROT, a - a0), "open", tol=0.04, max_steps=6)


def _retreat(s: Scene, rot, grip="open", dy=-0.1, steps=6):
    """Back the hand straight out toward the robot (world -y)."""
    p = s.ee() + np.array([0.0, dy, 0.0])
    yield from s.move(p, rot, grip, tol=0.03, max_steps=steps)


def slide_cabinet(s: Scene):
    """Open the slide cabinet: the closed hand against the left side of its vertical handle, then
    pushed right (world +x) 0.22-0.32 m."""
    o = s.style.offset
    h = s.site("slide_site") + o() * np.array([0.3, 0.5, 1.0])
    side = h + np.array([-0.065, 0.0, 0.0])
    yield from s.approach(side + np.array([0.0, -0.1, 0.0]), HOME_ROT, "close")
    yield from s.move(side, HOME_ROT, "close", tol=0.015, max_steps=25)
    push = s.style.rng.uniform(0.22, 0.32)
    yield from s.move(side + np.array([push + 0.04, 0.0, 0.0]), HOME_ROT, "close", tol=0.02, max_steps=40)
    yield from _retreat(s, HOME_ROT, "close")


def light_switch(s: Scene):
    """Turn on the light: the closed hand to the right of the switch's lever, then swept left
    (world -x) past it, turning it about its vertical hinge."""
    o = s.style.offset
    lever = s.site("light_site") + o() * np.array([0.3, 0.5, 1.0])
    right = lever + np.array([0.06, 0.02, 0.0])  # 2 cm deeper than the lever's tip: it must not slip off
    yield from s.approach(right + np.array([0.0, -0.1, 0.0]), HOME_ROT, "close")
    yield from s.move(right, HOME_ROT, "close", tol=0.015, max_steps=25)
    sweep = s.style.rng.uniform(0.17, 0.23)
    yield from s.move(right + np.array([-sweep, 0.0, 0.0]), HOME_ROT, "close", tol=0.02, max_steps=30)
    yield from _retreat(s, HOME_ROT, "close")


def kettle(s: Scene):
    """Move the kettle from the bottom-left burner to the top-left one: the open hand (both
    fingertips) against its front face, 1.5 cm left of the middle, then pushed straight back
    (world +y) over the stove top until the kettle stands at the goal's (x, y), and drawn back
    out."""
    o = s.style.offset
    root = s.data.body("kettleroot").xpos.copy()
    goal = np.array(km.ELEMENT_GOALS["kettle"][:3])
    height = 1.70 + s.style.rng.uniform(-0.02, 0.02)
    # 1.5 cm left of the kettle's centre: a centred push turns it (its yaw drifts past the 0.3
    # threshold in a quarter of the demonstrations, measured); from there it slides straight.
    face = np.array([root[0] - 0.015, root[1] - 0.15, height]) + o() * np.array([1.0, 0.0, 0.0])
    # Only the fingers kept level (the full orientation cannot reach the push's far end); a hand
    # left turned by the previous skill (the arm in another posture) is first brought back to the
    # reset heading, high and in front.
    if np.linalg.norm(kc.rotation_error(kc.ee_rot(s.data), HOME_ROT)) > 0.15:
        yield from s.move(np.array([face[0], 0.15, 1.9]), HOME_ROT, "open", tol=0.05, max_steps=20, settle=0.1)
    yield from s.approach(face + np.array([0.0, -0.06, 0.0]), UPRIGHT, "open")
    yield from s.move(face, UPRIGHT, "open", tol=0.015, max_steps=20)
    shift = goal - root
    end = face + np.array([shift[0], shift[1] + s.style.rng.uniform(-0.01, 0.03), 0.0])
    yield from s.move(end, UPRIGHT, "open", tol=0.015, max_steps=50, speed=0.5)
    yield from _retreat(s, UPRIGHT, "open", dy=-0.1, steps=8)


def _knob(s: Scene, site: str, joint: int):
    """Turn a burner knob: grasp it from the front (the fingers across its thin grip), roll the
    hand about the knob's axis (world y) until the knob reaches a drawn angle in [-1.0, -0.8] rad
    or stops, let go."""
    o = s.style.offset
    k = s.site(site) + o(0.3) * np.array([0.3, 0.0, 0.3])
    yield from s.approach(k + np.array([0.0, -0.12, 0.0]), HOME_ROT, "open")
    # Line up in front of the knob before going in: its grip is 2.8 cm wide, the fingers' gap 8 cm.
    yield from s.move(k + np.array([0.0, -0.08, 0.0]), HOME_ROT, "open", tol=0.008, max_steps=15, settle=0.0)
    yield from s.move(k + np.array([0.0, 0.01, 0.0]), HOME_ROT, "open", tol=0.012, max_steps=25)
    yield from s.hold(k + np.array([0.0, 0.01, 0.0]), HOME_ROT, "close", 4)
    goal = s.style.rng.uniform(-1.0, -0.8)

    def rolled(a):  # lead the knob by 0.3 rad (not past the goal); it turns negative as the hand rolls
        return k + np.array([0.0, 0.01, 0.0]), kc.rot_axis((0.0, 1.0, 0.0), -max(goal, a - 0.3)) @ HOME_ROT

    yield from s.drive_joint(joint, goal, 0.02, 50, rolled)
    a = s.qpos(joint)
    yield from s.hold(k + np.array([0.0, 0.01, 0.0]), kc.rot_axis((0.0, 1.0, 0.0), -a) @ HOME_ROT, "open", 3)
    yield from _retreat(s, kc.rot_axis((0.0, 1.0, 0.0), -a) @ HOME_ROT, "open")


def bottom_burner(s: Scene):
    """Turn the bottom-left burner's knob (qpos 11) to on."""
    yield from _knob(s, "knob2_site", 11)


def top_burner(s: Scene):
    """Turn the top-left burner's knob (qpos 15) to on."""
    yield from _knob(s, "knob4_site", 15)
