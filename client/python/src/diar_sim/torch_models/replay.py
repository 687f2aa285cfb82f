"""Prioritised replay with the semantics of src/train/per.rs."""

import torch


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
