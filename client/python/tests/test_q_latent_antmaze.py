"""The q-latent check (does Q use its latent, on the data's own windows) with the tiny AntMaze
fixture bundle (random weights, H = 20) on a small generated AntMaze file."""
import importlib
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

from diar_sim.checks import q_latent_antmaze  # noqa: E402
from diar_sim.checks.cli import main  # noqa: E402
from diar_sim.checks.rank_antmaze import fine_path_distances  # noqa: E402
from diar_sim.checks.segments import encoded_segments  # noqa: E402
from diar_sim.checks.value_map_antmaze import antmaze_map, goal_region  # noqa: E402
from diar_sim.model_np import Bundle  # noqa: E402

from client_harness import small_antmaze_file  # noqa: E402

qmod = importlib.import_module("diar_sim.checks.q_latent_antmaze")  # the module (the package exports the function)

FIXTURE = Path(__file__).resolve().parents[3] / "tests" / "fixtures" / "bundles" / "tiny-antmaze"
SEGMENTS = 60


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return small_antmaze_file(tmp_path_factory, "antqlat", 3000)


def _progress_by_latent(dataset):
    """The path progress of each window, keyed by its latent's bytes, recomputed here."""
    b = Bundle(FIXTURE)
    maze, obs, _, starts, _, z, _ = encoded_segments(b, str(dataset), SEGMENTS, 0)
    amap = antmaze_map(maze)
    dist = fine_path_distances(amap, goal_region(amap)[2])
    prog = dist(obs[starts, :2]) - dist(obs[starts + b.horizon, :2])
    return b, {zk.tobytes(): p for zk, p in zip(z, prog)}


def test_report_is_seeded_and_its_bands_partition_the_windows(dataset):
    r = q_latent_antmaze(str(FIXTURE), str(dataset), SEGMENTS, 0)
    assert r == q_latent_antmaze(str(FIXTURE), str(dataset), SEGMENTS, 0)
    assert r["maze"] == "antmaze-umaze-v2" and r["horizon"] == 20
    assert sum(band["windows"] for band in r["bands"].values()) == r["segments"] == SEGMENTS
    assert list(r["bands"]) == ["0-4m", "4-12m", "12-18m", ">18m"]
    # Random weights: Q moves when the latent changes, so the own-vs-other gap is not zero.
    assert r["q_own_minus_other_abs"] > 0
    for band in r["bands"].values():
        if band["windows"] >= 3:
            assert -1 <= band["spearman_advantage_progress"] <= 1 and band["q_std"] >= 0


def test_a_q_that_ignores_z_has_no_own_vs_other_gap(dataset, monkeypatch):
    real = qmod.load_planning_networks

    def state_only(directory):
        q, den = real(directory)
        q.min_q = lambda s, z: np.asarray(s)[..., 0] * 0.5
        return q, den

    monkeypatch.setattr(qmod, "load_planning_networks", state_only)
    r = q_latent_antmaze(str(FIXTURE), str(dataset), SEGMENTS, 0)
    assert r["q_own_minus_other_abs"] == 0.0
    for band in r["bands"].values():
        if band["windows"] >= 3:
            assert band["q_own_minus_other"] == 0.0


def test_a_q_whose_advantage_is_the_progress_ranks_perfectly(dataset, monkeypatch):
    b, progress = _progress_by_latent(dataset)
    real = qmod.load_planning_networks

    def oracle(directory):
        q, den = real(directory)
        q.min_q = lambda s, z: b.value(s) + np.array([progress.get(zk.tobytes(), -99.0) for zk in np.asarray(z)])
        return q, den

    monkeypatch.setattr(qmod, "load_planning_networks", oracle)
    r = q_latent_antmaze(str(FIXTURE), str(dataset), SEGMENTS, 0)
    # (V + progress) - V is the progress up to rounding, which splits a few of its ties.
    assert r["spearman_advantage_progress"] == pytest.approx(1.0, abs=1e-3)
    assert r["q_own_minus_other_abs"] > 0


def test_cli_q_latent(dataset, capsys):
    import json

    assert main(["q-latent", "--bundle", str(FIXTURE), "--dataset", str(dataset), "--segments", "12"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["segments"] == 12 and "bands" in r


def _path_value_bundle(posture_weight: float):
    """A bundle class whose V is -0.02 per metre of path to the goal (plus, if asked, a term in
    the normalised torso height: a V that also depends on the posture)."""
    amap = antmaze_map("antmaze-umaze")
    dist = fine_path_distances(amap, goal_region(amap)[2])

    class PathValue(Bundle):
        def value(self, s):
            s = np.asarray(s)
            return -0.02 * dist(self.denormalize(s)[..., :2]) + posture_weight * s[..., 2]

    return PathValue


def test_the_value_resolution_of_a_path_value_and_of_one_that_also_sees_the_posture(dataset, monkeypatch):
    reports = {}
    for w in (0.0, 0.05):
        monkeypatch.setattr(qmod, "Bundle", _path_value_bundle(w))
        reports[w] = q_latent_antmaze(str(FIXTURE), str(dataset), SEGMENTS, 0)
    checked = 0
    for name, band in reports[0.0]["bands"].items():
        if band.get("value_bins", 0) >= 1:
            assert band["value_per_metre"] == pytest.approx(0.02, rel=1e-6)
            assert band["value_spread_in_metres"] < 1.0  # a 0.5 m bin spans at most ~1 m of path
            with_posture = reports[0.05]["bands"][name]
            assert with_posture["value_spread_in_bin"] > band["value_spread_in_bin"]
            checked += 1
    assert checked >= 1


def test_awr_bands_against_hand_values():
    """Two bands of two windows: at beta 0 every window weighs 1; at beta ln 3 the advantages
    (0, 1 | 0, 1) give raw weights 1 and 3, so each band keeps half the weight, its effective
    sample fraction is 16 / (2 * 10) = 0.8 and its weighted progress leans to the window with A = 1."""
    a = np.array([0.0, 1.0, 0.0, 1.0])
    progress = np.array([0.0, 1.0, 2.0, 4.0])
    d0 = np.array([1.0, 2.0, 5.0, 6.0])  # the first two in 0-4 m, the others in 4-12 m
    flat, tilted = qmod.awr_bands(a, progress, d0, [0.0, np.log(3.0)])
    assert flat["effective_sample_fraction"] == pytest.approx(1.0)
    assert flat["bands"]["0-4m"]["weight_share"] == pytest.approx(0.5)
    assert flat["bands"]["0-4m"]["weighted_progress_m"] == pytest.approx(0.5)
    assert tilted["bands"]["0-4m"]["weight_share"] == pytest.approx(0.5)
    assert tilted["bands"]["0-4m"]["effective_sample_fraction"] == pytest.approx(0.8)
    assert tilted["bands"]["0-4m"]["weighted_progress_m"] == pytest.approx(0.75)
    assert tilted["bands"]["4-12m"]["weighted_progress_m"] == pytest.approx(3.5)
    assert tilted["bands"]["12-18m"] == {"windows": 0}
    # A weight above the cap is cut to it before the scaling: exp(10 * 1) -> 100.
    capped = qmod.awr_bands(np.array([0.0, 1.0]), np.array([0.0, 1.0]), np.array([1.0, 1.0]), [10.0])[0]
    assert capped["bands"]["0-4m"]["weighted_progress_m"] == pytest.approx(100 / 101)


def test_cli_q_latent_reports_the_awr_weights(dataset, capsys):
    import json

    assert main(["q-latent", "--bundle", str(FIXTURE), "--dataset", str(dataset), "--segments", "12",
                 "--awr-beta", "0", "--awr-beta", "3"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert [x["beta"] for x in r["awr"]] == [0.0, 3.0]
    shares = [band.get("weight_share", 0.0) for band in r["awr"][1]["bands"].values()]
    assert sum(shares) == pytest.approx(1.0)
