"""Resumable generation of D4RL-style kitchen-*-v0 datasets from scripted demonstrations.

D4RL's recipe (fact sheet ``antmaze_kitchen.md`` §2.4) replays human teleoperation logs; those
logs cannot be fetched on this project's machines, so the demonstrations here are scripted
(:mod:`.skills`: task-space motions from MuJoCo Jacobians, every demonstration with its own
offsets, speed and action noise), composed the way D4RL composes its files:

* ``kitchen-complete``: every demonstration does the four targets, in D4RL's folder order
  (microwave, kettle, light switch, slide cabinet); 19 demonstrations by default (D4RL's
  folder holds 19).
* ``kitchen-partial`` and ``kitchen-mixed``: **the same** demonstrations (one pool, seeded the
  same), each a four-subtask sequence drawn from :data:`POOL_SEQUENCES`, relabelled for each
  file's targets. The pool holds the complete sequence (partial has some full solutions) and no
  sequence whose set is mixed's four targets (mixed has none), as D4RL's registration says.
  600 demonstrations by default (Minari's replay of D4RL's logs has 621).

Rows: ``observations[t]`` (60) the pre-step observation with obs[30:] overwritten by the file's
target goal vector (D4RL's script does this); ``actions[t]`` the applied action; ``rewards[t]``
the number of the file's targets satisfied (within 0.3) in the post-step noisy observation
(D4RL relabels with ``REMOVE_TASKS_WHEN_COMPLETE=False``: Markovian, it can repeat and fall);
``terminals[t]`` True at each demonstration's last step; ``timeouts`` all False;
``infos/demo[t]`` the demonstration's index.

Seeds: demonstration ``i`` draws everything from ``default_rng([seed, i, crc32(pool)])``, so
demonstrations are independent and a resumed run writes the same bytes. Resumability:
demonstrations in chunks of ``chunk_demos``, each saved to ``<out>.parts/chunk_NNNN.npz``
(temporary name + rename) with its rows' rewards already labelled; an existing chunk is not
recomputed. The HDF5 file is written (temporary file + rename) once every chunk exists.
"""

from __future__ import annotations

import json
import os
import shutil
import time
import zlib
from pathlib import Path

import h5py
import numpy as np

from . import model as km
from .demos import run_demo
from .tasks import KitchenTask, get_task

#: The pool's sequences (D4RL's demonstration folders that avoid the hinge cabinet, which our
#: skills do not do, plus one of ours); none is mixed's target set.
POOL_SEQUENCES: tuple[tuple[str, ...], ...] = (
    ("microwave", "kettle", "light switch", "slide cabinet"),
    ("kettle", "bottom burner", "light switch", "slide cabinet"),
    ("kettle", "top burner", "bottom burner", "slide cabinet"),
    ("microwave", "kettle", "top burner", "light switch"),
    ("microwave", "kettle", "bottom burner", "slide cabinet"),
    ("microwave", "bottom burner", "top burner", "slide cabinet"),
    ("microwave", "bottom burner", "light switch", "slide cabinet"),
)
DEFAULT_DEMOS = {"complete": 19, "pool": 600}
ACTION_NOISE = 0.05
#: Part of a file's identity: a file or a partial run made by other skills is not taken for this
#: one. 2: the microwave let go at a door angle, the kettle pushed off centre (the skills of 1
#: made other demonstrations from the same seeds).
FORMAT = "diar-kitchen-2"


def demo_sequence(task: KitchenTask, rng: np.random.Generator) -> tuple[str, ...]:
    if task.data == "complete":
        return task.targets
    return POOL_SEQUENCES[int(rng.integers(len(POOL_SEQUENCES)))]


def demo_rng(seed: int, index: int, pool: str) -> np.random.Generator:
    return np.random.default_rng([seed, index, zlib.crc32(pool.encode())])


def relabel(next_observations: np.ndarray, targets) -> np.ndarray:
    """(T,) float32: how many of ``targets`` the post-step observations satisfy."""
    return np.array([len(km.completed(o, targets)) for o in next_observations], dtype=np.float32)


def _chunk(task: KitchenTask, seed: int, first: int, count: int, noise: float) -> dict:
    obs, rewards, act, demo, seqs, reached, done = [], [], [], [], [], [], []
    for i in range(first, first + count):
        rng = demo_rng(seed, i, task.data)
        d = run_demo(demo_sequence(task, rng), rng, action_noise=noise)
        obs.append(d.observations)
        rewards.append(relabel(d.next_observations, task.targets))
        act.append(d.actions)
        demo.append(np.full(len(d), i, dtype=np.int32))
        seqs.append("|".join(d.sequence))
        reached.append(d.skill_reached)
        done.append("|".join(d.completed))
    return {"observations": np.concatenate(obs), "rewards": np.concatenate(rewards),
            "actions": np.concatenate(act), "demo": np.concatenate(demo), "sequences": np.array(seqs),
            "reached": np.array(reached, dtype=bool), "completed": np.array(done)}


def _save_npz(path: Path, arrays: dict) -> None:
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def dataset_stats(task: KitchenTask, chunks: list[dict]) -> dict:
    """Per element: how often its skill reached the threshold; demonstrations that end with all
    four targets done (sim state); rows; steps per demonstration."""
    per: dict[str, list[bool]] = {}
    full = 0
    lengths = []
    for c in chunks:
        for seq, reached, done, in zip(c["sequences"], c["reached"], c["completed"]):
            for e, r in zip(str(seq).split("|"), reached):
                per.setdefault(e, []).append(bool(r))
            full += set(task.targets) <= set(str(done).split("|"))
        lengths += np.bincount(c["demo"] - c["demo"].min()).tolist()
    n = sum(len(c["sequences"]) for c in chunks)
    return {"demos": n, "rows": int(sum(lengths)), "steps_per_demo_p50": float(np.median(lengths)),
            "steps_per_demo_max": int(max(lengths)),
            "skill_success": {e: round(float(np.mean(v)), 3) for e, v in sorted(per.items())},
            "demos_with_all_targets": int(full)}


def generate_kitchen(out, env: str, demos: int | None = None, seed: int = 0, noise: float = ACTION_NOISE,
                     chunk_demos: int = 20, progress: bool = True, force: bool = False,
                     stop_after_chunks: int | None = None) -> dict:
    """Writes (or resumes) ``out``: the task's dataset. Returns its stats (``complete`` False when
    stopped early by ``stop_after_chunks``)."""
    task = get_task(env)
    n = DEFAULT_DEMOS[task.data] if demos is None else int(demos)
    if n <= 0:
        raise ValueError("demos must be positive")
    out = Path(out)
    parts = Path(f"{out}.parts")
    ident = {"format": FORMAT, "env": task.d4rl_env_id, "demos": n, "seed": seed, "noise": noise, "chunk_demos": chunk_demos}
    if force:
        shutil.rmtree(parts, ignore_errors=True)
        out.unlink(missing_ok=True)
    if out.exists():
        with h5py.File(out, "r") as f:
            if json.loads(f.attrs.get("generator", "{}")) == ident:
                return {"complete": True, **json.loads(f.attrs["stats"])}
        raise SystemExit(f"{out} exists with other settings; pass --force to replace it")
    parts.mkdir(parents=True, exist_ok=True)
    manifest = parts / "manifest.json"
    if manifest.exists() and json.loads(manifest.read_text()) != ident:
        raise SystemExit(f"{parts} holds a run with other settings; pass --force to start over")
    manifest.write_text(json.dumps(ident))
    nchunks = (n + chunk_demos - 1) // chunk_demos
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, desc=task.d4rl_env_id, unit="demo")
    t0, made = time.perf_counter(), 0
    for c in range(nchunks):
        path = parts / f"chunk_{c:04d}.npz"
        first, count = c * chunk_demos, min(chunk_demos, n - c * chunk_demos)
        if not path.exists():
            if stop_after_chunks is not None and made >= stop_after_chunks:
                if bar:
                    bar.close()
                return {"complete": False, "demos_done": first}
            _save_npz(path, _chunk(task, seed, first, count, noise))
            made += 1
        if bar:
            bar.update(count)
    if bar:
        bar.close()
    chunks = [dict(np.load(parts / f"chunk_{c:04d}.npz")) for c in range(nchunks)]
    stats = dataset_stats(task, chunks)
    stats["seconds_this_run"] = round(time.perf_counter() - t0, 1)
    _write(out, task, chunks, ident, stats)
    shutil.rmtree(parts, ignore_errors=True)
    return {"complete": True, **stats}


def _write(out: Path, task: KitchenTask, chunks: list[dict], ident: dict, stats: dict) -> None:
    obs = np.concatenate([c["observations"] for c in chunks]).astype(np.float32)
    obs[:, km.N_STATE:] = km.goal_vector(task.targets)
    demo = np.concatenate([c["demo"] for c in chunks])
    terminals = np.zeros(len(demo), dtype=bool)
    terminals[:-1] = demo[1:] != demo[:-1]
    terminals[-1] = True
    tmp = out.with_name(out.name + ".tmp")
    with h5py.File(tmp, "w") as f:
        f.create_dataset("observations", data=obs)
        f.create_dataset("actions", data=np.concatenate([c["actions"] for c in chunks]).astype(np.float32))
        f.create_dataset("rewards", data=np.concatenate([c["rewards"] for c in chunks]))
        f.create_dataset("terminals", data=terminals)
        f.create_dataset("timeouts", data=np.zeros(len(demo), dtype=bool))
        f.create_dataset("infos/demo", data=demo)
        f.attrs["env_id"] = task.d4rl_env_id
        f.attrs["targets"] = json.dumps(list(task.targets))
        f.attrs["generator"] = json.dumps(ident)
        f.attrs["stats"] = json.dumps(stats)
        f.attrs["source"] = ("scripted demonstrations (diar_sim.kitchen.skills), not D4RL's human teleoperation "
                             "logs; composed and relabelled as D4RL's generate_kitchen_datasets.py")
    os.replace(tmp, out)
