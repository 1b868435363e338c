"""Where the float32 kernel's tanh comes from, and how close it is.

    python -m benchmarks.float32_tanh

tanh(x) ~ x P(x^2) / Q(x^2) with P(0) = Q(0) = 1, P and Q of degree 4, on
[0, TANH_CLAMP] (beyond it the kernel returns +-1).  The fit: a linearised
least-squares start (x P - tanh Q = 0, reweighted by 1/Q, as Loeb's method),
then Nelder-Mead on the largest error over a grid.  Prints the refitted
coefficients, their largest error in float64 and, for the coefficients the
kernel ships (firmware_model/float32.py) and for Eigen's degree-13/6 fit it
replaced, the largest error of a float32 evaluation in the kernel's order
(Horner, then x P / Q, every operation rounded to float32) over every float32
in [2^-12, TANH_CLAMP].
``tests/test_float32.py`` checks the compiled function itself.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from ppaftc.firmware.float32 import TANH_CLAMP, TANH_DENOMINATOR, TANH_MAX_ERROR, TANH_NUMERATOR

DEGREE = 4
# Eigen's fast float tanh (the kernel's tanh before): x N(x^2) / D(x^2), clamped at TANH_CLAMP
EIGEN_NUMERATOR = (4.89352455891786e-03, 6.37261928875436e-04, 1.48572235717979e-05,
                   5.12229709037114e-08, -8.60467152213735e-11, 2.00018790482477e-13,
                   -2.76076847742355e-16)
EIGEN_DENOMINATOR = (4.89352518554385e-03, 2.26843463243900e-03, 1.18534705686654e-04,
                     1.19825839466702e-06)


def rational(numerator, denominator, x):
    """x P(x^2) / Q(x^2) in float64, coefficients lowest degree first."""
    c2 = x * x
    return x * np.polyval(numerator[::-1], c2) / np.polyval(denominator[::-1], c2)


def fit(degree: int = DEGREE, clamp: float = TANH_CLAMP) -> tuple[np.ndarray, np.ndarray]:
    x = np.linspace(0.0, clamp, 4000)
    t = np.tanh(x)
    weight = np.ones_like(x)
    powers = [(x * x) ** k for k in range(1, degree + 1)]
    for _ in range(40):
        a = np.column_stack([x * p for p in powers] + [-t * p for p in powers])
        sol = np.linalg.lstsq(a * weight[:, None], (t - x) * weight, rcond=None)[0]
        weight = 1.0 / np.abs(np.polyval(np.r_[sol[degree:][::-1], 1.0], x * x))

    def split(p):
        return np.r_[1.0, p[:degree]], np.r_[1.0, p[degree:]]

    def worst(p):
        return np.max(np.abs(rational(*split(p), x) - t))
    for _ in range(2):
        sol = minimize(worst, sol, method="Nelder-Mead",
                       options={"maxiter": 40000, "xatol": 1e-14, "fatol": 1e-14}).x
    return split(sol)


def float32_error(numerator, denominator, clamp: float = TANH_CLAMP) -> tuple[float, float]:
    """(largest |error|, its x) of the kernel's float32 evaluation over every float32 in
    [2^-12, clamp] (tanh is odd, and below 2^-12 it is x to within 3e-11), and at the
    clamp, beyond which the kernel returns 1 (tests/test_float32.py checks the compiled
    function the same way)."""
    f = np.float32
    lo, hi = (int(np.array(v, dtype=f).view(np.uint32)) for v in (2.0 ** -12, clamp))
    worst, worst_x = 1.0 - float(np.tanh(float(f(clamp)))), float(f(clamp))
    for start in range(lo, hi, 1 << 24):
        xs = np.arange(start, min(start + (1 << 24), hi), dtype=np.uint32).view(f)
        c2 = xs * xs

        def horner(coefficients):
            acc = np.full_like(xs, f(coefficients[-1]))
            for c in reversed(coefficients[:-1]):
                acc = acc * c2 + f(c)
            return acc
        got = xs * horner(numerator) / horner(denominator)
        err = np.abs(got.astype(np.float64) - np.tanh(xs.astype(np.float64)))
        i = int(np.argmax(err))
        if err[i] > worst:
            worst, worst_x = float(err[i]), float(xs[i])
    return worst, worst_x


def main() -> int:
    numerator, denominator = fit()
    x = np.linspace(0.0, TANH_CLAMP, 80001)
    print(f"refit, degree {DEGREE}/{DEGREE} in x^2 on [0, {TANH_CLAMP:.6g}]:")
    print("  P =", ", ".join(f"{c:.15g}" for c in numerator))
    print("  Q =", ", ".join(f"{c:.15g}" for c in denominator))
    worst64 = np.max(np.abs(rational(numerator, denominator, x) - np.tanh(x)))
    print(f"  largest error in float64: {worst64:.3g}")
    fits = (("shipped (firmware_model/float32.py)", (TANH_NUMERATOR, TANH_DENOMINATOR)),
            ("Eigen's degree-13/6, before", (EIGEN_NUMERATOR, EIGEN_DENOMINATOR)))
    for name, (n, d) in fits:
        err, at = float32_error(np.array(n), np.array(d))
        # a coefficient of 1 is an immediate (VMOV), every other one a load from the pool
        loads = sum(c != 1.0 for c in (*n, *d))
        print(f"{name}: {loads} coefficients to load, largest float32 error {err:.3g} "
              f"at x = {at:.9g}")
    print(f"(beyond the clamp {TANH_CLAMP:.6g} the kernel returns 1: 1 - tanh(clamp) = "
          f"{1.0 - np.tanh(TANH_CLAMP):.3g}; the stated bound is {TANH_MAX_ERROR:.2g})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
