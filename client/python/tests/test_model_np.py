"""The numpy re-implementation of the bundle networks matches the Rust outputs committed in
tests/fixtures/bundles/tiny-parity (which a Rust test keeps in step with the Rust code)."""
import json
from pathlib import Path

import numpy as np
import pytest

from diar_sim.model_np import Bundle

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


def test_decoders_prior_and_value_match_rust(bundle, ref):
    s, z = arr(ref["s"]), arr(ref["z"])
    close(bundle.policy(s, z)[0], arr(ref["policy_mean"]), "policy mean")
    close(bundle.policy(s, z)[1], arr(ref["policy_std"]), "policy std")
    close(bundle.predict_future(s, z)[0], arr(ref["state_decoder_mean"]), "state decoder")
    close(bundle.prior(s)[0], arr(ref["prior_mean"]), "prior")
    close(bundle.value(s), arr(ref["value"]), "value")


def test_a_wrong_weight_is_detected(ref):
    bundle = Bundle(FIXTURE)
    s, z = arr(ref["s"]), arr(ref["z"])
    bundle.skill["policy.trunk.fc0.weight"] = bundle.skill["policy.trunk.fc0.weight"] + 1e-2
    with pytest.raises(AssertionError):
        close(bundle.policy(s, z)[0], arr(ref["policy_mean"]), "policy mean")
