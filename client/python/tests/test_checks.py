"""The sanity-check tools run end to end on the tiny parity bundle and a small generated file."""
import io
from pathlib import Path

import numpy as np
import pytest

from diar_sim.checks import cell_distances, loss_curves, spearman, skill_replay, value_map
from diar_sim.generate import generate
from diar_sim.mazes import get_maze

FIXTURE = Path(__file__).resolve().parents[3] / "tests" / "fixtures" / "bundles" / "tiny-parity"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("checks") / "maze2d-umaze-v1.hdf5"
    generate(out, maze="umaze", steps=2000, seed=0, chunk_size=1000, progress=False, log=io.StringIO())
    return out


def test_skill_replay_reports_errors_and_reproduces_the_data(dataset):
    r = skill_replay(str(FIXTURE), str(dataset), segments=5, seed=0)
    assert r["maze"] == "umaze" and r["segments"] == 5 and r["horizon"] == 30
    # Replaying the dataset's own actions from its states lands exactly on its s_{t+H}.
    assert r["dataset_actions_replayed_error"] < 1e-4
    for k in ("policy_final_position_error", "other_segment_latent_error", "state_decoder_position_error"):
        assert np.isfinite(r[k]) and r[k] >= 0


def test_value_map_draws_a_png(tmp_path):
    pytest.importorskip("matplotlib")
    import matplotlib.image

    from diar_sim.model_np import Bundle

    out = tmp_path / "v.png"
    r = value_map(str(FIXTURE), "umaze", str(out), resolution=6)
    img = matplotlib.image.imread(out)
    # A real heat-map was drawn: a sizeable image with many distinct colours, not a blank canvas.
    assert img.shape[0] > 100 and img.shape[1] > 100
    assert len(np.unique(img.reshape(-1, img.shape[-1]).round(3), axis=0)) > 50
    # The numbers describe the map: V varies over the free cells, every reachable free cell of
    # umaze is counted, and V at the goal is the network's value there.
    assert np.isfinite(r["v_min"]) and np.isfinite(r["v_max"]) and r["v_min"] < r["v_max"]
    grid = get_maze("umaze").grid
    assert r["cells"] == int((grid == 0).sum())
    b = Bundle(FIXTURE)
    goal = get_maze("umaze").eval_goal_xy()
    assert r["v_at_goal"] == pytest.approx(float(b.value(b.normalize(np.array([goal[0], goal[1], 0.0, 0.0])))))
    assert -1.0 <= r["spearman_v_vs_negative_path_distance"] <= 1.0


def test_loss_curves_run_diar_plot_and_copy_its_pngs(tmp_path):
    """loss-curves draws nothing itself: it runs `diar plot RUN_DIR` (here a stand-in that writes
    what the Rust CLI writes and prints its lines) and copies the PNGs it names."""
    run = tmp_path / "run"
    fake = tmp_path / "diar"
    fake.write_text('#!/bin/sh\n[ "$1" = plot ] || exit 2\nmkdir -p "$2/plots"\n'
                    'for s in vae qv; do printf "PNG-$s" > "$2/plots/$s.png"; echo "$2/plots/$s.png: 3 panels"; done\n')
    fake.chmod(0o755)
    drawn = loss_curves(str(run), diar_bin=str(fake))
    assert drawn == {s: f"{run}/plots/{s}.png" for s in ("vae", "qv")}
    copied = loss_curves(str(run), str(tmp_path / "out"), diar_bin=str(fake))
    assert {s: open(p).read() for s, p in copied.items()} == {"vae": "PNG-vae", "qv": "PNG-qv"}
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["loss_qv.png", "loss_vae.png"]
    with pytest.raises(FileNotFoundError):
        loss_curves(str(run), diar_bin=str(tmp_path / "missing"))


def test_path_distances_and_rank_correlation():
    grid = get_maze("umaze").grid
    d = cell_distances(grid, (1, 1))
    assert d[1, 1] == 0 and d[1, 2] == 1 and np.isinf(d[0, 0])
    assert d[3, 1] == 6  # around the U: (1,1)→(1,3)→(3,3)→(3,1)
    assert spearman(np.array([1.0, 2.0, 3.0]), np.array([10.0, 20.0, 30.0])) == pytest.approx(1.0)


def test_sampler_check_compares_served_samplers(dataset):
    """The sampler check against a real server on the tiny bundle: one row per sampler, every
    statistic finite, distances positive, progress within what H steps can cover."""
    import client_harness

    client_harness.need_module("grpc", "grpcio is not installed (pip install 'diar-sim[client]')")
    from diar_sim.checks import sampler_check

    srv = client_harness.shared_server()
    r = sampler_check(srv.addr, "", str(client_harness.FIXTURE), str(dataset), ["ddim:4", "ddpm:1"],
                      segments=4, samples=6, seed=0)
    assert r["maze"] == "umaze" and r["segments"] == 4 and r["samples_per_segment"] == 6
    assert set(r["samplers"]) == {"ddim:4", "ddpm:1"}
    for row in r["samplers"].values():
        assert all(v is None or np.isfinite(v) for v in row.values())
        assert row["mean_dist_to_own_encoder_latent"] > 0 and row["mean_dist_to_other_encoder_latents"] > 0
        assert row["q_best_mean"] >= row["q_mean"]
        assert row["executed_progress_to_goal_cells"] is None or abs(row["executed_progress_to_goal_cells"]) <= 30
    with pytest.raises(SystemExit):
        sampler_check(srv.addr, "", str(client_harness.FIXTURE), str(dataset), ["euler:3"], segments=1, samples=1)


def test_hold_check_executes_every_candidate(dataset):
    """The hold check against a real server on the tiny bundle: the oracle over the candidates is
    at least the Q-chosen skill and at least their mean, every rate lies in [0, 1], the numpy state
    decoder agrees with the served ŝ_{t+H}, and the data's own rate comes from states inside the
    radius."""
    import client_harness

    client_harness.need_module("grpc", "grpcio is not installed (pip install 'diar-sim[client]')")
    from diar_sim.checks import hold_check

    srv = client_harness.shared_server()
    r = hold_check(srv.addr, "", str(client_harness.FIXTURE), str(dataset), states=3, samples=5, seed=0)
    assert r["maze"] == "umaze" and r["samples_per_state"] == 5 and r["data_states_inside"] > 0
    assert 0 < r["data_held_fraction"] <= 1 and 0 <= r["data_ends_inside"] <= 1
    assert set(r["sets"]) == {"moving", "at_rest"}
    for row in r["sets"].values():
        assert row["states"] == 3
        assert row["held_fraction_oracle"] >= row["held_fraction_chosen"]
        assert row["held_fraction_oracle"] >= row["held_fraction_all_candidates"]
        assert row["ends_inside_any_candidate"] >= row["ends_inside_chosen"]
        for k in ("held_fraction_chosen", "held_fraction_all_candidates", "revaluation_fires"):
            assert 0 <= row[k] <= 1
        assert row["spearman_q_vs_held"] is None or -1 <= row["spearman_q_vs_held"] <= 1
        assert row["numpy_vs_served_prediction_error"] < 1e-3
        assert 1 <= row["distinct_held_counts_per_state"] <= 5 and row["candidate_latent_std"] > 0
    assert r["data_latent_std_inside"] > 0 and r["data_latent_std_near_state"] > 0
    ddpm = hold_check(srv.addr, "", str(client_harness.FIXTURE), str(dataset), states=2, samples=3, seed=0,
                      sampler="ddpm:1")
    assert ddpm["sampler"] == "ddpm:1" and ddpm["sets"]["at_rest"]["states"] == 2


def test_spearman_with_ties_usesaverage_ranks():
    from diar_sim.checks import average_ranks, spearman_with_ties

    assert list(average_ranks(np.array([3.0, 1.0, 1.0, 2.0]))) == [3.0, 0.5, 0.5, 2.0]
    # x = 1..4 against y = (0, 0, 0, 1): average ranks (1, 1, 1, 3) → r = sqrt(3/5).
    assert spearman_with_ties(np.array([1.0, 2.0, 3.0, 4.0]), np.array([0.0, 0.0, 0.0, 1.0])) == pytest.approx(
        np.sqrt(0.6))


def test_held_flags_follow_the_reward_radius():
    """From rest at the goal's centre the first post-step observation is inside the radius (one
    step cannot cover 0.5); from the far end of the U, behind its wall, no step of a 30-step skill
    is."""
    from diar_sim.checks import held_flags
    from diar_sim.mazes import make_pointmaze
    from diar_sim.model_np import Bundle

    b = Bundle(str(FIXTURE))
    spec = get_maze("umaze")
    goal = spec.eval_goal_xy()
    env = make_pointmaze(spec, seed=0)
    latents = np.random.default_rng(0).normal(size=(4, b.manifest["latent_dim"]))
    at_goal = held_flags(env, b, np.array([goal[0], goal[1], 0.0, 0.0]), latents, goal)
    assert at_goal.shape == (4, b.horizon) and at_goal[:, 0].all()
    far = held_flags(env, b, np.array([goal[0], -goal[1], 0.0, 0.0]), latents, goal)
    assert not far.any()
