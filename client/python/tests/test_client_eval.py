"""diar-eval end to end: real MuJoCo PointMaze through a real diar-server."""

import json
import subprocess
import sys

import client_harness
import pytest

client_harness.need_module("grpc", "grpcio is not installed (pip install 'diar-sim[client]')")
from diar_sim import evaluate  # noqa: E402


def _eval(tmp_path, name, *args):
    out = tmp_path / f"{name}.json"
    cmd = [sys.executable, "-m", "diar_sim.evaluate", "--server", client_harness.shared_server().addr,
           "--env", "maze2d-umaze", "--out", str(out), "--quiet", *args]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    return json.loads(out.read_text()), p.stdout


def test_defaults_are_full_d4rl_episodes():
    a = evaluate.build_parser().parse_args(["--server", "x:1", "--env", "maze2d-large", "--out", "r.json"])
    assert (a.episodes, a.seeds, a.max_steps, a.vector) == (100, 5, None, 1)
    assert [evaluate.maze_of(e) for e in ("maze2d-umaze", "maze2d-medium-v1", "large")] == ["umaze", "medium", "large"]
    assert {m: evaluate.get_maze(m).horizon for m in ("umaze", "medium", "large")} == {"umaze": 300, "medium": 600, "large": 800}
    with pytest.raises(ValueError):
        evaluate.maze_of("antmaze-umaze")


def test_episode_seeds_are_deterministic_and_distinct():
    seeds = {evaluate.episode_seeds(s, e) for s in range(5) for e in range(100)}
    assert len(seeds) == 500 and evaluate.episode_seeds(3, 7) == evaluate.episode_seeds(3, 7)
    assert all(0 <= a < 2**32 and 0 <= b < 2**64 for a, b in seeds)


def test_first_reach_credit_and_held_fraction():
    """The reference code's credit: T - k from the first rewarded (0-based) step k, else 0."""
    never = evaluate.Episode(0, 0, 1, 2)
    for t in range(300):
        never.record(t, (0.0, 0.0), "none", 0.0, False)
    assert never.first_reach_return(300) == 0.0 and never.held_fraction() is None
    e = evaluate.Episode(0, 1, 1, 2)
    rewards = [0.0] * 100 + [1.0, 1.0, 0.0, 1.0] + [0.0] * 196  # arrives at step 100, then 3 of 200 steps in
    for t, r in enumerate(rewards):
        e.record(t, (0.0, 0.0), "none", r, False)
    assert e.first_success_step == 100 and e.ret == 3.0
    assert e.first_reach_return(300) == 200.0
    assert e.held_fraction() == pytest.approx(3 / 200)
    j = e.to_json("umaze")
    assert j["first_reach_return"] == 200.0 and j["held_fraction"] == pytest.approx(0.015)


def test_two_episode_umaze_evaluation(tmp_path):
    res, stdout = _eval(tmp_path, "unary", "--episodes", "2", "--seeds", "1", "--mode", "diar",
                        "--num-samples", "8", "--sampler", "ddim", "--sampler-steps", "5")
    o = res["overall"]
    assert res["env"] == "maze2d-umaze-v1" and res["model"]["random_weights"]
    assert res["config"]["full_length"] and res["config"]["max_steps"] == 300
    assert o["episodes"] == 2 and o["steps"] == 600 and len(res["episodes"]) == 2
    assert res["config"]["resolved_options"]["num_samples"] == 8
    assert res["config"]["resolved_options"]["sampler_steps"] == 5
    ref = res["d4rl"]
    for e in res["episodes"]:
        assert e["steps"] == 300 and e["replans"]["start"] == 1
        assert e["normalized_score"] == pytest.approx(100 * (e["return"] - ref["ref_min_score"])
                                                      / (ref["ref_max_score"] - ref["ref_min_score"]))
        assert e["success"] == (e["return"] > 0)
        assert e["first_reach_return"] == (300 - e["first_success_step"] if e["success"] else 0.0)
        assert e["first_reach_return"] >= e["return"]
        assert e["server_summary"]["steps"] == "300"
        assert int(e["server_summary"]["replans_by_reason"]["horizon"]) == e["replans"]["horizon"]
    lat = res["latency_ms"]["all"]
    assert lat["count"] == 600 and lat["p50"] <= lat["p90"] <= lat["p99"] <= lat["max"]
    assert "D4RL normalized score" in stdout and "p99" in stdout and "success rate" in stdout
    assert "first-reach score" in stdout
    assert o["first_reach_score_mean"] >= o["normalized_score_mean"]


def test_vector_and_stream_modes_agree_and_plot(tmp_path):
    common = ["--episodes", "3", "--seeds", "2", "--max-steps", "70", "--mode", "no_revaluation"]
    vec, stdout = _eval(tmp_path, "vector", *common, "--vector", "2", "--plot", str(tmp_path / "plots"),
                        "--plot-episodes", "1")
    stream, _ = _eval(tmp_path, "stream", *common, "--transport", "stream")
    assert vec["config"]["transport"] == "act_batch" and not vec["config"]["full_length"]
    assert "SHORTENED" in stdout
    assert vec["latency_ms"]["all"]["count"] == 2 * 70 * 2  # chunks of 2 and 1 envs, 70 calls each, 2 seeds
    key = lambda r: [(e["seed"], e["episode"], e["env_seed"], e["replans"]) for e in r["episodes"]]  # noqa: E731
    assert key(vec) == key(stream)
    assert [p.split("/")[-1] for p in vec["plots"]] == ["umaze_seed0_ep000.png", "umaze_seed1_ep000.png"]
    for p in vec["plots"]:
        with open(p, "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_concurrent_episodes_decide_as_sequential_ones(tmp_path):
    # --concurrent K steps K episodes at once (threads): timing changes, decisions do not.
    common = ["--episodes", "3", "--seeds", "1", "--max-steps", "40", "--num-samples", "8"]
    conc, stdout = _eval(tmp_path, "concurrent", *common, "--concurrent", "3")
    seq, _ = _eval(tmp_path, "sequential", *common)
    assert conc["config"]["concurrent"] == 3 and "x3 at once" in stdout
    key = lambda r: [(e["seed"], e["episode"], e["return"], e["replans"]) for e in r["episodes"]]  # noqa: E731
    assert key(conc) == key(seq)
    lat = conc["latency_ms"]
    split = lat["server_time_replan_step"]["count"] + lat["server_time_plain_step"]["count"]
    assert split == lat["server_time_per_step"]["count"] == 3 * 40
    assert lat["server_time_replan_step"]["count"] >= 3, "every episode's first step re-plans"


def test_shards_merge_into_the_unsplit_evaluation(tmp_path):
    common = ["--seeds", "2", "--max-steps", "30", "--mode", "no_revaluation", "--num-samples", "8", "--vector", "2"]
    whole, _ = _eval(tmp_path, "whole", "--episodes", "3", *common)
    head, _ = _eval(tmp_path, "head", "--episodes", "1", *common)
    tail, stdout = _eval(tmp_path, "tail", "--episodes", "2", "--first-episode", "1", *common)
    assert [(e["seed"], e["episode"]) for e in tail["episodes"]] == [(0, 1), (0, 2), (1, 1), (1, 2)]
    assert tail["config"]["first_episode"] == 1
    merged = evaluate.merge_results([tail, head])
    assert merged["overall"] == whole["overall"] and merged["per_seed"] == whole["per_seed"]
    same = lambda r: [{k: v for k, v in e.items() if k not in ("episode_id", "server_summary")} for e in r["episodes"]]  # noqa: E731
    assert same(merged) == same(whole)
    assert merged["config"]["episodes"] == 3 and merged["config"]["first_episode"] == 0
    assert merged["latency_ms"] is None and len(merged["merged_from"]) == 2
    assert "merged from 2 shards" in evaluate.format_report(merged)
    with pytest.raises(ValueError, match="more than one shard"):
        evaluate.merge_results([whole, head])
    other = json.loads(json.dumps(head))
    other["config"]["resolved_options"]["num_samples"] = 9
    with pytest.raises(ValueError, match="options"):
        evaluate.merge_results([tail, other])
    one_seed = dict(head, episodes=[e for e in head["episodes"] if e["seed"] == 0])
    with pytest.raises(ValueError, match="episode counts"):
        evaluate.merge_results([tail, one_seed])


def test_unreachable_server_fails_cleanly(tmp_path):
    port = client_harness.free_port()
    p = subprocess.run([sys.executable, "-m", "diar_sim.evaluate", "--server", f"127.0.0.1:{port}", "--env",
                        "maze2d-umaze", "--out", str(tmp_path / "x.json"), "--wait", "0.5", "--quiet"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "not SERVING" in p.stderr and not (tmp_path / "x.json").exists()
