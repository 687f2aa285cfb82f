"""Optimiser steps as src/train/adam.rs takes them (plain Adam; the global gradient norm is always
computed, as the Rust code logs it, and clipped to when ``clip_grad_norm > 0``), and the
expectile loss of the V update."""

import torch


def make_adam(params, a):
    """torch Adam with an ``AdamConfig`` section's lr, betas and eps (weight decay 0, as the paper)."""
    return torch.optim.Adam(params, lr=a["lr"], betas=(a["beta1"], a["beta2"]), eps=a["eps"],
                            weight_decay=0.0)


def grad_norm_and_clip(params, clip):
    """The global L2 norm of the gradients (float), which are scaled to ``clip`` when it is > 0 and exceeded."""
    grads = [p.grad for p in params if p.grad is not None]
    norm = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads]))
    n = float(norm)
    if clip > 0 and n > clip:
        scale = clip / (n + 1e-12)
        torch._foreach_mul_(grads, scale)
    return n


def optimise(opt, params, loss, clip):
    """Backward, grad norm (+ clip) and one Adam step; returns the grad norm."""
    opt.zero_grad(set_to_none=True)
    loss.backward()
    gn = grad_norm_and_clip(params, clip)
    opt.step()
    return gn


def expectile(u, tau):
    """The expectile loss |τ - 1(u < 0)| u², elementwise."""
    return torch.where(u < 0, 1.0 - tau, tau) * u.square()
