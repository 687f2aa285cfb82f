"""The Rust networks (src/models) in PyTorch; attribute names reproduce the Rust parameter names,
so a bundle's safetensors load with ``strict=True``. Every constructor takes the network's
section of the resolved ``TrainConfig`` (``cfg["models"]["skill"]``, ...), see :mod:`.config`."""

import math

import torch
import torch.nn.functional as F
from torch import nn

from .blocks import GaussianHead, activation, bigru_loop, embed_mlp, head_mlp, sinusoidal_embedding


class SkillEncoder(nn.Module):
    """q(z | s_{0:H}, a_{0:H}): states (B, H, obs), actions (B, H, act) -> (mean, std) (B, latent)."""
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
    """MLP trunk + :class:`GaussianHead`: x (..., inp) -> (mean, std) (..., out)."""
    def __init__(self, inp, out, c):
        super().__init__()
        self.trunk = embed_mlp([inp, c["hidden"], c["hidden"]], c["activation"], False)
        self.head = GaussianHead(c["hidden"], c["hidden"], out, c["activation"], c["min_std"])

    def forward(self, x):
        return self.head(self.trunk(x))


class SkillModel(nn.Module):
    """The β-VAE's networks: encoder, policy π(a|s,z), state decoder f(s_{t+H}|s,z), state prior p(z|s)."""
    def __init__(self, c):
        super().__init__()
        sz = c["obs_dim"] + c["latent_dim"]
        self.encoder = SkillEncoder(c)
        self.policy = ConditionalGaussian(sz, c["act_dim"], c)
        self.state_decoder = ConditionalGaussian(sz, c["obs_dim"], c)
        self.prior = ConditionalGaussian(c["obs_dim"], c["latent_dim"], c)


class PriorBlock(nn.Module):
    """Pre-norm transformer block of src/models/aux_denoiser.rs (GELU-erf FFN, always)."""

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


class AuxDenoiser(nn.Module):
    """The VAE's auxiliary denoiser: (z_j (B, latent), j (B,), s0 (B, obs)) -> predicted z0 (B, latent)."""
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
    """One U-Net block of width d: state-conditioned, FiLM on the time embedding, residual."""
    def __init__(self, d, c):
        super().__init__()
        self.state_proj, self.state_norm = nn.Linear(c["state_embed"], d), nn.LayerNorm(d)
        self.fc1, self.norm1 = nn.Linear(2 * d, d), nn.LayerNorm(d)
        self.film = nn.Linear(c["time_embed"], 2 * d)
        self.fc2, self.norm2 = nn.Linear(d, d), nn.LayerNorm(d)
        self.act, self.d = activation(c["activation"]), d

    def forward(self, x, t_emb, s_emb):
        """x (B, d); t_emb (B or 1, time_embed); s_emb (B or 1, state_embed): one row of either
        is broadcast over the B latents (the grouped form of the samplers)."""
        s = self.state_norm(self.state_proj(s_emb))
        if s.shape[0] != x.shape[0]:
            s = s.expand(x.shape[0], -1)
        h = self.norm1(self.fc1(torch.cat([x, s], -1)))
        film = self.film(t_emb)
        scale, shift = film[:, :self.d], film[:, self.d:]
        h = self.act(h * (scale + 1.0) + shift)
        return x + self.act(self.norm2(self.fc2(h)))


class Resize(nn.Module):
    """Linear -> LayerNorm -> activation between U-Net widths a -> b."""
    def __init__(self, a, b, act):
        super().__init__()
        self.fc, self.norm, self.act = nn.Linear(a, b), nn.LayerNorm(b), activation(act)

    def forward(self, x):
        return self.act(self.norm(self.fc(x)))


class Denoiser(nn.Module):
    """src/models/denoiser.rs. ``forward(z (B, latent), steps (B or 1,), states (B or 1, obs),
    keep (B, 1) or None)`` -> predicted z0 (B, latent): row-wise as in training, or grouped (one
    step and one state broadcast over B latents) as in the samplers. ``keep`` mixes each row's
    state embedding with the learned null embedding (classifier-free guidance dropout)."""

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
    """One Q head: (s (B, obs), z (B, latent)) -> Q (B,)."""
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
    """The twin Q heads q1, q2 (each a :class:`QNet`)."""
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
    """V: s (B, obs) -> V (B,)."""
    def __init__(self, c):
        super().__init__()
        act = c["activation"]
        self.inputs = list(c.get("inputs") or [])  # observation columns V reads (all when empty)
        width = len(self.inputs) or c["obs_dim"]
        self.state_enc = embed_mlp([width, c["state_embed"], c["state_embed"]], act, True)
        self.head = head_mlp([c["state_embed"], *c["hidden"], 1], act, True)

    def forward(self, s):
        if self.inputs:
            s = s[..., self.inputs]
        return self.head(self.state_enc(s)).squeeze(-1)
