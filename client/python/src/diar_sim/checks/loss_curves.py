"""``loss-curves``: the training loss plots, drawn by the Rust CLI's ``diar plot RUN_DIR``
(src/train/plot.rs: one panel per logged quantity of ``RUN_DIR/metrics/<stage>.jsonl``,
validation series joined to their training panel, written to ``RUN_DIR/plots/<stage>.png``).
Python only runs it and, with ``out_dir``, copies the PNGs out as ``loss_<stage>.png``."""

from __future__ import annotations

import shutil
from pathlib import Path

from ..diar_cli import run_diar


def loss_curves(run_dir: str, out_dir: str | None = None, diar_bin: str | None = None) -> dict:
    """Runs ``diar plot run_dir``; returns {stage: PNG path} (the copies in ``out_dir`` if given)."""
    written = {}
    for line in run_diar(["plot", str(run_dir)], diar_bin).splitlines():
        path, sep, _ = line.rpartition(": ")  # "RUN/plots/vae.png: 7 panels"
        if sep and path.endswith(".png"):
            written[Path(path).stem] = path
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        for stage, path in written.items():
            written[stage] = str(shutil.copyfile(path, out / f"loss_{stage}.png"))
    return written
