"""(cos a, sin a) by fdlibm's argument reduction and kernels, inlined: its accuracy against
mpmath and its cost against glibc's sincos (what Numba calls for math.cos + math.sin).
A measurement for benchmarks/engine.md, not engine code."""
import math
import time

import numpy as np
from numba import njit

INV_PIO2 = 6.36619772367581382433e-01
PIO2_1 = 1.57079632673412561417e+00   # first 33 bits of pi/2
PIO2_1T = 6.07710050650619224932e-11  # pi/2 - PIO2_1
PIO2_2 = 6.07710050630396597660e-11   # second 33 bits
PIO2_2T = 2.02226624879595063154e-21
PIO2_3 = 2.02226624871116645580e-21   # third 33 bits
PIO2_3T = 8.47842766036889956997e-32
S1, S2, S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
S4, S5, S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
C1, C2, C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
C4, C5, C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11
LIMIT = 1.0e6  # |a| below which fn * PIO2_1 is exact (|fn| < 2^20)


@njit(inline="always", error_model="numpy")
def _exponent(x):
    """The biased exponent of x (its high word's bits 20-30)."""
    return (np.int64(np.float64(x).view(np.int64)) >> 52) & 0x7FF


@njit(inline="always", error_model="numpy")
def sincos(a):
    fn = np.rint(a * INV_PIO2)
    r = a - fn * PIO2_1
    w = fn * PIO2_1T  # first round, good to 85 bits
    x = r - w
    # fdlibm's further rounds, taken only after a cancellation (exponent drop > 16, > 49)
    if _exponent(a) - _exponent(x) > 16:
        t = r
        w = fn * PIO2_2
        r = t - w
        w = fn * PIO2_2T - ((t - r) - w)
        x = r - w
        if _exponent(a) - _exponent(x) > 49:
            t = r
            w = fn * PIO2_3
            r = t - w
            w = fn * PIO2_3T - ((t - r) - w)
    x = r - w
    y = (r - x) - w
    z = x * x
    # __kernel_sin(x, y, 1)
    v = z * x
    rs = S2 + z * (S3 + z * (S4 + z * (S5 + z * S6)))
    ks = x - ((z * (0.5 * y - v * rs) - y) - v * S1)
    # __kernel_cos(x, y)
    rc = z * (C1 + z * (C2 + z * (C3 + z * (C4 + z * (C5 + z * C6)))))
    hz = 0.5 * z
    wc = 1.0 - hz
    kc = wc + (((1.0 - wc) - hz) + (z * rc - x * y))
    q = np.int64(fn) & 3
    c = kc if q == 0 else (-ks if q == 1 else (-kc if q == 2 else ks))
    s = ks if q == 0 else (kc if q == 1 else (-ks if q == 2 else -kc))
    return c, s


@njit(error_model="numpy")
def many(a, out):
    for i in range(a.shape[0]):
        c, s = sincos(a[i])
        out[i, 0] = c
        out[i, 1] = s


@njit(error_model="numpy")
def libm(a, out):
    for i in range(a.shape[0]):
        out[i, 0] = math.cos(a[i])
        out[i, 1] = math.sin(a[i])


def ulp_errors(a, vals):
    """Largest error of (cos, sin) values in ulps, against mpmath at 113 bits."""
    import mpmath

    mpmath.mp.prec = 113
    worst = 0.0
    for ai, (c, sn) in zip(a, vals, strict=True):
        m = mpmath.mpf(float(ai))
        for v, ref in ((c, mpmath.cos(m)), (sn, mpmath.sin(m))):
            worst = max(worst, abs(float((mpmath.mpf(float(v)) - ref) / np.spacing(abs(v)))))
    return worst


if __name__ == "__main__":
    # PYTHONPATH=. python3 benchmarks/pair_loop/sincos.py
    rng = np.random.default_rng(1)
    ranges = ((-0.78, 0.78), (0.8, 2.4), (-40.0, 40.0), (1e4, 2e4), (1e5, 1e6))
    for lo, hi in ranges:
        a = rng.uniform(lo, hi, 5000)
        own = np.empty((a.size, 2))
        ref = np.empty((a.size, 2))
        many(a, own)
        libm(a, ref)
        print(f"[{lo:g}, {hi:g}]: max error own {ulp_errors(a, own):.3f} ulp, "
              f"libm {ulp_errors(a, ref):.3f} ulp; equal to libm {np.mean(own == ref):.3f}")
    near = np.arange(1, 4001) * (np.pi / 2)  # the doubles nearest multiples of pi/2
    own = np.empty((near.size, 2))
    many(near, own)
    print(f"near multiples of pi/2: max error own {ulp_errors(near, own):.3f} ulp")
    b = rng.uniform(-4, 4, 350)
    ob = np.empty((350, 2))
    for _ in range(5):
        t0 = time.process_time()
        for _ in range(20000):
            many(b, ob)
        t1 = time.process_time()
        for _ in range(20000):
            libm(b, ob)
        t2 = time.process_time()
        print(f"own {1e9 * (t1 - t0) / 20000 / 350:.1f} ns a call, glibc "
              f"{1e9 * (t2 - t1) / 20000 / 350:.1f} ns (350 angles a loop, call included)")
