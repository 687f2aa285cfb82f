"""The numpy re-implementation of the bundle networks (skill model and V in model_np, twin Q and
the latent denoiser in model_np_planning) matches the Rust outputs committed in
tests/fixtures/bundles/tiny-parity (which a Rust test keeps in step with the Rust code)."""
import json
from pathlib import Path

import numpy as np
import pytest

from diar_sim.model_np import Bundle
from diar_sim.model_np_planning import load_planning_networks, sinusoidal

FIXTURE = Path(__file__).resolve().parents[3] / "tests" / "fixtures" / "bundles" / "tiny-parity"


def arr(v):
    return np.asarray(v["data"], dtype=np.float64).reshape(v["shape"])


@pytest.fixture(scope="module")
def ref():
    return json.loads((FIXTURE / "outputs.json").read_text())


@pytest.fixture(scope="module")
def bundle():
    return Bundle(FIXTURE)


def close(got, want, what):
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5, err_msg=what)


def test_encoder_matches_rust(bundle, ref):
    mean, std = bundle.encode(arr(ref["segment_states"]), arr(ref["segment_actions"]))
    close(mean, arr(ref["encoder_mean"]), "encoder mean")
    close(std, arr(ref["encoder_std"]), "encoder std")


def test_decoders_state_prior_and_value_match_rust(bundle, ref):
    s, z = arr(ref["s"]), arr(ref["z"])
    close(bundle.policy(s, z)[0], arr(ref["policy_mean"]), "policy mean")
    close(bundle.policy(s, z)[1], arr(ref["policy_std"]), "policy std")
    close(bundle.predict_future(s, z)[0], arr(ref["state_decoder_mean"]), "state decoder")
    close(bundle.state_prior(s)[0], arr(ref["state_prior_mean"]), "state prior")
    close(bundle.value(s), arr(ref["value"]), "value")


def test_a_wrong_weight_is_detected(ref):
    bundle = Bundle(FIXTURE)
    s, z = arr(ref["s"]), arr(ref["z"])
    bundle.skill["policy.trunk.fc0.weight"] = bundle.skill["policy.trunk.fc0.weight"] + 1e-2
    with pytest.raises(AssertionError):
        close(bundle.policy(s, z)[0], arr(ref["policy_mean"]), "policy mean")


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


def test_a_value_on_some_columns_reads_only_them(ref):
    """``models.value.inputs``: V's first layer sees only the named columns, in their order."""
    full, part = Bundle(FIXTURE), Bundle(FIXTURE)
    s = arr(ref["s"])
    cols = [s.shape[-1] - 1, 0]
    w = full.value_p["state_enc.fc0.weight"]
    keep = np.zeros_like(w)
    keep[:, cols] = w[:, cols]
    full.value_p["state_enc.fc0.weight"] = keep  # the same V with every other column's weight zero
    part.value_cfg = dict(part.value_cfg, inputs=cols)
    part.value_p["state_enc.fc0.weight"] = w[:, cols]
    close(part.value(s), full.value(s), "value on columns")
    moved = s.copy()
    moved[..., 1:-1] += 3.0
    close(part.value(moved), part.value(s), "other columns")
