"""Starts a real ``diar-server`` binary for the client tests (not a test module itself).

The binary is ``$DIAR_SERVER_BIN``, else ``target/release/diar-server`` under the repository
root. Its model directory is a temporary copy of ``tests/fixtures/bundles/tiny`` (or, if the
fixture is missing, a tiny bundle written by the ``write_random_bundle`` example when that is
built). Tests skip with a message when the binary, a bundle or grpcio is missing, and fail
instead when ``DIAR_REQUIRE_SERVER=1`` is set (CI sets it, so a missing binary cannot pass
silently): see :func:`missing` and :func:`need_module`.

One server is shared by every test module of the process (:func:`shared_server`), so no
conftest.py is needed; :func:`start_server` starts extra ones (e.g. with ``--auth-token``;
``models=`` shares one model directory between several, ``env=`` adds environment variables).
"""

from __future__ import annotations

import atexit
import importlib
import os
import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]
FIXTURE = REPO / "tests" / "fixtures" / "bundles" / "tiny"
WRITER = REPO / "target" / "release" / "examples" / "write_random_bundle"

#: Set to 1 to make every test that needs the server fail, not skip, when something is missing.
REQUIRE_ENV = "DIAR_REQUIRE_SERVER"


def missing(reason: str):
    """Skips the calling test (or module) for ``reason``; fails it when ``$DIAR_REQUIRE_SERVER``
    is ``1``. Never returns."""
    if os.environ.get(REQUIRE_ENV) == "1":
        pytest.fail(f"{reason} [{REQUIRE_ENV}=1: the server tests must run, not skip]", pytrace=False)
    pytest.skip(reason, allow_module_level=True)


def need_module(name: str, reason: str):
    """``pytest.importorskip`` that fails under ``DIAR_REQUIRE_SERVER=1`` (see :func:`missing`)."""
    try:
        return importlib.import_module(name)
    except ImportError:
        missing(reason)


def server_bin() -> Path:
    return Path(os.environ.get("DIAR_SERVER_BIN") or REPO / "target" / "release" / "diar-server")


def free_port() -> int:
    """A loopback TCP port that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _models_dir() -> Path:
    d = Path(tempfile.mkdtemp(prefix="diar-client-test-models-"))
    if (FIXTURE / "manifest.json").is_file():
        shutil.copytree(FIXTURE, d / "tiny")
    elif WRITER.is_file():
        subprocess.run([str(WRITER), str(d / "tiny"), "--tiny", "--name", "tiny", "--seed", "7"],
                       check=True, capture_output=True, timeout=60)
    else:
        shutil.rmtree(d, ignore_errors=True)
        missing(f"no test bundle: neither {FIXTURE} nor {WRITER} exists "
                "(cargo build --release -p diar-server --example write_random_bundle)")
    return d


class Server:
    def __init__(self, proc: subprocess.Popen, addr: str, models: Path, log: Path, owns_models: bool = True):
        self.proc, self.addr, self.models, self.log = proc, addr, models, log
        self.owns_models = owns_models

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        if self.owns_models:
            shutil.rmtree(self.models, ignore_errors=True)
        else:
            shutil.rmtree(self.log.parent, ignore_errors=True)


def models_dir() -> Path:
    """A fresh model directory holding the tiny test bundle (the caller removes it), for
    ``start_server(models=...)``."""
    return _models_dir()


def start_server(*extra_args: str, models: Path | None = None, env: dict[str, str] | None = None,
                 addr: str | None = None) -> Server:
    """Starts ``diar-server`` on a free loopback port and waits until it is SERVING.

    ``models``: serve this model directory (shared, not removed by :meth:`Server.stop`; the
    log goes to a directory of its own) instead of a fresh copy of the test bundle. ``env``:
    extra environment variables of the server process. ``addr``: listen there (a restart at the
    address of a killed server) instead of on a free port."""
    binary = server_bin()
    if not binary.is_file():
        missing(f"diar-server binary not found at {binary} "
                "(cargo build --release -p diar-server, or set DIAR_SERVER_BIN)")
    from diar_sim.client import DiarClient

    owns_models = models is None
    if owns_models:
        models = _models_dir()
        logdir = models
    else:
        logdir = Path(tempfile.mkdtemp(prefix="diar-client-test-log-"))
    last_err, fixed_addr = None, addr
    for _ in range(3):  # a port taken between free_port and bind: try another
        addr = fixed_addr or f"127.0.0.1:{free_port()}"
        log = logdir / "server.log"
        with open(log, "wb") as out:
            proc = subprocess.Popen(
                [str(binary), "--addr", addr, "--models", str(models), "--no-metrics", "--log", "warn", *extra_args],
                stdout=out, stderr=subprocess.STDOUT, env={**os.environ, "RUST_BACKTRACE": "1", **(env or {})},
            )
        client = DiarClient(addr, deadline=2.0, retries=0)
        try:
            end = time.monotonic() + 30
            while time.monotonic() < end:
                if proc.poll() is not None:
                    break
                try:
                    if client.health() == "SERVING":
                        return Server(proc, addr, models, log, owns_models)
                except Exception as e:  # noqa: BLE001 - still starting
                    last_err = e
                time.sleep(0.05)
        finally:
            client.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
        last_err = f"{last_err}; server log:\n{log.read_text(errors='replace')[-3000:]}"
    shutil.rmtree(models if owns_models else logdir, ignore_errors=True)
    raise RuntimeError(f"diar-server did not become SERVING: {last_err}")


_SHARED: Server | None = None


def shared_server() -> Server:
    """The process-wide test server (started on first use, stopped at exit)."""
    global _SHARED
    if _SHARED is None or _SHARED.proc.poll() is not None:
        _SHARED = start_server()
        atexit.register(_SHARED.stop)
    return _SHARED


def small_antmaze_file(tmp_path_factory, name: str, rows: int) -> Path:
    """A generated antmaze-umaze file of ``rows`` rows (seed 0, chunks of 1000: complete
    1001-step episodes with time-outs, then a cut-off one), in a fresh temp dir ``name``."""
    import io

    from diar_sim.antmaze.generate import generate_antmaze

    out = tmp_path_factory.mktemp(name) / "data.hdf5"  # the name says nothing: the map comes from env_id
    res = generate_antmaze(out, env="antmaze-umaze", num_samples=rows, seed=0, chunk_size=1000, progress=False,
                           log=io.StringIO())
    assert res["complete"]
    return out


def fixture_server(name: str):
    """A generator for a module fixture: ``diar-server`` over the maze2d tiny bundle and a copy
    of the committed fixture bundle ``tests/fixtures/bundles/<name>``; yields the server, then
    stops it and removes its models."""
    src = REPO / "tests" / "fixtures" / "bundles" / name
    if not (src / "manifest.json").is_file():
        missing(f"no {name} test bundle at {src}")
    models = models_dir()  # the maze2d "tiny" bundle too, for the refusal tests
    shutil.copytree(src, models / name)
    srv = start_server(models=models)
    try:
        yield srv
    finally:
        srv.stop()
        shutil.rmtree(models, ignore_errors=True)


def run_eval(srv, tmp_path, name: str, *args, env: str, model: str, ok: bool = True):
    """``python -m diar_sim.evaluate`` against ``srv`` (4 samples per plan, quiet, JSON to
    ``tmp_path/<name>.json``). ``ok``: assert success and return (result, stdout); else return the
    finished process."""
    import json
    import sys

    out = tmp_path / f"{name}.json"
    cmd = [sys.executable, "-m", "diar_sim.evaluate", "--server", srv.addr, "--env", env, "--model", model,
           "--out", str(out), "--quiet", "--num-samples", "4", *args]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    if not ok:
        return p
    assert p.returncode == 0, p.stdout + p.stderr
    return json.loads(out.read_text()), p.stdout
