"""MJCF of D4RL's AntMaze ant, with a map's wall boxes, generated from Python.

From the fact sheet (``antmaze_kitchen.md`` §1.4, D4RL ``locomotion/assets/ant.xml``):

* ``timestep`` 0.02 s, RK4 integrator; the env steps ``FRAME_SKIP`` = 5 times per action,
  so one env step is ``DT`` = 0.1 s (10 Hz);
* 8 ``motor`` actuators, gear 1, ``ctrlrange`` -30..30 (torque, N m), in D4RL's order
  ``ACTUATOR_JOINTS`` = hip_4, ankle_4, hip_1, ankle_1, hip_2, ankle_2, hip_3, ankle_3;
* hips range -30..30 deg; ankles 30..70 deg (legs 1, 4) and -70..-30 deg (legs 2, 3);
* sphere torso of radius 0.25, capsule legs of radius 0.08, density 5, a 40 x 40 floor plane;
* the maze's walls: boxes of half-size (2, 2, 1) at z = 1 (:meth:`AntMazeMap.wall_boxes`).

qpos (15) = torso xyz, torso quaternion (w, x, y, z), then ``JOINTS`` = hip_1, ankle_1, hip_2,
ankle_2, hip_3, ankle_3, hip_4, ankle_4 (radians); qvel (14) = torso linear velocity (world
frame, m/s), angular velocity (body frame, rad/s), joint velocities (rad/s).

Where we may differ from D4RL
-----------------------------
The fact sheet is silent on these; the values are those of the classic rllab / gym ``ant.xml``
that D4RL's ant descends from:

* leg geometry: per leg a 0.2 x 0.2 m (horizontal, diagonal) hip capsule from the torso centre,
  a 0.2 x 0.2 m thigh, and a 0.4 x 0.4 m shin; legs 1..4 point to (+x,+y), (-x,+y), (-x,-y),
  (+x,-y); hip axes z, ankle axes (-1,1,0) legs 1, 3 and (1,1,0) legs 2, 4;
* joints: ``armature`` 1, ``damping`` 1, limited; the free root joint has no armature or damping;
* contacts: ``condim`` 3, ``friction`` (1, 0.5, 0.5), ``margin`` 0.01 on every geom; the ant's
  geoms have ``conaffinity`` 0 (no self-collision), floor and walls ``conaffinity`` 1;
* initial pose (``qpos0``, the base of D4RL's reset noise): torso at (0, 0, 0.75), identity
  quaternion, every joint angle 0 (outside the ankle ranges: the joint limits push the legs in
  during the first steps, as in the gym ant);
* MuJoCo 3.11's engine instead of MuJoCo 2.1 (mujoco_py): same model, but the solver and the
  contact pipeline are not bit-identical across versions, so trajectories differ numerically;
* the floor plane is 40 x 40 m for rendering only (MuJoCo planes collide everywhere), and a
  ``goal`` site (no physics) and a top-down ``overview`` camera are added for rendering.
"""

from __future__ import annotations

from .maps import AntMazeMap

TIMESTEP = 0.02
FRAME_SKIP = 5
DT = TIMESTEP * FRAME_SKIP
CTRL_LIMIT = 30.0
TORSO_Z0 = 0.75

#: qpos[7:15] / qvel[6:14] joint order (the model's body order).
JOINTS = ("hip_1", "ankle_1", "hip_2", "ankle_2", "hip_3", "ankle_3", "hip_4", "ankle_4")
#: D4RL's actuator order: action[k] drives ACTUATOR_JOINTS[k].
ACTUATOR_JOINTS = ("hip_4", "ankle_4", "hip_1", "ankle_1", "hip_2", "ankle_2", "hip_3", "ankle_3")
#: Joint ranges in degrees.
JOINT_RANGES_DEG = {
    "hip_1": (-30, 30), "ankle_1": (30, 70),
    "hip_2": (-30, 30), "ankle_2": (-70, -30),
    "hip_3": (-30, 30), "ankle_3": (-70, -30),
    "hip_4": (-30, 30), "ankle_4": (30, 70),
}

# leg k: (body name, horizontal direction (sx, sy), ankle axis)
_LEGS = (
    ("front_left_leg", (1, 1), "-1 1 0"),
    ("front_right_leg", (-1, 1), "1 1 0"),
    ("back_leg", (-1, -1), "-1 1 0"),
    ("right_back_leg", (1, -1), "1 1 0"),
)


def _leg(k: int) -> str:
    name, (sx, sy), ankle_axis = _LEGS[k - 1]
    a, b = f"{0.2 * sx:g} {0.2 * sy:g}", f"{0.4 * sx:g} {0.4 * sy:g}"
    lo, hi = JOINT_RANGES_DEG[f"ankle_{k}"]
    return f"""
      <body name="{name}" pos="0 0 0">
        <geom name="aux_{k}_geom" type="capsule" size="0.08" fromto="0 0 0 {a} 0"/>
        <body name="aux_{k}" pos="{a} 0">
          <joint name="hip_{k}" type="hinge" axis="0 0 1" pos="0 0 0" range="-30 30"/>
          <geom name="leg_{k}_geom" type="capsule" size="0.08" fromto="0 0 0 {a} 0"/>
          <body name="foot_{k}" pos="{a} 0">
            <joint name="ankle_{k}" type="hinge" axis="{ankle_axis}" pos="0 0 0" range="{lo} {hi}"/>
            <geom name="ankle_{k}_geom" type="capsule" size="0.08" fromto="0 0 0 {b} 0"/>
          </body>
        </body>
      </body>"""


def ant_maze_xml(maze: AntMazeMap | None = None) -> str:
    """The MJCF string of the ant, plus ``maze``'s wall boxes (no walls for ``None``: an open
    arena)."""
    walls = ""
    if maze is not None:
        walls = "".join(
            f'\n    <geom name="{n}" type="box" pos="{p[0]:g} {p[1]:g} {p[2]:g}" size="{h[0]:g} {h[1]:g} {h[2]:g}"'
            ' contype="1" conaffinity="1" rgba="0.4 0.4 0.4 1"/>'
            for n, p, h in maze.wall_boxes()
        )
    x0, x1, y0, y1 = maze.extent() if maze is not None else (-10.0, 10.0, -10.0, 10.0)
    cx, cy, span = (x0 + x1) / 2, (y0 + y1) / 2, max(x1 - x0, y1 - y0)
    motors = "".join(
        f'\n    <motor name="m_{j}" joint="{j}" gear="1" ctrllimited="true" ctrlrange="-{CTRL_LIMIT:g} {CTRL_LIMIT:g}"/>'
        for j in ACTUATOR_JOINTS
    )
    legs = "".join(_leg(k) for k in range(1, 5))
    return f"""<mujoco model="d4rl_antmaze">
  <compiler angle="degree" inertiafromgeom="true"/>
  <option timestep="{TIMESTEP:g}" integrator="RK4"/>
  <visual><global offwidth="640" offheight="640"/></visual>
  <default>
    <joint limited="true" armature="1" damping="1"/>
    <geom condim="3" density="5.0" friction="1 0.5 0.5" margin="0.01" conaffinity="0" rgba="0.8 0.6 0.4 1"/>
  </default>
  <worldbody>
    <light directional="true" pos="0 0 50" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <camera name="overview" pos="{cx:g} {cy:g} {1.1 * span:g}" xyaxes="1 0 0 0 1 0"/>
    <geom name="floor" type="plane" pos="0 0 0" size="40 40 40" conaffinity="1" condim="3" rgba="0.8 0.9 0.8 1"/>
    <site name="goal" type="sphere" pos="0 0 0.5" size="0.5" rgba="1 0 0 0.4"/>{walls}
    <body name="torso" pos="0 0 {TORSO_Z0:g}">
      <geom name="torso_geom" type="sphere" pos="0 0 0" size="0.25"/>
      <joint name="root" type="free" pos="0 0 0" limited="false" armature="0" damping="0" margin="0.01"/>{legs}
    </body>
  </worldbody>
  <actuator>{motors}
  </actuator>
</mujoco>
"""
