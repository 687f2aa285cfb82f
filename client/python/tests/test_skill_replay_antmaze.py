"""The skill-replay check on an AntMaze dataset (29-dim observations, D4RL's ant) with the tiny
AntMaze fixture bundle (random weights, H = 20)."""
import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

from diar_sim.checks import skill_replay  # noqa: E402
from diar_sim.checks.cli import main  # noqa: E402
from diar_sim.checks.segments import encoded_segments, read_dataset, window_starts  # noqa: E402
from diar_sim.model_np import Bundle  # noqa: E402

from client_harness import small_antmaze_file  # noqa: E402

FIXTURE = Path(__file__).resolve().parents[3] / "tests" / "fixtures" / "bundles" / "tiny-antmaze"
SEGMENTS = 6
FIELDS = ("mean_displacement_in_data", "policy_final_position_error", "policy_final_position_error_median",
          "dataset_actions_replayed_error", "dataset_actions_replayed_error_median", "other_segment_latent_error",
          "state_decoder_position_error", "policy_flipped_fraction", "dataset_actions_replayed_flipped_fraction",
          "other_segment_latent_flipped_fraction")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    # 3000 rows: two complete episodes (timeouts on rows 1000 and 2001) and a cut-off third.
    return small_antmaze_file(tmp_path_factory, "antreplay", 3000)


@pytest.fixture(scope="module")
def report(dataset):
    return skill_replay(str(FIXTURE), str(dataset), segments=SEGMENTS, seed=0)


def test_window_starts_skip_resets_and_keep_draws_without_them():
    h, n = 20, 100
    resets = np.zeros(n, bool)
    resets[[30, 60]] = True
    starts = window_starts(n, h, 500, np.random.default_rng(1), resets)
    assert len(starts) == 500
    for t in starts:  # rows t..t+H in one episode: no reset after rows t..t+H-1
        assert not resets[t : t + h].any()
    assert set(starts) == set(range(0, 11)) | set(range(31, 41)) | set(range(61, n - h - 1))
    # No resets (maze2d: one trajectory): exactly the plain draw, so maze2d's segments are unchanged.
    np.testing.assert_array_equal(window_starts(n, h, 50, np.random.default_rng(2), np.zeros(n, bool)),
                                  np.random.default_rng(2).integers(0, n - h - 1, size=50))
    resets[::10] = True
    with pytest.raises(SystemExit, match="within one episode"):
        window_starts(n, h, 5, np.random.default_rng(0), resets)


def test_antmaze_segments_stay_in_their_episode(dataset):
    maze, obs, _, resets = read_dataset(str(dataset))
    assert maze == "antmaze-umaze-v2" and obs.shape == (3000, 29)
    np.testing.assert_array_equal(np.flatnonzero(resets), [1000, 2001])
    b = Bundle(FIXTURE)
    _, _, _, starts, s_seq, z, _ = encoded_segments(b, str(dataset), 300, 0)
    assert s_seq.shape == (300, 20, 29) and z.shape == (300, 16)
    assert not any(resets[t : t + b.horizon].any() for t in starts)


def test_antmaze_skill_replay_reproduces_the_data(report):
    r = report
    assert r["maze"] == "antmaze-umaze-v2" and r["map"] == "U_MAZE"
    assert r["segments"] == SEGMENTS and r["horizon"] == 20
    for k in FIELDS:
        assert np.isfinite(r[k]) and r[k] >= 0, k
    for k in FIELDS[-3:]:
        assert 0 <= r[k] <= 1
    # Replaying the data's own actions from its exact states lands on its s_{t+H}: the simulator
    # and the map are the generator's. (float32 storage can diverge in a rare contact-heavy window,
    # hence the median; these seeded segments replay cleanly, so the mean too. On a wrong map the
    # error would be of the order of the displacement.)
    assert r["dataset_actions_replayed_error_median"] < 1e-4
    assert r["dataset_actions_replayed_error"] < 1e-4
    assert r["mean_displacement_in_data"] > 0.1
    assert r["dataset_actions_replayed_flipped_fraction"] == 0.0  # the gait's data does not flip here


def test_antmaze_skill_replay_is_seeded_and_the_cli_prints_it(dataset, report):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["skill-replay", "--bundle", str(FIXTURE), "--dataset", str(dataset),
                     "--segments", str(SEGMENTS), "--seed", "0"]) == 0
    assert json.loads(out.getvalue()) == report
    other = skill_replay(str(FIXTURE), str(dataset), segments=SEGMENTS, seed=1)
    assert other["policy_final_position_error"] != report["policy_final_position_error"]


def test_a_maze2d_bundle_on_antmaze_data_is_refused(dataset):
    parity = FIXTURE.parent / "tiny-parity"
    with pytest.raises(SystemExit, match="29"):
        skill_replay(str(parity), str(dataset), segments=2, seed=0)


def test_the_noise_floor_replays_the_data_with_fresh_action_noise(dataset, report):
    assert "noisy_actions_replayed_error" not in report  # off unless asked
    r = skill_replay(str(FIXTURE), str(dataset), segments=SEGMENTS, seed=0, action_noise=0.2)
    assert {k: r[k] for k in FIELDS} == {k: report[k] for k in FIELDS}  # the other rows are untouched
    assert r["action_noise"] == 0.2
    # Fresh noise moves the windows' ends away from the data's (the replay without it lands within
    # 1e-4 m), by less than the windows' own displacement; more noise moves them further.
    assert 1e-3 < r["noisy_actions_replayed_error"] < r["mean_displacement_in_data"]
    more = skill_replay(str(FIXTURE), str(dataset), segments=SEGMENTS, seed=0, action_noise=1.0)
    assert more["noisy_actions_replayed_error"] > r["noisy_actions_replayed_error"]
    # The same for windows of H / 2, H and 2H steps; longer windows move further.
    floor = r["noise_floor_by_horizon"]
    assert sorted(floor, key=int) == ["10", "20", "40"]
    for h in floor.values():
        assert 0 < h["noise_scatter_m"] and 0 < h["displacement_m"]
        assert h["scatter_per_displacement"] == pytest.approx(h["noise_scatter_m"] / h["displacement_m"])
    assert floor["40"]["displacement_m"] > floor["10"]["displacement_m"]
