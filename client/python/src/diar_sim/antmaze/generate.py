"""Resumable generation of D4RL-style antmaze-*-v2 datasets on D4RL's ant (MuJoCo, our model).

Recipe (fact sheet ``antmaze_kitchen.md`` §1.7, D4RL ``locomotion/generate_dataset.py`` with
``--noisy``; frame and maps of :mod:`diar_sim.antmaze.maps`, metres):

* Collection env: the task's **generation map** (``U_MAZE`` / ``BIG_MAZE`` / ``HARDEST_MAZE``,
  with their G marks), D4RL's ant at 10 Hz, actions in [-1, 1] scaled to 30 a.
* Episode start: qpos = qpos0 + U(-0.1, 0.1) on all 15 entries, qvel = 0.1 N(0, 1); with
  ``multi_start`` (every task but ``antmaze-umaze-v2``) the torso's (x, y) is then replaced by a
  uniformly drawn start cell (a ``.`` or ``R`` cell: the map-array zeros; G cells and walls are
  not starts) centre + U(0, 1) per axis (clamped at >= 0, a no-op on these maps).
* Commanded goal, drawn after the start at every episode: D4RL's ``goal_sampler`` on the
  generation map: a uniformly drawn G cell's centre + U(0, 1) + U(0, 0.5) per axis, clamped at
  >= 0 (:func:`diar_sim.antmaze.env.sample_goal`). Stored per row in ``infos/goal``.
* Navigation, every step: the robot's and the goal's cells by D4RL's ``_xy_to_rowcol``
  (:func:`diar_sim.antmaze.maps.d4rl_xy_to_rowcol`: coordinates clamped at >= 0, then
  ``(int(1 + y / 4), int(1 + x / 4))``, a floor, so the planner's cells are shifted half a cell
  (+x, +y) against the walls; the clamp is D4RL's, not in the fact sheet); a BFS from the goal's
  cell over the non-wall cells picks the robot's next cell (D4RL's order: layer by
  layer from the goal, neighbours left, right, down, up; the robot's own cell may be a wall cell
  of the grid, the path starts at its first free neighbour); the waypoint is the **exact goal**
  when that next cell is the goal's cell (this includes being in it), otherwise the next cell's
  centre + U(0, 1) per axis, re-drawn every step.
* Low-level control: :class:`~diar_sim.antmaze.gait.MarkovTrot` (the default, ``--gait markov``:
  the trot's phase read from the body, so the action is a function of the observation and the
  waypoint, as D4RL's learned policy's is) or the clocked :class:`diar_sim.antmaze.gait.TrotGait`
  (``--gait clock``, the data of the first AntMaze results) steered at the waypoint, then D4RL's
  action noise ``a + N(0, 0.2^2)``, clipped to [-1, 1]. The noisy action is applied and stored.
* Episodes: a step counter ``ts`` from 0; the row with ``ts >= 1000`` is the episode's last
  (``timeouts`` True), so complete episodes have **1001 transitions**; nothing else ends an
  episode (no early termination at the goal, a flipped ant goes on). ``num_samples`` rows in all
  (1e6 by default: 999 complete episodes + 1 row of the 1000th), the last episode cut off by the
  sample count with ``timeouts`` False, as in D4RL's script.
* Rows: ``observations[t]`` (29) the pre-step state qpos[0:15] + qvel[0:14]; ``actions[t]``;
  ``infos/goal[t]`` the commanded goal; ``infos/qpos[t]`` / ``infos/qvel[t]`` the **post-step**
  MuJoCo state (D4RL appends ``env.physics.data`` after ``env.step``), so within an episode
  ``infos/qpos[t] == observations[t + 1][:15]``.
* Rewards (D4RL ``scripts/generation/relabel_antmaze_rewards.py``): against the **evaluation**
  env's goal, one noisy sample of the evaluation map's goal formula drawn once from a seeded RNG
  (attribute ``eval_goal``): ``rewards[t] = terminals[t] = 1`` iff
  ``||observations[t + 1][:2] - eval_goal|| <= 0.5`` (the stored float32 observation), and
  ``rewards[-1] = terminals[-1] = 0``. Trajectories are not cut at these terminals. The rule is
  applied across episode boundaries too (the last row of an episode is labelled by the next
  episode's first observation), as D4RL's relabelling of the flat arrays does.

Seeds: every draw (start, goals, waypoint noise, action noise) comes from one
``numpy.random.Generator`` seeded with ``(seed, crc32(task id))``; the eval goal from
``(seed, crc32(task id), 1)``. The task id is mixed in so that tasks with the same recipe
(medium-play / medium-diverse) get different data for the same ``--seed``.

Resumability: as :mod:`diar_sim.generate` (maze2d): rows in chunks of ``chunk_size`` rows, each
written with the full generator state (bit-generator state, MuJoCo integration state from
``mj_getState``, gait clock, episode counters) to ``<out>.parts/chunk_NNNNNN.npz`` via a
temporary name + rename; the running process reloads that saved state, exactly as a resumed one
does, so a killed-and-resumed run writes the same bytes as an uninterrupted one. The HDF5 file is
written (temporary file + rename) once all chunks exist; rewards are labelled then.

Statistics (attributes and the final report): episodes complete, the **goal-reach rate** (the
fraction of complete episodes in which the torso came within 0.5 m of the episode's commanded
goal at some post-step state), the median steps to the first reach, episodes with a flip (the
torso's z axis pointing down at some step), the fraction of rows with reward 1, and the
transitions generated per second.

Where this differs from D4RL's datasets
---------------------------------------
* **Low-level controller**: a scripted trot (:mod:`diar_sim.antmaze.gait`) instead of D4RL's
  learned rlkit policy (weights not public). D4RL fed its policy ``obs[2:-2]`` plus the waypoint
  direction rescaled to norm 10; the trot uses the 29-dim observation and only the waypoint's
  direction (equivalent information: the norm-10 rescaling also keeps only the direction). The
  gait's speed, its gait pattern and the way it meets walls are ours, so state-action statistics
  differ from D4RL's (D4RL's policy turned its torso; the trot walks in any direction without
  turning).
* **Behaviour at the goal**: like D4RL's policy (fed only a direction), the trot cannot stop; it
  keeps stepping at the goal, whose direction flips as the torso passes over it, so the ant
  hovers around the goal until the episode ends, and this is where most flips happen (seed-0
  files: 5-7 % of episodes flip, 80-96 % of those after reaching the goal; about 2-3 % of all rows
  show a flipped ant, which stays flipped: D4RL has no early termination).
* **Simulator**: our port of D4RL's ant (:mod:`diar_sim.antmaze.ant_xml`, with its own listed
  differences) on MuJoCo 3.11 instead of MuJoCo 2.1 via mujoco_py.
* **Random numbers**: one seeded ``numpy.random.Generator`` instead of D4RL's mix of the global
  ``np.random`` and the env's RNG; the draw order is ours. The eval goal used for the labels is
  one seeded sample; D4RL's was one unseeded sample that is only recoverable from their files.
* **No-path fallback**: when D4RL's floored robot cell is a wall cell with no free neighbour on a
  path (rare: the torso in the lower-left quarter of a cell whose left and lower neighbours are
  walls), D4RL's BFS raises ``ValueError`` (its script would stop). We use the robot's geometric
  cell for that step instead and count these steps (attribute ``planner_fallback_steps``).
* **play vs diverse**: as in D4RL's public script, ``--multigoal`` changes nothing, so
  ``*-play`` and ``*-diverse`` data are made by the same recipe (D4RL's own play/diverse split,
  "hand-picked" goals per the wiki, is not reproducible from its code); only their seeds differ.
* File layout: float32 arrays and bool flags as D4RL's v2 files; we add ``timeouts`` (v1/v2
  files have it) and HDF5 attributes describing the run; no ``infos/`` keys beyond goal, qpos and
  qvel. gzip-compressed.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import zlib
from dataclasses import asdict
from pathlib import Path

import numpy as np

from .. import __version__
from ..chunks import chunk_path, finished_attrs, open_parts, run_chunks
from .ant_xml import CTRL_LIMIT, FRAME_SKIP
from .env import GOAL_RADIUS, RESET_POS_NOISE, RESET_VEL_STD, AntMazeEnv, sample_goal
from .gait import DEFAULT_MARKOV_GAIT, GaitParams, controller_name, make_gait, noisy_action
from .maps import MAPS
from .navigate import Navigator
from .tasks import AntMazeTask, get_task

DEFAULT_CHUNK = 100_000
DEFAULT_NUM_SAMPLES = 1_000_000
ACTION_NOISE = 0.2
MAX_EPISODE_STEPS = 1000  # ts >= 1000 ends an episode: 1001 transitions
START_NOISE = 1.0  # multi-start cell centre + U(0, 1) per axis
def _salt(task: AntMazeTask) -> int:
    return zlib.crc32(task.d4rl_env_id.encode())


def eval_goal(task: AntMazeTask, seed: int) -> np.ndarray:
    """The labelling goal: one sample of the evaluation map's goal formula, seeded."""
    return sample_goal(MAPS[task.eval_map], np.random.default_rng([seed, _salt(task), 1]))


def _upright(q) -> float:
    n = q[3] * q[3] + q[4] * q[4] + q[5] * q[5] + q[6] * q[6]
    return 1.0 - 2.0 * (q[4] * q[4] + q[5] * q[5]) / n


class _Generator:
    def __init__(self, task: AntMazeTask, seed: int, noise: float, gait: GaitParams):
        import mujoco

        self._mj_step = mujoco.mj_step
        self.task, self.seed, self.noise = task, seed, noise
        self.maze = MAPS[task.generation_map]
        self.env = AntMazeEnv(self.maze, seed=0)  # model/data only; every draw is self.rng's
        self.model, self.data = self.env.model, self.env.data
        self.rng = np.random.default_rng([seed, _salt(task)])
        self.gait = make_gait(gait)
        self.nav = Navigator(self.maze)
        self.starts = self.maze.start_cells
        self.t = 0
        self.episodes_started = 0
        self.first_reach: list[int] = []  # per complete episode: step of the first reach, -1 never
        self.flipped: list[bool] = []  # per complete episode
        self._new_episode()

    def _new_episode(self) -> None:
        rng, env = self.rng, self.env
        qpos = env.init_qpos + rng.uniform(-RESET_POS_NOISE, RESET_POS_NOISE, size=self.model.nq)
        qvel = env.init_qvel + RESET_VEL_STD * rng.standard_normal(self.model.nv)
        if self.task.multi_start:
            cell = self.starts[rng.integers(len(self.starts))]
            qpos[:2] = np.maximum(self.maze.cell_center(cell) + rng.uniform(0.0, START_NOISE, size=2), 0.0)
        env.set_state(qpos, qvel)
        self.goal = sample_goal(self.maze, rng)
        env.set_goal(self.goal)
        self.obs = np.concatenate([self.data.qpos, self.data.qvel])
        self.gait.reset()
        self.ts = 0
        self.reach = -1
        self.flip = False
        self.episodes_started += 1

    # ---- state ----------------------------------------------------------------------------
    def state(self) -> dict:
        import mujoco

        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        buf = np.empty(mujoco.mj_stateSize(self.model, spec), dtype=np.float64)
        mujoco.mj_getState(self.model, self.data, buf, spec)
        return {
            "t": self.t, "ts": self.ts, "goal": self.goal.tolist(), "obs": self.obs.tolist(),
            "reach": self.reach, "flip": self.flip, "episodes_started": self.episodes_started,
            "first_reach": self.first_reach, "flipped": self.flipped,
            "fallback_steps": self.nav.fallback_steps,
            "rng": self.rng.bit_generator.state, "gait": self.gait.state_dict(), "mj": buf.tolist(),
        }

    def restore(self, st: dict) -> None:
        import mujoco

        self.t, self.ts = int(st["t"]), int(st["ts"])
        self.goal = np.array(st["goal"], dtype=np.float64)
        self.env.set_goal(self.goal)
        self.obs = np.array(st["obs"], dtype=np.float64)
        self.reach, self.flip = int(st["reach"]), bool(st["flip"])
        self.episodes_started = int(st["episodes_started"])
        self.first_reach = [int(v) for v in st["first_reach"]]
        self.flipped = [bool(v) for v in st["flipped"]]
        self.nav.fallback_steps = int(st["fallback_steps"])
        self.rng.bit_generator.state = st["rng"]
        self.gait.load_state_dict(st["gait"])
        mujoco.mj_setState(self.model, self.data, np.asarray(st["mj"], dtype=np.float64),
                           mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(self.model, self.data)

    # ---- rows -----------------------------------------------------------------------------
    def run(self, n: int, bar=None) -> dict[str, np.ndarray]:
        obs_out = np.empty((n, 29), np.float32)
        act_out = np.empty((n, 8), np.float32)
        goal_out = np.empty((n, 2), np.float32)
        qpos_out = np.empty((n, 15), np.float32)
        qvel_out = np.empty((n, 14), np.float32)
        timeouts = np.zeros((n,), bool)
        rng, noise, gait, nav = self.rng, self.noise, self.gait, self.nav
        model, data, step = self.model, self.data, self._mj_step
        qpos, qvel, ctrl = data.qpos, data.qvel, data.ctrl
        r2 = GOAL_RADIUS * GOAL_RADIUS
        obs, goal = self.obs, self.goal
        for k in range(n):
            wp = nav.waypoint(obs[:2], goal, rng)
            a = noisy_action(gait.act(obs, wp), rng, noise)
            ctrl[:] = CTRL_LIMIT * a
            step(model, data, nstep=FRAME_SKIP)
            obs_out[k] = obs
            act_out[k] = a
            goal_out[k] = goal
            qpos_out[k] = qpos
            qvel_out[k] = qvel
            obs = np.concatenate([qpos, qvel])
            dx, dy = obs[0] - goal[0], obs[1] - goal[1]
            if self.reach < 0 and dx * dx + dy * dy <= r2:
                self.reach = self.ts + 1
            if not self.flip and _upright(qpos) < 0:
                self.flip = True
            done = self.ts >= MAX_EPISODE_STEPS
            self.ts += 1
            if done:
                timeouts[k] = True
                self.first_reach.append(self.reach)
                self.flipped.append(self.flip)
                self._new_episode()
                obs, goal = self.obs, self.goal
            if bar is not None and (k + 1) % 1000 == 0:
                bar.update(1000)
                if self.first_reach:
                    bar.set_postfix(reach=f"{np.mean(np.array(self.first_reach) >= 0):.2f}", refresh=False)
        if bar is not None and n % 1000:
            bar.update(n % 1000)
        self.obs, self.goal = obs, goal
        self.t += n
        return {"observations": obs_out, "actions": act_out, "goals": goal_out, "qpos": qpos_out,
                "qvel": qvel_out, "timeouts": timeouts}

    def stats(self) -> dict:
        fr = np.array(self.first_reach, dtype=np.int64)
        ok = fr[fr >= 0]
        return {
            "episodes": int(len(fr)),
            "episodes_reached": int(len(ok)),
            "goal_reach_rate": float(len(ok) / len(fr)) if len(fr) else float("nan"),
            "steps_to_reach_p50": float(np.median(ok)) if len(ok) else float("nan"),
            "episodes_flipped": int(sum(self.flipped)),
            "planner_fallback_steps": int(self.nav.fallback_steps),
        }


def relabel(observations: np.ndarray, goal, radius: float = GOAL_RADIUS) -> np.ndarray:
    """D4RL's antmaze relabelling: ``r[t] = 1`` iff ``||observations[t + 1][:2] - goal|| <= radius``;
    ``r[-1] = 0``. Returns float32 (N,)."""
    d = observations[1:, :2].astype(np.float64) - np.asarray(goal, dtype=np.float64)
    r = np.zeros(len(observations), np.float32)
    r[:-1] = np.sqrt((d * d).sum(axis=1)) <= radius
    return r


def _manifest(task, num_samples, seed, noise, chunk, gait) -> dict:
    return {"generator_version": __version__, "env_id": task.d4rl_env_id, "num_samples": num_samples,
            "seed": seed, "action_noise_std": noise, "chunk_size": chunk, "gait": asdict(gait)}


def _attrs(task, num_samples, seed, noise, gait: GaitParams, stats: dict, goal) -> dict:
    import gymnasium
    import mujoco

    return {
        "env_id": task.d4rl_env_id,
        "maze": task.maze,
        "generation_map": task.generation_map,
        "generation_map_rows": json.dumps(list(MAPS[task.generation_map].rows)),
        "eval_map": task.eval_map,
        "multi_start": task.multi_start,
        "simulator": f"diar_sim.antmaze (D4RL ant port), mujoco {mujoco.__version__}, gymnasium {gymnasium.__version__}",
        "frame": "D4RL's AntMaze frame: cell (i, j) centred at (4 (j - 1), 4 (i - 1)) m, +x along columns, "
                 "+y along rows, origin at the start cell (1, 1)",
        "controller": controller_name(gait),
        "planner": "D4RL create_navigation_policy: floored _xy_to_rowcol cells, BFS next cell, waypoint = its "
                   "centre + U(0, 1) per axis per step, exact goal when the next cell is the goal's",
        "eval_goal": np.asarray(goal, dtype=np.float64),
        "reward_threshold": GOAL_RADIUS,
        "reward_convention": "rewards[t] = terminals[t] = 1 iff ||observations[t + 1, :2] - eval_goal|| <= 0.5, "
                             "rewards[-1] = 0 (D4RL relabel_antmaze_rewards.py); trajectories not cut",
        "timeouts_convention": "True on the last row of each episode (ts >= 1000: 1001 rows); no early termination",
        "infos_convention": "infos/goal: the episode's commanded goal; infos/qpos, infos/qvel: post-step state",
        "action_noise_std": noise,
        "max_episode_steps": MAX_EPISODE_STEPS,
        "seed": seed,
        "num_samples": num_samples,
        "generator": "diar_sim.antmaze.generate",
        "generator_version": __version__,
        **stats,
    }


_STAT_KEYS = ("episodes", "episodes_reached", "goal_reach_rate", "steps_to_reach_p50", "episodes_flipped",
              "planner_fallback_steps", "reward_fraction", "terminals")


def _merge(out: Path, parts: Path, nchunks: int, attrs: dict, num_samples: int, goal) -> dict:
    import h5py

    tmp = out.with_name(out.name + ".tmp")
    if tmp.exists():
        tmp.unlink()
    rows = min(num_samples, 1 << 15)
    xy = np.empty((num_samples, 2), np.float32)
    with h5py.File(tmp, "w") as f:
        def ds(name, shape, dtype):
            return f.create_dataset(name, shape=shape, dtype=dtype, chunks=(rows,) + shape[1:],
                                    compression="gzip", compression_opts=4, track_times=False)

        d = {"observations": ds("observations", (num_samples, 29), np.float32),
             "actions": ds("actions", (num_samples, 8), np.float32),
             "timeouts": ds("timeouts", (num_samples,), np.bool_),
             "goals": ds("infos/goal", (num_samples, 2), np.float32),
             "qpos": ds("infos/qpos", (num_samples, 15), np.float32),
             "qvel": ds("infos/qvel", (num_samples, 14), np.float32)}
        a = 0
        for k in range(nchunks):
            with np.load(chunk_path(parts, k)) as z:
                b = a + len(z["observations"])
                for key, dset in d.items():
                    dset[a:b] = z[key]
                xy[a:b] = z["observations"][:, :2]
            a = b
        assert a == num_samples, (a, num_samples)
        r = relabel(xy, goal)
        ds("rewards", (num_samples,), np.float32)[:] = r
        ds("terminals", (num_samples,), np.bool_)[:] = r > 0
        extra = {"reward_fraction": float(r.mean()), "terminals": int((r > 0).sum())}
        for key, val in {**attrs, **extra}.items():
            f.attrs[key] = val
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, out)
    return extra


def generate_antmaze(
    out,
    env: str = "antmaze-umaze-diverse-v2",
    num_samples: int | None = None,
    seed: int = 0,
    noise: float = ACTION_NOISE,
    chunk_size: int = DEFAULT_CHUNK,
    gait: GaitParams = DEFAULT_MARKOV_GAIT,
    progress: bool = True,
    force: bool = False,
    stop_after_chunks: int | None = None,
    log=sys.stdout,
) -> dict:
    """Generate (or resume generating) an antmaze dataset (module doc). Returns run statistics;
    ``complete`` is False only when ``stop_after_chunks`` cut the run short (a test hook)."""
    task = get_task(env)
    num_samples = DEFAULT_NUM_SAMPLES if num_samples is None else int(num_samples)
    if num_samples <= 1 or chunk_size <= 0:
        raise ValueError("num_samples must be > 1 and chunk_size positive")
    out = Path(out)
    parts = out.with_name(out.name + ".parts")
    manifest = _manifest(task, num_samples, seed, noise, chunk_size, gait)
    goal = eval_goal(task, seed)

    def same(attrs: dict) -> bool:
        return (attrs.get("env_id") == task.d4rl_env_id and int(attrs.get("num_samples", -1)) == num_samples
                and int(attrs.get("seed", -1)) == seed
                and float(attrs.get("action_noise_std", -1)) == noise
                and attrs.get("controller") == controller_name(gait)
                and attrs.get("generator_version") == __version__)

    done = finished_attrs(out, parts, force, same)
    if done is not None:
        stats = {k: done[k].item() for k in _STAT_KEYS if k in done}
        print(f"{out} is already complete ({num_samples} transitions); nothing to do", file=log)
        return {"complete": True, "resumed_from": num_samples, "steps_per_s": float("nan"), **stats}

    open_parts(parts, manifest)
    g = _Generator(task, seed, noise, gait)
    run = run_chunks(g, out, parts, num_samples, chunk_size, unit="transition", desc=task.d4rl_env_id,
                     progress=progress, stop_after_chunks=stop_after_chunks, stats=g.stats, log=log)
    if not run["complete"]:
        return run
    start_t, elapsed, nchunks = run["resumed_from"], run["elapsed_s"], run["nchunks"]
    stats = g.stats()
    extra = _merge(out, parts, nchunks, _attrs(task, num_samples, seed, noise, gait, stats, goal), num_samples, goal)
    stats.update(extra)
    shutil.rmtree(parts, ignore_errors=True)
    rate = (num_samples - start_t) / elapsed if elapsed > 0 else float("nan")
    print(
        f"wrote {out}: {num_samples} transitions of {task.d4rl_env_id} (seed {seed})"
        + (f", resumed at transition {start_t}" if start_t else "")
        + f"\n  episodes: {stats['episodes']} complete of 1001 transitions (+ {num_samples - 1001 * stats['episodes']} "
        f"rows of an unfinished one)"
        f"\n  controller: commanded goal reached in {stats['episodes_reached']}/{stats['episodes']} episodes "
        f"(goal-reach rate {stats['goal_reach_rate']:.3f}, median {stats['steps_to_reach_p50']:.0f} steps to reach), "
        f"{stats['episodes_flipped']} episodes with a flip, {stats['planner_fallback_steps']} planner fallback steps"
        f"\n  labels: eval goal ({goal[0]:.3f}, {goal[1]:.3f}); reward 1 on {stats['terminals']} rows "
        f"({stats['reward_fraction']:.4f})"
        f"\n  speed: {rate:.0f} transitions/s over {num_samples - start_t} generated now ({elapsed:.1f} s)",
        file=log,
    )
    return {"complete": True, "resumed_from": start_t, "steps_per_s": rate, "elapsed_s": elapsed, **stats}
