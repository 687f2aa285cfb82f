"""Building blocks of the Rust networks (src/nn) in PyTorch: MLPs with the Rust parameter names,
the sinusoidal step embedding, the step-by-step bidirectional GRU, diagonal Gaussians."""

import math

import torch
import torch.nn.functional as F
from torch import nn

#: ln(2π) / 2.
HALF_LN_2PI = 0.9189385332046728


def activation(name):
    """The torch module of a Rust ``Activation`` name (``relu``, ``gelu_erf``, ``gelu_tanh``, ``silu``)."""
    return {"relu": nn.ReLU(), "gelu_erf": nn.GELU(), "gelu_tanh": nn.GELU(approximate="tanh"),
            "silu": nn.SiLU()}[name]


class Mlp(nn.Module):
    """src/nn/mlp.rs: Linear -> [LayerNorm] -> act per layer; names fc{i}, ln{i}. The last Linear is
    plain when `plain_last` (a head) and activated like the others otherwise (an embedding)."""

    def __init__(self, dims, act, layer_norm, plain_last):
        super().__init__()
        self.n = len(dims) - 1
        self.activated = [i + 1 < self.n or not plain_last for i in range(self.n)]
        self.has_ln = [layer_norm and a for a in self.activated]
        for i in range(self.n):
            setattr(self, f"fc{i}", nn.Linear(dims[i], dims[i + 1]))
            if self.has_ln[i]:
                setattr(self, f"ln{i}", nn.LayerNorm(dims[i + 1], eps=1e-5))
        self.act = activation(act)

    def forward(self, x):
        for i in range(self.n):
            x = getattr(self, f"fc{i}")(x)
            if self.has_ln[i]:
                x = getattr(self, f"ln{i}")(x)
            if self.activated[i]:
                x = self.act(x)
        return x


def head_mlp(dims, act, ln):
    """An :class:`Mlp` whose last Linear is plain (an output head)."""
    return Mlp(dims, act, ln, plain_last=True)


def embed_mlp(dims, act, ln):
    """An :class:`Mlp` whose every Linear is activated (an embedding)."""
    return Mlp(dims, act, ln, plain_last=False)


def sinusoidal_embedding(steps, dim):
    """src/nn/time_embedding.rs: freq_k = exp(-ln(1e4)*k/(dim/2)), [sin(j*f), cos(j*f)]."""
    half = dim // 2
    freqs = torch.tensor([math.exp(-math.log(10000.0) * k / half) for k in range(half)], dtype=torch.float32)
    args = steps[:, None] * freqs[None]
    return torch.cat([args.sin(), args.cos()], 1)


def bigru_loop(gru, x):
    """src/nn/bigru.rs line by line, on torch.nn.GRU's parameters (gate order r, z, n): one input
    matmul per direction, then the recurrence step by step. Returns (output (B,T,2H), h_n (2L,B,H))."""
    b, t, _ = x.shape
    hid = gru.hidden_size
    inp = x
    finals = []
    for k in range(gru.num_layers):
        per_dir = []
        for suffix, reverse in (("", False), ("_reverse", True)):
            w_ih = getattr(gru, f"weight_ih_l{k}{suffix}")
            w_hh_t = getattr(gru, f"weight_hh_l{k}{suffix}").t()
            b_ih = getattr(gru, f"bias_ih_l{k}{suffix}")
            b_hh = getattr(gru, f"bias_hh_l{k}{suffix}")
            gi = (inp.reshape(b * t, -1) @ w_ih.t() + b_ih).reshape(b, t, 3 * hid)
            h = x.new_zeros(b, hid)
            outs = [None] * t
            for step in range(t):
                idx = t - 1 - step if reverse else step
                gi_t = gi[:, idx]
                gh = h @ w_hh_t + b_hh
                r = torch.sigmoid(gi_t[:, :hid] + gh[:, :hid])
                z = torch.sigmoid(gi_t[:, hid:2 * hid] + gh[:, hid:2 * hid])
                n = torch.tanh(gi_t[:, 2 * hid:] + r * gh[:, 2 * hid:])
                h = n + z * (h - n)
                outs[idx] = h
            per_dir.append(outs)
        f, bw = per_dir
        finals += [f[t - 1], bw[0]]
        inp = torch.stack([torch.cat([f[i], bw[i]], 1) for i in range(t)], 1)
    return inp, torch.stack(finals, 0)


class GaussianHead(nn.Module):
    """Diagonal Gaussian head: x (..., inp) -> (mean, std) (..., out), std = softplus + min_std."""
    def __init__(self, inp, hidden, out, act, min_std):
        super().__init__()
        self.mean = head_mlp([inp, hidden, out], act, False)
        self.std = head_mlp([inp, hidden, out], act, False)
        self.min_std = min_std

    def forward(self, x):
        # softplus: Rust uses relu(x) + log(1 + exp(-|x|)), the same function.
        return self.mean(x), F.softplus(self.std(x)) + self.min_std


def gauss_log_prob(mean, std, x):
    """log N(x; mean, diag(std²)) summed over the last axis: (...)."""
    zs = (x - mean) / std
    return (-0.5 * zs.square() - std.log() - HALF_LN_2PI).sum(-1)


def gauss_kl(m1, s1, m2, s2):
    """KL(N(m1, s1²) || N(m2, s2²)) summed over the last axis: (...)."""
    return (s2.log() - s1.log() + (s1.square() + (m1 - m2).square()) / (2.0 * s2.square()) - 0.5).sum(-1)
