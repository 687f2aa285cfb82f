"""First measurement toward issue #21's controller bar: env speed and a scripted trot gait.

Run from the repository root (single process, single thread; takes about a minute)::

    .venv/bin/python client/python/scripts/antmaze_controller_probe.py             # 200 trials
    .venv/bin/python client/python/scripts/antmaze_controller_probe.py --trials 50 --action-noise 0.2
    .venv/bin/python client/python/scripts/antmaze_controller_probe.py --json out.json

What it measures
----------------
1. Simulation speed of :class:`diar_sim.antmaze.env.AntMazeEnv` (env steps/s, one env step =
   0.1 s = 5 RK4 steps of 0.02 s), random actions, for the open arena and the three eval maps.
2. The bar of #21 §1 for a *scripted* goal-reaching controller: in an open arena (no walls),
   from D4RL's noisy start at the origin, a goal at distance U(2, 10) m in a uniformly random
   direction; success = torso within 0.5 m of the goal (the env's termination) within
   ``--budget`` env steps. Reported: success rate, time to goal (steps and s), speed (m/s),
   flips (the torso's z axis pointing down at any step) and final distances of failures.
   ``--action-noise`` adds D4RL's data-collection noise N(0, sigma^2) to the action, clipped.
3. ``--maze-episodes N``: the same gait in each evaluation env (``antmaze-*-v2``: D4RL's start,
   goal noise, 700 / 1000 steps), steered at the next cell centre of a BFS path over the map
   (the goal itself in the goal's cell). A probe of the mazes' step budgets, not D4RL's planner.

The controller (:class:`diar_sim.antmaze.gait.TrotGait`, moved into the package)
--------------------------------------------------------------------------------
A trot: diagonal leg pairs (1, 3) and (2, 4) in anti-phase, phase ``p = 2 pi f t + pi pair``.
The ant is symmetric, so it walks in any direction without turning: with ``u`` the unit goal
direction in the torso's yaw frame and ``t_k`` the direction leg k's foot moves for a positive hip
angle, hip_k tracks ``A (u . t_k) cos p`` (the stance foot moves against ``u``) and ankle_k tracks
``s_k (m_stance - (m_stance - m_swing) max(0, -sin p))`` (the foot lifts in the swing half;
``s_k`` = +1 legs 1, 4, -1 legs 2, 3). A PD law ``tau = kp (q_ref - q) - kd qdot`` turns the
references into torques, sent as ``a = tau / 30`` clipped to [-1, 1]. Inputs: the 29-dim
observation and the goal; state: the step counter (the gait clock), reset per episode.
The first guess was f 1 Hz, A 0.4 rad, stance 1.1 rad, swing 0.7 rad, kp 40, kd 2; the package's
default is now kp 60, kd 3 (about 25 % faster under D4RL's action noise with no flips; the sweep
is in :mod:`diar_sim.antmaze.gait`'s docstring). ``--kp`` / ``--kd`` override the gains.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from diar_sim.antmaze.ant_xml import DT
from diar_sim.antmaze.env import AntMazeEnv
from diar_sim.antmaze.gait import TrotGait, noisy_action, open_arena_trials

def env_speed(maze, steps: int, seed: int = 0) -> float:
    """Env steps/s of the bare env with uniform random actions (resets included, every 1000)."""
    env = AntMazeEnv(maze, seed=seed)
    rng = np.random.default_rng(seed)
    acts = rng.uniform(-1, 1, size=(steps, 8))
    env.reset()
    t0 = time.perf_counter()
    for k in range(steps):
        env.step(acts[k])
        if (k + 1) % 1000 == 0:
            env.reset()
    return steps / (time.perf_counter() - t0)


def next_cell(grid: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> tuple[int, int]:
    """The first cell after ``start`` on a BFS shortest path to ``goal`` over the non-wall cells
    (``start`` itself when it is the goal or unreachable)."""
    from collections import deque

    prev = {goal: None}
    q = deque([goal])
    while q:  # BFS from the goal: prev[c] is c's neighbour one step closer to the goal
        c = q.popleft()
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            n = (c[0] + di, c[1] + dj)
            if 0 <= n[0] < grid.shape[0] and 0 <= n[1] < grid.shape[1] and not grid[n] and n not in prev:
                prev[n] = c
                q.append(n)
    nxt = prev.get(start)
    return start if nxt is None else nxt


def maze_episodes(maze: str, episodes: int, seed: int, action_noise: float, gait: TrotGait) -> list[dict]:
    """The eval env of ``maze`` (its own start, goal and 700 / 1000-step limit), the gait steered
    every step at the centre of the next cell of a BFS path (geometric cells, not D4RL's floored
    ones), or at the goal itself once in the goal's cell."""
    from diar_sim.antmaze import get_task, make_antmaze_env

    task = {"umaze": "antmaze-umaze-v2", "medium": "antmaze-medium-diverse-v2", "large": "antmaze-large-diverse-v2"}[maze]
    env = make_antmaze_env(task, seed=seed)
    u = env.unwrapped
    rng = np.random.default_rng([seed, 2])
    out = []
    for i in range(episodes):
        obs, info = env.reset()
        goal_cell = u.maze.xy_to_cell(info["goal"])
        gait.reset()
        flipped, steps, success = False, get_task(task).max_episode_steps, False
        for t in range(steps):
            cell = u.maze.xy_to_cell(obs[:2])
            wp = info["goal"] if cell == goal_cell else u.maze.cell_center(next_cell(u.maze.grid, cell, goal_cell))
            a = noisy_action(gait.act(obs, wp), rng, action_noise)
            obs, _, term, trunc, info = env.step(a)
            flipped |= info["upright"] < 0
            if term:
                success, steps = True, t + 1
                break
        out.append({"episode": i, "success": success, "steps": steps, "flipped": bool(flipped),
                    "final_distance": float(info["distance"])})
    return out


def summarize(recs: list[dict], budget: int) -> dict:
    ok = [r for r in recs if r["success"]]
    steps = np.array([r["steps"] for r in ok], dtype=np.float64)
    speed = np.array([r["distance0"] / (r["steps"] * DT) for r in ok])
    return {
        "trials": len(recs),
        "success_rate": len(ok) / len(recs),
        "success_at_budget": {b: float(np.mean([r["success"] and r["steps"] <= b for r in recs]))
                              for b in (100, 150, 200, 300, budget)},
        "steps_to_goal": {"p50": float(np.median(steps)), "p90": float(np.percentile(steps, 90)),
                          "max": float(steps.max())} if ok else None,
        "seconds_to_goal_p50": float(np.median(steps) * DT) if ok else None,
        "speed_m_per_s": {"p10": float(np.percentile(speed, 10)), "p50": float(np.median(speed))} if ok else None,
        "flips": int(sum(r["flipped"] for r in recs)),
        "failures_final_distance": [round(r["final_distance"], 2) for r in recs if not r["success"]],
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--budget", type=int, default=500, help="env steps per trial (0.1 s each)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--action-noise", type=float, default=0.0, help="sigma of N(0, sigma^2) added to actions")
    ap.add_argument("--speed-steps", type=int, default=5000, help="steps per env-speed measurement (0: skip)")
    ap.add_argument("--maze-episodes", type=int, default=0,
                    help="also run the gait with BFS waypoints in each eval maze for this many episodes")
    ap.add_argument("--kp", type=float, default=None, help="gait P gain (default: the package's)")
    ap.add_argument("--kd", type=float, default=None, help="gait D gain (default: the package's)")
    ap.add_argument("--json", help="write the full result here")
    args = ap.parse_args(argv)

    result = {"config": vars(args), "load_avg_1min": os.getloadavg()[0]}
    if args.speed_steps:
        result["env_steps_per_s"] = {str(m): round(env_speed(m, args.speed_steps), 1)
                                     for m in (None, "umaze", "medium", "large")}
        print("env steps/s (bare env, random actions, 1 process):", result["env_steps_per_s"])
    t0 = time.perf_counter()
    gait = TrotGait(**{k: v for k, v in (("kp", args.kp), ("kd", args.kd)) if v is not None})
    recs = open_arena_trials(args.trials, args.budget, args.seed, args.action_noise, gait)
    result["wall_s"] = time.perf_counter() - t0
    result["summary"] = summarize(recs, args.budget)
    result["trials"] = recs
    print(json.dumps({k: result[k] for k in ("summary", "wall_s", "load_avg_1min")}, indent=1))
    if args.maze_episodes:
        result["mazes"] = {}
        for maze in ("umaze", "medium", "large"):
            recs = maze_episodes(maze, args.maze_episodes, args.seed, args.action_noise, gait)
            ok = [r["steps"] for r in recs if r["success"]]
            result["mazes"][maze] = {"episodes": len(recs), "score": 100.0 * len(ok) / len(recs),
                                     "steps_to_goal_p50": float(np.median(ok)) if ok else None,
                                     "steps_to_goal_max": float(np.max(ok)) if ok else None,
                                     "flips": int(sum(r["flipped"] for r in recs)),
                                     "failures_final_distance": [round(r["final_distance"], 2) for r in recs
                                                                 if not r["success"]]}
            print(maze, json.dumps(result["mazes"][maze]))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
