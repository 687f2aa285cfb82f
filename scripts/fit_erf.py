"""Fits the polynomial erf approximation used by diar's fast GELU (src/nn/gelu.rs).

erf(x) ≈ x·P(s) with s = 2x²/C² − 1 ∈ [−1, 1] for |x| ≤ C = 3.9 (x clamped beyond, where
|erf| = 1 to within 3.5e-8), P a degree-14 polynomial from a Chebyshev least-squares fit of
erf(x)/x in float64. Checks the float32 Horner evaluation against math.erf and prints the
coefficients (highest degree first) as a Rust array.
Run: python3 scripts/fit_erf.py  (needs numpy)
"""
import math
import numpy as np

C, DEG = 3.9, 14
u = C**2 * (0.5 - 0.5 * np.cos(np.linspace(0, np.pi, 20000)))
x = np.sqrt(u)
x[0] = 1e-9
f = np.array([math.erf(v) for v in x]) / x
cheb = np.polynomial.chebyshev.Chebyshev.fit(u, f, DEG, domain=[0, C**2])
mono = np.polynomial.chebyshev.cheb2poly(cheb.coef)  # in s, lowest degree first

t = np.linspace(-8, 8, 400001).astype(np.float32)
xs = np.clip(t, -C, C)
s = (np.float32(2 / C**2) * xs * xs - np.float32(1)).astype(np.float32)
acc = np.zeros_like(s)
for c in mono[::-1]:
    acc = (acc * s + np.float32(c)).astype(np.float32)
ref = np.array([math.erf(v) for v in t.astype(np.float64)])
print(f"max |erf error| over [-8, 8], float32: {np.abs(xs * acc - ref).max():.2e}")
print("const ERF_POLY: [f32; %d] = [" % (DEG + 1))
for c in mono[::-1]:
    print(f"    {float(np.float32(c))!r},")
print("];")
