"""One optimiser step of each training stage, as the Rust loop computes it (src/train/vae.rs,
diffusion.rs, qv.rs), on synthetic random data of the configured shapes. Each stage's
``step()`` returns the loss (float) after drawing a batch, forward, backward, grad norm (+ clip),
the Adam update (and for Q/V the PER update and the Polyak update)."""

import copy

import torch

from .blocks import gauss_kl, gauss_log_prob
from .diffusion import Schedule
from .networks import Denoiser, AuxDenoiser, SkillModel, TwinQ, ValueNet
from .optim import expectile, make_adam, optimise
from .replay import PrioritizedReplay


class VaeStage:
    """Stage 1 (β-VAE + auxiliary denoiser) on ``n_segments`` synthetic H-step segments."""
    def __init__(self, cfg, gru_impl, n_segments=4096):
        m, c = cfg["models"], cfg["vae"]
        self.c, self.h = c, cfg["data"]["horizon"]
        sk = m["skill"]
        self.latent, self.batch = sk["latent_dim"], c["batch"]
        self.skill, self.prior = SkillModel(sk), AuxDenoiser(m["aux_denoiser"])
        self.skill.encoder.gru_impl = gru_impl
        self.sched = Schedule(m["aux_denoiser_steps"], m["schedule"]["beta_start"], m["schedule"]["beta_end"])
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
        z_prior = z.detach() if c["aux_detach_z"] else z
        js = torch.randint(1, self.sched.steps + 1, (b,))
        zj = self.sched.add_noise(z_prior, torch.randn(b, lat), js)
        pred = self.prior(zj, js.float(), s0)
        prior = (((pred - z_prior).square().sum(1)) * self.w[js]).mean()
        total = action_nll + kl * c["beta"] + state_nll + prior
        loss = total.item()  # Rust reads every term back; one sync is enough on the CPU
        optimise(self.opt, self.params, total, c["adam"]["clip_grad_norm"])
        return loss


class DiffusionStage:
    """Stage 2 (latent denoiser) on ``n_encoded`` synthetic (state, latent) pairs."""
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
    """Stage 3 (V expectile step, then twin-Q step with PER and Polyak) on a synthetic replay
    buffer of ``buffer`` segments and a latent pool of ``pool_states`` states."""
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
