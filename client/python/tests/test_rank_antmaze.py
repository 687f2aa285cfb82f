"""The rank check on an AntMaze dataset against a real server serving the tiny AntMaze fixture
bundle (random weights, 29 in, 8 out, H = 20), and its path distances."""
import contextlib
import io
import json
import shutil

import client_harness
import numpy as np
import pytest

pytest.importorskip("mujoco")
client_harness.need_module("grpc", "grpcio is not installed (pip install 'diar-sim[client]')")

from diar_sim.antmaze.maps import get_map  # noqa: E402
from diar_sim.checks import rank_check_antmaze  # noqa: E402
from diar_sim.checks.cli import main  # noqa: E402
from diar_sim.checks.rank_antmaze import fine_path_distances  # noqa: E402

ANT_FIXTURE = client_harness.REPO / "tests" / "fixtures" / "bundles" / "tiny-antmaze"
CHOICES = {"q", "future_value", "true_end_value", "first_sample", "oracle"}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return client_harness.small_antmaze_file(tmp_path_factory, "antrank", 2100)


@pytest.fixture(scope="module")
def server():
    if not (ANT_FIXTURE / "manifest.json").is_file():
        client_harness.missing(f"no AntMaze test bundle at {ANT_FIXTURE}")
    models = client_harness.models_dir()
    shutil.copytree(ANT_FIXTURE, models / "tiny-antmaze")
    srv = client_harness.start_server(models=models)
    yield srv
    srv.stop()
    shutil.rmtree(models, ignore_errors=True)


def test_path_distances_follow_the_u():
    umaze = get_map("umaze")
    dist = fine_path_distances(umaze, np.array([0.0, 8.0]))
    assert dist(np.array([0.0, 8.0])) == 0.0
    # Start (0, 0) to goal (0, 8) around the wall: ~8 + 8 + 8 m of path, though 8 m as the crow flies.
    assert 20.0 <= dist(np.array([0.0, 0.0])) <= 26.0
    assert dist(np.array([8.0, 4.0])) == pytest.approx((dist(np.array([0.0, 0.0])) + 0.0) / 2, abs=2.5)
    assert np.isinf(dist(np.array([4.0, 4.0])))  # inside the wall block


def test_rank_check_executes_every_candidate(server, dataset):
    r = rank_check_antmaze(server.addr, "tiny-antmaze", str(ANT_FIXTURE), str(dataset), states=3, samples=4, seed=0)
    assert r["maze"] == "antmaze-umaze-v2" and r["states"] == 3 and r["samples_per_state"] == 4 and r["horizon"] == 20
    p = r["progress_m_of_choice"]
    assert set(p) == CHOICES
    for k in CHOICES - {"oracle"}:
        assert p["oracle"] >= p[k] - 1e-12, k
    assert p["oracle"] >= r["progress_m_all_candidates"]
    for v in r["spearman_with_progress"].values():
        assert v is None or -1 <= v <= 1
    assert 0 <= r["flipped_fraction"] <= 1
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["rank", "--server", server.addr, "--model", "tiny-antmaze", "--bundle", str(ANT_FIXTURE),
                     "--dataset", str(dataset), "--states", "3", "--samples", "4", "--seed", "0"]) == 0
    assert json.loads(out.getvalue()) == r, "seeded: the same draw, plans and rollouts"
