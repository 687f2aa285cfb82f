import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from diar_sim import env_id, register_envs
from diar_sim.controller import WaypointController
from diar_sim.envs import Maze2dEvalEnv, make_eval_env, normalized_score, reference_score
from diar_sim.mazes import MAZES, get_maze


@pytest.mark.parametrize("maze", sorted(MAZES))
def test_registered_env_passes_gymnasiums_checker(maze):
    """gymnasium.make works on the id registered at import, wraps D4RL's horizon in a TimeLimit,
    and the env passes check_env. The only warnings allowed are those about the unbounded Box
    (D4RL's observation space is unbounded too; velocities are clipped to ±5 before a step, not
    after it, so no finite bound holds)."""
    eid = env_id(maze)
    assert eid == f"diar_sim/maze2d-{maze}-v1" and eid in register_envs() and eid in gymnasium.registry
    env = gymnasium.make(eid)
    assert env.spec.max_episode_steps == get_maze(maze).horizon
    assert isinstance(env.unwrapped, Maze2dEvalEnv) and env.unwrapped.maze == maze
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    assert all("infinity" in str(w.message) for w in caught), [str(w.message) for w in caught]
    env.close()


def test_seeding_matches_numpy_default_rng():
    """reset(seed=s) draws the start state from np.random.default_rng(s), the generator the env
    used before it seeded through gymnasium: evaluations with the same seeds keep their starts."""
    spec = get_maze("large")
    env = make_eval_env("large", seed=0)
    for seed in (0, 7, 2**32 - 1):
        rng = np.random.default_rng(seed)
        cell = np.array(spec.free_cells, dtype=np.float64)[rng.integers(len(spec.free_cells))]
        q, v = cell + rng.uniform(-0.1, 0.1, size=2), rng.normal(0.0, 0.1, size=2)
        obs, _ = env.reset(seed=seed)
        np.testing.assert_array_equal(obs, np.concatenate([spec.d4rl_to_xy(q), spec.d4rl_vel_to_xy(v)]))


def test_episode_length_no_termination_and_reward():
    env = make_eval_env("umaze", seed=0)
    obs, info = env.reset()
    assert obs.shape == (4,) and obs.dtype == np.float64
    rng = np.random.default_rng(1)
    n, ret = 0, 0.0
    truncated = False
    while not truncated:
        obs, r, terminated, truncated, info = env.step(rng.uniform(-1, 1, 2))
        n += 1
        assert terminated is False
        # reward on the post-step observation, radius 0.5 around the fixed goal
        assert r == float(np.linalg.norm(obs[:2] - env.unwrapped.goal) <= 0.5)
        ret += r
    assert n == 300
    for maze, horizon in (("medium", 600), ("large", 800)):
        e = make_eval_env(maze, seed=0)
        assert e.unwrapped.horizon == horizon == e.spec.max_episode_steps
        e.reset()
        steps = 0
        while True:
            _, _, term, trunc, _ = e.step(np.zeros(2))
            steps += 1
            assert not term
            if trunc:
                break
        assert steps == horizon


def test_goal_stays_and_reward_continues_at_goal():
    env = make_eval_env("umaze", seed=0).unwrapped  # the bare env: no TimeLimit
    spec = get_maze("umaze")
    obs, _ = env.reset(options={"reset_cell": spec.goal_cell})
    assert np.linalg.norm(obs[:2] - env.goal) <= 0.15
    rewards = []
    for _ in range(300):
        obs, r, term, trunc, _ = env.step(-obs[2:] + 10 * (env.goal - obs[:2]))
        rewards.append(r)
    assert sum(rewards) == 300  # no termination, the goal never moves
    np.testing.assert_allclose(env.goal, [-0.8, 0.8])


def test_reset_distribution_and_seeding():
    spec = get_maze("medium")
    env = make_eval_env("medium", seed=5)
    pts = spec.d4rl_to_xy(np.array(spec.free_cells, dtype=float))
    first = []
    for _ in range(50):
        obs, _ = env.reset()
        first.append(obs)
        d = np.abs(pts - obs[:2]).max(axis=1)
        assert d.min() <= 0.1 + 1e-9  # D4RL point of a free cell + U(-0.1, 0.1)
        assert np.all(np.abs(obs[2:]) < 0.6)  # N(0, 0.1^2) velocities
    other = make_eval_env("medium", seed=5)
    np.testing.assert_array_equal(np.array(first[:5]), np.array([other.reset()[0] for _ in range(5)]))
    np.testing.assert_array_equal(env.reset(seed=5)[0], first[0])


def test_normalized_score():
    assert normalized_score("umaze", 161.86) == pytest.approx(100.0)
    assert normalized_score("umaze", 23.85) == pytest.approx(0.0)
    assert normalized_score("medium", 277.39) == pytest.approx(100.0)
    assert normalized_score("medium", 13.13) == pytest.approx(0.0)
    assert normalized_score("large", 273.99) == pytest.approx(100.0)
    assert normalized_score("large", 6.7) == pytest.approx(0.0)
    assert normalized_score("large", 140.345) == pytest.approx(50.0)
    assert normalized_score("umaze", 0.0) == pytest.approx(100 * -23.85 / (161.86 - 23.85))
    assert make_eval_env("umaze").unwrapped.get_normalized_score(161.86) == pytest.approx(1.0)


@pytest.mark.parametrize("maze,episodes", [("umaze", 20), ("medium", 5), ("large", 5)])
def test_controller_reaches_goal(maze, episodes):
    env = make_eval_env(maze, seed=0)
    ctrl = WaypointController(get_maze(maze), np.random.default_rng(0))
    reached = 0
    for _ in range(episodes):
        obs, _ = env.reset()
        ctrl.target_cell = None  # plan afresh each episode
        hit = False
        trunc = False
        while not trunc:
            a, _ = ctrl.get_action(obs[:2], obs[2:], env.unwrapped.goal)
            obs, r, _, trunc, _ = env.step(a)
            hit |= r > 0
        reached += hit
    assert reached >= 0.9 * episodes


def test_reference_score_runs():
    r = reference_score("umaze", episodes=3, seed=0)
    assert r["episodes"] == 3 and len(r["returns"]) == 3
    assert r["normalized_score"] == pytest.approx(normalized_score("umaze", r["mean_return"]))
    assert all(0 <= x <= 300 for x in r["returns"])


def test_reference_score_reports_first_reach_and_hold_consistently(monkeypatch):
    """The data's controller, re-planning at every reset, made to reverse its action in alternate
    40-step spells from step 150 of each episode on, so that it arrives, leaves and comes back:
    it reaches umaze's goal in every episode; the first-reach credit (T - k) then exceeds its
    return (reward only on the steps inside, from step k on), and the held fraction is that
    return over T - k. (The plain controller never leaves, so its two scores coincide.)"""
    arrive = WaypointController.get_action
    calls = [0]

    def leaving(self, pos, vel, goal):
        a, info = arrive(self, pos, vel, goal)
        t = calls[0] % get_maze("umaze").horizon
        calls[0] += 1
        return (-np.asarray(a) if t >= 150 and (t // 40) % 2 == 1 else a), info

    monkeypatch.setattr(WaypointController, "get_action", leaving)
    r = reference_score("umaze", episodes=3, seed=0, replan=True)
    T = get_maze("umaze").horizon
    ks = r["first_success_steps"]
    assert r["success_rate"] == 1.0 and all(k is not None and 0 <= k < T for k in ks)
    assert r["first_reach_score"] == pytest.approx(normalized_score("umaze", float(np.mean([T - k for k in ks]))))
    assert r["first_reach_score"] > r["normalized_score"] + 10 and r["held_fraction_mean"] < 0.9
    assert all(ret <= T - k for ret, k in zip(r["returns"], ks))
    assert r["held_fraction_mean"] == pytest.approx(np.mean([ret / (T - k) for ret, k in zip(r["returns"], ks)]))
    assert r["first_reach_step_median"] == pytest.approx(float(np.median(ks)))
