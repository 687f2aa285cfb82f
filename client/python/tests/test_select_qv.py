"""scripts/select_qv.py: stage-3 runs ranked by held-out TD, and refused when not comparable."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[3] / "scripts" / "select_qv.py"


def _module():
    spec = importlib.util.spec_from_file_location("select_qv", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _run(root: Path, name: str, seed: int, val_td: float, dataset: str = "kitchen-mixed-v0", skill: bytes = b"skill") -> Path:
    run = root / name
    (run / "weights").mkdir(parents=True)
    (run / "bundle").mkdir()
    (run / "weights" / "skill.safetensors").write_bytes(skill)
    (run / "weights" / "denoiser.safetensors").write_bytes(b"denoiser")
    (run / "summary.json").write_text(json.dumps({"qv": {"final_val_td": val_td, "final_td_abs_ema": val_td / 2, "final_v_mean_ema": 100.0}}))
    (run / "train_config.json").write_text(json.dumps({"seed": seed}))
    (run / "bundle" / "manifest.json").write_text(json.dumps({"dataset": {"name": dataset}}))
    return run


def test_the_lowest_held_out_td_is_picked_and_printed(tmp_path, capsys):
    mod = _module()
    runs = [_run(tmp_path, "a", 0, 10.5), _run(tmp_path, "b", 1, 7.0), _run(tmp_path, "c", 2, 9.9)]
    table = mod.rows(runs)
    assert [r["seed"] for r in table] == [1, 2, 0]
    assert mod.main([str(r) for r in runs]) == 0
    out = capsys.readouterr().out
    assert out.strip().splitlines()[-1] == f"pick: {runs[1]} (lowest held-out TD, 7.00)"


def test_runs_on_other_stages_or_other_rewards_are_refused(tmp_path):
    mod = _module()
    base = _run(tmp_path, "a", 0, 10.5)
    with pytest.raises(SystemExit, match="skill or denoiser differs"):
        mod.rows([base, _run(tmp_path, "b", 1, 7.0, skill=b"other")])
    with pytest.raises(SystemExit, match="not comparable"):
        mod.rows([base, _run(tmp_path, "c", 1, 7.0, dataset="kitchen-partial-v0")])
    unfinished = _run(tmp_path, "d", 3, 1.0)
    (unfinished / "summary.json").write_text(json.dumps({"vae": {}}))
    with pytest.raises(SystemExit, match="no finished stage 3"):
        mod.rows([base, unfinished])
