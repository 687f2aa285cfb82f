"""Running the Rust ``diar`` CLI (``cargo build --release --features cli --bin diar``) from Python.

The binary is the first of: an explicit path (a script's ``--diar-bin``), ``$DIAR_BIN``, ``diar``
on ``PATH``, and ``target/release/diar`` of the source checkout this package sits in.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

#: The repository root when this package runs from a source checkout (``pip install -e``).
CHECKOUT = Path(__file__).resolve().parents[4]

BUILD_HINT = "build it with `cargo build --release --features cli --bin diar`, or pass its path (--diar-bin / $DIAR_BIN)"


def find_diar_bin(explicit: str | os.PathLike | None = None) -> Path:
    """The ``diar`` executable (see the module doc); raises ``FileNotFoundError`` if none exists."""
    if explicit:
        path = Path(explicit)
        if not path.is_file():
            raise FileNotFoundError(f"diar binary {path} does not exist ({BUILD_HINT})")
        return path
    for candidate in (os.environ.get("DIAR_BIN"), shutil.which("diar"),
                      CHECKOUT / "target" / "release" / "diar" if (CHECKOUT / "Cargo.toml").is_file() else None):
        if candidate and Path(candidate).is_file():
            return Path(candidate)
    raise FileNotFoundError(f"no diar binary found ({BUILD_HINT})")


def run_diar(args: list[str], diar_bin: str | os.PathLike | None = None, timeout: float = 600.0) -> str:
    """Runs ``diar ARGS...`` and returns its stdout; raises ``RuntimeError`` with its stderr when it
    exits non-zero."""
    cmd = [str(find_diar_bin(diar_bin)), *args]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited with {p.returncode}: {p.stderr.strip()}")
    return p.stdout

