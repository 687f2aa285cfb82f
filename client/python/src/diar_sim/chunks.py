"""Resumable chunked dataset generation, shared by the maze2d (:mod:`diar_sim.generate`) and the
AntMaze (:mod:`diar_sim.antmaze.generate`) generators.

A run writes ``OUT.parts/``: ``manifest.json`` (the run's identity) and one ``chunk_KKKKKK.npz``
per ``chunk_size`` rows, each holding its rows and the generator's state after them (written
atomically). A killed run continues from its last complete chunk; the caller merges the chunks
into ``OUT`` and removes the parts. A generator here is any object with ``t`` (rows so far),
``run(n, bar) -> rows``, ``state() -> dict`` and ``restore(dict)``.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np


def write_atomic(path: Path, writer) -> None:
    """``writer(file)`` into ``path.tmp``, fsync, then rename over ``path``."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        writer(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def save_chunk(path: Path, rows: dict[str, np.ndarray], state_json: str) -> None:
    write_atomic(path, lambda f: np.savez(f, state_json=np.array(state_json), **rows))


def chunk_path(parts: Path, k: int) -> Path:
    return parts / f"chunk_{k:06d}.npz"


def finished_attrs(out: Path, parts: Path, force: bool, same: Callable[[dict], bool]) -> dict | None:
    """Removes ``parts`` and ``out`` when ``force``. When ``out`` is complete (it exists and no parts
    do), returns its HDF5 attributes if ``same(attrs)`` says they are this run's settings, and
    raises :class:`FileExistsError` otherwise; ``None`` when there is work to do."""
    if force:
        shutil.rmtree(parts, ignore_errors=True)
        if out.exists():
            out.unlink()
    if not out.exists() or parts.exists():
        return None
    import h5py

    with h5py.File(out, "r") as f:
        attrs = dict(f.attrs.items())
    if not same(attrs):
        raise FileExistsError(f"{out} exists with other settings; pass force=True / --force to overwrite")
    return attrs


def open_parts(parts: Path, manifest: dict) -> None:
    """Creates ``parts`` with ``manifest``, or checks that the parts there are this run's
    (:class:`RuntimeError` otherwise); removes half-written files."""
    parts.mkdir(parents=True, exist_ok=True)
    mpath = parts / "manifest.json"
    if mpath.exists():
        old = json.loads(mpath.read_text())
        if old != manifest:
            raise RuntimeError(f"{parts} belongs to another run ({old}); use --force to start over")
    else:
        write_atomic(mpath, lambda f: f.write(json.dumps(manifest, indent=1).encode()))
    for stray in parts.glob("*.tmp"):
        stray.unlink()


def run_chunks(g, out: Path, parts: Path, total: int, chunk_size: int, *, unit: str, desc: str, progress: bool,
               stop_after_chunks: int | None, stats: Callable[[], dict], log=sys.stdout) -> dict:
    """Restores ``g`` from the last chunk present in ``parts``, then generates and saves the rest
    (``total`` rows in chunks of ``chunk_size``; ``unit`` names a row in messages). Returns
    ``{"complete": False, "resumed_from", "t", **stats()}`` when ``stop_after_chunks`` cut the run
    short (a test hook), else ``{"complete": True, "resumed_from", "elapsed_s", "nchunks"}``:
    every chunk is present and the caller merges them."""
    nchunks = -(-total // chunk_size)
    done = 0
    while done < nchunks and chunk_path(parts, done).exists():
        done += 1
    if done:
        with np.load(chunk_path(parts, done - 1)) as z:
            st = json.loads(str(z["state_json"][()]))
        expected = min(done * chunk_size, total)
        if st["t"] != expected:
            raise RuntimeError(f"chunk {done - 1} ends at {unit} {st['t']}, expected {expected}")
        g.restore(st)
        print(f"resuming {out} at {unit} {g.t} ({done}/{nchunks} chunks present)", file=log)
    start_t = g.t

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=start_t, unit="step", unit_scale=True, mininterval=2.0,
                   desc=desc, file=sys.stderr, dynamic_ncols=True)
    t0 = time.perf_counter()
    written = 0
    try:
        for k in range(done, nchunks):
            rows = g.run(min(chunk_size, total - g.t), bar)
            state_json = json.dumps(g.state())
            save_chunk(chunk_path(parts, k), rows, state_json)
            # continue from the saved state itself, exactly as a resumed process would
            g.restore(json.loads(state_json))
            written += 1
            if stop_after_chunks is not None and written >= stop_after_chunks and k + 1 < nchunks:
                return {"complete": False, "resumed_from": start_t, "t": g.t, **stats()}
    finally:
        if bar is not None:
            bar.close()
    return {"complete": True, "resumed_from": start_t, "elapsed_s": time.perf_counter() - t0, "nchunks": nchunks}
