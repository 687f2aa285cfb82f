"""PyTorch reference timing of the DIAR latent denoiser (same architecture as
src/models/denoiser.rs, default sizes), run by hand: torch is a multi-GB install, so not in CI.

    python3 -m venv /tmp/torchvenv && /tmp/torchvenv/bin/pip install torch
    /tmp/torchvenv/bin/python scripts/torch_denoiser.py [--threads 1]

Prints the median time of one row-wise forward on 500 latents and of the grouped form (time and
state embeddings computed once and broadcast), matching `cargo bench --bench core`.
"""
import argparse
import math
import statistics
import time

import torch
from torch import nn


class ResBlock(nn.Module):
    def __init__(self, d, state_embed=256, time_embed=256):
        super().__init__()
        self.state_proj, self.state_norm = nn.Linear(state_embed, d), nn.LayerNorm(d)
        self.fc1, self.norm1 = nn.Linear(2 * d, d), nn.LayerNorm(d)
        self.film = nn.Linear(time_embed, 2 * d)
        self.fc2, self.norm2 = nn.Linear(d, d), nn.LayerNorm(d)
        self.act, self.d = nn.GELU(), d

    def forward(self, x, t_emb, s_emb):
        s = self.state_norm(self.state_proj(s_emb))
        if s.shape[0] != x.shape[0]:  # grouped: one state row broadcast over the latents
            s = s.expand(x.shape[0], -1)
        h = self.norm1(self.fc1(torch.cat([x, s], -1)))
        scale, shift = self.film(t_emb).chunk(2, -1)
        h = self.act(h * (1 + scale) + shift)
        return x + self.act(self.norm2(self.fc2(h)))


def emb_mlp(i, o):
    return nn.Sequential(nn.Linear(i, o), nn.LayerNorm(o), nn.GELU(), nn.Linear(o, o), nn.LayerNorm(o), nn.GELU())


class Denoiser(nn.Module):
    def __init__(self, obs=4, latent=16, widths=(128, 32, 16, 8)):
        super().__init__()
        self.time, self.state = emb_mlp(128, 256), emb_mlp(obs, 256)
        self.input = nn.Linear(latent, widths[0])
        self.down = nn.ModuleList(ResBlock(d) for d in widths)
        resize = lambda a, b: nn.Sequential(nn.Linear(a, b), nn.LayerNorm(b), nn.GELU())
        self.down_proj = nn.ModuleList(resize(widths[i], widths[i + 1]) for i in range(len(widths) - 1))
        self.up_proj = nn.ModuleList(resize(widths[i + 1], widths[i]) for i in range(len(widths) - 1))
        self.up = nn.ModuleList(ResBlock(widths[i]) for i in range(len(widths) - 1))
        self.final_block, self.output = ResBlock(widths[0]), nn.Linear(widths[0], latent)

    def forward(self, z, steps, states):
        half = 64
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half) / half)
        args = steps[:, None] * freqs[None]
        t_emb = self.time(torch.cat([args.sin(), args.cos()], -1))
        s_emb = self.state(states)
        x_in = self.input(z)
        x, skips = x_in, []
        for i, b in enumerate(self.down):
            h = b(x, t_emb, s_emb)
            x = self.down_proj[i](h) if i < len(self.down_proj) else h
            skips.append(h)
        for i in reversed(range(len(self.up))):
            x = self.up[i](self.up_proj[i](x) + skips[i], t_emb, s_emb)
        return self.output(self.final_block(x + x_in, t_emb, s_emb))


def bench(f, reps):
    f()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts) * 1e3


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reps", type=int, default=30)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    net = Denoiser().eval()
    z, s = torch.randn(500, 16), torch.randn(500, 4)
    with torch.inference_mode():
        row = bench(lambda: net(z, torch.full((500,), 250.0), s), a.reps)
        grouped = bench(lambda: net(z, torch.full((1,), 250.0), s[:1]), a.reps)
        ddim = bench(lambda: [net(z, torch.full((1,), float(t)), s[:1]) for t in range(10)], max(3, a.reps // 5))
    print(f"torch {torch.__version__}, threads {a.threads}")
    print(f"denoiser forward, batch 500 (row-wise):      {row:8.3f} ms")
    print(f"denoiser grouped forward, 1 state x 500:     {grouped:8.3f} ms")
    print(f"10 grouped forwards (DDIM-10 network cost):  {ddim:8.3f} ms")


if __name__ == "__main__":
    main()
