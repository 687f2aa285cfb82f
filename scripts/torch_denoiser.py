"""PyTorch reference timing of the DIAR latent denoiser (``diar_sim.torch_models.networks.Denoiser``,
the mirror of src/models/denoiser.rs, sized by the Rust configuration), run by hand: torch is a
multi-GB install, so not in CI.

    .venv/bin/pip install torch      # the CPU build is enough
    cargo run --release --features cli --bin diar -- config --preset cpu > /tmp/cpu.json
    .venv/bin/python scripts/torch_denoiser.py --config-json /tmp/cpu.json [--threads 1]
    .venv/bin/python scripts/torch_denoiser.py --diar-bin target/release/diar --presets paper

Prints, for each config, the median time of one row-wise forward on ``--batch`` latents and of
the grouped form (time and state embeddings computed once and broadcast), and of ``--ddim-steps``
grouped forwards; ``--batch 500`` and ``--ddim-steps 10`` are the sizes of ``cargo bench --bench
core`` (benches/core.rs), to compare against it.
"""
import argparse

import torch

from diar_sim.torch_models.config import add_config_args, configs_from_args
from diar_sim.torch_models.networks import Denoiser
from diar_sim.torch_models.timing import timed


def bench(f, reps):
    """Median milliseconds of ``reps`` calls of ``f`` after one warm-up call."""
    return timed(f, reps)["p50"]


def time_denoiser(cfg, batch, ddim_steps, reps):
    """(row-wise, grouped, ddim_steps grouped) median ms of the config's denoiser, at step T/2."""
    dc = cfg["models"]["denoiser"]
    net = Denoiser(dc).eval()
    z, s = torch.randn(batch, dc["latent_dim"]), torch.randn(batch, dc["obs_dim"])
    mid = float(cfg["models"]["schedule"]["steps"] // 2)
    with torch.inference_mode():
        row = bench(lambda: net(z, torch.full((batch,), mid), s), reps)
        grouped = bench(lambda: net(z, torch.full((1,), mid), s[:1]), reps)
        ddim = bench(lambda: [net(z, torch.full((1,), float(t)), s[:1]) for t in range(ddim_steps)],
                     max(3, reps // 5))
    return row, grouped, ddim


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_config_args(ap, presets="cpu")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reps", type=int, default=30)
    ap.add_argument("--batch", type=int, default=500, help="latents per forward (benches/core.rs: 500)")
    ap.add_argument("--ddim-steps", type=int, default=10, help="grouped forwards of a DDIM run (benches/core.rs: 10)")
    a = ap.parse_args()
    configs = configs_from_args(a)
    torch.set_num_threads(a.threads)
    print(f"torch {torch.__version__}, threads {a.threads}")
    for label, cfg in configs:
        row, grouped, ddim = time_denoiser(cfg, a.batch, a.ddim_steps, a.reps)
        widths = cfg["models"]["denoiser"]["widths"]
        print(f"{label}: denoiser widths {widths}, T={cfg['models']['schedule']['steps']}")
        print(f"  denoiser forward, batch {a.batch} (row-wise):      {row:8.3f} ms")
        print(f"  denoiser grouped forward, 1 state x {a.batch}:     {grouped:8.3f} ms")
        print(f"  {a.ddim_steps} grouped forwards (DDIM-{a.ddim_steps} network cost):  {ddim:8.3f} ms")


if __name__ == "__main__":
    main()
