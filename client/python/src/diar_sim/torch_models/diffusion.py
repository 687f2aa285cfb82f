"""The linear-β diffusion schedule of src/diffusion/schedule.rs, in f64 like the Rust code."""

import torch


class Schedule:
    """Linear β_1..β_T; ``alpha_bar`` (T+1,) f64 with ᾱ_0 = 1; ``signal`` / ``noise`` (T+1,) f32
    = √ᾱ / √(1-ᾱ)."""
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
