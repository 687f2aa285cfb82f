"""Dataset segments for the checks: a D4RL-format HDF5 file's arrays and H-step windows, encoded
by a bundle's encoder (numpy, :mod:`diar_sim.model_np`).

maze2d files (:mod:`diar_sim.generate`) are one trajectory that is never reset: their
``timeouts`` only mark goal switches, so a window may span them. AntMaze files
(:mod:`diar_sim.antmaze.generate`) are episodes: after a ``timeouts`` row the ant is reset, and a
window must not span that."""

from __future__ import annotations

import numpy as np

from ..model_np import Bundle
from ..antmaze.tasks import is_antmaze_id


def _maze_from_attrs(f) -> str:
    """maze2d: ``umaze`` / ``medium`` / ``large``; AntMaze: the D4RL task id
    (``antmaze-umaze-v2``, :func:`diar_sim.antmaze.tasks.get_task`)."""
    env_id = f.attrs.get("env_id", "")
    if isinstance(env_id, bytes):
        env_id = env_id.decode()
    if is_antmaze_id(env_id):
        from ..antmaze.tasks import get_task

        try:
            return get_task(env_id).d4rl_env_id
        except ValueError as e:
            raise SystemExit(f"dataset attribute env_id={env_id!r}: {e}") from None
    for name in ("umaze", "medium", "large"):
        if name in env_id:
            return name
    raise SystemExit(f"cannot tell the maze from the dataset attribute env_id={env_id!r}")


def read_dataset(dataset: str):
    """(maze, observations (N, obs), actions (N, act), resets (N,) bool) of a D4RL-format HDF5
    file; ``maze`` as :func:`_maze_from_attrs`; ``resets[t]``: the simulator was reset after row
    t (AntMaze's ``timeouts``; none in maze2d, see the module doc)."""
    import h5py

    with h5py.File(dataset, "r") as f:
        maze = _maze_from_attrs(f)
        obs, act = f["observations"][:], f["actions"][:]
        resets = f["timeouts"][:].astype(bool) if is_antmaze_id(maze) else np.zeros(len(obs), bool)
    return maze, obs, act, resets


def read_episodes(dataset: str):
    """(observations (N, obs), actions (N, act), resets (N,) bool) of any of the project's D4RL-format
    files: kitchen files (``infos/demo``) end an episode where the next row belongs to another
    demonstration; maze2d and AntMaze files as :func:`read_dataset`."""
    import h5py

    with h5py.File(dataset, "r") as f:
        if "infos/demo" in f:
            obs, act, demo = f["observations"][:], f["actions"][:], f["infos/demo"][:]
            return obs, act, np.append(demo[1:] != demo[:-1], True)
    _, obs, act, resets = read_dataset(dataset)
    return obs, act, resets


def require_dims(b: Bundle, obs, act, what: str) -> None:
    """SystemExit unless the bundle takes ``obs``' and ``act``'s widths (``what`` names the data)."""
    if obs.shape[1] != len(b.obs_mean) or act.shape[1] != len(b.act_mean):
        raise SystemExit(f"the bundle takes {len(b.obs_mean)}-dim observations and {len(b.act_mean)}-dim actions; "
                         f"{what} has {obs.shape[1]} and {act.shape[1]}")


def dataset_windows(b: Bundle, obs, act, starts):
    """The H-step windows starting at ``starts``: normalised states (S, H, obs) and actions
    (S, H, act)."""
    h = b.horizon
    return (np.stack([b.normalize(obs[t : t + h]) for t in starts]),
            np.stack([act[t : t + h] for t in starts]).astype(np.float64))


def window_starts(n: int, h: int, segments: int, rng: np.random.Generator, resets) -> np.ndarray:
    """``segments`` starts t, uniform over those in [0, n - h - 1) whose window's rows t..t+H
    (states and s_{t+H}) lie in one episode: no reset after rows t..t+H-1. Drawn as
    ``rng.integers(0, n - h - 1, size=segments)``, windows that span a reset drawn again."""
    count = np.concatenate([[0], np.cumsum(resets, dtype=np.int64)])  # resets before row k

    def spans(t):
        return count[t + h] != count[t]

    if n - h - 1 <= 0 or spans(np.arange(n - h - 1)).all():
        raise SystemExit(f"no {h}-step window of the dataset ({n} rows) lies within one episode")
    starts = rng.integers(0, n - h - 1, size=segments)
    bad = spans(starts)
    while bad.any():
        starts[bad] = rng.integers(0, n - h - 1, size=int(bad.sum()))
        bad = spans(starts)
    return starts


def encoded_segments(b: Bundle, dataset: str, segments: int, seed: int):
    """``segments`` random H-step windows of the dataset within one episode each
    (:func:`window_starts`), encoded: (maze, observations, actions, window starts, normalised
    window states (S, H, obs), encoder mean and std (S, latent))."""
    h = b.horizon
    maze, obs, act, resets = read_dataset(dataset)
    require_dims(b, obs, act, f"{dataset} ({maze})")
    starts = window_starts(len(obs), h, segments, np.random.default_rng(seed), resets)
    s_seq, a_seq = dataset_windows(b, obs, act, starts)
    z, z_std = b.encode(s_seq, a_seq)
    return maze, obs, act, starts, s_seq, z, z_std
