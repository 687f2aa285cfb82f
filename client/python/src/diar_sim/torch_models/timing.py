"""Wall-clock timing for the PyTorch comparison scripts (``scripts/torch_*.py``); no torch needed."""
import statistics
import time


def timed(f, reps):
    """Milliseconds of ``reps`` calls of ``f`` after one warm-up call: ``{"p50": ..., "p99": ...}``."""
    f()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        ts.append((time.perf_counter() - t) * 1e3)
    ts.sort()
    return {"p50": statistics.median(ts), "p99": ts[min(len(ts) - 1, round((len(ts) - 1) * 0.99))]}
