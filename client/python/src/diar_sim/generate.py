"""Resumable generation of D4RL-style maze2d datasets in gymnasium-robotics' MuJoCo PointMaze.

Procedure (D4RL ``scripts/generation/generate_maze2d_datasets.py`` semantics, PointMaze frame):

* One continuous trajectory; the simulator is never reset. The start is a random free cell's
  D4RL point + U(-0.1, 0.1) per axis with velocity N(0, 0.1^2), like D4RL's ``reset_model``.
* Navigation goal: a random free cell's D4RL point + U(-0.1, 0.1) per axis (``set_target``).
* Each step: ``a, solved = controller.get_action(pos, vel, goal)``; ``a += N(0, noise^2)``;
  clip to [-1, 1]; ``done = solved or ts >= horizon`` where ``ts`` counts the steps already taken
  towards the current goal; the row (obs, a, goal, done) is recorded, the env steps, and on
  ``done`` a new goal is drawn. So ``timeouts[t]`` is True exactly on the last row of each goal
  segment and ``infos/goal`` changes on the next row. ``terminals`` are all False.
* D4RL's bug of not advancing ``s`` on the switch step (D4RL issues #65/#69) is *not* copied:
  ``observations[t+1]`` is always the simulator state after ``actions[t]``.
* Rewards follow D4RL's ``relabel_maze2d_rewards.py``: ``rewards[t] = 1`` iff
  ``||observations[t, :2] - eval_goal|| <= 0.5`` on the stored (float32) **pre-step** observation,
  against the fixed maze2d-*-v1 goal (not the navigation goal).

Resumability: rows are produced in chunks (default 100k steps). After each chunk the rows plus
the complete generator state (numpy bit-generator state, MuJoCo integration state from
``mj_getState``, controller state, counters) go to ``<out>.parts/chunk_NNNNNN.npz``, written to a
temporary name and renamed, so a kill leaves only whole chunks. The running process then reloads
that same state, exactly as a resumed process does, so an interrupted-and-resumed run produces
the same bytes as an uninterrupted one. When all chunks exist they are merged into ``<out>``
(via a temporary file + rename) and the parts folder is removed.
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import numpy as np

from . import __version__
from .chunks import chunk_path, finished_attrs, open_parts, run_chunks
from .controller import WaypointController
from .mazes import REWARD_THRESHOLD, MazeSpec, frame_description, get_maze, make_pointmaze, set_ball_state, set_marker

DEFAULT_CHUNK = 100_000
ACTION_NOISE = 0.5
GOAL_JITTER = 0.1
RESET_POS_NOISE = 0.1
RESET_VEL_STD = 0.1


def sparse_rewards(observations: np.ndarray, goal_xy, threshold: float = REWARD_THRESHOLD) -> np.ndarray:
    """D4RL relabelling: 1.0 where the (pre-step) observation's position is within ``threshold``."""
    d = observations[:, :2].astype(np.float64) - np.asarray(goal_xy, dtype=np.float64)
    return (np.sqrt((d * d).sum(axis=1)) <= threshold).astype(np.float32)


def _mj_state(env) -> np.ndarray:
    import mujoco

    pe = env.point_env
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    buf = np.empty(mujoco.mj_stateSize(pe.model, spec), dtype=np.float64)
    mujoco.mj_getState(pe.model, pe.data, buf, spec)
    return buf


def _set_mj_state(env, buf) -> None:
    import mujoco

    pe = env.point_env
    mujoco.mj_setState(pe.model, pe.data, np.asarray(buf, dtype=np.float64), mujoco.mjtState.mjSTATE_INTEGRATION)
    mujoco.mj_forward(pe.model, pe.data)


class _Generator:
    def __init__(self, spec: MazeSpec, seed: int, noise: float):
        self.spec, self.seed, self.noise = spec, seed, noise
        self.rng = np.random.default_rng(seed)
        self.env = make_pointmaze(spec, seed=seed)
        self.ctrl = WaypointController(spec, self.rng)
        self.eval_goal = spec.eval_goal_xy()
        self.free = np.array(spec.free_cells, dtype=np.float64)
        # initial goal, then initial state (D4RL: env.set_target(); env.reset())
        self.goal = self._draw_goal()
        cell = self.free[self.rng.integers(len(self.free))]
        q = cell + self.rng.uniform(-RESET_POS_NOISE, RESET_POS_NOISE, size=2)
        v = self.rng.normal(0.0, RESET_VEL_STD, size=2)
        set_ball_state(self.env, spec.d4rl_to_xy(q), spec.d4rl_vel_to_xy(v))
        set_marker(self.env, self.goal)
        pe = self.env.point_env
        self.s = np.concatenate([pe.data.qpos, pe.data.qvel]).astype(np.float64)
        self.t = 0
        self.ts = 0
        self.goals_set, self.goals_reached, self.goals_timed_out = 1, 0, 0

    def _draw_goal(self) -> np.ndarray:
        cell = self.free[self.rng.integers(len(self.free))]
        return self.spec.d4rl_to_xy(cell + self.rng.uniform(-GOAL_JITTER, GOAL_JITTER, size=2))

    def state(self) -> dict:
        return {
            "t": self.t,
            "ts": self.ts,
            "goal": self.goal.tolist(),
            "s": self.s.tolist(),
            "rng": self.rng.bit_generator.state,
            "ctrl": self.ctrl.state_dict(),
            "mj": _mj_state(self.env).tolist(),
            "goals_set": self.goals_set,
            "goals_reached": self.goals_reached,
            "goals_timed_out": self.goals_timed_out,
        }

    def restore(self, st: dict) -> None:
        self.t, self.ts = int(st["t"]), int(st["ts"])
        self.goal = np.array(st["goal"], dtype=np.float64)
        self.s = np.array(st["s"], dtype=np.float64)
        self.rng.bit_generator.state = st["rng"]
        self.ctrl.load_state_dict(st["ctrl"])
        _set_mj_state(self.env, st["mj"])
        set_marker(self.env, self.goal)
        self.goals_set = int(st["goals_set"])
        self.goals_reached = int(st["goals_reached"])
        self.goals_timed_out = int(st["goals_timed_out"])

    def run(self, n: int, bar=None) -> dict[str, np.ndarray]:
        obs = np.empty((n, 4), np.float32)
        act = np.empty((n, 2), np.float32)
        goals = np.empty((n, 2), np.float32)
        timeouts = np.zeros((n,), bool)
        horizon, noise = self.spec.horizon, self.noise
        rng, get_action = self.rng, self.ctrl.get_action
        step = self.env.point_env.step
        s, goal, ts = self.s, self.goal, self.ts
        for k in range(n):
            a, solved = get_action(s[:2], s[2:], goal)
            if noise > 0.0:
                a = np.clip(a + rng.normal(0.0, noise, size=2), -1.0, 1.0)
            done = solved or ts >= horizon
            obs[k] = s
            act[k] = a
            goals[k] = goal
            s = step(a)[0]
            ts += 1
            if done:
                timeouts[k] = True
                if solved:
                    self.goals_reached += 1
                else:
                    self.goals_timed_out += 1
                goal = self._draw_goal()
                set_marker(self.env, goal)
                self.goals_set += 1
                ts = 0
            if bar is not None and (k + 1) % 1000 == 0:
                bar.update(1000)
        if bar is not None and n % 1000:
            bar.update(n % 1000)
        self.s, self.goal, self.ts = s, goal, ts
        self.t += n
        return {
            "observations": obs,
            "actions": act,
            "rewards": sparse_rewards(obs, self.eval_goal),
            "timeouts": timeouts,
            "goals": goals,
        }


def _manifest(spec: MazeSpec, steps: int, seed: int, noise: float, chunk: int) -> dict:
    return {
        "generator_version": __version__,
        "maze": spec.name,
        "steps": steps,
        "seed": seed,
        "action_noise_std": noise,
        "chunk_size": chunk,
    }


def _attrs(spec: MazeSpec, steps: int, seed: int, noise: float, stats: dict) -> dict:
    import gymnasium
    import gymnasium_robotics
    import mujoco

    return {
        "env_id": spec.d4rl_env_id,
        "maze": spec.name,
        "simulator": f"gymnasium-robotics {gymnasium_robotics.__version__} PointMazeEnv ({spec.gym_env_id} layout), "
        f"mujoco {mujoco.__version__}, gymnasium {gymnasium.__version__}",
        "maze_map": spec.maze_map_json(),
        "eval_goal": spec.eval_goal_xy(),
        "eval_goal_cell_d4rl": np.array(spec.goal_cell, dtype=np.int64),
        "reward_threshold": REWARD_THRESHOLD,
        "reward_convention": "rewards[t] = 1.0 iff ||observations[t, :2] - eval_goal|| <= reward_threshold "
        "(pre-step observation, float32 as stored; as D4RL's relabel_maze2d_rewards.py)",
        "timeouts_convention": "True on the last row of each navigation-goal segment (goal reached or "
        "max_episode_steps elapsed); infos/goal changes on the next row. terminals are all False.",
        "frame": frame_description(spec),
        "action_noise_std": noise,
        "goal_jitter": GOAL_JITTER,
        "waypoint_jitter": 0.2,
        "p_gain": 10.0,
        "d_gain": -1.0,
        "solve_threshold": 0.1,
        "max_episode_steps": spec.horizon,
        "seed": seed,
        "num_steps": steps,
        "generator": "diar_sim.generate",
        "generator_version": __version__,
        "goals_set": stats["goals_set"],
        "goals_reached": stats["goals_reached"],
        "goals_timed_out": stats["goals_timed_out"],
        "success_rate": stats["success_rate"],
    }


def _merge(out: Path, parts: Path, nchunks: int, spec: MazeSpec, steps: int, seed: int, noise: float, stats: dict):
    import h5py

    tmp = out.with_name(out.name + ".tmp")
    if tmp.exists():
        tmp.unlink()
    rows = min(steps, 1 << 16)
    with h5py.File(tmp, "w") as f:
        def ds(name, shape, dtype):
            return f.create_dataset(name, shape=shape, dtype=dtype, chunks=(rows,) + shape[1:],
                                    compression="gzip", compression_opts=4, track_times=False)

        d_obs = ds("observations", (steps, 4), np.float32)
        d_act = ds("actions", (steps, 2), np.float32)
        d_rew = ds("rewards", (steps,), np.float32)
        d_term = ds("terminals", (steps,), np.bool_)
        d_to = ds("timeouts", (steps,), np.bool_)
        d_goal = ds("infos/goal", (steps, 2), np.float32)
        d_qpos = ds("infos/qpos", (steps, 2), np.float32)
        d_qvel = ds("infos/qvel", (steps, 2), np.float32)
        a = 0
        for k in range(nchunks):
            with np.load(chunk_path(parts, k)) as z:
                o = z["observations"]
                b = a + len(o)
                d_obs[a:b] = o
                d_act[a:b] = z["actions"]
                d_rew[a:b] = z["rewards"]
                d_term[a:b] = np.zeros(len(o), bool)
                d_to[a:b] = z["timeouts"]
                d_goal[a:b] = z["goals"]
                d_qpos[a:b] = o[:, :2]
                d_qvel[a:b] = o[:, 2:]
            a = b
        assert a == steps, (a, steps)
        for key, val in _attrs(spec, steps, seed, noise, stats).items():
            f.attrs[key] = val
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, out)


def _stats(g: _Generator) -> dict:
    return {
        "goals_set": g.goals_set,
        "goals_reached": g.goals_reached,
        "goals_timed_out": g.goals_timed_out,
        "success_rate": g.goals_reached / max(g.goals_set, 1),
    }


def generate(
    out,
    maze: str = "umaze",
    steps: int | None = None,
    seed: int = 0,
    noise: float = ACTION_NOISE,
    chunk_size: int = DEFAULT_CHUNK,
    progress: bool = True,
    force: bool = False,
    stop_after_chunks: int | None = None,
    log=sys.stdout,
) -> dict:
    """Generate (or resume generating) a dataset. Returns a dict of run statistics;
    ``complete`` is False only when ``stop_after_chunks`` cut the run short (a test hook)."""
    spec = get_maze(maze)
    steps = spec.default_steps if steps is None else int(steps)
    if steps <= 0 or chunk_size <= 0:
        raise ValueError("steps and chunk_size must be positive")
    out = Path(out)
    parts = out.with_name(out.name + ".parts")
    manifest = _manifest(spec, steps, seed, noise, chunk_size)

    def same(attrs: dict) -> bool:
        return (attrs.get("maze") == spec.name and int(attrs.get("num_steps", -1)) == steps
                and int(attrs.get("seed", -1)) == seed
                and float(attrs.get("action_noise_std", -1)) == noise
                and attrs.get("generator_version") == __version__)

    done = finished_attrs(out, parts, force, same)
    if done is not None:
        stats = {k: done[k].item() if hasattr(done[k], "item") else done[k]
                 for k in ("goals_set", "goals_reached", "goals_timed_out", "success_rate")}
        print(f"{out} is already complete ({steps} steps); nothing to do", file=log)
        return {"complete": True, "resumed_from": steps, "steps_per_s": float("nan"), **stats}

    open_parts(parts, manifest)
    g = _Generator(spec, seed, noise)
    run = run_chunks(g, out, parts, steps, chunk_size, unit="step", desc=f"{spec.d4rl_env_id}", progress=progress,
                     stop_after_chunks=stop_after_chunks, stats=lambda: _stats(g), log=log)
    if not run["complete"]:
        return run
    start_t, elapsed, nchunks = run["resumed_from"], run["elapsed_s"], run["nchunks"]
    stats = _stats(g)
    _merge(out, parts, nchunks, spec, steps, seed, noise, stats)
    shutil.rmtree(parts, ignore_errors=True)
    rate = (steps - start_t) / elapsed if elapsed > 0 else float("nan")
    print(
        f"wrote {out}: {steps} steps of {spec.d4rl_env_id} (seed {seed})"
        + (f", resumed at step {start_t}" if start_t else "")
        + f"\n  controller: goals set {stats['goals_set']} (incl. the one open at the end), "
        f"reached {stats['goals_reached']}, timed out {stats['goals_timed_out']}, "
        f"success rate {stats['success_rate']:.4f}"
        f"\n  speed: {rate:.0f} steps/s over {steps - start_t} steps generated now ({elapsed:.1f} s)",
        file=log,
    )
    return {"complete": True, "resumed_from": start_t, "steps_per_s": rate, "elapsed_s": elapsed, **stats}
