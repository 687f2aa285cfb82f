"""A scripted goal-reaching controller for D4RL's ant: an omnidirectional trot, clocked
(:class:`TrotGait`) or with its phase read from the body (:class:`MarkovTrot`, whose action is a
function of the observation and the target alone; ``diar-sim generate --gait markov``).

This is the data tool of issue #21 that stands in for D4RL's learned (rlkit) goal-reaching ant
policy, whose weights are not public (fact sheet ``antmaze_kitchen.md`` §1.8). It needs no
training: it is a gait pattern plus PD joint control.

The gait
--------
A trot: the diagonal leg pairs (1, 3) and (2, 4) move in anti-phase, with phase
``p_k = 2 pi f t dt + pi pair_k`` (``t`` the step counter since :meth:`TrotGait.reset`,
``dt`` = 0.1 s). The ant is 4-fold symmetric, so it walks in any direction without turning its
torso: with ``u`` the unit direction to the target in the torso's yaw frame and ``t_k`` the
horizontal direction in which leg k's foot moves for a positive hip angle,

* hip_k tracks ``A (u . t_k) cos p_k`` (the stance foot sweeps against ``u``, pushing the body
  along ``u``);
* ankle_k tracks ``s_k (m_stance - (m_stance - m_swing) max(0, -sin p_k))``: the foot is lifted
  (ankle angle reduced to ``m_swing``) during the swing half of the cycle; ``s_k`` = +1 for legs
  1 and 4, -1 for legs 2 and 3 (their ankle ranges are mirrored);
* torque ``tau = kp (q_ref - q) - kd qdot`` per joint, sent as the normalised action
  ``a = tau / 30`` (D4RL's ``NormalizedBoxEnv`` scale) clipped to [-1, 1], in D4RL's actuator
  order (:data:`diar_sim.antmaze.ant_xml.ACTUATOR_JOINTS`).

Inputs are the 29-dim observation and a target (x, y); the only state is the step counter (the
gait clock), so :meth:`TrotGait.act` is deterministic given ``(t, obs, target)`` and the
controller has no randomness of its own: the action noise of a data set is added by the caller
from its own seeded generator. :meth:`state_dict` / :meth:`load_state_dict` save and restore the
clock (used by the resumable generator).

Settings (:data:`DEFAULT_GAIT`): ``f`` 1 Hz, ``A`` 0.4 rad, ``m_stance`` 1.1 rad, ``m_swing``
0.7 rad as in the first probe (``scripts/antmaze_controller_probe.py``); PD gains ``kp`` 60,
``kd`` 3 (the probe had 40 / 2). Chosen by a sweep in the open arena with D4RL's action noise
N(0, 0.2^2), 100 trials (goals 2-10 m, 500-step budget), seed 0; median speed to the goal:

====================  ========  =====  ===========
setting               success   flips  median m/s
====================  ========  =====  ===========
kp 40, kd 2 (probe)   100/100   0      0.47
kp 50, kd 2           99/100    1      0.54
kp 60, kd 2           99/100    1      0.60
**kp 60, kd 3**       100/100   0      0.59
kp 60, kd 4           100/100   0      0.57
kp 70, kd 3           99/100    1      0.63
kp 80, kd 4           100/100   0      0.63
f 1.2 / f 1.5         93 / 45   0      0.25 / 0.14
A 0.5                 100/100   0      0.50
====================  ========  =====  ===========

kp 60 / kd 3 was then checked on seeds 1 and 2 (noise 0.2: 200/200, no flips, 0.61 / 0.60 m/s)
and without noise (seed 3: 100/100, no flips, 0.80 m/s); kp 80 / kd 4 flipped once without
noise, so the margin kept is the 25 % of kp 60 / kd 3.

:func:`open_arena_trials` is issue #21's controller bar: from D4RL's noisy start at the origin in
an arena without walls, a goal U(2, 10) m away in a uniformly random direction; success = torso
within 0.5 m (the env's termination) within ``budget`` steps. Seeded: the same arguments give the
same records.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .ant_xml import ACTUATOR_JOINTS, CTRL_LIMIT, DT, JOINTS

#: For each actuator (D4RL order), its joint's index in obs[7:15] / obs[21:29].
ACT_IDX = np.array([JOINTS.index(j) for j in ACTUATOR_JOINTS])
_PHI = np.radians([45.0, 135.0, 225.0, 315.0])  # leg k's radial direction in the torso frame
_TAN = np.stack([-np.sin(_PHI), np.cos(_PHI)], axis=1)  # foot motion for a positive hip angle
_ANKLE_SIGN = np.array([1.0, -1.0, -1.0, 1.0])
_PAIR = np.array([0.0, 1.0, 0.0, 1.0])  # trot pairs (1, 3), (2, 4)


@dataclass(frozen=True)
class GaitParams:
    """Trot settings: frequency (Hz), hip amplitude (rad), ankle angles in stance / swing (rad),
    PD gains (torque per rad, per rad/s)."""

    freq: float = 1.0
    amp: float = 0.4
    m_stance: float = 1.1
    m_swing: float = 0.7
    kp: float = 60.0
    kd: float = 3.0


#: The setting used for the data sets (see the module doc and issue #21's report).
DEFAULT_GAIT = GaitParams()


def torso_yaw(quat) -> float:
    """Yaw (rad) of a (w, x, y, z) quaternion."""
    w, x, y, z = quat
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


class TrotGait:
    """Scripted omnidirectional trot toward a target (see module doc).

    ``act(obs (29,), target (2,))`` -> action (8,) in [-1, 1], D4RL actuator order; every call
    advances the gait clock by one env step. ``reset()`` at the start of each episode.
    """

    def __init__(self, params: GaitParams | None = None, **overrides):
        p = params or DEFAULT_GAIT
        if overrides:
            p = type(p)(**{**asdict(p), **overrides})
        self.params = p
        self._w = 2 * np.pi * p.freq * DT
        self.t = 0

    def reset(self) -> None:
        self.t = 0

    def state_dict(self) -> dict:
        return {"t": self.t, "params": asdict(self.params)}

    def load_state_dict(self, st: dict) -> None:
        if type(self.params)(**st["params"]) != self.params:
            raise ValueError(f"gait state of other settings: {st['params']} vs {asdict(self.params)}")
        self.t = int(st["t"])

    def phase(self, obs: np.ndarray) -> float:
        """The gait phase (rad) this step commands: the clock's ``2 pi f t dt``."""
        return self._w * self.t

    def act(self, obs: np.ndarray, target) -> np.ndarray:
        p = self.params
        d0 = float(target[0]) - obs[0]
        d1 = float(target[1]) - obs[1]
        th = torso_yaw(obs[3:7])
        c, s = np.cos(th), np.sin(th)
        u = np.array([c * d0 + s * d1, -s * d0 + c * d1])
        u /= np.sqrt(u[0] * u[0] + u[1] * u[1]) + 1e-9
        ph = self.phase(obs) + np.pi * _PAIR
        self.t += 1
        ref = np.empty(8)
        ref[0::2] = p.amp * (_TAN @ u) * np.cos(ph)
        ref[1::2] = _ANKLE_SIGN * (p.m_stance - (p.m_stance - p.m_swing) * np.maximum(0.0, -np.sin(ph)))
        tau = p.kp * (ref - obs[7:15]) - p.kd * obs[21:29]
        return np.clip(tau[ACT_IDX] / CTRL_LIMIT, -1.0, 1.0)


@dataclass(frozen=True)
class MarkovGaitParams(GaitParams):
    """:class:`MarkovTrot` settings: the trot's, plus the phase lead (degrees) commanded ahead of
    the phase read from the body, and the rate (Hz) that scales the ankles' lift velocity into
    the phase's cosine. ``freq`` is unused (the body sets the cadence)."""

    m_swing: float = 0.6
    lead_deg: float = 55.0
    phase_rate: float = 1.3


#: The Markov trot's setting (see :class:`MarkovTrot`).
DEFAULT_MARKOV_GAIT = MarkovGaitParams()


class MarkovTrot(TrotGait):
    """The trot with the clock replaced by a phase read from the body: a **Markov** controller,
    ``act(obs, target)`` a function of its arguments only (the step counter is kept for
    :meth:`state_dict` but steers nothing).

    Why: the clock is not in the observation, so a policy that imitates :class:`TrotGait`'s data
    must infer the phase from the joints. Where its own states leave the data's narrow limit cycle
    the inference fails and the ant steps in place; the clocked controller itself, put in those
    states with a clock that does not match the body, stalls the same way (docs/results_antmaze.md).
    A controller whose action depends on the observation alone, as D4RL's learned policy's does,
    gives data whose actions any state-conditioned imitator can match everywhere the data go.

    The phase: with ``lift_k = (m_stance - |ankle_k|) / (m_stance - m_swing)`` (0 in stance, 1 at
    the top of the swing) and ``l_p`` its mean over trot pair p, ``sin phi ~ l_1 - l_0`` (pair 0 is
    lifted while sin phi < 0) and ``cos phi ~ d(l_1 - l_0)/dt / (2 pi phase_rate)`` from the ankle
    velocities, so ``phi_body = atan2(.,.)``. On the clocked gait's data this reads the clock's
    phase to 9 degrees at the median, lagging it by 55 degrees (the joints' PD lag); commanding
    ``phi_body + lead_deg`` closes the loop into a self-sustained trot whose cadence the body sets.
    At rest both pairs stand alike, phi_body = 0, and the trot starts from there.

    Open arena (issue #21's bar, 500-step budget, action noise N(0, 0.2^2)), 30 trials per row,
    seed 0 (lead 55 unless named): lead 35 / 45 / 50 / 65 / 75 / 90: 0.31 / 0.43 / 0.45 / 0.33 /
    0.17 (13/30) / 0 (0/30) m/s; phase_rate 1.0 / 1.3 / 1.6 / 2.0: 0.47 / 0.49 / 0.51 / 0.52;
    with m_swing 0.6 (a higher swing): phase_rate 1.3 0.53, 1.6 0.53; kp 80 kd 4 0.42; amp 0.45
    0.50; all 30/30 without flips except where named.
    """

    def __init__(self, params: MarkovGaitParams | None = None, **overrides):
        p = params or DEFAULT_MARKOV_GAIT
        if not isinstance(p, MarkovGaitParams):
            raise TypeError(f"MarkovTrot takes MarkovGaitParams, got {type(p).__name__}")
        super().__init__(p, **overrides)
        self._lead = np.radians(self.params.lead_deg)

    def body_phase(self, obs: np.ndarray) -> float:
        """The trot phase (rad) the joints are at (class doc)."""
        p = self.params
        ankle = obs[8:16:2]
        span = p.m_stance - p.m_swing
        lift = (p.m_stance - np.abs(ankle)) / span
        dlift = -obs[22:30:2] * np.sign(ankle) / span
        s = lift[_PAIR == 1].mean() - lift[_PAIR == 0].mean()
        c = (dlift[_PAIR == 1].mean() - dlift[_PAIR == 0].mean()) / (2 * np.pi * p.phase_rate)
        return float(np.arctan2(s, c))

    def phase(self, obs: np.ndarray) -> float:
        return self.body_phase(obs) + self._lead


def _controller_class(params: GaitParams) -> type[TrotGait]:
    return MarkovTrot if isinstance(params, MarkovGaitParams) else TrotGait


def make_gait(params: GaitParams) -> TrotGait:
    """The controller of a setting: :class:`MarkovTrot` for :class:`MarkovGaitParams`, else the
    clocked :class:`TrotGait`."""
    return _controller_class(params)(params)


def controller_name(params: GaitParams) -> str:
    """How a data file names its controller: class path and settings, e.g.
    ``diar_sim.antmaze.gait.TrotGait {"freq": 1.0, ...}``."""
    import json

    return f"diar_sim.antmaze.gait.{_controller_class(params).__name__} " + json.dumps(asdict(params))


#: ``--gait`` names of the settings.
GAITS: dict[str, GaitParams] = {"clock": DEFAULT_GAIT, "markov": DEFAULT_MARKOV_GAIT}


def noisy_action(a: np.ndarray, rng: np.random.Generator, sigma: float) -> np.ndarray:
    """D4RL's ``--noisy``: ``a + N(0, sigma^2)`` per entry, clipped to [-1, 1] (``sigma`` 0: ``a``)."""
    if sigma <= 0:
        return a
    return np.clip(a + sigma * rng.standard_normal(a.shape[0]), -1.0, 1.0)


def open_arena_trials(trials: int, budget: int = 500, seed: int = 0, action_noise: float = 0.0,
                      gait: TrotGait | None = None, dist_range=(2.0, 10.0)) -> list[dict]:
    """Issue #21's controller bar (module doc); one record per trial: ``distance0`` (m),
    ``success``, ``steps`` (to the goal, or ``budget``), ``flipped`` (the torso's z axis pointed
    down at some step), ``final_distance`` (m). Deterministic for a seed."""
    from .env import AntMazeEnv

    gait = gait or TrotGait()
    env = AntMazeEnv(None, seed=seed)
    rng = np.random.default_rng([seed, 1])
    out = []
    for i in range(trials):
        obs, _ = env.reset()
        r, ang = rng.uniform(*dist_range), rng.uniform(0.0, 2 * np.pi)
        goal = obs[:2] + r * np.array([np.cos(ang), np.sin(ang)])
        env.set_goal(goal)
        gait.reset()
        flipped, steps, success, info = False, budget, False, {}
        for t in range(budget):
            a = noisy_action(gait.act(obs, goal), rng, action_noise)
            obs, _, term, _, info = env.step(a)
            flipped |= info["upright"] < 0
            if term:
                success, steps = True, t + 1
                break
        out.append({"trial": i, "distance0": float(r), "success": success, "steps": steps, "flipped": bool(flipped),
                    "final_distance": float(info["distance"])})
    return out
