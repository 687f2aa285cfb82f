"""diar-sim generate --env kitchen-...: the dataset's keys, shapes and relabelling on tiny files,
partial and mixed as one pool of demonstrations relabelled twice, and resuming."""

import json

import h5py
import numpy as np
import pytest

from diar_sim import cli
from diar_sim.kitchen import model as km
from diar_sim.kitchen.generate import POOL_SEQUENCES, generate_kitchen
from diar_sim.kitchen.tasks import MKBL, MKLS


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("kitchen")
    out = {}
    for env, n in (("kitchen-complete", 2), ("kitchen-partial", 3), ("kitchen-mixed", 3)):
        out[env] = d / f"{env}.hdf5"
        generate_kitchen(out[env], env, demos=n, seed=4, chunk_demos=2, progress=False)
    return out


def _read(path):
    with h5py.File(path, "r") as f:
        return {k: f[k][:] for k in ("observations", "actions", "rewards", "terminals", "timeouts", "infos/demo")}, dict(f.attrs)


def test_keys_shapes_and_types(files):
    data, attrs = _read(files["kitchen-complete"])
    n = len(data["actions"])
    assert data["observations"].shape == (n, 60) and data["observations"].dtype == np.float32
    assert data["actions"].shape == (n, 9) and data["actions"].dtype == np.float32
    assert data["rewards"].shape == (n,) and data["terminals"].dtype == bool and data["timeouts"].dtype == bool
    assert np.all(np.abs(data["actions"]) <= 1.0)
    assert attrs["env_id"] == "kitchen-complete-v0" and json.loads(attrs["targets"]) == list(MKLS)
    assert "scripted" in attrs["source"]
    stats = json.loads(attrs["stats"])
    assert stats["demos"] == 2 and stats["rows"] == n


def test_terminals_end_each_demonstration_and_the_goal_vector_is_the_targets(files):
    data, _ = _read(files["kitchen-complete"])
    demo = data["infos/demo"]
    ends = np.flatnonzero(data["terminals"])
    assert list(demo[ends]) == [0, 1] and ends[-1] == len(demo) - 1
    assert np.all(demo[ends[:-1] + 1] == demo[ends[:-1]] + 1) and not data["timeouts"].any()
    np.testing.assert_array_equal(data["observations"][:, 30:], np.broadcast_to(km.goal_vector(MKLS).astype(np.float32), (len(demo), 30)))


def test_rewards_are_the_markovian_count_of_targets_satisfied_after_the_step(files):
    for env, targets in (("kitchen-complete", MKLS), ("kitchen-mixed", MKBL)):
        data, _ = _read(files[env])
        obs, r, term = data["observations"], data["rewards"], data["terminals"]
        # within a demonstration, the post-step observation of row t is row t + 1's observation
        inside = np.flatnonzero(~term)
        want = np.array([len(km.completed(obs[t + 1].astype(np.float64), targets)) for t in inside])
        np.testing.assert_array_equal(r[inside], want)
        assert set(np.unique(r)) <= {0.0, 1.0, 2.0, 3.0, 4.0}
    complete, _ = _read(files["kitchen-complete"])
    assert complete["rewards"].max() >= 3  # the scripted complete demonstrations do the targets


def test_partial_and_mixed_are_one_pool_relabelled(files):
    partial, pa = _read(files["kitchen-partial"])
    mixed, ma = _read(files["kitchen-mixed"])
    np.testing.assert_array_equal(partial["actions"], mixed["actions"])
    np.testing.assert_array_equal(partial["observations"][:, :30], mixed["observations"][:, :30])
    np.testing.assert_array_equal(mixed["observations"][0, 30:], km.goal_vector(MKBL).astype(np.float32))
    assert json.loads(ma["targets"]) == list(MKBL)
    assert not any(set(s) == set(MKBL) for s in POOL_SEQUENCES)  # mixed has no full solution
    assert MKLS in POOL_SEQUENCES  # partial has some


def test_resume_writes_the_same_bytes(tmp_path, files):
    out = tmp_path / "c.hdf5"
    r = generate_kitchen(out, "kitchen-complete", demos=2, seed=4, chunk_demos=1, progress=False, stop_after_chunks=1)
    assert r == {"complete": False, "demos_done": 1} and not out.exists()
    generate_kitchen(out, "kitchen-complete", demos=2, seed=4, chunk_demos=1, progress=False)
    a, _ = _read(out)
    b, _ = _read(files["kitchen-complete"])
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    # finished: a rerun returns its stats; other settings are refused
    assert generate_kitchen(out, "kitchen-complete", demos=2, seed=4, chunk_demos=1, progress=False)["complete"]
    with pytest.raises(SystemExit, match="other settings"):
        generate_kitchen(out, "kitchen-complete", demos=3, seed=4, chunk_demos=1, progress=False)


def test_cli_generates_a_kitchen_file(tmp_path, capsys):
    out = tmp_path / "cli.hdf5"
    assert cli.main(["generate", "--env", "kitchen-complete", "--demos", "1", "--out", str(out), "--no-progress"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["demos"] == 1
    with h5py.File(out, "r") as f:
        assert f["observations"].shape[1] == 60


def test_demo_replay_check_runs_the_decoder_from_reset_on_each_demonstration(files):
    from client_harness import REPO

    from diar_sim.checks import demo_replay_kitchen

    r = demo_replay_kitchen(str(REPO / "tests" / "fixtures" / "bundles" / "tiny-kitchen"),
                            str(files["kitchen-mixed"]), demos=2, seed=1)
    assert r["env_id"] == "kitchen-mixed-v0" and r["targets"] == list(MKBL) and r["demos"] == 2 and r["horizon"] == 20
    for kind in ("encoder", "state_prior"):
        s = r["summary"][kind]
        assert s["score"] == 25 * s["tasks_completed_mean"] and set(s["per_task"]) == set(MKBL)
        assert [e["demo"] for e in r["episodes"][kind]] == [0, 1]
        assert all(1 <= e["steps"] <= 280 and set(e["completed"]) <= set(MKBL) for e in r["episodes"][kind])
    with pytest.raises(SystemExit, match="29-dim observations and 8-dim actions; .* has 60 and 9"):
        demo_replay_kitchen(str(REPO / "tests" / "fixtures" / "bundles" / "tiny-antmaze"), str(files["kitchen-mixed"]))


def test_revaluation_check_splits_the_test_on_the_datas_own_windows(files):
    from client_harness import REPO

    from diar_sim.checks.revaluation_kitchen import data_windows
    from diar_sim.model_np import Bundle

    bundle = str(REPO / "tests" / "fixtures" / "bundles" / "tiny-kitchen")
    r = data_windows(bundle, str(files["kitchen-mixed"]), windows=64, seed=3)
    assert r["windows"] == 64 and 0 <= r["test_fails"] <= 1
    for key in ("progress_percentiles", "prediction_percentiles"):
        p = [r[key][k] for k in ("5", "25", "50", "75", "95")]
        assert p == sorted(p)
    # The same draw gives the same numbers; a window's progress is V(s_{t+H}) − V(s_t) of the file's rows.
    assert data_windows(bundle, str(files["kitchen-mixed"]), windows=64, seed=3) == r
    b = Bundle(bundle)
    d, _ = _read(files["kitchen-mixed"])
    rows = np.flatnonzero(d["infos/demo"][:-20] == d["infos/demo"][20:])
    prog = b.value(b.normalize(d["observations"][rows + 20])) - b.value(b.normalize(d["observations"][rows]))
    assert prog.min() <= r["progress_percentiles"]["5"] and r["progress_percentiles"]["95"] <= prog.max()


def test_margin_check_replays_the_servers_test_on_the_datas_windows(files, capsys):
    """The offline margin: each window's gaps are V(s_{t+h}) − V(ŝ_{t+H}) of its own rows and
    encoder latent, windows stay in one demonstration, and the calibrated margin interrupts at most
    α of them (the smallest such margin, never below the paper's 0)."""
    from client_harness import REPO

    from diar_sim.checks import cli as checks_cli
    from diar_sim.checks.margin import calibrated_margin, margin_check, window_gaps
    from diar_sim.checks.segments import read_episodes
    from diar_sim.model_np import Bundle

    bundle = str(REPO / "tests" / "fixtures" / "bundles" / "tiny-kitchen")
    path = str(files["kitchen-partial"])
    b = Bundle(bundle)
    obs, act, resets = read_episodes(path)
    demo = _read(path)[0]["infos/demo"]
    np.testing.assert_array_equal(resets, np.append(demo[1:] != demo[:-1], True))

    # One window by hand: the state decoder's mean from (s_t, encoder mean), V along the recorded rows.
    t, h = 5, b.horizon
    s = b.normalize(obs[t : t + h])[None]
    z, _ = b.encode(s, act[t : t + h][None].astype(np.float64))
    v_hat = b.value(b.predict_future(b.normalize(obs[t])[None], z)[0])[0]
    want = b.value(b.normalize(obs[t : t + h])) - v_hat
    np.testing.assert_allclose(window_gaps(b, obs, act, np.array([t]))[0], want, rtol=1e-9, atol=1e-9)

    r = margin_check(bundle, path, windows=300, seed=2, alphas=(0.1, 0.5))
    assert r["windows"] == 300 and r["horizon"] == 20
    assert margin_check(bundle, path, windows=300, seed=2, alphas=(0.1, 0.5)) == r, "seeded"
    m01, m05 = r["calibrated_margin"]["0.1"], r["calibrated_margin"]["0.5"]
    assert 0.0 <= m05 <= m01
    rates = r["interrupted_at_margin"]
    for m, alpha in ((m01, 0.1), (m05, 0.5)):
        assert rates[str(m)] <= alpha
    assert rates["0.0"] >= rates[str(m05)] >= rates[str(m01)]
    assert 0 <= r["fails_at_plan_step_0"] <= 1

    # The quantile rule itself: the smallest margin with at most α above it, clamped at 0.
    x = np.arange(100.0)
    assert calibrated_margin(x, 0.1) == 89.0 and np.mean(x > 89.0) <= 0.1 < np.mean(x > 88.0)
    assert calibrated_margin(np.r_[np.zeros(95), np.full(5, 7.0)], 0.1) == 0.0, "ties at the top stay below the rate"
    assert calibrated_margin(np.r_[np.zeros(85), np.full(15, 7.0)], 0.1) == 7.0
    assert calibrated_margin(x - 1000.0, 0.1) == 0.0, "never stricter than the paper's margin 0"
    with pytest.raises(ValueError):
        calibrated_margin(x, 0.0)

    assert checks_cli.main(["margin", "--bundle", bundle, "--dataset", path, "--windows", "50", "--alpha", "0.2"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert set(printed["calibrated_margin"]) == {"0.2"} and printed["windows"] == 50
