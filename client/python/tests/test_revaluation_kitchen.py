"""The kitchen revaluation check against a real server serving the kitchen-shaped fixture bundle
(random weights, 60 in, 9 out, H = 20): its trace is the server's own test, and its sums."""
import client_harness
import numpy as np
import pytest

pytest.importorskip("mujoco")
client_harness.need_module("grpc", "grpcio is not installed (pip install 'diar-sim[client]')")

from diar_sim.proto import policy_pb2 as pb  # noqa: E402
from diar_sim.checks import revaluation_kitchen  # noqa: E402
from diar_sim.checks.revaluation_kitchen import return_to_go, trace_episode  # noqa: E402
from diar_sim.client import DiarClient  # noqa: E402
from diar_sim.kitchen.env import KitchenEnv  # noqa: E402


@pytest.fixture(scope="module")
def server():
    yield from client_harness.fixture_server("tiny-kitchen")


def test_return_to_go_discounts_and_continues_a_finished_episode():
    g = return_to_go(np.array([0, 1, 2]), terminated=False, gamma=0.5, n_targets=4)
    np.testing.assert_allclose(g, [0 + 0.5 * 1 + 0.25 * 2, 1 + 0.5 * 2, 2])
    g = return_to_go(np.array([3, 4]), terminated=True, gamma=0.5, n_targets=4)
    np.testing.assert_allclose(g, [3 + 0.5 * (4 + 0.5 * 8), 4 + 0.5 * 8])


def test_the_trace_predicts_the_servers_first_revaluation(server):
    """Until its first re-plan a DIAR episode is the no_revaluation episode of the same seed, so
    its first revaluation (a re-sample right after a plan, or a re-plan within one) falls on the
    first step where the trace's V(s_now) > V(ŝ_{t+H})."""
    checked = 0
    with DiarClient(server.addr) as c:
        for seed in range(4):
            trace = trace_episode(c, "tiny-kitchen", KitchenEnv(), seed, steps=60)
            diar = trace_episode(c, "tiny-kitchen", KitchenEnv(), seed, steps=60, mode="diar")
            fires = np.flatnonzero(trace["v_now"] > trace["v_future"])
            fired = np.flatnonzero((diar["reason"] == pb.REPLAN_REASON_REVALUATION) | (diar["resamples"] > 0))
            if len(fires) == 0:
                assert len(fired) == 0
                continue
            assert len(fired) and fired[0] == fires[0], (seed, fires[:3], fired[:3])
            n = fires[0]
            np.testing.assert_array_equal(trace["v_now"][:n], diar["v_now"][:n])
            checked += 1
    assert checked >= 1, "random weights should fail the test somewhere in 60 steps"


def test_check_reports_fractions_that_fall_with_the_margin(server):
    r = revaluation_kitchen(server.addr, "tiny-kitchen", "kitchen-mixed", episodes=2, seed=0, steps=50)
    assert r["env"] == "kitchen-mixed-v0" and r["horizon"] == 20 and r["steps"] == 2 * 40  # two whole plans each
    f = [r["fires_at_margin"][k] for k in sorted(r["fires_at_margin"], key=float)]
    assert all(0 <= x <= 1 for x in f) and f == sorted(f, reverse=True)
    assert set(r["by_plan_step"]) == set(range(20))
    p = r["gap_percentiles"]
    assert p["5"] <= p["50"] <= p["95"]
    rho = r["v_vs_return_to_go_spearman"]
    assert rho is None or -1 <= rho <= 1
