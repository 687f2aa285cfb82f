"""AntMaze data tools: the trot-gait controller, D4RL's waypoint planner, and a tiny generated
dataset's keys, shapes, episodes, relabelling, seeding and resumability (fact sheet
``shared/research/antmaze_kitchen.md`` §1.7)."""

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from diar_sim.antmaze.env import AntMazeEnv
from diar_sim.antmaze.gait import (DEFAULT_GAIT, DEFAULT_MARKOV_GAIT, GAITS, MarkovTrot, TrotGait, controller_name,
                                   make_gait, open_arena_trials)
from diar_sim.antmaze.generate import generate_antmaze, relabel
from diar_sim.antmaze.navigate import Navigator, bfs_next_cell, d4rl_cell
from diar_sim.antmaze.maps import MAPS

N, CHUNK = 3000, 1000
KEYS = {
    "observations": ((N, 29), np.float32),
    "actions": ((N, 8), np.float32),
    "rewards": ((N,), np.float32),
    "terminals": ((N,), np.bool_),
    "timeouts": ((N,), np.bool_),
    "infos/goal": ((N, 2), np.float32),
    "infos/qpos": ((N, 15), np.float32),
    "infos/qvel": ((N, 14), np.float32),
}


def sha(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def load(path):
    with h5py.File(path, "r") as f:
        data = {k: f[k][:] for k in f if isinstance(f[k], h5py.Dataset)}
        data.update({f"infos/{k}": f["infos"][k][:] for k in f["infos"]})
        attrs = {k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in f.attrs.items()}
    return data, attrs


# ---- the controller ------------------------------------------------------------------------

def test_gait_reaches_a_4m_goal_and_is_deterministic():
    env = AntMazeEnv(None, seed=0)
    gait = TrotGait()
    for ang in (0.3, 2.0, 4.0):
        obs, _ = env.reset()
        goal = obs[:2] + 4.0 * np.array([np.cos(ang), np.sin(ang)])
        env.set_goal(goal)
        gait.reset()
        for t in range(120):  # 4 m at >= 0.4 m/s
            obs, _, term, _, info = env.step(gait.act(obs, goal))
            if term:
                break
        assert term and info["upright"] > 0.5, (ang, info)
    a = open_arena_trials(3, budget=200, seed=5, action_noise=0.2)
    b = open_arena_trials(3, budget=200, seed=5, action_noise=0.2)
    assert a == b and all(r["success"] for r in a)
    assert open_arena_trials(3, budget=200, seed=6, action_noise=0.2) != a
    # the clock is the only state; it round-trips
    g = TrotGait()
    obs = env.reset(seed=1)[0]
    for _ in range(7):
        g.act(obs, (1.0, 1.0))
    h = TrotGait()
    h.load_state_dict(json.loads(json.dumps(g.state_dict())))
    np.testing.assert_array_equal(g.act(obs, (1.0, 1.0)), h.act(obs, (1.0, 1.0)))
    with pytest.raises(ValueError):
        TrotGait(kp=1.0).load_state_dict(g.state_dict())
    assert DEFAULT_GAIT.kp == 60.0 and DEFAULT_GAIT.kd == 3.0


def test_the_markov_trot_reads_the_clocks_phase_from_the_body_and_acts_on_the_observation_alone():
    env = AntMazeEnv(None, seed=0)
    # On the clocked trot's own walk the body's phase follows the clock, lagging by the PD lag.
    clock, markov = TrotGait(), MarkovTrot()
    obs = env.reset(seed=2)[0]
    diffs = []
    for t in range(150):
        if t >= 30:  # past the start-up
            diffs.append(np.angle(np.exp(1j * (clock.phase(obs) - markov.body_phase(obs)))))
        obs = env.step(clock.act(obs, (8.0, 3.0)))[0]
    diffs = np.array(diffs)
    lag = np.degrees(np.angle(np.mean(np.exp(1j * diffs))))
    spread = np.degrees(np.abs(np.angle(np.exp(1j * (diffs - np.radians(lag))))))
    assert 35 <= lag <= 75 and np.median(spread) < 20, (lag, np.median(spread))
    # Markov: the action is a function of (obs, target); the step counter changes nothing.
    a, b = MarkovTrot(), MarkovTrot()
    for _ in range(7):
        b.act(obs, (1.0, 1.0))
    np.testing.assert_array_equal(a.act(obs, (1.0, 1.0)), b.act(obs, (1.0, 1.0)))
    assert not np.array_equal(a.act(obs, (1.0, 1.0)), a.act(obs, (-5.0, 1.0)))
    # It walks: the bar's trials in short, and seeded.
    r = open_arena_trials(4, budget=300, seed=5, action_noise=0.2, gait=MarkovTrot())
    assert all(x["success"] and not x["flipped"] for x in r), r
    assert r == open_arena_trials(4, budget=300, seed=5, action_noise=0.2, gait=MarkovTrot())
    # Settings, names and the factory.
    assert isinstance(make_gait(GAITS["markov"]), MarkovTrot) and type(make_gait(GAITS["clock"])) is TrotGait
    assert controller_name(DEFAULT_GAIT).startswith("diar_sim.antmaze.gait.TrotGait {")
    assert controller_name(DEFAULT_MARKOV_GAIT).startswith("diar_sim.antmaze.gait.MarkovTrot {")
    assert '"lead_deg": 55.0' in controller_name(DEFAULT_MARKOV_GAIT)
    with pytest.raises(TypeError):
        MarkovTrot(DEFAULT_GAIT)
    m = MarkovTrot(lead_deg=40.0)
    assert m.params.lead_deg == 40.0 and isinstance(m.params, type(DEFAULT_MARKOV_GAIT))
    with pytest.raises(ValueError):
        MarkovTrot().load_state_dict(m.state_dict())


# ---- the planner ---------------------------------------------------------------------------

def test_d4rl_cells_and_bfs():
    assert d4rl_cell((3.9, 3.9)) == (1, 1) and d4rl_cell((4.0, 0.0)) == (1, 2)
    assert d4rl_cell((-1.5, -0.2)) == (1, 1)  # clamped at 0 (else the border wall (0, 0))
    assert d4rl_cell((32.7, 24.3)) == (7, 9)
    u = MAPS["U_MAZE"].grid
    # umaze: (1,1) -> (1,2) -> (1,3) -> (2,3) -> (3,3) -> (3,2) -> (3,1)
    path, c = [], (1, 1)
    while c != (3, 1):
        c = bfs_next_cell(u, c, (3, 1))
        path.append(c)
    assert path == [(1, 2), (1, 3), (2, 3), (3, 3), (3, 2), (3, 1)]
    assert bfs_next_cell(u, (3, 1), (3, 1)) == (3, 1)
    assert bfs_next_cell(u, (2, 2), (3, 1)) == (3, 2)  # a wall cell next to the path: its free neighbour
    assert bfs_next_cell(u, (0, 0), (3, 1)) is None  # a wall cell with no free neighbour
    # a tie (two shortest paths from (2, 2) to (1, 1)): the search from (1, 1) reaches (1, 2)
    # (its right neighbour) before (2, 1) (its lower one), so (1, 2) wins
    big = MAPS["BIG_MAZE"].grid
    assert bfs_next_cell(big, (2, 2), (1, 1)) == (1, 2)
    nav = Navigator(MAPS["U_MAZE"])
    rng = np.random.default_rng(0)
    goal = np.array([0.7, 8.9])
    wp = np.array([nav.waypoint((0.5, 0.5), goal, rng) for _ in range(200)])  # next cell (1, 2): centre (4, 0)
    assert np.all((wp >= [4, 0]) & (wp <= [5, 1])) and wp.std(axis=0).min() > 0.2
    np.testing.assert_array_equal(nav.waypoint((4.5, 8.5), goal, rng), goal)  # next cell is the goal's: exact goal
    np.testing.assert_array_equal(nav.waypoint((0.2, 8.1), goal, rng), goal)  # in the goal's cell
    r = relabel(np.array([[0, 0], [0.7, 8.5], [5, 5], [0.7, 9.2]], np.float32), goal)
    np.testing.assert_array_equal(r, [1, 0, 1, 0])


# ---- a tiny dataset ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def umaze(tmp_path_factory):
    out = tmp_path_factory.mktemp("antgen") / "umaze.hdf5"
    res = generate_antmaze(out, env="antmaze-umaze", num_samples=N, seed=0, chunk_size=CHUNK, progress=False)
    assert res["complete"]
    return out


def test_keys_dtypes_shapes_attrs(umaze):
    assert not Path(str(umaze) + ".parts").exists()
    with h5py.File(umaze, "r") as f:
        for k, (shape, dtype) in KEYS.items():
            assert f[k].shape == shape and f[k].dtype == dtype, k
        assert set(f) == {"observations", "actions", "rewards", "terminals", "timeouts", "infos"}
        assert set(f["infos"]) == {"goal", "qpos", "qvel"}
        a = f.attrs
        assert a["env_id"] == "antmaze-umaze-v2" and a["generation_map"] == "U_MAZE" and not a["multi_start"]
        assert a["num_samples"] == N and a["seed"] == 0 and a["action_noise_std"] == 0.2
        assert a["max_episode_steps"] == 1000 and a["reward_threshold"] == 0.5
        g = a["eval_goal"]
        assert 0 <= g[0] <= 1.5 and 8 <= g[1] <= 9.5  # the umaze eval goal formula's range
        assert a["episodes"] == 2 and 0 <= a["goal_reach_rate"] <= 1 and a["generator_version"]
        assert json.loads(a["generation_map_rows"]) == list(MAPS["U_MAZE"].rows)


def test_episodes_timeouts_and_infos(umaze):
    d, a = load(umaze)
    np.testing.assert_array_equal(np.flatnonzero(d["timeouts"]), [1000, 2001])  # 1001 transitions each
    assert np.all(np.abs(d["actions"]) <= 1.0)
    starts = [0, 1001, 2002]
    # fixed start (umaze non-diverse): qpos0 + U(-0.1, 0.1)
    assert np.all(np.abs(d["observations"][starts, :2]) <= 0.1)
    # commanded goal: constant within an episode, re-drawn per episode, in the G cell (3, 1): (0, 8) + [0, 1.5]^2
    for s, e in zip(starts, starts[1:] + [N]):
        assert np.all(d["infos/goal"][s:e] == d["infos/goal"][s])
    g = d["infos/goal"][starts]
    assert len({tuple(x) for x in g}) == 3
    assert np.all((g >= [0, 8]) & (g <= [1.5, 9.5]))
    # infos/qpos, infos/qvel are the post-step state: the next observation within an episode
    inside = np.ones(N - 1, bool)
    inside[[1000, 2001]] = False
    np.testing.assert_array_equal(d["infos/qpos"][:-1][inside], d["observations"][1:, :15][inside])
    np.testing.assert_array_equal(d["infos/qvel"][:-1][inside], d["observations"][1:, 15:][inside])
    assert not np.array_equal(d["infos/qpos"][1000], d["observations"][1001, :15])  # reset in between
    # the reach statistic agrees with the data: some post-step xy within 0.5 of the commanded goal
    reached = [np.linalg.norm(d["infos/qpos"][s:e, :2].astype(np.float64) - d["infos/goal"][s], axis=1).min() <= 0.5
               for s, e in ((0, 1001), (1001, 2002))]
    assert a["episodes_reached"] == sum(reached)


def test_reward_relabelling_against_the_eval_goal(umaze):
    d, a = load(umaze)
    goal = np.asarray(a["eval_goal"], dtype=np.float64)
    # independently of the observations: the post-step torso xy of infos/qpos is obs[t + 1][:2]
    # inside an episode; at episode ends D4RL's flat relabelling looks at the next episode's start
    nxt = d["infos/qpos"][:, :2].astype(np.float64)
    ends = np.flatnonzero(d["timeouts"])
    nxt[ends[ends < N - 1]] = d["observations"][ends[ends < N - 1] + 1, :2]
    want = (np.linalg.norm(nxt - goal, axis=1) <= 0.5).astype(np.float32)
    want[-1] = 0.0
    np.testing.assert_array_equal(d["rewards"], want)
    np.testing.assert_array_equal(d["terminals"], want > 0)
    assert d["rewards"].sum() > 0  # the commanded and eval goals share the G cell: the ant gets there
    assert a["terminals"] == int(want.sum()) and a["reward_fraction"] == pytest.approx(want.mean())
    # the pre-step convention (maze2d's) labels differently
    pre = np.linalg.norm(d["observations"][:, :2].astype(np.float64) - goal, axis=1) <= 0.5
    assert np.any(pre != (d["rewards"] > 0))
    # and trajectories are not cut at terminals: episodes go on after them
    assert np.any(d["terminals"] & ~d["timeouts"])


def test_multi_start_and_goal_cells(tmp_path):
    out = tmp_path / "medium.hdf5"
    generate_antmaze(out, env="antmaze-medium-diverse", num_samples=2002, seed=0, chunk_size=2002, progress=False)
    d, a = load(out)
    np.testing.assert_array_equal(np.flatnonzero(d["timeouts"]), [1000, 2001])
    big = MAPS["BIG_MAZE"]
    starts = d["observations"][[0, 1001], :2].astype(np.float64)
    lo = big.cell_center(np.array(big.start_cells))
    assert all(np.any(np.all((s >= lo) & (s <= lo + 1.0), axis=1)) for s in starts)
    gl = big.cell_center(np.array(big.goal_cells))
    goals = d["infos/goal"][[0, 1001]].astype(np.float64)
    assert all(np.any(np.all((g >= gl) & (g <= gl + 1.5 + 1e-6), axis=1)) for g in goals)
    assert a["multi_start"] and a["generation_map"] == "BIG_MAZE"
    ev = a["eval_goal"]
    assert 20 <= ev[0] <= 21.5 and 20 <= ev[1] <= 21.5


def test_determinism_and_resume(umaze, tmp_path):
    """Stopped after a chunk, a half-written chunk left behind, resumed: the fixture's bytes
    (and test_cli_killed_and_resumed checks a second process against the same file)."""
    out = tmp_path / "resumed.hdf5"
    parts = Path(str(out) + ".parts")
    res = generate_antmaze(out, env="antmaze-umaze", num_samples=N, seed=0, chunk_size=CHUNK, progress=False,
                           stop_after_chunks=1)
    assert not res["complete"] and res["t"] == CHUNK
    assert not out.exists() and (parts / "chunk_000000.npz").exists()
    (parts / "chunk_000001.npz.tmp").write_bytes(b"half-written chunk from a killed run")
    res = generate_antmaze(out, env="antmaze-umaze", num_samples=N, seed=0, chunk_size=CHUNK, progress=False)
    assert res["complete"] and res["resumed_from"] == CHUNK and not parts.exists()
    assert sha(out) == sha(umaze)
    res = generate_antmaze(out, env="antmaze-umaze", num_samples=N, seed=0, chunk_size=CHUNK, progress=False)
    assert res["complete"] and res["resumed_from"] == N  # finished: nothing to do
    with pytest.raises(FileExistsError):
        generate_antmaze(out, env="antmaze-umaze", num_samples=N, seed=1, chunk_size=CHUNK, progress=False)
    generate_antmaze(tmp_path / "x.hdf5", env="antmaze-umaze", num_samples=300, seed=0, chunk_size=100,
                     progress=False, stop_after_chunks=1)
    with pytest.raises(RuntimeError):  # a partial run with other settings is refused
        generate_antmaze(tmp_path / "x.hdf5", env="antmaze-umaze", num_samples=300, seed=3, chunk_size=100,
                         progress=False)
    other = tmp_path / "seed1.hdf5"  # another seed, other data
    generate_antmaze(other, env="antmaze-umaze", num_samples=50, seed=1, chunk_size=CHUNK, progress=False)
    assert not np.array_equal(load(other)[0]["actions"], load(umaze)[0]["actions"][:50])


def test_cli_killed_and_resumed(umaze, tmp_path):
    """SIGKILL the real CLI after its first chunk, rerun the same command: the same file as the
    fixture's uninterrupted run."""
    killed = tmp_path / "killed.hdf5"
    cmd = [sys.executable, "-m", "diar_sim.cli", "generate", "--env", "antmaze-umaze-v2", "--num-samples", str(N),
           "--seed", "0", "--chunk-size", str(CHUNK), "--no-progress", "--out", str(killed)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    first = Path(str(killed) + ".parts") / "chunk_000000.npz"
    deadline = time.time() + 60
    while not first.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    assert first.exists()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    if killed.exists():
        pytest.skip("generation finished before it could be killed")
    out = subprocess.run(cmd, capture_output=True, text=True, check=True)
    assert "resuming" in out.stdout and "goal-reach rate" in out.stdout and "transitions/s" in out.stdout
    assert sha(killed) == sha(umaze)


def test_plot_dataset(umaze, tmp_path):
    pytest.importorskip("matplotlib")
    from diar_sim.antmaze.plot import episode_bounds, plot_dataset

    assert episode_bounds(np.array([0, 0, 1, 0, 1, 0], bool)) == [(0, 3), (3, 5), (5, 6)]
    png = plot_dataset(umaze, tmp_path / "fig.png", episodes=5)
    assert png.stat().st_size > 1000


def test_markov_gait_data_name_their_controller_and_resume(umaze, tmp_path):
    """The Markov trot is the default; the attrs name the controller and its settings, the clocked
    trot (``gait=DEFAULT_GAIT``, ``--gait clock``) gives other data, a resumed Markov run writes the
    same bytes, and a finished clocked file is not taken for a Markov one."""
    from diar_sim.antmaze.gait import DEFAULT_MARKOV_GAIT, controller_name

    assert load(umaze)[1]["controller"] == controller_name(DEFAULT_MARKOV_GAIT)
    kw = dict(env="antmaze-umaze", num_samples=600, seed=0, chunk_size=300, progress=False)
    clocked = tmp_path / "clock.hdf5"
    generate_antmaze(clocked, gait=DEFAULT_GAIT, **kw)
    data, attrs = load(clocked)
    assert attrs["controller"] == controller_name(DEFAULT_GAIT)
    assert not np.array_equal(data["actions"], load(umaze)[0]["actions"][:600])
    resumed = tmp_path / "resumed.hdf5"
    assert not generate_antmaze(resumed, stop_after_chunks=1, **kw)["complete"]
    assert generate_antmaze(resumed, **kw)["resumed_from"] == 300
    np.testing.assert_array_equal(load(resumed)[0]["actions"], load(umaze)[0]["actions"][:600])
    with pytest.raises(FileExistsError):
        generate_antmaze(clocked, **kw)


def test_the_data_controllers_reference_score_in_the_eval_env():
    from diar_sim.antmaze.reference import antmaze_reference_score

    r = antmaze_reference_score("antmaze-umaze-diverse", episodes=2, seed=0)
    assert r["env_id"] == "antmaze-umaze-diverse-v2" and r["controller"] == "markov"
    assert r["max_episode_steps"] == 700 and r["normalized_score"] == 100.0  # the trot gets there, both times
    assert 200 <= r["steps_to_goal_p50"] <= 700 and r["flipped_fraction"] == 0.0
    again = antmaze_reference_score("antmaze-umaze-diverse", episodes=2, seed=0)
    assert {k: v for k, v in again.items() if k != "steps_per_s"} == {k: v for k, v in r.items() if k != "steps_per_s"}
    out = subprocess.run([sys.executable, "-m", "diar_sim.cli", "reference-score", "--env", "antmaze-umaze-diverse",
                          "--episodes", "2", "--json"], capture_output=True, text=True, check=True)
    got = json.loads(out.stdout)
    assert got["normalized_score"] == r["normalized_score"] and got["steps_to_goal_p50"] == r["steps_to_goal_p50"]
