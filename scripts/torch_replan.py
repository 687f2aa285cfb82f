"""PyTorch and plain-GEMM reference timings of one DIAR re-plan, for ``cargo bench --bench planner``.

A re-plan (Algorithm 2, lines 4-8) samples ``n`` latents for one state with DDIM (``--ddim-steps``,
eta = 0) from the latent denoiser and ranks them with min(Q1, Q2). This script loads a bundle's
trained weights into the PyTorch mirrors (``diar_sim.torch_models.networks``) and times it three
ways, on ``--threads`` threads:

* ``torch_mirror``: the mirrors' grouped forward (time and state embeddings computed once per
  call and broadcast; Q's state features expanded per latent), the form the reference code uses;
* ``torch_split``: the same networks with the algebra the Rust fused path uses: each block's
  state share of ``fc1`` and the Q head's state share of its first layer computed once per plan,
  the FiLM factors once per step, so per latent only the latent path's GEMMs remain;
* ``gemm_numpy`` / ``gemm_torch``: only the per-latent GEMMs of ``torch_split`` (the weights each
  latent row meets: ``ddim_steps`` x the denoiser's latent path, plus both Q heads' latent path),
  as plain float32 products ``X (n, in) @ W (in, out)``, no bias, norm or activation: the floor
  a fused implementation can approach.

Prints one JSON object of medians (ms) and p99s. Needs torch and numpy (not CI dependencies):

    PYTHONPATH=client/python/src python scripts/torch_replan.py --bundle models/maze2d-large --threads 2
"""
import argparse
import json
import os
import sys


def parse():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bundle", default="models/maze2d-large")
    ap.add_argument("--n", type=int, default=500)
    ap.add_argument("--states", type=int, default=1, help="states planned in one call (k)")
    ap.add_argument("--ddim-steps", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reps", type=int, default=30)
    return ap.parse_args()


a = parse()
# BLAS thread counts must be set before numpy / torch load their libraries.
for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = str(a.threads)

import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "client", "python", "src"))
from diar_sim.torch_models.blocks import sinusoidal_embedding  # noqa: E402
from diar_sim.torch_models.networks import Denoiser, TwinQ  # noqa: E402
from diar_sim.torch_models.safetensors import read_safetensors  # noqa: E402
from diar_sim.torch_models.timing import timed  # noqa: E402


def load(net, path):
    w = read_safetensors(path, with_data=True)
    missing = net.load_state_dict(w, strict=True)
    assert not missing.missing_keys and not missing.unexpected_keys, missing
    return net.eval()


def ddim(manifest, steps):
    d = manifest["diffusion"]
    betas = np.linspace(d["beta_start"], d["beta_end"], d["steps"], dtype=np.float64)
    ab = np.concatenate([[1.0], np.cumprod(1.0 - betas)])  # ab[0] = 1, ab[j] for j = 1..T
    T = d["steps"]
    ts = sorted({max(1, (k * T) // steps) for k in range(1, steps + 1)}, reverse=True)
    coef = []
    for i, t in enumerate(ts):
        tp = ts[i + 1] if i + 1 < len(ts) else 0
        dd = np.sqrt(1.0 - ab[tp])
        inv = 1.0 / np.sqrt(1.0 - ab[t])
        coef.append((t, float(np.sqrt(ab[tp]) - dd * np.sqrt(ab[t]) * inv), float(dd * inv)))
    return coef


def main():
    torch.set_num_threads(a.threads)
    m = json.load(open(os.path.join(a.bundle, "manifest.json")))
    nets = m["networks"]
    den = load(Denoiser(nets["denoiser"]["config"]), os.path.join(a.bundle, nets["denoiser"]["file"]))
    q = load(TwinQ(nets["q"]["config"]), os.path.join(a.bundle, nets["q"]["file"]))
    coef = ddim(m, a.ddim_steps)
    k, n, latent = a.states, a.n, m["latent_dim"]
    g = torch.Generator().manual_seed(0)
    states = torch.randn(k, m["obs_dim"], generator=g)
    z0 = torch.randn(k * n, latent, generator=g)

    def mirror():
        z = z0
        s = states.repeat_interleave(n, 0) if k > 1 else states
        for t, ca, cb in coef:
            z = ca * den(z, torch.full((1,), float(t)), s) + cb * z
        return q.min_q_grouped(states, z.reshape(k, n, latent))

    # The split form: per-plan state terms and per-step FiLM factors, then the latent path.
    blocks = list(den.down) + list(den.up) + [den.final_block]

    def split_terms():
        s_emb = den.state(states)
        terms = []
        for b in blocks:
            w1 = b.fc1.weight
            s = b.state_norm(b.state_proj(s_emb))
            terms.append((w1[:, :b.d].t().contiguous(), (s @ w1[:, b.d:].t() + b.fc1.bias).repeat_interleave(n, 0)))
        return terms

    def step_terms(t):
        t_emb = den.time(sinusoidal_embedding(torch.full((1,), float(t)), den.tsin))
        return [b.film(t_emb) for b in blocks]

    def block(b, wx_term, film, x):
        wx, term = wx_term
        h = torch.nn.functional.layer_norm(torch.addmm(term, x, wx), (b.d,), b.norm1.weight, b.norm1.bias)
        h = b.act(h * (film[:, :b.d] + 1.0) + film[:, b.d:])
        return x + b.act(b.norm2(b.fc2(h)))

    levels = len(den.down)

    def q_terms():
        """Each head's state share of its first layer (with the bias), one row per latent."""
        out = []
        for head in (q.q1, q.q2):
            f = head.state_enc(states)
            fc0, e = head.head.fc0, f.shape[1]
            out.append((fc0.weight[:, e:].t().contiguous(), (f @ fc0.weight[:, :e].t() + fc0.bias).repeat_interleave(n, 0)))
        return out

    def q_split(z, qt):
        outs = []
        for head, (wz, term) in zip((q.q1, q.q2), qt):
            mlp, h = head.head, torch.addmm(term, head.latent_enc(z), wz)
            for i in range(mlp.n):
                if i > 0:
                    h = getattr(mlp, f"fc{i}")(h)
                if mlp.has_ln[i]:
                    h = getattr(mlp, f"ln{i}")(h)
                if mlp.activated[i]:
                    h = mlp.act(h)
            outs.append(h.squeeze(-1))
        return torch.minimum(outs[0], outs[1])

    def split():
        terms, qt = split_terms(), q_terms()
        z = z0
        for t, ca, cb in coef:
            films = step_terms(t)
            x_in = den.input(z)
            x, skips = x_in, []
            for i in range(levels):
                h = block(blocks[i], terms[i], films[i], x)
                x = den.down_proj[i](h) if i < levels - 1 else h
                skips.append(h)
            for i in reversed(range(levels - 1)):
                j = levels + i
                x = block(blocks[j], terms[j], films[j], den.up_proj[i](x) + skips[i])
            x = block(blocks[-1], terms[-1], films[-1], x + x_in)
            z = ca * den.output(x) + cb * z
        return q_split(z, qt)

    # Per-latent GEMM shapes of the split form: (in, out) of each product a latent row meets.
    shapes = []
    for _ in coef:
        shapes.append(den.input.weight.shape[::-1])
        for b in blocks:
            shapes += [(b.d, b.d), (b.d, b.d)]
        for r in list(den.down_proj) + list(den.up_proj):
            shapes.append(r.fc.weight.shape[::-1])
        shapes.append(den.output.weight.shape[::-1])
    for head in (q.q1, q.q2):
        lin = [mod for mod in head.latent_enc.modules() if isinstance(mod, torch.nn.Linear)]
        shapes += [w.weight.shape[::-1] for w in lin]
        hl = [mod for mod in head.head.modules() if isinstance(mod, torch.nn.Linear)]
        shapes.append((hl[0].weight.shape[1] - nets["q"]["config"]["state_embed"], hl[0].weight.shape[0]))
        shapes += [w.weight.shape[::-1] for w in hl[1:]]
    rows = k * n
    np_mats = [(np.random.rand(rows, i).astype(np.float32), np.random.rand(i, o).astype(np.float32)) for i, o in shapes]
    t_mats = [(torch.from_numpy(x), torch.from_numpy(w)) for x, w in np_mats]
    flops = sum(2.0 * rows * i * o for i, o in shapes)

    with torch.inference_mode():
        out = {
            "torch": torch.__version__,
            "threads": a.threads,
            "rows": rows,
            "per_latent_gflop": flops / 1e9,
            "torch_mirror": timed(mirror, a.reps),
            "torch_split": timed(split, a.reps),
            "gemm_numpy": timed(lambda: [x @ w for x, w in np_mats], a.reps),
            "gemm_torch": timed(lambda: [torch.mm(x, w) for x, w in t_mats], a.reps),
        }
        # The split form must compute what the mirror does.
        diff = float((mirror().flatten() - split().flatten()).abs().max())
        out["split_vs_mirror_max_abs_diff"] = diff
    print(json.dumps(out))


main()
