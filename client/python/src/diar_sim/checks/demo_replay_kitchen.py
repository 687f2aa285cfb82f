"""``demo-replay`` on kitchen datasets: can the decoder policy redo a demonstration from its
own latents?

The kitchen observation has no velocities, so an env cannot be put at a dataset state; instead
each demonstration is redone from D4RL's reset, closed loop, in the evaluation env of the file's
targets (280 steps, tasks paid once, termination). Every H steps the policy gets a latent:

* ``encoder``: the encoder's mean of the demonstration's own window k (rows kH .. kH + H - 1,
  the last window repeated once the demonstration runs out): the skills the data did, in order;
* ``state_prior``: the VAE's state prior's mean at the current state (no diffusion, no Q).

π(a | s, z) acts with its mean. If ``encoder`` redoes the demonstrations' tasks, stage 1 is
sound and the gap is in choosing latents (stage 2/3); if it does not, the decoder's closed-loop
imitation limits every planner on top of it."""

from __future__ import annotations

import json

import h5py
import numpy as np

from ..kitchen.env import KitchenEnv
from ..kitchen.model import MAX_EPISODE_STEPS
from ..model_np import Bundle
from .segments import dataset_windows


def _episode(b: Bundle, env: KitchenEnv, seed: int, latent_for) -> tuple[list[str], int]:
    s, _ = env.reset(seed=seed)
    info = {"completed": []}
    t, k = 0, 0
    while t < MAX_EPISODE_STEPS:
        z = latent_for(k, s)
        for _ in range(b.horizon):
            a = b.env_action(b.policy(b.normalize(s), z)[0])
            s, _, done, _, info = env.step(a)
            t += 1
            if done or t >= MAX_EPISODE_STEPS:
                return list(info["completed"]), t
        k += 1
    return list(info["completed"]), t


def demo_replay_kitchen(bundle: str, dataset: str, demos: int = 10, seed: int = 0) -> dict:
    b = Bundle(bundle)
    with h5py.File(dataset, "r") as f:
        obs = f["observations"][:].astype(np.float64)
        act = f["actions"][:].astype(np.float64)
        demo = f["infos/demo"][:]
        targets = tuple(json.loads(f.attrs["targets"]))
        env_id = str(f.attrs["env_id"])
    if obs.shape[1] != len(b.obs_mean) or act.shape[1] != len(b.act_mean):
        raise SystemExit(f"the bundle takes {len(b.obs_mean)}-dim observations and {len(b.act_mean)}-dim actions; "
                         f"{dataset} has {obs.shape[1]} and {act.shape[1]}")
    h = b.horizon
    ids = np.unique(demo)[:demos]
    out = {"encoder": [], "state_prior": []}
    for i, d in enumerate(ids):
        rows = np.flatnonzero(demo == d)

        def from_encoder(k, s, rows=rows):
            lo = rows[0] + min(k * h, len(rows) - h)
            return b.encode(*dataset_windows(b, obs, act, [lo]))[0][0]

        def from_prior(k, s):
            return b.state_prior(b.normalize(s))[0]

        for kind, fn in (("encoder", from_encoder), ("state_prior", from_prior)):
            done, steps = _episode(b, KitchenEnv(tasks=targets), seed + i, fn)
            out[kind].append({"demo": int(d), "completed": done, "steps": steps})
    summary = {kind: {"tasks_completed_mean": float(np.mean([len(e["completed"]) for e in eps])),
                      "score": float(25 * np.mean([len(e["completed"]) for e in eps])),
                      "per_task": {t: float(np.mean([t in e["completed"] for e in eps])) for t in targets}}
               for kind, eps in out.items()}
    return {"env_id": env_id, "targets": list(targets), "demos": int(len(ids)), "horizon": h,
            "summary": summary, "episodes": out}
