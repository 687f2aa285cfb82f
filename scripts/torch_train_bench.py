"""PyTorch reference timing of one DIAR TRAINING step per stage, on the CPU.

An independent re-implementation, in PyTorch, of the networks and of exactly what one optimiser
step of each training stage computes in the Rust code, to compare step speed against candle:

* ``vae``       -- src/train/vae.rs: SkillModel (state-embedding MLP -> 2-layer bidirectional GRU
  -> Gaussian head; policy / state decoder / state prior Gaussian MLPs, ReLU, no LayerNorm) plus the
  PriorTransformer auxiliary diffusion loss L4, one Adam over both networks.
  ``L = -mean log pi(a|s,z) + beta*KL(q||p(z|s0))/H - log f(s_{t+H}|s0, z.detach())/H + L4``,
  ``L4 = mean_B min(SNR(j),gamma)*||z.detach() - prior(z_j, j, s0)||^2``, j ~ U{1..prior_steps}.
* ``diffusion`` -- src/train/diffusion.rs: the U-Net Denoiser, z0-prediction with Min-SNR-gamma
  weights, j ~ U{1..T}, each row's state replaced by the learned null embedding with prob drop_prob.
* ``qv``        -- src/train/qv.rs: V step (expectile loss against min over the *target* twin Q of
  ``num_latents`` pooled latents per state; no sampling in the step), then the Q step on a
  prioritised batch (PER weights, y = R + gamma*(1-done)*V(s_{t+H}).detach()), grad-norm clipping,
  PER priority update and the Polyak update of the target twins.

Every step includes what the Rust loop does per step: drawing the batch from a (here synthetic,
random) pool, the random draws, forward, backward, global grad-norm (+ clipping where configured),
the Adam update and the loss read-back. Validation, logging and checkpoints are excluded.

Before timing, the script checks every network's parameter names/shapes/count against the Rust
bundle (``models/maze2d-umaze/*.safetensors``; the VAE's transformer prior is not in the bundle,
so ``/work/runs/umaze-cpu/weights/prior.safetensors``), checks that the loop GRU (a line-by-line
mirror of src/nn/bigru.rs) equals ``torch.nn.GRU``, and that its Denoiser equals the one in
``scripts/torch_denoiser.py`` (which lacks only the 256-wide ``null_state``) on the bundle
weights. Any mismatch aborts with exit status 1.

Presets mirror ``TrainConfig::paper()`` / ``TrainConfig::cpu()`` (src/train/config.rs); a resolved
``train_config.json`` can be benchmarked with ``--config``. Shapes: obs 4, act 2 (maze2d), H 30,
latent 16.

Usage (torch is not in the system python here; a CPU venv works):

    python3 -m venv /tmp/torchvenv && /tmp/torchvenv/bin/pip install torch   # no other package needed
    /tmp/torchvenv/bin/python scripts/torch_train_bench.py [--threads 1] [--presets cpu,paper]
        [--stages vae,diffusion,qv] [--steps 30] [--warmup 5] [--budget 90] [--gru native|loop|both]
        [--config /work/runs/umaze-cpu/train_config.json] [--json OUT.json]

``--gru native`` (default) uses torch.nn.GRU's fused CPU kernel for the encoder; ``loop`` uses the
step-by-step mirror of the Rust BiGru (same parameters, same math); ``both`` times the VAE stage
with each. A stage whose warm-up step is slow runs fewer timed steps, so that the timed part stays
within ``--budget`` seconds (never fewer than ``--min-steps``). Timings are noisy when other jobs
share the cores: the table is printed with the wall-clock time and the load average.
"""
import argparse
import copy
import datetime
import importlib.util
import json
import math
import os
import platform
import statistics
import struct
import sys
import time

import torch
import torch.nn.functional as F
from torch import nn

HALF_LN_2PI = 0.9189385332046728
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# --------------------------------------------------------------------------------------------
# Configuration: the fields of TrainConfig that a training step depends on, in the layout of
# the resolved train_config.json, so that `--config FILE` can be read the same way.
# --------------------------------------------------------------------------------------------


def adam_cfg(lr, clip=0.0):
    return {"lr": lr, "beta1": 0.9, "beta2": 0.999, "eps": 1e-8, "weight_decay": 0.0, "clip_grad_norm": clip}


def paper_config():
    """TrainConfig::paper() with set_dims(4, 2) (maze2d)."""
    return {
        "data": {"horizon": 30, "gamma": 0.995},
        "models": {
            "skill": {"obs_dim": 4, "act_dim": 2, "latent_dim": 16, "horizon": 30, "hidden": 256,
                      "gru_hidden": 128, "gru_layers": 2, "activation": "relu", "min_std": 1e-4},
            "prior": {"obs_dim": 4, "latent_dim": 16, "d_model": 128, "heads": 4, "layers": 2, "ffn": 256,
                      "time_sinusoid_dim": 128},
            "denoiser": {"obs_dim": 4, "latent_dim": 16, "widths": [128, 32, 16, 8], "time_sinusoid_dim": 128,
                         "time_embed": 256, "state_embed": 256, "activation": "gelu_erf"},
            "q": {"obs_dim": 4, "latent_dim": 16, "state_embed": 256, "latent_embed": 128, "hidden": [256, 256],
                  "activation": "gelu_erf"},
            "value": {"obs_dim": 4, "state_embed": 256, "hidden": [256, 256], "activation": "gelu_erf"},
            "schedule": {"steps": 500, "beta_start": 1e-4, "beta_end": 0.02},
            "prior_steps": 200,
        },
        "vae": {"batch": 128, "adam": adam_cfg(5e-5), "beta": 0.1, "min_snr_gamma": 5.0,
                "detach_state_decoder": True, "prior_detach_z": True},
        "diffusion": {"batch": 128, "adam": adam_cfg(1e-4), "drop_prob": 0.1, "min_snr_gamma": 5.0},
        "qv": {"batch": 128, "adam": adam_cfg(5e-4, 1.0), "gamma": 0.995, "discount": "per_segment",
               "polyak": 0.995, "expectile": 0.9, "per_alpha": 0.7, "per_beta_start": 0.3, "per_beta_end": 1.0,
               "num_latents": 500, "pool_states": 0, "buffer_stride": 1, "steps": 100_000},
    }


def cpu_config():
    """TrainConfig::cpu(): paper() with the deviations listed there (those that matter per step)."""
    c = paper_config()
    c["vae"]["batch"] = 64
    c["vae"]["adam"]["lr"] = 5e-4
    c["diffusion"]["adam"]["lr"] = 5e-4
    c["qv"]["num_latents"] = 32
    c["qv"]["pool_states"] = 8192
    c["qv"]["buffer_stride"] = 8
    c["qv"]["steps"] = 10_000
    return c


# --------------------------------------------------------------------------------------------
# Building blocks (src/nn)
# --------------------------------------------------------------------------------------------


def activation(name):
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
    return Mlp(dims, act, ln, plain_last=True)


def embed_mlp(dims, act, ln):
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


# --------------------------------------------------------------------------------------------
# Networks (src/models); attribute names reproduce the Rust parameter names.
# --------------------------------------------------------------------------------------------


class GaussianHead(nn.Module):
    def __init__(self, inp, hidden, out, act, min_std):
        super().__init__()
        self.mean = head_mlp([inp, hidden, out], act, False)
        self.std = head_mlp([inp, hidden, out], act, False)
        self.min_std = min_std

    def forward(self, x):
        # softplus: Rust uses relu(x) + log(1 + exp(-|x|)), the same function.
        return self.mean(x), F.softplus(self.std(x)) + self.min_std


def gauss_log_prob(mean, std, x):
    zs = (x - mean) / std
    return (-0.5 * zs.square() - std.log() - HALF_LN_2PI).sum(-1)


def gauss_kl(m1, s1, m2, s2):
    return (s2.log() - s1.log() + (s1.square() + (m1 - m2).square()) / (2.0 * s2.square()) - 0.5).sum(-1)


class SkillEncoder(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.embed = embed_mlp([c["obs_dim"], c["hidden"], c["hidden"]], c["activation"], False)
        self.gru = nn.GRU(c["hidden"] + c["act_dim"], c["gru_hidden"], c["gru_layers"], batch_first=True,
                          bidirectional=True)
        self.head = GaussianHead(2 * c["gru_hidden"], c["hidden"], c["latent_dim"], c["activation"], c["min_std"])
        self.gru_impl = "native"

    def forward(self, states, actions):
        x = torch.cat([self.embed(states), actions], -1)
        if self.gru_impl == "loop":
            _, h_n = bigru_loop(self.gru, x)
        else:
            _, h_n = self.gru(x)
        return self.head(torch.cat([h_n[-2], h_n[-1]], -1))  # last layer's fwd/bwd final states


class ConditionalGaussian(nn.Module):
    def __init__(self, inp, out, c):
        super().__init__()
        self.trunk = embed_mlp([inp, c["hidden"], c["hidden"]], c["activation"], False)
        self.head = GaussianHead(c["hidden"], c["hidden"], out, c["activation"], c["min_std"])

    def forward(self, x):
        return self.head(self.trunk(x))


class SkillModel(nn.Module):
    def __init__(self, c):
        super().__init__()
        sz = c["obs_dim"] + c["latent_dim"]
        self.encoder = SkillEncoder(c)
        self.policy = ConditionalGaussian(sz, c["act_dim"], c)
        self.state_decoder = ConditionalGaussian(sz, c["obs_dim"], c)
        self.prior = ConditionalGaussian(c["obs_dim"], c["latent_dim"], c)


class PriorBlock(nn.Module):
    """Pre-norm transformer block of src/models/prior_transformer.rs (GELU-erf FFN, always)."""

    def __init__(self, c):
        super().__init__()
        d = c["d_model"]
        self.norm1, self.qkv, self.proj = nn.LayerNorm(d), nn.Linear(d, 3 * d), nn.Linear(d, d)
        self.norm2, self.ff1, self.ff2 = nn.LayerNorm(d), nn.Linear(d, c["ffn"]), nn.Linear(c["ffn"], d)
        self.heads = c["heads"]

    def forward(self, x):
        b, n, d = x.shape
        dh = d // self.heads
        q, k, v = (t.reshape(b, n, self.heads, dh).transpose(1, 2) for t in self.qkv(self.norm1(x)).split(d, -1))
        attn = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(dh), -1)
        x = x + self.proj((attn @ v).transpose(1, 2).reshape(b, n, d))
        return x + self.ff2(F.gelu(self.ff1(self.norm2(x))))


class PriorTransformer(nn.Module):
    def __init__(self, c):
        super().__init__()
        d = c["d_model"]
        self.tsin = c["time_sinusoid_dim"]
        self.state_tok = nn.Linear(c["obs_dim"], d)
        self.latent_tok = nn.Linear(c["latent_dim"], d)
        self.time_tok = nn.Linear(self.tsin, d)
        self.position = nn.Parameter(torch.randn(3, d) * 0.02)
        self.blocks = nn.ModuleList(PriorBlock(c) for _ in range(c["layers"]))
        self.norm = nn.LayerNorm(d)
        self.output = nn.Linear(d, c["latent_dim"])

    def forward(self, z, steps, states):
        t = sinusoidal_embedding(steps, self.tsin)
        x = torch.stack([self.state_tok(states), self.latent_tok(z), self.time_tok(t)], 1) + self.position[None]
        for blk in self.blocks:
            x = blk(x)
        return self.output(self.norm(x[:, 1]))


class ResBlock(nn.Module):
    def __init__(self, d, c):
        super().__init__()
        self.state_proj, self.state_norm = nn.Linear(c["state_embed"], d), nn.LayerNorm(d)
        self.fc1, self.norm1 = nn.Linear(2 * d, d), nn.LayerNorm(d)
        self.film = nn.Linear(c["time_embed"], 2 * d)
        self.fc2, self.norm2 = nn.Linear(d, d), nn.LayerNorm(d)
        self.act, self.d = activation(c["activation"]), d

    def forward(self, x, t_emb, s_emb):
        s = self.state_norm(self.state_proj(s_emb))
        h = self.norm1(self.fc1(torch.cat([x, s], -1)))
        film = self.film(t_emb)
        scale, shift = film[:, :self.d], film[:, self.d:]
        h = self.act(h * (scale + 1.0) + shift)
        return x + self.act(self.norm2(self.fc2(h)))


class Resize(nn.Module):
    def __init__(self, a, b, act):
        super().__init__()
        self.fc, self.norm, self.act = nn.Linear(a, b), nn.LayerNorm(b), activation(act)

    def forward(self, x):
        return self.act(self.norm(self.fc(x)))


class Denoiser(nn.Module):
    """src/models/denoiser.rs (row-wise `forward`, the one used in training)."""

    def __init__(self, c):
        super().__init__()
        w, act = c["widths"], c["activation"]
        self.tsin = c["time_sinusoid_dim"]
        self.time = embed_mlp([self.tsin, c["time_embed"], c["time_embed"]], act, True)
        self.state = embed_mlp([c["obs_dim"], c["state_embed"], c["state_embed"]], act, True)
        self.null_state = nn.Parameter(torch.randn(c["state_embed"]) * 0.02)
        self.input = nn.Linear(c["latent_dim"], w[0])
        self.down = nn.ModuleList(ResBlock(d, c) for d in w)
        self.down_proj = nn.ModuleList(Resize(w[i], w[i + 1], act) for i in range(len(w) - 1))
        self.up_proj = nn.ModuleList(Resize(w[i + 1], w[i], act) for i in range(len(w) - 1))
        self.up = nn.ModuleList(ResBlock(w[i], c) for i in range(len(w) - 1))
        self.final_block = ResBlock(w[0], c)
        self.output = nn.Linear(w[0], c["latent_dim"])

    def forward(self, z, steps, states, keep=None):
        t_emb = self.time(sinusoidal_embedding(steps, self.tsin))
        s_emb = self.state(states)
        if keep is not None:  # keep*s_emb + (1-keep)*null
            s_emb = s_emb * keep + (1.0 - keep) * self.null_state[None]
        x_in = self.input(z)
        x, skips = x_in, []
        for i, blk in enumerate(self.down):
            h = blk(x, t_emb, s_emb)
            x = self.down_proj[i](h) if i < len(self.down_proj) else h
            skips.append(h)
        for i in reversed(range(len(self.up))):
            x = self.up[i](self.up_proj[i](x) + skips[i], t_emb, s_emb)
        return self.output(self.final_block(x + x_in, t_emb, s_emb))


class QNet(nn.Module):
    def __init__(self, c):
        super().__init__()
        act = c["activation"]
        self.state_enc = embed_mlp([c["obs_dim"], c["state_embed"], c["state_embed"]], act, True)
        self.latent_enc = embed_mlp([c["latent_dim"], c["latent_embed"], c["latent_embed"]], act, True)
        self.head = head_mlp([c["state_embed"] + c["latent_embed"], *c["hidden"], 1], act, True)

    def forward_features(self, f, z):
        return self.head(torch.cat([f, self.latent_enc(z)], -1)).squeeze(-1)

    def forward(self, s, z):
        return self.forward_features(self.state_enc(s), z)


class TwinQ(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.q1, self.q2 = QNet(c), QNet(c)

    def forward(self, s, z):
        return self.q1(s, z), self.q2(s, z)

    def min_q_grouped(self, states, z):
        """(k, obs), (k, n, latent) -> (k, n): each state encoded once, features materialised per
        latent (Rust: broadcast_as + contiguous)."""
        k, n, latent = z.shape
        flat = z.reshape(k * n, latent)
        outs = []
        for head in (self.q1, self.q2):
            f = head.state_enc(states)
            f = f[:, None].expand(k, n, f.shape[1]).reshape(k * n, f.shape[1])
            outs.append(head.forward_features(f, flat))
        return torch.minimum(outs[0], outs[1]).reshape(k, n)


class ValueNet(nn.Module):
    def __init__(self, c):
        super().__init__()
        act = c["activation"]
        self.state_enc = embed_mlp([c["obs_dim"], c["state_embed"], c["state_embed"]], act, True)
        self.head = head_mlp([c["state_embed"], *c["hidden"], 1], act, True)

    def forward(self, s):
        return self.head(self.state_enc(s)).squeeze(-1)


# --------------------------------------------------------------------------------------------
# Diffusion schedule (src/diffusion/schedule.rs), in f64 like the Rust code.
# --------------------------------------------------------------------------------------------


class Schedule:
    def __init__(self, steps, beta_start, beta_end):
        ab, acc = [1.0], 1.0
        for j in range(1, steps + 1):
            acc *= 1.0 - (beta_start + (beta_end - beta_start) * (j - 1) / (steps - 1))
            ab.append(acc)
        self.steps = steps
        self.alpha_bar = torch.tensor(ab, dtype=torch.float64)
        self.signal = self.alpha_bar.sqrt().float()
        self.noise = (1.0 - self.alpha_bar).sqrt().float()

    def min_snr_weights(self, gamma):
        snr = self.alpha_bar / (1.0 - self.alpha_bar)  # index 0 is inf; j >= 1 always
        return snr.clamp(max=gamma).float()

    def add_noise(self, z0, eps, js):
        return z0 * self.signal[js, None] + eps * self.noise[js, None]


# --------------------------------------------------------------------------------------------
# Optimiser helpers (src/train/adam.rs): plain Adam; the Rust Adam always computes the global
# gradient norm (it is logged) and clips to it when clip_grad_norm > 0.
# --------------------------------------------------------------------------------------------


def make_adam(params, a):
    return torch.optim.Adam(params, lr=a["lr"], betas=(a["beta1"], a["beta2"]), eps=a["eps"],
                            weight_decay=0.0)


def grad_norm_and_clip(params, clip):
    grads = [p.grad for p in params if p.grad is not None]
    norm = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads]))
    n = float(norm)
    if clip > 0 and n > clip:
        scale = clip / (n + 1e-12)
        torch._foreach_mul_(grads, scale)
    return n


def optimise(opt, params, loss, clip):
    opt.zero_grad(set_to_none=True)
    loss.backward()
    gn = grad_norm_and_clip(params, clip)
    opt.step()
    return gn


def expectile(u, tau):
    return torch.where(u < 0, 1.0 - tau, tau) * u.square()


class PrioritizedReplay:
    """src/train/per.rs semantics (stratified sampling proportional to p^alpha, IS weights
    normalised by their max, new priority |td| + 1e-6). The Rust code keeps a sum tree
    (O(B log N)); this uses a cumsum + searchsorted (O(N)), ~0.1 ms at N = 125k."""

    def __init__(self, n, alpha, initial=100.0):
        self.n, self.alpha = n, alpha
        self.p = torch.full((n,), initial ** alpha, dtype=torch.float64)

    def sample(self, batch, beta):
        cum = torch.cumsum(self.p, 0)
        total = cum[-1]
        u = (torch.arange(batch, dtype=torch.float64) + torch.rand(batch, dtype=torch.float64)) * (total / batch)
        idx = torch.searchsorted(cum, u, right=True).clamp_(max=self.n - 1)
        w = (self.n * self.p[idx] / total).pow(-beta)
        return idx, (w / w.max()).float()

    def update(self, idx, td):
        self.p[idx] = (td.double().abs() + 1e-6).pow(self.alpha)


# --------------------------------------------------------------------------------------------
# The three training steps.
# --------------------------------------------------------------------------------------------


class VaeStage:
    def __init__(self, cfg, gru_impl, n_segments=4096):
        m, c = cfg["models"], cfg["vae"]
        self.c, self.h = c, cfg["data"]["horizon"]
        sk = m["skill"]
        self.latent, self.batch = sk["latent_dim"], c["batch"]
        self.skill, self.prior = SkillModel(sk), PriorTransformer(m["prior"])
        self.skill.encoder.gru_impl = gru_impl
        self.sched = Schedule(m["prior_steps"], m["schedule"]["beta_start"], m["schedule"]["beta_end"])
        self.w = self.sched.min_snr_weights(c["min_snr_gamma"])
        self.params = list(self.skill.parameters()) + list(self.prior.parameters())
        self.opt = make_adam(self.params, c["adam"])
        # Synthetic normalised segments: states (N, H, obs), actions in [-1, 1], s_{t+H}.
        g = torch.Generator().manual_seed(1)
        self.states = torch.randn(n_segments, self.h, sk["obs_dim"], generator=g)
        self.actions = torch.rand(n_segments, self.h, sk["act_dim"], generator=g) * 2 - 1
        self.next_state = torch.randn(n_segments, sk["obs_dim"], generator=g)
        self.trained = sum(p.numel() for p in self.params)

    def step(self):
        c, sk, b, h, lat = self.c, self.skill, self.batch, self.h, self.latent
        ids = torch.randint(0, self.states.shape[0], (b,))
        states, actions, nxt = self.states[ids], self.actions[ids], self.next_state[ids]
        s0 = states[:, 0].contiguous()
        mean, std = sk.encoder(states, actions)
        z = mean + std * torch.randn(b, lat)
        zz = z[:, None].expand(b, h, lat)
        action_nll = -gauss_log_prob(*sk.policy(torch.cat([states, zz], -1)), actions).mean()
        kl = gauss_kl(mean, std, *sk.prior(s0)).mean() / h
        z_dec = z.detach() if c["detach_state_decoder"] else z
        state_nll = -gauss_log_prob(*sk.state_decoder(torch.cat([s0, z_dec], -1)), nxt).mean() / h
        z_prior = z.detach() if c["prior_detach_z"] else z
        js = torch.randint(1, self.sched.steps + 1, (b,))
        zj = self.sched.add_noise(z_prior, torch.randn(b, lat), js)
        pred = self.prior(zj, js.float(), s0)
        prior = (((pred - z_prior).square().sum(1)) * self.w[js]).mean()
        total = action_nll + kl * c["beta"] + state_nll + prior
        loss = total.item()  # Rust reads every term back; one sync is enough on the CPU
        optimise(self.opt, self.params, total, c["adam"]["clip_grad_norm"])
        return loss


class DiffusionStage:
    def __init__(self, cfg, n_encoded=8192):
        m, c = cfg["models"], cfg["diffusion"]
        dc = m["denoiser"]
        self.c, self.batch, self.latent = c, c["batch"], dc["latent_dim"]
        self.den = Denoiser(dc)
        self.sched = Schedule(m["schedule"]["steps"], m["schedule"]["beta_start"], m["schedule"]["beta_end"])
        self.w = self.sched.min_snr_weights(c["min_snr_gamma"])
        self.params = list(self.den.parameters())
        self.opt = make_adam(self.params, c["adam"])
        g = torch.Generator().manual_seed(2)
        self.states = torch.randn(n_encoded, dc["obs_dim"], generator=g)
        self.latents = torch.randn(n_encoded, dc["latent_dim"], generator=g) * 0.5
        self.trained = sum(p.numel() for p in self.params)

    def step(self):
        b = self.batch
        ids = torch.randint(0, self.states.shape[0], (b,))
        s, z0 = self.states[ids], self.latents[ids]
        js = torch.randint(1, self.sched.steps + 1, (b,))
        zj = self.sched.add_noise(z0, torch.randn(b, self.latent), js)
        keep = (torch.rand(b, 1, dtype=torch.float64) >= self.c["drop_prob"]).float()
        pred = self.den(zj, js.float(), s, keep)
        loss = ((pred - z0).square().sum(1) * self.w[js]).mean()
        val = loss.item()
        optimise(self.opt, self.params, loss, self.c["adam"]["clip_grad_norm"])
        return val


class QvStage:
    def __init__(self, cfg, pool_states=1024, buffer=124_997):
        m, c = cfg["models"], cfg["qv"]
        self.c, self.batch, self.n_lat = c, c["batch"], c["num_latents"]
        obs, lat = m["q"]["obs_dim"], m["q"]["latent_dim"]
        self.q, self.v = TwinQ(m["q"]), ValueNet(m["value"])
        self.target = copy.deepcopy(self.q).requires_grad_(False)
        self.qp, self.vp = list(self.q.parameters()), list(self.v.parameters())
        self.tp = list(self.target.parameters())
        self.opt_q, self.opt_v = make_adam(self.qp, c["adam"]), make_adam(self.vp, c["adam"])
        self.discount = c["gamma"] if c["discount"] == "per_segment" else c["gamma"] ** cfg["data"]["horizon"]
        g = torch.Generator().manual_seed(3)
        # Latent pool for the V target: (P, obs) states with num_latents latents each.
        self.pool_s = torch.randn(pool_states, obs, generator=g)
        self.pool_z = torch.randn(pool_states, self.n_lat, lat, generator=g)
        # Replay buffer (s_t, z_t, R, s_{t+H}, done).
        self.s0 = torch.randn(buffer, obs, generator=g)
        self.z = torch.randn(buffer, lat, generator=g)
        self.ret = (torch.rand(buffer, generator=g) < 0.125).float() * torch.rand(buffer, generator=g) * 30
        self.next = torch.randn(buffer, obs, generator=g)
        self.done = torch.zeros(buffer)
        self.per = PrioritizedReplay(buffer, c["per_alpha"])
        self.n_step, self.total_steps = 0, max(1, c["steps"])
        self.trained = sum(p.numel() for p in self.qp) + sum(p.numel() for p in self.vp)

    def step(self):
        c, b = self.c, self.batch
        clip = c["adam"]["clip_grad_norm"]
        # V step on pool states (target twins, no graph).
        pids = torch.randint(0, self.pool_s.shape[0], (b,))
        s_v, z_v = self.pool_s[pids], self.pool_z[pids]
        with torch.no_grad():
            q_t = self.target.min_q_grouped(s_v, z_v)
        v_s = self.v(s_v)
        loss_v = expectile(q_t - v_s[:, None], c["expectile"]).mean()
        lv = loss_v.item()
        optimise(self.opt_v, self.vp, loss_v, clip)
        # Q step on a prioritised batch.
        beta = c["per_beta_start"] + (c["per_beta_end"] - c["per_beta_start"]) * (self.n_step / self.total_steps)
        idx, w = self.per.sample(b, beta)
        s, z, r, d = self.s0[idx], self.z[idx], self.ret[idx], self.done[idx]
        with torch.no_grad():
            v_next = self.v(self.next[idx])
        y = r + (1.0 - d) * v_next * self.discount
        q1, q2 = self.q(s, z)
        e1, e2 = q1 - y, q2 - y
        loss_q = ((e1.square() + e2.square()) * w).mean()
        lq = loss_q.item()
        optimise(self.opt_q, self.qp, loss_q, clip)
        self.per.update(idx, ((e1.abs() + e2.abs()) * 0.5).detach())
        with torch.no_grad():  # Polyak: target <- rho*target + (1-rho)*online
            torch._foreach_lerp_(self.tp, self.qp, 1.0 - c["polyak"])
        self.n_step += 1
        return lv + lq


# --------------------------------------------------------------------------------------------
# Checks against the Rust bundle.
# --------------------------------------------------------------------------------------------

ST_DTYPES = {"F32": torch.float32, "F64": torch.float64, "F16": torch.float16, "BF16": torch.bfloat16}


def read_safetensors(path, with_data=False):
    """name -> shape (or tensor): 8-byte little-endian header length, JSON header, raw data."""
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(n))
        header.pop("__metadata__", None)
        if not with_data:
            return {k: tuple(v["shape"]) for k, v in header.items()}
        data = f.read()
    out = {}
    for k, v in header.items():
        a, b = v["data_offsets"]
        t = torch.frombuffer(bytearray(data[a:b]), dtype=ST_DTYPES[v["dtype"]]) if b > a else torch.empty(0)
        out[k] = t.reshape(v["shape"]).float()
    return out


def check_parameters(cfg, bundle_dir, prior_path):
    m = cfg["models"]
    nets = [("skill (encoder+policy+state_decoder+state prior)", SkillModel(m["skill"]),
             os.path.join(bundle_dir, "skill.safetensors")),
            ("prior transformer (VAE aux. loss)", PriorTransformer(m["prior"]), prior_path),
            ("denoiser (U-Net)", Denoiser(m["denoiser"]), os.path.join(bundle_dir, "denoiser.safetensors")),
            ("twin Q", TwinQ(m["q"]), os.path.join(bundle_dir, "q.safetensors")),
            ("value", ValueNet(m["value"]), os.path.join(bundle_dir, "value.safetensors"))]
    rows, ok = [], True
    for name, net, path in nets:
        mine = {k: tuple(v.shape) for k, v in net.state_dict().items()}
        torch_count = sum(p.numel() for p in net.parameters())
        if not os.path.exists(path):
            print(f"FAIL: {path} not found", file=sys.stderr)
            rows.append({"network": name, "torch": torch_count, "rust": None, "file": path, "match": False})
            ok = False
            continue
        rust = read_safetensors(path)
        rust_count = sum(math.prod(s) for s in rust.values())
        problems = [f"missing in torch: {k} {rust[k]}" for k in sorted(set(rust) - set(mine))]
        problems += [f"extra in torch: {k} {mine[k]}" for k in sorted(set(mine) - set(rust))]
        problems += [f"shape {k}: torch {mine[k]} rust {rust[k]}" for k in sorted(set(mine) & set(rust))
                     if mine[k] != rust[k]]
        match = not problems and torch_count == rust_count
        if not match:
            ok = False
            print(f"FAIL: {name}: torch {torch_count} params, rust {rust_count} ({path})", file=sys.stderr)
            for p in problems:
                print("   ", p, file=sys.stderr)
        else:  # names and shapes agree: the bundle's weights load strictly
            net.load_state_dict(read_safetensors(path, with_data=True), strict=True)
        rows.append({"network": name, "torch": torch_count, "rust": rust_count, "tensors": len(rust),
                     "file": os.path.relpath(path, REPO) if path.startswith(REPO) else path, "match": match})
    return rows, ok, {n.split(" ")[0]: net for n, net, _ in nets}


def check_gru(cfg):
    """The loop BiGru (Rust mirror) equals torch.nn.GRU, forward and gradients."""
    enc = SkillEncoder(cfg["models"]["skill"])
    x = torch.randn(3, cfg["data"]["horizon"], enc.gru.input_size, requires_grad=True)
    out_n, h_n = enc.gru(x)
    out_l, h_l = bigru_loop(enc.gru, x)
    g_n = torch.autograd.grad(h_n.sum() + out_n.square().sum(), x)[0]
    g_l = torch.autograd.grad(h_l.sum() + out_l.square().sum(), x)[0]
    diffs = [(out_n - out_l).abs().max(), (h_n - h_l).abs().max(), (g_n - g_l).abs().max()]
    return max(float(d.detach()) for d in diffs)


def check_reference_denoiser(mine):
    """Our Denoiser (with the bundle weights) vs scripts/torch_denoiser.py's, which has the same
    modules but nn.Sequential names and no null_state. Returns (param diff, max |output diff|)."""
    path = os.path.join(REPO, "scripts", "torch_denoiser.py")
    if not os.path.exists(path):
        return None
    spec = importlib.util.spec_from_file_location("torch_denoiser", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    ref = mod.Denoiser()
    seq = {"0": "fc0", "1": "ln0", "3": "fc1", "4": "ln1"}
    mapped = {}
    for k in ref.state_dict():
        p = k.split(".")
        if p[0] in ("time", "state"):
            p[1] = seq[p[1]]
        elif p[0] in ("down_proj", "up_proj"):
            p[2] = {"0": "fc", "1": "norm"}[p[2]]
        mapped[k] = mine.state_dict()[".".join(p)]
    ref.load_state_dict(mapped, strict=True)
    diff = sum(p.numel() for p in mine.parameters()) - sum(p.numel() for p in ref.parameters())
    z, s, steps = torch.randn(64, 16), torch.randn(64, 4), torch.randint(1, 501, (64,)).float()
    with torch.no_grad():
        err = float((mine(z, steps, s) - ref(z, steps, s)).abs().max())
    return diff, err


# --------------------------------------------------------------------------------------------
# Timing.
# --------------------------------------------------------------------------------------------


def time_stage(step, warmup, steps, min_steps, budget):
    t_warm = []
    for _ in range(max(1, warmup)):
        t0 = time.perf_counter()
        loss = step()
        t_warm.append(time.perf_counter() - t0)
        if not math.isfinite(loss):
            raise RuntimeError(f"non-finite loss {loss} during warm-up")
    per = min(t_warm[-2:]) if len(t_warm) > 1 else t_warm[-1]
    n = steps if per * steps <= budget else max(min_steps, int(budget / per))
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        step()
        ts.append(time.perf_counter() - t0)
    ms = sorted(t * 1e3 for t in ts)
    p90 = statistics.quantiles(ms, n=10, method="inclusive")[-1] if len(ms) > 1 else ms[0]
    med = statistics.median(ms)
    return {"steps_timed": n, "warmup": len(t_warm), "median_ms": med, "p90_ms": p90, "mean_ms": statistics.fmean(ms),
            "min_ms": ms[0], "steps_per_s": 1e3 / med, "times_ms": [t * 1e3 for t in ts]}


def cpu_name():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=1, help="torch.set_num_threads (default 1)")
    ap.add_argument("--presets", default="cpu,paper", help="comma list of cpu, paper")
    ap.add_argument("--config", action="append", default=[], help="resolved train_config.json to time as well")
    ap.add_argument("--stages", default="vae,diffusion,qv")
    ap.add_argument("--steps", type=int, default=30, help="timed steps per stage (default 30)")
    ap.add_argument("--min-steps", type=int, default=8, help="fewest timed steps for a slow stage")
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--budget", type=float, default=90.0, help="seconds of timed steps per stage before cutting --steps")
    ap.add_argument("--gru", choices=["native", "loop", "both"], default="native")
    ap.add_argument("--pool-states", type=int, default=1024, help="V-target latent pool states (synthetic)")
    ap.add_argument("--buffer", type=int, default=124_997, help="replay-buffer segments (umaze cpu run: 124997)")
    ap.add_argument("--bundle", default=os.path.join(REPO, "models", "maze2d-umaze"))
    ap.add_argument("--prior-weights", default="/work/runs/umaze-cpu/weights/prior.safetensors")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="write results to this file")
    a = ap.parse_args()

    torch.set_num_threads(a.threads)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass
    torch.manual_seed(a.seed)
    started = datetime.datetime.now().astimezone()
    load0 = os.getloadavg()

    presets = []
    for p in [x for x in a.presets.split(",") if x]:
        presets.append((p, {"cpu": cpu_config, "paper": paper_config}[p]()))
    for path in a.config:
        with open(path) as f:
            presets.append((os.path.basename(os.path.dirname(os.path.abspath(path))) or path, json.load(f)))

    # ---- checks
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, python {platform.python_version()}, "
          f"cpu: {cpu_name()} x{os.cpu_count()}")
    rows, ok, nets = check_parameters(presets[0][1], a.bundle, a.prior_weights)
    print("\n| network | torch params | rust params (safetensors) | tensors | match |")
    print("|---|---:|---:|---:|:-:|")
    for r in rows:
        print(f"| {r['network']} | {r['torch']:,} | {r['rust'] if r['rust'] is None else format(r['rust'], ',')} "
              f"| {r.get('tensors', '-')} | {'yes' if r['match'] else 'NO'} |")
    gru_err = check_gru(presets[0][1])
    print(f"\nloop BiGru (Rust mirror) vs torch.nn.GRU: max |diff| (outputs, h_n, input grad) = {gru_err:.2e}")
    ref = check_reference_denoiser(nets["denoiser"]) if ok else None
    if ref is not None:
        print(f"scripts/torch_denoiser.py Denoiser: {ref[0]} fewer parameters (null_state, unused there), "
              f"max |output diff| on bundle weights = {ref[1]:.2e}")
    if gru_err > 1e-4 or (ref is not None and (ref[1] > 1e-4 or ref[0] != nets["denoiser"].null_state.numel())):
        ok = False
        print("FAIL: a functional check did not match", file=sys.stderr)
    if not ok:
        print("FAIL: parameter/architecture checks failed; not timing.", file=sys.stderr)
        sys.exit(1)

    # ---- timing
    stages = [s for s in a.stages.split(",") if s]
    results = []
    gru_impls = ["native", "loop"] if a.gru == "both" else [a.gru]
    for pname, cfg in presets:
        for stage in stages:
            variants = [(f"vae (GRU {g})", lambda g=g: VaeStage(cfg, g)) for g in gru_impls] if stage == "vae" else \
                [("diffusion", lambda: DiffusionStage(cfg))] if stage == "diffusion" else \
                [("qv", lambda: QvStage(cfg, a.pool_states, a.buffer))]
            for label, build in variants:
                torch.manual_seed(a.seed)
                st = build()
                if stage == "vae":
                    shape = f"B={st.batch}, H={st.h}, prior T={st.sched.steps}"
                elif stage == "diffusion":
                    shape = f"B={st.batch}, T={st.sched.steps}, drop={st.c['drop_prob']}"
                else:
                    shape = f"B={st.batch}, latents/state={st.n_lat}"
                r = time_stage(st.step, a.warmup, a.steps, a.min_steps, a.budget)
                r.update({"preset": pname, "stage": label, "shape": shape, "trained_params": st.trained,
                          "loadavg_after": os.getloadavg()})
                results.append(r)
                print(f"  {pname:>6} {label:<18} {shape:<34} median {r['median_ms']:9.2f} ms  "
                      f"p90 {r['p90_ms']:9.2f} ms  ({r['steps_timed']} steps, load {r['loadavg_after'][0]:.2f})",
                      flush=True)
                del st

    finished = datetime.datetime.now().astimezone()
    load1 = os.getloadavg()
    print(f"\nPyTorch {torch.__version__}, torch.set_num_threads({a.threads}); one full optimiser step "
          f"(batch draw, forward, backward, grad norm/clip, Adam{', Polyak' if 'qv' in stages else ''})")
    print(f"wall clock {started:%Y-%m-%d %H:%M:%S %Z} -> {finished:%H:%M:%S} "
          f"({(finished - started).total_seconds():.0f} s); load average (1/5/15 min) at start "
          f"{load0[0]:.2f}/{load0[1]:.2f}/{load0[2]:.2f}, at end {load1[0]:.2f}/{load1[1]:.2f}/{load1[2]:.2f} "
          f"on {os.cpu_count()} cores\n")
    print("| preset | stage | batch | trained params | steps timed | median ms/step | p90 ms/step | steps/s | load1 |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|")
    for r in results:
        print(f"| {r['preset']} | {r['stage']} | {r['shape']} | {r['trained_params']:,} | {r['steps_timed']} | "
              f"{r['median_ms']:.1f} | {r['p90_ms']:.1f} | {r['steps_per_s']:.2f} | {r['loadavg_after'][0]:.2f} |")

    if a.json:
        out = {"torch": torch.__version__, "python": platform.python_version(), "threads": a.threads,
               "cpu": cpu_name(), "cores": os.cpu_count(), "started": started.isoformat(),
               "finished": finished.isoformat(), "loadavg_start": load0, "loadavg_end": load1,
               "args": vars(a), "parameter_check": rows, "gru_loop_vs_native_max_diff": gru_err,
               "reference_denoiser": None if ref is None else {"param_diff": ref[0], "max_abs_diff": ref[1]},
               "results": results}
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2)
        print(f"\nwrote {a.json}")


if __name__ == "__main__":
    main()
