"""Dataset segments for the checks: a D4RL-format HDF5 file's arrays and H-step windows, encoded
by a bundle's encoder (numpy, :mod:`diar_sim.model_np`)."""

from __future__ import annotations

import numpy as np

from ..model_np import Bundle


def _maze_from_attrs(f) -> str:
    env_id = f.attrs.get("env_id", "")
    if isinstance(env_id, bytes):
        env_id = env_id.decode()
    for name in ("umaze", "medium", "large"):
        if name in env_id:
            return name
    raise SystemExit(f"cannot tell the maze from the dataset attribute env_id={env_id!r}")


def read_dataset(dataset: str):
    """(maze, observations (N, obs), actions (N, act)) of a D4RL-format HDF5 file."""
    import h5py

    with h5py.File(dataset, "r") as f:
        return _maze_from_attrs(f), f["observations"][:], f["actions"][:]


def dataset_windows(b: Bundle, obs, act, starts):
    """The H-step windows starting at ``starts``: normalised states (S, H, obs) and actions
    (S, H, act)."""
    h = b.horizon
    return (np.stack([b.normalize(obs[t : t + h]) for t in starts]),
            np.stack([act[t : t + h] for t in starts]).astype(np.float64))


def encoded_segments(b: Bundle, dataset: str, segments: int, seed: int):
    """``segments`` random H-step windows of the dataset, encoded: (maze, observations, actions,
    window starts, normalised window states (S, H, obs), encoder mean and std (S, latent))."""
    h = b.horizon
    maze, obs, act = read_dataset(dataset)
    rng = np.random.default_rng(seed)
    starts = rng.integers(0, len(obs) - h - 1, size=segments)
    s_seq, a_seq = dataset_windows(b, obs, act, starts)
    z, z_std = b.encode(s_seq, a_seq)
    return maze, obs, act, starts, s_seq, z, z_std
