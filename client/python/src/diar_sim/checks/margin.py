"""``margin``: Adaptive Revaluation's margin set offline, from the data's own skills.

The server re-plans at step h of a plan made at s_t when V(s_{t+h}) > V(ŝ_{t+H}) + margin
(h = 0 is the check right after the plan). With an exact V and state decoder, a skill the data
really followed to a better state would never fail that test at margin 0. A learned V and decoder
fail it anyway, and how often is measurable without the env: replay the test on the dataset's own
H-step windows, each with its own encoder latent z = E[q(z | s, a)], ŝ_{t+H} the state decoder's
mean for (s_t, z) and s_{t+h} the window's recorded states.

A window is **interrupted** at a margin m when the test fails at some h in 0..H-1:
max_h V(s_{t+h}) - V(ŝ_{t+H}) > m. The calibrated margin for a rate α is the smallest margin at
which at most a fraction α of the data's recorded skills would be cut short as recorded (an
upper quantile of that per-window maximum). It is clamped at 0 (the paper's rule) when the
data already pass the test that often at margin 0, so it never makes the test stricter than the
paper's. The rule reads only the bundle and its training data; the evaluation env is never
consulted.

Windows lie within one episode: kitchen files by ``infos/demo``, AntMaze files by ``timeouts``
(:mod:`.segments`), maze2d files anywhere (one trajectory)."""

from __future__ import annotations

import numpy as np

from ..model_np import Bundle
from .revaluation_kitchen import percentiles
from .segments import dataset_windows, read_episodes, require_dims, window_starts

ALPHAS = (0.05, 0.1, 0.2)


def window_gaps(b: Bundle, obs, act, starts) -> np.ndarray:
    """The test's gap V(s_{t+h}) - V(ŝ_{t+H}) (S, H) on the windows starting at ``starts``, h = 0..H-1,
    ŝ_{t+H} the state decoder's mean for the window's first state and its encoder mean."""
    s_seq, a_seq = dataset_windows(b, obs, act, starts)
    z, _ = b.encode(s_seq, a_seq)
    v_future = b.value(b.predict_future(s_seq[:, 0], z)[0])
    return b.value(s_seq) - v_future[:, None]


def calibrated_margin(max_gap: np.ndarray, alpha: float) -> float:
    """max(0, the smallest m with at most a fraction ``alpha`` of ``max_gap`` above it): with k =
    floor(alpha · n), the (n − k)-th smallest value, so ties never push the rate above alpha."""
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must lie in (0, 1), got {alpha}")
    x = np.sort(np.asarray(max_gap, dtype=np.float64))
    k = int(np.floor(alpha * len(x) + 1e-9))
    return max(0.0, float(x[len(x) - 1 - k])) if k < len(x) else 0.0


def margin_check(bundle: str, dataset: str, windows: int = 4000, seed: int = 0, alphas=ALPHAS) -> dict:
    """See the module doc: the interruption rate of the data's windows at margin 0, at each
    calibrated margin, and the per-step failure rate, for ``windows`` windows drawn with ``seed``."""
    b = Bundle(bundle)
    obs, act, resets = read_episodes(dataset)
    require_dims(b, obs, act, dataset)
    starts = window_starts(len(obs), b.horizon, windows, np.random.default_rng(seed), resets)
    gaps = window_gaps(b, obs, act, starts)
    max_gap = gaps.max(axis=1)
    margins = {str(a): calibrated_margin(max_gap, a) for a in alphas}
    at = sorted({0.0, *margins.values()})
    return {
        "bundle": bundle, "dataset": dataset, "windows": int(len(starts)), "seed": seed, "horizon": b.horizon,
        "interrupted_at_margin": {str(m): float(np.mean(max_gap > m)) for m in at},
        "fails_per_step_at_margin": {str(m): float(np.mean(gaps > m)) for m in at},
        "fails_at_plan_step_0": float(np.mean(gaps[:, 0] > 0)),
        "max_gap_percentiles": percentiles(max_gap),
        "calibrated_margin": margins,
    }
