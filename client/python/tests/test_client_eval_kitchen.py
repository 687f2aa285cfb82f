"""diar-eval --env kitchen-...: D4RL's kitchen eval env (MuJoCo Franka) through a real diar-server
serving the kitchen-shaped fixture bundle (random weights, 60 in, 9 out, H = 20)."""

import client_harness
import pytest

client_harness.need_module("grpc", "grpcio is not installed (pip install 'diar-sim[client]')")
from diar_sim import evaluate  # noqa: E402


@pytest.fixture(scope="module")
def server():
    yield from client_harness.fixture_server("tiny-kitchen")


def _eval(srv, tmp_path, name, *args, env="kitchen-complete", model="tiny-kitchen", ok=True):
    return client_harness.run_eval(srv, tmp_path, name, *args, env=env, model=model, ok=ok)


def _check(res, env="kitchen-complete-v0", steps=30, episodes=2, seeds=2):
    o = res["overall"]
    assert res["env"] == env and res["maze"] == env.removesuffix("-v0")
    assert res["model"]["name"] == "tiny-kitchen" and res["model"]["random_weights"]
    assert res["d4rl"] == {"ref_min_score": 0.0, "ref_max_score": 4.0}
    assert res["kitchen"]["threshold"] == 0.3 and res["kitchen"]["max_episode_steps"] == 280
    assert res["config"]["max_steps"] == steps and not res["config"]["full_length"]
    assert o["episodes"] == episodes * seeds == len(res["episodes"])
    assert o["first_reach_is_d4rl_score"] and o["first_reach_score_mean"] == o["normalized_score_mean"]
    assert o["normalized_score_mean"] == pytest.approx(25 * o["tasks_completed_mean"])
    assert o["held_fraction_mean"] is None and "antmaze" not in res
    targets = res["kitchen"]["targets"]
    assert set(o["per_task_rate"]) == set(targets)
    assert sum(o["per_task_rate"].values()) == pytest.approx(o["tasks_completed_mean"])
    for e in res["episodes"]:
        assert 1 <= e["steps"] <= steps and e["return"] in (0.0, 1.0, 2.0, 3.0, 4.0)
        assert len(e["tasks"]) == len(set(e["tasks"])) == e["return"] and set(e["tasks"]) <= set(targets)
        assert e["normalized_score"] == 25 * e["return"] and "goal" not in e
        assert e["replans"]["start"] == 1
        assert e["steps"] <= 20 or e["replans"]["horizon"] + e["replans"]["revaluation"] >= 1  # H = 20
        assert int(e["server_summary"]["steps"]) == e["steps"]


def test_task_table():
    for name, targets in (("kitchen-complete", ["microwave", "kettle", "light switch", "slide cabinet"]),
                          ("kitchen-partial-v0", ["microwave", "kettle", "light switch", "slide cabinet"]),
                          ("kitchen-mixed", ["microwave", "kettle", "bottom burner", "light switch"])):
        t = evaluate.eval_task(name)
        assert (t.family, t.horizon, t.obs_dim, t.act_dim, t.terminates_at_goal) == ("kitchen", 280, 60, 9, True)
        assert t.gym_id == f"diar_sim/{t.env_id}" and t.info()["targets"] == targets
    from diar_sim.evaluation.tasks import env_names

    assert "kitchen-mixed" in env_names()


def test_complete_unary_and_vector_agree(server, tmp_path):
    unary, stdout = _eval(server, tmp_path, "unary", "--seeds", "2", "--episodes", "2", "--max-steps", "30")
    vec, _ = _eval(server, tmp_path, "vector", "--seeds", "2", "--episodes", "2", "--max-steps", "30", "--vector", "2")
    _check(unary)
    _check(vec)
    assert "25 x tasks completed" in stdout and "SHORTENED" in stdout
    key = lambda r: [(e["seed"], e["episode"], e["env_seed"], e["steps"], e["return"], e["replans"])  # noqa: E731
                     for e in r["episodes"]]
    assert key(unary) == key(vec)


def test_mixed_env_and_plot_refusal(server, tmp_path):
    res, _ = _eval(server, tmp_path, "mixed", "--seeds", "1", "--episodes", "1", "--max-steps", "25",
                   env="kitchen-mixed")
    _check(res, env="kitchen-mixed-v0", steps=25, episodes=1, seeds=1)
    assert res["kitchen"]["targets"] == ["microwave", "kettle", "bottom burner", "light switch"]
    p = _eval(server, tmp_path, "plot", "--seeds", "1", "--episodes", "1", "--max-steps", "5",
              "--plot", str(tmp_path / "plots"), ok=False)
    assert p.returncode != 0 and "kitchen has none" in p.stderr


def test_model_with_other_dims_is_refused(server, tmp_path):
    p = _eval(server, tmp_path, "refused", "--seeds", "1", "--episodes", "1", "--max-steps", "5", model="tiny", ok=False)
    assert p.returncode != 0 and "serve a kitchen bundle" in p.stderr


def test_records_name_the_completed_subtasks_and_the_overall_block_rates_each_target():
    from diar_sim.evaluation.episodes import Episode
    from diar_sim.evaluation.scores import summarize

    eps = []
    for seed, steps in ((0, [[], ["kettle"], []]), (1, [["microwave"], [], ["kettle", "light switch"]])):
        ep = Episode(seed, 0, 0, 0)
        for t, done in enumerate(steps):
            ep.record(t, (0.0, 0.0), "none", float(len(done)), False)
            ep.note_completions({"step_completions": done, "completed": []})
        eps.append(ep.to_json("kitchen-complete"))
    assert [e["tasks"] for e in eps] == [["kettle"], ["microwave", "kettle", "light switch"]]
    _, o = summarize("kitchen-complete", eps)
    assert o["per_task_rate"] == {"microwave": 0.5, "kettle": 1.0, "light switch": 0.5, "slide cabinet": 0.0}
    # Records written before the evaluator named the subtasks have no rates, not wrong ones.
    _, old = summarize("kitchen-complete", [{k: v for k, v in e.items() if k != "tasks"} for e in eps])
    assert "per_task_rate" not in old and old["tasks_completed_mean"] == 2.0
