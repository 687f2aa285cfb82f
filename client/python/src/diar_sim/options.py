"""Request building blocks of :mod:`diar_sim.client`: episode options, observations and the
names of the replan reasons."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from .proto import policy_pb2 as pb


#: ReplanReason enum value -> short name.
REPLAN_REASONS = {
    pb.REPLAN_REASON_NONE: "none",
    pb.REPLAN_REASON_START: "start",
    pb.REPLAN_REASON_HORIZON: "horizon",
    pb.REPLAN_REASON_REVALUATION: "revaluation",
}


def reason_name(reason: int) -> str:
    """``"none" | "start" | "horizon" | "revaluation"`` for a ``ReplanReason`` value."""
    return REPLAN_REASONS.get(reason, f"unknown({reason})")


_OPTION_FIELDS = {f.name for f in pb.EpisodeOptions.DESCRIPTOR.fields}


def make_options(options: pb.EpisodeOptions | Mapping[str, Any] | None = None, **kwargs) -> pb.EpisodeOptions:
    """An ``EpisodeOptions`` from a message, a dict and/or keyword arguments (``None`` values are
    left unset, so the server takes the model's default)."""
    out = pb.EpisodeOptions()
    if isinstance(options, pb.EpisodeOptions):
        out.CopyFrom(options)
    elif options:
        kwargs = {**dict(options), **kwargs}
    for k, v in kwargs.items():
        if k not in _OPTION_FIELDS:
            raise ValueError(f"unknown episode option {k!r}; known: {sorted(_OPTION_FIELDS)}")
        if v is not None:
            setattr(out, k, v)
    return out


def obs_list(observation) -> list[float]:
    """An observation (any array-like of obs_dim numbers) as the float32 list a request carries."""
    return np.asarray(observation, dtype=np.float32).reshape(-1).tolist()
