"""A numpy re-implementation of a DIAR bundle's skill model and value network.

Reads a bundle directory written by the Rust core (``manifest.json`` + safetensors) without any
Rust code, so sanity checks (skill replay in MuJoCo, value heat-maps) run in plain Python and
double as an independent check of the Rust networks: ``tests/test_model_np.py`` compares these
functions with outputs the Rust code committed under ``tests/fixtures/bundles/tiny-parity``.

Parameter names and network shapes follow ``src/nn/mlp.rs``, ``src/nn/bigru.rs``,
``src/models/skill.rs`` and ``src/models/value.rs``.
"""
from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import numpy as np

_DTYPES = {"F32": np.float32, "F64": np.float64, "F16": np.float16}


def load_safetensors(path: str | Path) -> dict[str, np.ndarray]:
    """Tensors of a safetensors file as float64 arrays (header: u64 length + JSON)."""
    raw = Path(path).read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    body = raw[8 + n :]
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        start, end = info["data_offsets"]
        arr = np.frombuffer(body[start:end], dtype=_DTYPES[info["dtype"]]).reshape(info["shape"])
        out[name] = arr.astype(np.float64)
    return out


def _act(name: str, x: np.ndarray) -> np.ndarray:
    if name == "relu":
        return np.maximum(x, 0.0)
    if name == "gelu_erf":
        erf = np.vectorize(math.erf)
        return 0.5 * x * (1.0 + erf(x / math.sqrt(2.0)))
    if name == "gelu_tanh":
        return 0.5 * x * (1.0 + np.tanh(math.sqrt(2.0 / math.pi) * (x + 0.044715 * x**3)))
    if name == "silu":
        return x / (1.0 + np.exp(-x))
    raise ValueError(f"unknown activation {name!r}")


def _layer_norm(x, w, b, eps=1e-5):
    m = x.mean(-1, keepdims=True)
    v = ((x - m) ** 2).mean(-1, keepdims=True)
    return (x - m) / np.sqrt(v + eps) * w + b


def _softplus(x):
    return np.maximum(x, 0.0) + np.log1p(np.exp(-np.abs(x)))


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def mlp(p: dict, prefix: str, x: np.ndarray, n_layers: int, act: str, layer_norm: bool, plain_last: bool):
    """``nn::Mlp``: Linear → [LayerNorm] → activation per layer (the last one plain if asked)."""
    for i in range(n_layers):
        x = x @ p[f"{prefix}fc{i}.weight"].T + p[f"{prefix}fc{i}.bias"]
        activated = i + 1 < n_layers or not plain_last
        if activated:
            if layer_norm:
                x = _layer_norm(x, p[f"{prefix}ln{i}.weight"], p[f"{prefix}ln{i}.bias"])
            x = _act(act, x)
    return x


def bigru_summary(p: dict, prefix: str, x: np.ndarray, layers: int) -> np.ndarray:
    """``nn::BiGru`` (PyTorch layout, gates r, z, n): the last layer's final forward and backward
    states concatenated. x: (B, T, in) → (B, 2H)."""
    b, t, _ = x.shape
    inp = x
    finals = None
    for k in range(layers):
        outs = []
        finals = []
        for suffix, order in (("", range(t)), ("_reverse", reversed(range(t)))):
            w_ih = p[f"{prefix}weight_ih_l{k}{suffix}"]
            w_hh = p[f"{prefix}weight_hh_l{k}{suffix}"]
            b_ih = p[f"{prefix}bias_ih_l{k}{suffix}"]
            b_hh = p[f"{prefix}bias_hh_l{k}{suffix}"]
            hid = w_hh.shape[1]
            h = np.zeros((b, hid))
            seq = np.zeros((b, t, hid))
            for s in order:
                gi = inp[:, s] @ w_ih.T + b_ih
                gh = h @ w_hh.T + b_hh
                r = _sigmoid(gi[:, :hid] + gh[:, :hid])
                z = _sigmoid(gi[:, hid : 2 * hid] + gh[:, hid : 2 * hid])
                n = np.tanh(gi[:, 2 * hid :] + r * gh[:, 2 * hid :])
                h = (1 - z) * n + z * h
                seq[:, s] = h
            outs.append(seq)
            finals.append(h)
        inp = np.concatenate(outs, axis=-1)
    return np.concatenate(finals, axis=-1)


class Bundle:
    """The skill model and V of a bundle directory, in numpy (float64).

    An action-level bundle (``"kind": "action"``, e.g. IQL) has V but no skill model: only
    :meth:`value` and the unit conversions work on it."""

    def __init__(self, directory: str | Path):
        d = Path(directory)
        self.manifest = json.loads((d / "manifest.json").read_text())
        nets = self.manifest["networks"]
        self.is_action = self.manifest.get("kind") == "action"
        self.value_cfg = nets["value"]["config"]
        if self.is_action:
            self.skill_cfg, self.skill = None, None
        else:
            self.skill_cfg = nets["skill"]["config"]
            self.skill = load_safetensors(d / nets["skill"]["file"])
        self.value_p = load_safetensors(d / nets["value"]["file"])
        norm = self.manifest["normalization"]
        self.obs_mean = np.asarray(norm["obs_mean"], dtype=np.float64)
        self.obs_std = np.asarray(norm["obs_std"], dtype=np.float64)
        self.act_mean = np.asarray(norm["act_mean"], dtype=np.float64)
        self.act_std = np.asarray(norm["act_std"], dtype=np.float64)
        self.low = np.asarray(self.manifest["action_low"], dtype=np.float64)
        self.high = np.asarray(self.manifest["action_high"], dtype=np.float64)
        self.horizon = None if self.is_action else int(self.manifest["horizon"])

    # -- units ---------------------------------------------------------------------------------
    def normalize(self, obs):
        return (np.asarray(obs, dtype=np.float64) - self.obs_mean) / self.obs_std

    def denormalize(self, obs):
        return np.asarray(obs) * self.obs_std + self.obs_mean

    def env_action(self, a):
        return np.clip(np.asarray(a) * self.act_std + self.act_mean, self.low, self.high)

    # -- networks (normalised inputs) ------------------------------------------------------------
    def _require_skill_model(self) -> None:
        """Raises for an action-level bundle (called by every entry point that uses the skill model)."""
        if self.skill is None:
            raise ValueError(f"{self.manifest['name']!r} is an action-level bundle: it has V but no skill model")

    def _gaussian_head(self, prefix: str, x):
        c = self.skill_cfg
        mean = mlp(self.skill, f"{prefix}mean.", x, 2, c["activation"], False, True)
        std = _softplus(mlp(self.skill, f"{prefix}std.", x, 2, c["activation"], False, True)) + c["min_std"]
        return mean, std

    def _conditional(self, prefix: str, x):
        self._require_skill_model()
        c = self.skill_cfg
        h = mlp(self.skill, f"{prefix}trunk.", x, 2, c["activation"], False, False)
        return self._gaussian_head(f"{prefix}head.", h)

    def encode(self, states, actions):
        """q(z | s, a): states (B, H, obs), actions (B, H, act) → (mean, std) (B, latent)."""
        self._require_skill_model()
        c = self.skill_cfg
        emb = mlp(self.skill, "encoder.embed.", np.asarray(states), 2, c["activation"], False, False)
        x = np.concatenate([emb, np.asarray(actions)], axis=-1)
        summary = bigru_summary(self.skill, "encoder.gru.", x, c["gru_layers"])
        return self._gaussian_head("encoder.head.", summary)

    def policy(self, s, z):
        """π(a | s, z): (…, obs), (…, latent) → (mean, std) (…, act)."""
        return self._conditional("policy.", np.concatenate([s, z], axis=-1))

    def predict_future(self, s, z):
        """f(s_{t+H} | s_t, z): → (mean, std) (…, obs)."""
        return self._conditional("state_decoder.", np.concatenate([s, z], axis=-1))

    def state_prior(self, s):
        """p(z | s): → (mean, std) (…, latent)."""
        return self._conditional("prior.", np.asarray(s))

    def value(self, s):
        """V(s): (…, obs) → (…)."""
        c = self.value_cfg
        s = np.asarray(s)
        if c.get("inputs"):  # V reads only these observation columns (models.value.inputs)
            s = s[..., list(c["inputs"])]
        h = mlp(self.value_p, "state_enc.", s, 2, c["activation"], True, False)
        out = mlp(self.value_p, "head.", h, len(c["hidden"]) + 1, c["activation"], True, True)
        return out[..., 0]
