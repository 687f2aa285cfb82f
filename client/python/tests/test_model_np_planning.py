"""The numpy twin Q and latent denoiser match the Rust outputs committed in
tests/fixtures/bundles/tiny-parity (kept in step with the Rust code by tests/np_parity.rs)."""
import json
from pathlib import Path

import numpy as np
import pytest

from diar_sim.model_np_planning import load_planning_networks, sinusoidal

FIXTURE = Path(__file__).resolve().parents[3] / "tests" / "fixtures" / "bundles" / "tiny-parity"


def arr(v):
    return np.asarray(v["data"], dtype=np.float64).reshape(v["shape"])


@pytest.fixture(scope="module")
def ref():
    return json.loads((FIXTURE / "outputs.json").read_text())


def close(got, want, what):
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5, err_msg=what)


def test_twin_q_matches_rust(ref):
    q, _ = load_planning_networks(FIXTURE)
    s, z = arr(ref["s"]), arr(ref["z"])
    close(q.head("q1", s, z), arr(ref["q1"]), "q1")
    close(q.head("q2", s, z), arr(ref["q2"]), "q2")
    close(q.min_q(s, z), arr(ref["min_q"]), "min(q1, q2)")


def test_denoiser_matches_rust_with_and_without_the_state(ref):
    _, den = load_planning_networks(FIXTURE)
    keep = arr(ref["denoiser_keep"])
    got = den.x0(arr(ref["denoiser_z_t"]), arr(ref["denoiser_steps"]), arr(ref["s"]), keep)
    close(got, arr(ref["denoiser_x0"]), "denoiser x0")
    # The unconditional row really used the null embedding: with the state it differs.
    cond = den.x0(arr(ref["denoiser_z_t"]), arr(ref["denoiser_steps"]), arr(ref["s"]), np.ones_like(keep))
    assert np.abs(cond[1] - got[1]).max() > 1e-6


def test_a_wrong_denoiser_weight_is_detected(ref):
    _, den = load_planning_networks(FIXTURE)
    den.p["down.1.film.weight"] = den.p["down.1.film.weight"] + 1e-2
    got = den.x0(arr(ref["denoiser_z_t"]), arr(ref["denoiser_steps"]), arr(ref["s"]), arr(ref["denoiser_keep"]))
    with pytest.raises(AssertionError):
        close(got, arr(ref["denoiser_x0"]), "denoiser x0")


def test_sinusoidal_embedding_closed_form():
    e = sinusoidal(np.array([0.0, 2.0]), 4)
    np.testing.assert_allclose(e[0], [0.0, 0.0, 1.0, 1.0])
    np.testing.assert_allclose(e[1], [np.sin(2.0), np.sin(2.0 / 100.0), np.cos(2.0), np.cos(2.0 / 100.0)])
