"""The PyTorch mirrors (diar_sim.torch_models): configs come from the Rust CLI's JSON, never from
numbers written in Python; the networks match the shipped bundle's parameters. The config tests
need no torch; the network tests skip without it (torch is not a dependency of diar-sim)."""

import argparse
import json
import sys
from pathlib import Path

import pytest

from diar_sim.torch_models.config import add_config_args, configs_from_args, load_config_json, preset_config, set_dims

CPU_JSON = Path(__file__).resolve().parent / "fixtures" / "train_config_cpu.json"
BUNDLE = Path(__file__).resolve().parents[3] / "models" / "maze2d-umaze"


def _args(*argv):
    ap = argparse.ArgumentParser()
    add_config_args(ap, presets="cpu")
    return ap.parse_args(list(argv))


def _fake_diar(tmp_path, body: str) -> Path:
    """A stand-in for the Rust `diar` binary: `diar config --preset P` prints ``body``."""
    fake = tmp_path / "diar"
    fake.write_text(f"#!{sys.executable}\nimport sys\nassert sys.argv[1:3] == ['config', '--preset'], sys.argv\n"
                    f"print({body!r})\n")
    fake.chmod(0o755)
    return fake


def test_set_dims_fills_every_network_like_the_rust_set_dims():
    cfg = set_dims(load_config_json(CPU_JSON), obs_dim=29, act_dim=8)
    m = cfg["models"]
    assert (m["skill"]["obs_dim"], m["skill"]["act_dim"], m["skill"]["horizon"]) == (29, 8, cfg["data"]["horizon"])
    assert {m[n]["obs_dim"] for n in ("aux_denoiser", "denoiser", "q", "value")} == {29}
    assert {m[n]["latent_dim"] for n in ("aux_denoiser", "denoiser", "q")} == {m["skill"]["latent_dim"]}
    assert load_config_json(CPU_JSON)["models"]["skill"]["obs_dim"] == 4  # the file's dict is not changed


def test_configs_come_from_the_json_file_or_from_diar_config(tmp_path):
    [(label, cfg)] = configs_from_args(_args("--config-json", str(CPU_JSON)))
    assert label == "train_config_cpu" and cfg == set_dims(load_config_json(CPU_JSON), 4, 2)
    run = tmp_path / "umaze-run"
    run.mkdir()
    (run / "train_config.json").write_text(CPU_JSON.read_text())
    assert configs_from_args(_args("--config-json", str(run / "train_config.json")))[0][0] == "umaze-run"
    fake = _fake_diar(tmp_path, CPU_JSON.read_text())
    pairs = configs_from_args(_args("--diar-bin", str(fake), "--presets", "cpu,paper"))
    assert [p for p, _ in pairs] == ["cpu", "paper"] and pairs[0][1] == cfg


def test_a_diar_that_prints_toml_is_refused(tmp_path):
    fake = _fake_diar(tmp_path, 'name = "diar"\nseed = 0\n')
    with pytest.raises(RuntimeError, match="did not print JSON"):
        preset_config("cpu", str(fake))
    with pytest.raises(SystemExit, match="--config-json"):
        configs_from_args(_args("--diar-bin", str(tmp_path / "no-such-diar")))


def test_networks_match_the_bundle_and_every_stage_steps():
    torch = pytest.importorskip("torch", reason="torch is not installed (not a dependency of diar-sim)")
    from diar_sim.torch_models.networks import Denoiser, SkillModel, TwinQ, ValueNet
    from diar_sim.torch_models.safetensors import read_safetensors
    from diar_sim.torch_models.stages import DiffusionStage, QvStage, VaeStage

    cfg = set_dims(load_config_json(CPU_JSON), 4, 2)
    m = cfg["models"]
    for net, name in ((SkillModel(m["skill"]), "skill"), (Denoiser(m["denoiser"]), "denoiser"),
                      (TwinQ(m["q"]), "q"), (ValueNet(m["value"]), "value")):
        weights = read_safetensors(BUNDLE / f"{name}.safetensors", with_data=True)
        assert {k: tuple(v.shape) for k, v in net.state_dict().items()} == {k: tuple(v.shape) for k, v in weights.items()}
        net.load_state_dict(weights, strict=True)
    den = Denoiser(m["denoiser"]).eval()
    z, s = torch.randn(5, m["denoiser"]["latent_dim"]), torch.randn(1, m["denoiser"]["obs_dim"])
    with torch.no_grad():  # the grouped form equals the row-wise one with the state repeated
        torch.testing.assert_close(den(z, torch.full((1,), 7.0), s), den(z, torch.full((5,), 7.0), s.expand(5, -1)))
    torch.manual_seed(0)
    for stage in (VaeStage(cfg, "loop", n_segments=64), DiffusionStage(cfg, n_encoded=256),
                  QvStage(cfg, pool_states=16, buffer=512)):
        assert torch.isfinite(torch.tensor(stage.step()))


def test_the_json_fixture_is_the_cpu_preset_the_bundle_was_trained_with():
    """The fixture stands in for `diar config --preset cpu`; the shipped bundle records the config
    it was trained with (the cpu preset), so every key both have must agree (name aside)."""
    fixture = load_config_json(CPU_JSON)
    trained = json.loads((BUNDLE / "manifest.json").read_text())["provenance"]["training"]["config"]
    # The shipped bundle was trained before the auxiliary denoiser got its name (format 1).
    trained["models"]["aux_denoiser"] = trained["models"].pop("prior")
    trained["models"]["aux_denoiser_steps"] = trained["models"].pop("prior_steps")
    trained["vae"]["aux_detach_z"] = trained["vae"].pop("prior_detach_z")

    def common(a, b, path=""):
        for k in set(a) & set(b):
            if isinstance(a[k], dict):
                yield from common(a[k], b[k], f"{path}{k}.")
            elif path + k != "name":
                yield path + k, a[k], b[k]

    assert [(k, x, y) for k, x, y in common(fixture, trained) if x != y] == []
