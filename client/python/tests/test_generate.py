import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from diar_sim.generate import generate
from diar_sim.mazes import get_maze

N, CHUNK = 3000, 1000
KEYS = {
    "observations": ((N, 4), np.float32),
    "actions": ((N, 2), np.float32),
    "rewards": ((N,), np.float32),
    "terminals": ((N,), np.bool_),
    "timeouts": ((N,), np.bool_),
    "infos/goal": ((N, 2), np.float32),
    "infos/qpos": ((N, 2), np.float32),
    "infos/qvel": ((N, 2), np.float32),
}


def sha(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def load(path):
    with h5py.File(path, "r") as f:
        data = {k: f[k][:] for k in KEYS}
        attrs = {k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in f.attrs.items()}
    return data, attrs


@pytest.fixture(scope="module")
def umaze(tmp_path_factory):
    out = tmp_path_factory.mktemp("gen") / "umaze.hdf5"
    res = generate(out, maze="umaze", steps=N, seed=0, chunk_size=CHUNK, progress=False)
    assert res["complete"]
    return out


def test_keys_dtypes_shapes_attrs(umaze):
    assert not Path(str(umaze) + ".parts").exists()
    with h5py.File(umaze, "r") as f:
        for k, (shape, dtype) in KEYS.items():
            assert f[k].shape == shape, k
            assert f[k].dtype == dtype, k
        a = f.attrs
        assert a["env_id"] == "maze2d-umaze-v1"
        assert json.loads(a["maze_map"]) == get_maze("umaze").maze_map()
        np.testing.assert_allclose(a["eval_goal"], [-0.8, 0.8])
        assert a["reward_threshold"] == 0.5
        assert a["action_noise_std"] == 0.5
        assert a["seed"] == 0
        assert a["generator_version"]
        assert "PointMaze" in a["frame"]
        assert a["num_steps"] == N and a["max_episode_steps"] == 300


def test_terminals_timeouts_and_goals(umaze):
    d, a = load(umaze)
    assert not d["terminals"].any()
    goal_changes = np.any(d["infos/goal"][1:] != d["infos/goal"][:-1], axis=1)
    np.testing.assert_array_equal(d["timeouts"][:-1], goal_changes)
    assert d["timeouts"].sum() >= 10
    # segments never exceed the D4RL timeout (ts >= 300 -> switch, so at most 301 rows)
    ends = np.flatnonzero(d["timeouts"])
    assert np.diff(np.concatenate([[-1], ends])).max() <= 301
    # navigation goals are D4RL points of free cells + U(-0.1, 0.1)
    spec = get_maze("umaze")
    pts = spec.d4rl_to_xy(np.array(spec.free_cells, dtype=float))
    dmin = np.abs(d["infos/goal"][:, None, :] - pts[None]).max(axis=2).min(axis=1)
    assert dmin.max() <= 0.1 + 1e-6
    np.testing.assert_array_equal(d["infos/qpos"], d["observations"][:, :2])
    np.testing.assert_array_equal(d["infos/qvel"], d["observations"][:, 2:])
    assert np.all(np.abs(d["actions"]) <= 1.0)
    assert a["goals_reached"] >= 0.95 * (a["goals_set"] - 1)
    assert a["goals_set"] == d["timeouts"].sum() + 1


def test_reward_relabelling_pre_step(umaze):
    d, a = load(umaze)
    goal = np.array([-0.8, 0.8])
    dist = np.linalg.norm(d["observations"][:, :2].astype(np.float64) - goal, axis=1)
    np.testing.assert_array_equal(d["rewards"], (dist <= 0.5).astype(np.float32))
    assert set(np.unique(d["rewards"])) <= {0.0, 1.0}
    assert d["rewards"].sum() > 0
    # the post-step convention gives a different labelling (observations[t+1] is the next state)
    post = (dist[1:] <= 0.5).astype(np.float32)
    assert np.any(post != d["rewards"][:-1])


def test_observations_are_continuous(umaze):
    d, _ = load(umaze)
    o = d["observations"].astype(np.float64)
    # x_{t+1} = x_t + 0.01 * v_{t+1} (Euler), no repeated states at goal switches
    step = o[1:, :2] - o[:-1, :2]
    assert np.abs(step - 0.01 * o[1:, 2:]).max() < 1e-5
    assert np.all(np.any(o[1:] != o[:-1], axis=1))


def test_determinism(umaze, tmp_path):
    out = tmp_path / "again.hdf5"
    generate(out, maze="umaze", steps=N, seed=0, chunk_size=CHUNK, progress=False)
    assert sha(out) == sha(umaze)
    other = tmp_path / "seed1.hdf5"
    generate(other, maze="umaze", steps=N, seed=1, chunk_size=CHUNK, progress=False)
    assert not np.array_equal(load(other)[0]["observations"], load(umaze)[0]["observations"])


def test_resume_identical(umaze, tmp_path):
    out = tmp_path / "resumed.hdf5"
    parts = Path(str(out) + ".parts")
    res = generate(out, maze="umaze", steps=N, seed=0, chunk_size=CHUNK, progress=False, stop_after_chunks=1)
    assert not res["complete"] and res["t"] == CHUNK
    assert not out.exists() and (parts / "chunk_000000.npz").exists()
    (parts / "chunk_000001.npz.tmp").write_bytes(b"half-written chunk from a killed run")
    res = generate(out, maze="umaze", steps=N, seed=0, chunk_size=CHUNK, progress=False, stop_after_chunks=1)
    assert res["resumed_from"] == CHUNK and res["t"] == 2 * CHUNK
    res = generate(out, maze="umaze", steps=N, seed=0, chunk_size=CHUNK, progress=False)
    assert res["complete"] and res["resumed_from"] == 2 * CHUNK
    assert not parts.exists()
    assert sha(out) == sha(umaze)
    # rerunning a finished command does nothing
    res = generate(out, maze="umaze", steps=N, seed=0, chunk_size=CHUNK, progress=False)
    assert res["complete"] and res["resumed_from"] == N
    with pytest.raises(FileExistsError):
        generate(out, maze="umaze", steps=N, seed=1, chunk_size=CHUNK, progress=False)
    # a partial run with other settings is refused, not silently mixed in
    generate(tmp_path / "x.hdf5", maze="umaze", steps=N, seed=0, chunk_size=CHUNK, progress=False,
             stop_after_chunks=1)
    with pytest.raises(RuntimeError):
        generate(tmp_path / "x.hdf5", maze="umaze", steps=N, seed=3, chunk_size=CHUNK, progress=False)


def test_cli_killed_and_resumed(tmp_path):
    """SIGKILL the real CLI after its first chunk, rerun the same command, compare with a clean run."""
    cmd = [sys.executable, "-m", "diar_sim.cli", "generate", "--maze", "medium", "--steps", "40000", "--seed", "7",
           "--chunk-size", "10000", "--no-progress"]
    killed = tmp_path / "killed.hdf5"
    proc = subprocess.Popen(cmd + ["--out", str(killed)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    first = Path(str(killed) + ".parts") / "chunk_000000.npz"
    deadline = time.time() + 60
    while not first.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    assert first.exists()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    if killed.exists():  # finished before the kill landed: nothing to resume, still a valid check
        pytest.skip("generation finished before it could be killed")
    out = subprocess.run(cmd + ["--out", str(killed)], capture_output=True, text=True, check=True)
    assert "resuming" in out.stdout
    clean = tmp_path / "clean.hdf5"
    generate(clean, maze="medium", steps=40000, seed=7, chunk_size=10000, progress=False)
    assert sha(killed) == sha(clean)
