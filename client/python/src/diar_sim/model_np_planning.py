"""The planning networks of a bundle in numpy (float64): twin Q and the latent denoiser μψ.

An independent reference for the Rust networks (``src/models/q.rs``, ``src/models/denoiser.rs``),
written from their documented architecture; ``tests/test_model_np.py`` checks it against
the Rust outputs committed with the tiny parity bundle.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .model_np import _act, _layer_norm, load_safetensors, mlp


def sinusoidal(steps: np.ndarray, dim: int) -> np.ndarray:
    """``nn::sinusoidal_embedding``: freq_k = exp(-ln(10000) k / (dim/2)), [sin(j f), cos(j f)].
    steps: (B,) → (B, dim)."""
    half = dim // 2
    freqs = np.exp(-math.log(10000.0) * np.arange(half) / half)
    args = np.asarray(steps, dtype=np.float64)[:, None] * freqs[None, :]
    return np.concatenate([np.sin(args), np.cos(args)], axis=1)


def _linear(p: dict, prefix: str, x: np.ndarray) -> np.ndarray:
    return x @ p[f"{prefix}.weight"].T + p[f"{prefix}.bias"]


def _ln(p: dict, prefix: str, x: np.ndarray) -> np.ndarray:
    return _layer_norm(x, p[f"{prefix}.weight"], p[f"{prefix}.bias"])


class TwinQ:
    """Clipped double-Q: per head, state MLP (2 embedding layers) ‖ latent MLP (2 embedding
    layers) → head MLP (hidden layers with LayerNorm, plain output)."""

    def __init__(self, weights: dict, config: dict):
        self.p, self.c = weights, config

    def head(self, name: str, s: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Q_name(s, z). s: (B, obs), z: (B, latent) → (B,)."""
        act = self.c["activation"]
        sf = mlp(self.p, f"{name}.state_enc.", s, 2, act, True, False)
        zf = mlp(self.p, f"{name}.latent_enc.", z, 2, act, True, False)
        n_layers = len(self.c["hidden"]) + 1
        return mlp(self.p, f"{name}.head.", np.concatenate([sf, zf], axis=-1), n_layers, act, True, True)[:, 0]

    def min_q(self, s: np.ndarray, z: np.ndarray) -> np.ndarray:
        """min(Q1, Q2)(s, z). (B, obs), (B, latent) → (B,)."""
        return np.minimum(self.head("q1", s, z), self.head("q2", s, z))


class Denoiser:
    """The latent U-Net denoiser predicting z_0 (see the diagram in ``src/models/denoiser.rs``)."""

    def __init__(self, weights: dict, config: dict):
        self.p, self.c = weights, config

    def _block(self, prefix: str, x, t_emb, s_emb):
        act, d = self.c["activation"], x.shape[1]
        s = _ln(self.p, f"{prefix}.state_norm", _linear(self.p, f"{prefix}.state_proj", s_emb))
        h = _ln(self.p, f"{prefix}.norm1", _linear(self.p, f"{prefix}.fc1", np.concatenate([x, s], axis=1)))
        film = _linear(self.p, f"{prefix}.film", t_emb)
        h = _act(act, h * (film[:, :d] + 1.0) + film[:, d:])
        h = _act(act, _ln(self.p, f"{prefix}.norm2", _linear(self.p, f"{prefix}.fc2", h)))
        return x + h

    def _resize(self, prefix: str, x):
        return _act(self.c["activation"], _ln(self.p, f"{prefix}.norm", _linear(self.p, f"{prefix}.fc", x)))

    def x0(self, z_t: np.ndarray, steps: np.ndarray, s: np.ndarray, keep: np.ndarray | None = None) -> np.ndarray:
        """Predicted z_0. z_t: (B, latent), steps: (B,), s: (B, obs), keep: (B, 1) with 1 = use
        the state and 0 = the learned null embedding (classifier-free guidance) → (B, latent)."""
        act, widths = self.c["activation"], self.c["widths"]
        t_emb = mlp(self.p, "time.", sinusoidal(steps, self.c["time_sinusoid_dim"]), 2, act, True, False)
        s_emb = mlp(self.p, "state.", s, 2, act, True, False)
        if keep is not None:
            s_emb = keep * s_emb + (1.0 - keep) * self.p["null_state"][None, :]
        x_in = _linear(self.p, "input", z_t)
        x, skips = x_in, []
        for i in range(len(widths)):
            h = self._block(f"down.{i}", x, t_emb, s_emb)
            x = self._resize(f"down_proj.{i}", h) if i + 1 < len(widths) else h
            skips.append(h)
        for i in reversed(range(len(widths) - 1)):
            x = self._resize(f"up_proj.{i}", x) + skips[i]
            x = self._block(f"up.{i}", x, t_emb, s_emb)
        x = self._block("final_block", x + x_in, t_emb, s_emb)
        return _linear(self.p, "output", x)


def load_planning_networks(directory: str | Path) -> tuple[TwinQ, Denoiser]:
    """Twin Q and the latent denoiser of the bundle in ``directory``."""
    d = Path(directory)
    nets = json.loads((d / "manifest.json").read_text())["networks"]
    q = TwinQ(load_safetensors(d / nets["q"]["file"]), nets["q"]["config"])
    den = Denoiser(load_safetensors(d / nets["denoiser"]["file"]), nets["denoiser"]["config"])
    return q, den
