"""PyTorch reference timing of one DIAR TRAINING step per stage, on the CPU.

The networks and exactly what one optimiser step of each training stage computes in the Rust
code, in PyTorch (the shared mirrors in ``diar_sim.torch_models``), to compare step speed
against candle:

* ``vae``       -- src/train/vae.rs: SkillModel (state-embedding MLP -> 2-layer bidirectional GRU
  -> Gaussian head; policy / state decoder / state prior Gaussian MLPs, ReLU, no LayerNorm) plus the
  AuxDenoiser auxiliary diffusion loss L4, one Adam over both networks.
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
bundle (``--bundle``, default ``models/maze2d-umaze`` of this checkout; the VAE's transformer
prior is not in a bundle: ``--prior-weights`` names a run's prior safetensors, unchecked without
it) and checks that the loop GRU (a line-by-line mirror of src/nn/bigru.rs) equals
``torch.nn.GRU``. Any mismatch aborts with exit status 1.

Every hyper-parameter comes from the Rust configuration: ``--config-json FILE`` (the JSON that
``diar config --preset P`` prints, or a run's ``train_config.json``), else ``diar config --preset
P`` run for each of ``--presets`` (``--diar-bin``, see ``diar_sim.torch_models.config``).

Usage (torch is not a dependency of diar-sim; install it into the project venv by hand):

    .venv/bin/pip install torch      # the CPU build is enough
    cargo run --release --features cli --bin diar -- config --preset cpu > /tmp/cpu.json
    .venv/bin/python scripts/torch_train_bench.py --config-json /tmp/cpu.json [--threads 1]
        [--stages vae,diffusion,qv] [--steps 30] [--warmup 5] [--budget 90] [--gru native|loop|both]
        [--bundle DIR] [--prior-weights FILE] [--json OUT.json]
    .venv/bin/python scripts/torch_train_bench.py --diar-bin target/release/diar --presets cpu,paper

``--gru native`` (default) uses torch.nn.GRU's fused CPU kernel for the encoder; ``loop`` uses the
step-by-step mirror of the Rust BiGru (same parameters, same math); ``both`` times the VAE stage
with each. A stage whose warm-up step is slow runs fewer timed steps, so that the timed part stays
within ``--budget`` seconds (never fewer than ``--min-steps``). Timings are noisy when other jobs
share the cores: the table is printed with the wall-clock time and the load average.
"""
import argparse
import datetime
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import torch

from diar_sim.torch_models.blocks import bigru_loop
from diar_sim.torch_models.config import add_config_args, configs_from_args
from diar_sim.torch_models.networks import Denoiser, AuxDenoiser, SkillEncoder, SkillModel, TwinQ, ValueNet
from diar_sim.torch_models.safetensors import read_safetensors
from diar_sim.torch_models.stages import DiffusionStage, QvStage, VaeStage

REPO = Path(__file__).resolve().parents[1]


def check_parameters(cfg, bundle_dir, prior_path):
    """Each network's parameter names, shapes and count against the Rust safetensors (a network
    whose file is None is not checked). Returns (table rows, all matched, {name: network})."""
    m = cfg["models"]
    nets = [("skill (encoder+policy+state_decoder+state prior)", SkillModel(m["skill"]),
             os.path.join(bundle_dir, "skill.safetensors")),
            ("prior transformer (VAE aux. loss)", AuxDenoiser(m["aux_denoiser"]), prior_path),
            ("denoiser (U-Net)", Denoiser(m["denoiser"]), os.path.join(bundle_dir, "denoiser.safetensors")),
            ("twin Q", TwinQ(m["q"]), os.path.join(bundle_dir, "q.safetensors")),
            ("value", ValueNet(m["value"]), os.path.join(bundle_dir, "value.safetensors"))]
    rows, ok = [], True
    for name, net, path in nets:
        mine = {k: tuple(v.shape) for k, v in net.state_dict().items()}
        torch_count = sum(p.numel() for p in net.parameters())
        if path is None:
            rows.append({"network": name, "torch": torch_count, "rust": None, "file": None, "match": None})
            continue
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
        shown = os.path.relpath(path, REPO) if Path(path).resolve().is_relative_to(REPO) else path
        rows.append({"network": name, "torch": torch_count, "rust": rust_count, "tensors": len(rust),
                     "file": shown, "match": match})
    return rows, ok, {n.split(" ")[0]: net for n, net, _ in nets}


def check_gru(cfg):
    """The loop BiGru (Rust mirror) equals torch.nn.GRU, forward and gradients: the max |diff|."""
    enc = SkillEncoder(cfg["models"]["skill"])
    x = torch.randn(3, cfg["data"]["horizon"], enc.gru.input_size, requires_grad=True)
    out_n, h_n = enc.gru(x)
    out_l, h_l = bigru_loop(enc.gru, x)
    g_n = torch.autograd.grad(h_n.sum() + out_n.square().sum(), x)[0]
    g_l = torch.autograd.grad(h_l.sum() + out_l.square().sum(), x)[0]
    diffs = [(out_n - out_l).abs().max(), (h_n - h_l).abs().max(), (g_n - g_l).abs().max()]
    return max(float(d.detach()) for d in diffs)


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
    c0 = time.process_time()
    for _ in range(n):
        t0 = time.perf_counter()
        step()
        ts.append(time.perf_counter() - t0)
    # Process CPU time (all threads) per step: unlike wall time, not inflated by other jobs.
    cpu_ms = (time.process_time() - c0) / n * 1e3
    ms = sorted(t * 1e3 for t in ts)
    p90 = statistics.quantiles(ms, n=10, method="inclusive")[-1] if len(ms) > 1 else ms[0]
    med = statistics.median(ms)
    return {"steps_timed": n, "warmup": len(t_warm), "median_ms": med, "p90_ms": p90, "cpu_ms": cpu_ms, "mean_ms": statistics.fmean(ms),
            "min_ms": ms[0], "steps_per_s": 1e3 / med, "times_ms": [t * 1e3 for t in ts]}


def cpu_name():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()



def parse_args():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_config_args(ap, presets="cpu,paper")
    ap.add_argument("--threads", type=int, default=1, help="torch.set_num_threads (default 1)")
    ap.add_argument("--stages", default="vae,diffusion,qv")
    ap.add_argument("--steps", type=int, default=30, help="timed steps per stage (default 30)")
    ap.add_argument("--min-steps", type=int, default=8, help="fewest timed steps for a slow stage")
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--budget", type=float, default=90.0, help="seconds of timed steps per stage before cutting --steps")
    ap.add_argument("--gru", choices=["native", "loop", "both"], default="native")
    ap.add_argument("--pool-states", type=int, default=1024, help="V-target latent pool states (synthetic)")
    ap.add_argument("--buffer", type=int, default=124_997, help="replay-buffer segments (umaze cpu run: 124997)")
    ap.add_argument("--bundle", default=str(REPO / "models" / "maze2d-umaze"))
    ap.add_argument("--prior-weights", default=None,
                    help="the VAE's transformer prior of a run (not in a bundle); unchecked without it")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="write results to this file")
    return ap.parse_args()


def run_checks(a, cfg):
    """Prints the parameter table and the GRU check; exits 1 on any mismatch."""
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, python {platform.python_version()}, "
          f"cpu: {cpu_name()} x{os.cpu_count()}")
    rows, ok, _ = check_parameters(cfg, a.bundle, a.prior_weights)
    print("\n| network | torch params | rust params (safetensors) | tensors | match |")
    print("|---|---:|---:|---:|:-:|")
    for r in rows:
        verdict = "not checked" if r["match"] is None else "yes" if r["match"] else "NO"
        print(f"| {r['network']} | {r['torch']:,} | {r['rust'] if r['rust'] is None else format(r['rust'], ',')} "
              f"| {r.get('tensors', '-')} | {verdict} |")
    gru_err = check_gru(cfg)
    print(f"\nloop BiGru (Rust mirror) vs torch.nn.GRU: max |diff| (outputs, h_n, input grad) = {gru_err:.2e}")
    if gru_err > 1e-4:
        ok = False
        print("FAIL: a functional check did not match", file=sys.stderr)
    if not ok:
        print("FAIL: parameter/architecture checks failed; not timing.", file=sys.stderr)
        sys.exit(1)
    return rows, gru_err


def stage_variants(stage, cfg, a):
    """(label, constructor) of each timed variant of ``stage`` (the VAE once per --gru choice)."""
    if stage == "vae":
        gru_impls = ["native", "loop"] if a.gru == "both" else [a.gru]
        return [(f"vae (GRU {g})", lambda g=g: VaeStage(cfg, g)) for g in gru_impls]
    if stage == "diffusion":
        return [("diffusion", lambda: DiffusionStage(cfg))]
    return [("qv", lambda: QvStage(cfg, a.pool_states, a.buffer))]


def stage_shape(stage, st):
    """A short description of a built stage's batch shape."""
    if stage == "vae":
        return f"B={st.batch}, H={st.h}, prior T={st.sched.steps}"
    if stage == "diffusion":
        return f"B={st.batch}, T={st.sched.steps}, drop={st.c['drop_prob']}"
    return f"B={st.batch}, latents/state={st.n_lat}"


def time_all(a, presets, stages):
    """Times every stage variant of every config; returns one result row each."""
    results = []
    for pname, cfg in presets:
        for stage in stages:
            for label, build in stage_variants(stage, cfg, a):
                torch.manual_seed(a.seed)
                st = build()
                shape = stage_shape(stage, st)
                r = time_stage(st.step, a.warmup, a.steps, a.min_steps, a.budget)
                r.update({"preset": pname, "stage": label, "shape": shape, "trained_params": st.trained,
                          "loadavg_after": os.getloadavg()})
                results.append(r)
                print(f"  {pname:>6} {label:<18} {shape:<34} median {r['median_ms']:9.2f} ms  "
                      f"p90 {r['p90_ms']:9.2f} ms  cpu {r['cpu_ms']:9.2f} ms  "
                      f"({r['steps_timed']} steps, load {r['loadavg_after'][0]:.2f})",
                      flush=True)
                del st
    return results


def main():
    a = parse_args()
    presets = configs_from_args(a)
    torch.set_num_threads(a.threads)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass
    torch.manual_seed(a.seed)
    started = datetime.datetime.now().astimezone()
    load0 = os.getloadavg()
    rows, gru_err = run_checks(a, presets[0][1])
    stages = [s for s in a.stages.split(",") if s]
    results = time_all(a, presets, stages)

    finished = datetime.datetime.now().astimezone()
    load1 = os.getloadavg()
    print(f"\nPyTorch {torch.__version__}, torch.set_num_threads({a.threads}); one full optimiser step "
          f"(batch draw, forward, backward, grad norm/clip, Adam{', Polyak' if 'qv' in stages else ''})")
    print(f"wall clock {started:%Y-%m-%d %H:%M:%S %Z} -> {finished:%H:%M:%S} "
          f"({(finished - started).total_seconds():.0f} s); load average (1/5/15 min) at start "
          f"{load0[0]:.2f}/{load0[1]:.2f}/{load0[2]:.2f}, at end {load1[0]:.2f}/{load1[1]:.2f}/{load1[2]:.2f} "
          f"on {os.cpu_count()} cores\n")
    print("| preset | stage | batch | trained params | steps timed | median ms/step | p90 ms/step | cpu ms/step | steps/s | load1 |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in results:
        print(f"| {r['preset']} | {r['stage']} | {r['shape']} | {r['trained_params']:,} | {r['steps_timed']} | "
              f"{r['median_ms']:.1f} | {r['p90_ms']:.1f} | {r['cpu_ms']:.1f} | {r['steps_per_s']:.2f} | {r['loadavg_after'][0]:.2f} |")

    if a.json:
        out = {"torch": torch.__version__, "python": platform.python_version(), "threads": a.threads,
               "cpu": cpu_name(), "cores": os.cpu_count(), "started": started.isoformat(),
               "finished": finished.isoformat(), "loadavg_start": load0, "loadavg_end": load1,
               "args": vars(a), "configs": dict(presets), "parameter_check": rows,
               "gru_loop_vs_native_max_diff": gru_err, "results": results}
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2)
        print(f"\nwrote {a.json}")


if __name__ == "__main__":
    main()
