"""The resolved Rust ``TrainConfig`` for the PyTorch mirrors, as the Rust CLI prints it.

A config is the serde JSON of ``TrainConfig`` (src/train/config.rs): what
``diar config --preset P [--config FILE.toml]`` prints, and what a training run writes to
``RUN_DIR/train_config.json``. Nothing here knows a preset's numbers: they come from a JSON file
(``--config-json``) or from running ``diar config`` (``--diar-bin``, else the binary that
:func:`diar_sim.diar_cli.find_diar_bin` finds). This module does not need torch.
"""

from __future__ import annotations

import argparse
import copy
import json
from pathlib import Path

from ..diar_cli import run_diar


def set_dims(cfg: dict, obs_dim: int, act_dim: int) -> dict:
    """A copy of ``cfg`` with the dataset's dims filled into every network, as
    ``TrainConfig::set_dims`` does (and the skill horizon and latent widths made consistent)."""
    cfg = copy.deepcopy(cfg)
    m = cfg["models"]
    latent = m["skill"]["latent_dim"]
    m["skill"].update(obs_dim=obs_dim, act_dim=act_dim, horizon=cfg["data"]["horizon"])
    for net in ("aux_denoiser", "denoiser", "q"):
        m[net].update(obs_dim=obs_dim, latent_dim=latent)
    m["value"]["obs_dim"] = obs_dim
    return cfg


def load_config_json(path: str | Path) -> dict:
    """A ``TrainConfig`` JSON file (``diar config ... > FILE.json`` or a run's train_config.json)."""
    return json.loads(Path(path).read_text())


def preset_config(preset: str, diar_bin: str | None = None, config_toml: str | None = None) -> dict:
    """Runs ``diar config --preset PRESET [--config FILE.toml]`` and parses the JSON it prints."""
    args = ["config", "--preset", preset, *(["--config", config_toml] if config_toml else [])]
    out = run_diar(args, diar_bin)
    try:
        return json.loads(out)
    except json.JSONDecodeError as e:
        raise RuntimeError(f"`diar {' '.join(args)}` did not print JSON ({e}); this diar is too old "
                           "(it prints TOML): rebuild it, or pass --config-json") from None


def add_config_args(ap: argparse.ArgumentParser, presets: str) -> None:
    """The options every torch script takes to get its configs (see :func:`configs_from_args`)."""
    ap.add_argument("--config-json", action="append", default=[], metavar="FILE",
                    help="TrainConfig JSON (`diar config --preset P > FILE`, or a run's train_config.json); "
                         "repeatable; given, no diar binary is run")
    ap.add_argument("--diar-bin", default=None, help="the Rust `diar` binary to ask for --presets "
                    "(default: $DIAR_BIN, `diar` on PATH, target/release/diar of this checkout)")
    ap.add_argument("--presets", default=presets, help=f"comma list of presets for `diar config` (default {presets})")
    ap.add_argument("--config-toml", default=None, help="a TOML file `diar config --config` applies over each preset")
    ap.add_argument("--obs-dim", type=int, default=4, help="dataset observation width (maze2d: 4)")
    ap.add_argument("--act-dim", type=int, default=2, help="dataset action width (maze2d: 2)")


def configs_from_args(a: argparse.Namespace) -> list[tuple[str, dict]]:
    """(label, config) pairs: each --config-json file (labelled by its name, or its run
    directory's for a train_config.json), else each --presets entry from ``diar config``; the
    dataset dims filled in."""
    if a.config_json:
        pairs = [(_label(Path(p)), load_config_json(p)) for p in a.config_json]
    else:
        try:
            pairs = [(p, preset_config(p, a.diar_bin, a.config_toml)) for p in a.presets.split(",") if p]
        except (FileNotFoundError, RuntimeError) as e:
            raise SystemExit(f"{e}\n(or give the config as --config-json FILE)") from None
    if not pairs:
        raise SystemExit("no config: give --config-json FILE or --presets with a diar binary")
    return [(label, set_dims(cfg, a.obs_dim, a.act_dim)) for label, cfg in pairs]


def _label(path: Path) -> str:
    return path.resolve().parent.name if path.stem == "train_config" else path.stem
