"""diar-eval --env antmaze-...: D4RL's AntMaze eval env (MuJoCo ant) through a real diar-server
serving the AntMaze-shaped fixture bundle (random weights, 29 in, 8 out, H = 20); and the vector
path's termination handling on fake envs."""

import client_harness
import numpy as np
import pytest

client_harness.need_module("grpc", "grpcio is not installed (pip install 'diar-sim[client]')")
from diar_sim import evaluate  # noqa: E402
from diar_sim.evaluation.runner import step_vector  # noqa: E402


@pytest.fixture(scope="module")
def server():
    yield from client_harness.fixture_server("tiny-antmaze")


def _eval(srv, tmp_path, name, *args, env="antmaze-umaze", model="tiny-antmaze", ok=True):
    return client_harness.run_eval(srv, tmp_path, name, *args, env=env, model=model, ok=ok)


def _check(res, steps=30, episodes=2, seeds=2):
    o = res["overall"]
    assert res["env"] == "antmaze-umaze-v2" and res["maze"] == "antmaze-umaze"
    assert res["model"]["name"] == "tiny-antmaze" and res["model"]["random_weights"]
    assert res["d4rl"] == {"ref_min_score": 0.0, "ref_max_score": 1.0}
    assert res["antmaze"]["maze"] == "umaze" and res["antmaze"]["terminates_at_goal"]
    assert res["antmaze"]["max_episode_steps"] == 700
    assert res["config"]["max_steps"] == steps and not res["config"]["full_length"]
    assert o["episodes"] == episodes * seeds == len(res["episodes"]) and len(res["per_seed"]) == seeds
    assert all(s["episodes"] == episodes for s in res["per_seed"])
    assert 0.0 <= o["normalized_score_mean"] <= 100.0 and 0.0 <= o["success_rate"] <= 1.0
    assert o["normalized_score_mean"] == pytest.approx(100 * o["success_rate"])
    assert o["first_reach_is_d4rl_score"] and o["first_reach_score_mean"] == o["normalized_score_mean"]
    assert o["held_fraction_mean"] is None and "steps_to_goal" in o
    for e in res["episodes"]:
        assert 1 <= e["steps"] <= steps and e["return"] in (0.0, 1.0)
        assert e["success"] == (e["return"] == 1.0) and e["normalized_score"] == 100 * e["return"]
        assert e["held_fraction"] is None and e["first_reach_return"] == e["return"]
        # the goal is the seeded v2 draw: umaze's G cell centre (0, 8) + U(0, 1.5) per axis
        assert 0.0 <= e["goal"][0] <= 1.5 and 8.0 <= e["goal"][1] <= 9.5
        assert e["replans"]["start"] == 1
        assert e["steps"] <= 20 or e["replans"]["horizon"] + e["replans"]["revaluation"] >= 1  # H = 20
        assert int(e["server_summary"]["steps"]) == e["steps"]
    assert len({tuple(e["goal"]) for e in res["episodes"]}) == len(res["episodes"]), "a goal per episode"
    assert o["steps"] == sum(e["steps"] for e in res["episodes"])
    lat = res["latency_ms"]
    assert lat["all"]["count"] >= 1 and lat["server_time_per_step"]["count"] == o["steps"]


def test_task_table():
    t = evaluate.eval_task("antmaze-umaze")
    assert (t.env_id, t.gym_id, t.horizon, t.obs_dim, t.act_dim, t.terminates_at_goal) == (
        "antmaze-umaze-v2", "diar_sim/antmaze-umaze-v2", 700, 29, 8, True)
    assert {n: evaluate.eval_task(n).horizon for n in
            ("antmaze-umaze-diverse-v2", "antmaze-medium-diverse", "antmaze-large-diverse")} == {
        "antmaze-umaze-diverse-v2": 700, "antmaze-medium-diverse": 1000, "antmaze-large-diverse": 1000}
    assert evaluate.eval_task("antmaze-large-diverse-v2").name == "antmaze-large-diverse"
    m = evaluate.eval_task("maze2d-umaze")
    assert (m.name, m.env_id, m.horizon, m.obs_dim, m.act_dim, m.terminates_at_goal) == (
        "umaze", "maze2d-umaze-v1", 300, 4, 2, False)
    assert evaluate.eval_task("umaze") == m
    for bad in ("antmaze-huge", "maze2d-huge", "kitchen-hard"):
        with pytest.raises(ValueError, match="unknown env"):
            evaluate.eval_task(bad)
    assert t.normalized_score(1.0) == 100.0 and t.normalized_score(0.0) == 0.0


def test_summary_of_terminating_episodes():
    """Success rate x 100 per seed, mean ± std over seeds; first-reach = the same; steps to goal."""
    recs = [{"seed": s, "episode": e, "return": r, "first_success_step": k, "steps": n, "replans": {"start": 1}}
            for s, e, r, k, n in [(0, 0, 1.0, 99, 100), (0, 1, 0.0, None, 700),
                                  (1, 0, 1.0, 299, 300), (1, 1, 1.0, 49, 50)]]
    per_seed, o = evaluate.summarize("antmaze-umaze", recs)
    assert [s["normalized_score"] for s in per_seed] == [50.0, 100.0]
    assert o["normalized_score_mean"] == 75.0 and o["normalized_score_std_over_seeds"] == 25.0
    assert o["first_reach_score_mean"] == 75.0 and o["first_reach_is_d4rl_score"]
    assert o["success_rate"] == 0.75 and o["held_fraction_mean"] is None
    assert o["steps_to_goal"]["count"] == 3 and o["steps_to_goal"]["p50"] == 100 and o["steps_to_goal"]["max"] == 300
    # an episode that went on after its reward (not D4RL's AntMaze) is caught, not hidden
    recs[0]["steps"] = 200
    assert not evaluate.summarize("antmaze-umaze", recs)[1]["first_reach_is_d4rl_score"]


def test_umaze_unary_with_plots(server, tmp_path):
    res, stdout = _eval(server, tmp_path, "unary", "--seeds", "2", "--episodes", "2", "--max-steps", "30",
                        "--plot", str(tmp_path / "plots"), "--plot-episodes", "1")
    _check(res)
    assert res["config"]["transport"] == "unary"
    assert "100 x success rate" in stdout and "the same number as the D4RL score" in stdout
    assert "SHORTENED" in stdout and "steps to goal" in stdout
    assert [p.split("/")[-1] for p in res["plots"]] == ["antmaze-umaze_seed0_ep000.png", "antmaze-umaze_seed1_ep000.png"]
    for p in res["plots"]:
        with open(p, "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_umaze_vector_and_stream_agree(server, tmp_path):
    vec, _ = _eval(server, tmp_path, "vector", "--seeds", "2", "--episodes", "2", "--max-steps", "30", "--vector", "2")
    stream, _ = _eval(server, tmp_path, "stream", "--seeds", "2", "--episodes", "2", "--max-steps", "30",
                      "--transport", "stream")
    _check(vec)
    _check(stream)
    assert vec["config"]["transport"] == "act_batch" and stream["config"]["transport"] == "stream"
    key = lambda r: [(e["seed"], e["episode"], e["env_seed"], e["goal"], e["steps"], e["replans"])  # noqa: E731
                     for e in r["episodes"]]
    assert key(vec) == key(stream)


def test_concurrent(server, tmp_path):
    res, stdout = _eval(server, tmp_path, "concurrent", "--seeds", "1", "--episodes", "2", "--max-steps", "25",
                        "--concurrent", "2", "--env", "antmaze-umaze-diverse-v2")
    assert res["env"] == "antmaze-umaze-diverse-v2" and res["config"]["concurrent"] == 2 and "x2 at once" in stdout
    assert res["overall"]["episodes"] == 2 and all(e["steps"] <= 25 for e in res["episodes"])


def test_model_with_other_dims_is_refused(server, tmp_path):
    p = _eval(server, tmp_path, "refused", "--seeds", "1", "--episodes", "1", "--max-steps", "5",
              model="tiny", ok=False)
    assert p.returncode != 0 and "obs_dim 4, act_dim 2" in p.stderr and "antmaze needs 29 and 8" in p.stderr
    assert not (tmp_path / "refused.json").exists()
    p = _eval(server, tmp_path, "refused2", "--seeds", "1", "--episodes", "1", "--max-steps", "5",
              env="maze2d-umaze", ok=False)
    assert p.returncode != 0 and "obs_dim 29, act_dim 8" in p.stderr and "maze2d needs 4 and 2" in p.stderr


def _goal_at_start_env(**kwargs):
    """The umaze eval env, except that an even ``reset`` seed puts the goal on the start (the
    episode terminates at its first step); odd seeds keep the drawn goal."""
    from diar_sim.antmaze.env import AntMazeEnv

    class GoalAtStart(AntMazeEnv):
        def reset(self, *, seed=None, options=None):
            obs, info = super().reset(seed=seed, options=options)
            if seed is not None and seed % 2 == 0:
                self.set_goal(obs[:2])
                info = self._info()
            return obs, info

    return GoalAtStart(maze="umaze", **kwargs)


@pytest.mark.parametrize("extra", [[], ["--vector", "3"], ["--transport", "stream"]], ids=["unary", "vector", "stream"])
def test_terminated_episodes_end_at_the_goal(server, extra):
    """Real terminations through the server: an episode whose env terminates stops there (every
    transport; with --vector its slot leaves the ActBatch and the others go on)."""
    import dataclasses

    import gymnasium
    from diar_sim.evaluation.runner import Evaluator

    gid = "diar_sim_test/antmaze-goal-at-start-v2"
    if gid not in gymnasium.registry:
        gymnasium.register(id=gid, entry_point=_goal_at_start_env, max_episode_steps=700)
    args = evaluate.build_parser().parse_args(
        ["--server", server.addr, "--env", "antmaze-umaze", "--model", "tiny-antmaze", "--out", "unused.json",
         "--quiet", "--seeds", "2", "--episodes", "3", "--max-steps", "25", "--num-samples", "4", *extra])
    ev = Evaluator(args)
    ev.task = dataclasses.replace(ev.task, gym_id=gid)
    try:
        res = ev.run()
    finally:
        ev.client.close()
    eps = res["episodes"]
    at_start = [e for e in eps if e["env_seed"] % 2 == 0]
    assert at_start and len(at_start) < len(eps), "the seeds give both kinds of episode"
    for e in eps:
        if e["env_seed"] % 2 == 0:
            assert e["steps"] == 1 and e["success"] and e["return"] == 1.0 and e["first_success_step"] == 0
        else:
            assert e["steps"] == 25 and not e["success"]
        assert int(e["server_summary"]["steps"]) == e["steps"], "a terminated episode does not act again"
    o = res["overall"]
    assert o["success_rate"] == pytest.approx(len(at_start) / len(eps))
    assert o["normalized_score_mean"] == pytest.approx(np.mean([s["success_rate"] for s in res["per_seed"]]) * 100)
    assert o["first_reach_is_d4rl_score"] and o["first_reach_score_mean"] == pytest.approx(o["normalized_score_mean"])
    assert o["steps_to_goal"]["count"] == len(at_start) and o["steps_to_goal"]["max"] == 1
    assert res["latency_ms"]["server_time_per_step"]["count"] == o["steps"]
    if extra[:1] == ["--vector"]:  # one ActBatch per step while any slot runs: 25 per chunk
        assert res["latency_ms"]["all"]["count"] == 2 * 25
    assert "steps to goal (reached episodes" in evaluate.format_report(res)


def test_batch_act_on_a_subset_of_slots(server):
    """ActBatch over the slots still running: a left slot is not stepped on the server."""
    from diar_sim.agent import VectorDiarAgent
    from diar_sim.client import DiarClient

    with DiarClient(server.addr) as c, VectorDiarAgent(c, 3, model="tiny-antmaze", options={"num_samples": 4}) as a:
        a.reset(seeds=[1, 2, 3])
        obs = np.zeros((3, 29), dtype=np.float32)
        assert a.act(obs).shape == (3, 8)
        assert a.act(obs[[0, 2]], indices=[0, 2]).shape == (2, 8) and len(a.last) == 2
        assert a.act(obs[[2]], indices=[2]).shape == (1, 8)
        with pytest.raises(ValueError, match="distinct slots"):
            a.act(obs[[0, 0]], indices=[0, 0])
        summaries = a.end()
    assert [int(s.steps) for s in summaries] == [2, 1, 3]


# -- the vector path's termination handling, without a server --
class _FakeEnv:
    """Terminates (reward 1) on its ``end``-th step; stepping it after that is an error."""

    def __init__(self, end: int | None):
        self.end, self.t, self.done = end, 0, False

    def step(self, action):
        assert not self.done, "a terminated env was stepped"
        assert np.shape(action) == (8,)
        self.t += 1
        self.done = self.end is not None and self.t >= self.end
        obs = np.full(29, float(self.t))
        return obs, float(self.done), self.done, False, {}


class _FakeResponse:
    def __init__(self, t):
        self.replan_reason = 1 if t == 0 else 0  # "start" on the first step
        self.replanned = t == 0


class _FakeAgent:
    """Records which slots act at each call; answers zero actions."""

    def __init__(self):
        self.calls, self.latencies, self.last, self.steps = [], [], None, {}

    def act(self, obs, indices):
        assert len(obs) == len(indices)
        self.calls.append(list(indices))
        self.last = [_FakeResponse(self.steps.get(i, 0)) for i in indices]
        for i in indices:
            self.steps[i] = self.steps.get(i, 0) + 1
        self.latencies.append(0.001)
        return np.zeros((len(indices), 8), dtype=np.float32)


def test_vector_path_stops_a_terminated_slot():
    envs = [_FakeEnv(3), _FakeEnv(None), _FakeEnv(5)]
    eps = [evaluate.Episode(0, e, 0, 0) for e in range(3)]
    agent, seen = _FakeAgent(), []
    obs = step_vector(agent, envs, np.zeros((3, 29)), eps, [True] * 3, horizon=8,
                      on_call=lambda rs, lat: seen.append(len(rs)))
    assert agent.calls == [[0, 1, 2]] * 3 + [[1, 2]] * 2 + [[1]] * 3
    assert seen == [3, 3, 3, 2, 2, 1, 1, 1]
    assert [e.steps for e in eps] == [3, 8, 5] and [e.ret for e in eps] == [1.0, 0.0, 1.0]
    assert [e.first_success_step for e in eps] == [2, None, 4]
    assert [e.replans["start"] for e in eps] == [1, 1, 1] and len(eps[1].positions) == 8
    assert list(obs[:, 0]) == [3.0, 8.0, 5.0], "a terminated slot keeps the observation it ended with"
    rec = [e.to_json("antmaze-umaze") for e in eps]
    assert [r["first_reach_return"] for r in rec] == [1.0, 0.0, 1.0] == [r["return"] for r in rec]
    # every slot terminated: no call after the last one
    envs, agent = [_FakeEnv(2), _FakeEnv(1)], _FakeAgent()
    step_vector(agent, envs, np.zeros((2, 29)), [evaluate.Episode(0, e, 0, 0) for e in range(2)], [False] * 2, 10)
    assert agent.calls == [[0, 1], [0]]
