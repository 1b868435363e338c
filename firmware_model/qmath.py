"""Integer primitives with the exact semantics of the C kernel.

Every function here has a twin of the same name in the generated C kernel
(``firmware_model/templates/ppaftc_kernel.c``), written so that the two give
the same bits for every input:

* storage is int32, products and sums are formed in int64;
* ``asr`` is an arithmetic right shift (floor division by 2**n).  C leaves
  ``>>`` of a negative value implementation-defined, so the kernel computes
  it as ``~(~x >> n)``, which only shifts non-negative values;
* ``rshift_round`` rounds half up (towards +inf): ``floor((x + 2**(n-1)) / 2**n)``;
  a negative shift is an exact multiplication by 2**-n;
* ``sat32`` saturates to [INT32_MIN, INT32_MAX], never wraps, and counts
  each event in a ``SatCounter`` owned by the caller (one per step);
* ``qdiv`` divides by a normalised Newton reciprocal (no division instruction);
* ``rsqrt_q30`` is 1/sqrt by a table start and Newton iterations;
* ``tanh_q30`` interpolates a table linearly.

A negative number shifted by ``rshift_round`` rounds ties towards +inf, as
``QuantizationMode.TIES_POS`` of apytypes (the tests use apytypes as the oracle).
"""
from __future__ import annotations

import math

INT32_MIN = -(1 << 31)
INT32_MAX = (1 << 31) - 1
ONE_Q30 = 1 << 30

# tanh table: x in [0, TANH_X_MAX] with step 2**-TANH_STEP_BITS, values in Q30.
TANH_STEP_BITS = 7
TANH_X_MAX = 8
TANH_SEGMENTS = TANH_X_MAX << TANH_STEP_BITS
TANH_ARG_FRAC = 24          # the argument of tanh_q30 is Q24
# 1/d for d in [0.5, 1): a table start (the top RECIP_TABLE_BITS bits of d after its
# leading one select the reciprocal of the segment's midpoint), then Newton.
RECIP_TABLE_BITS = 7
RECIP_ITERATIONS = 2
# 1/sqrt(u) for u in [1, 4): table on u's top bits (step 1/16), then Newton.
RSQRT_TABLE_SHIFT = 26          # u in Q30: index = u >> 26, 16..63
RSQRT_ITERATIONS = 3


class SatCounter:
    """Saturation events of one controller step (passed explicitly, never global)."""

    __slots__ = ("n",)

    def __init__(self) -> None:
        self.n = 0


def sat32(x: int, sat: SatCounter | None) -> int:
    """Clamp to int32; count the event unless ``sat`` is None (a documented clamp)."""
    if x > INT32_MAX:
        if sat is not None:
            sat.n += 1
        return INT32_MAX
    if x < INT32_MIN:
        if sat is not None:
            sat.n += 1
        return INT32_MIN
    return x


def asr(x: int, n: int) -> int:
    return x >> n


def rshift_round(x: int, n: int) -> int:
    """x / 2**n rounded half up (n > 0); x * 2**-n exactly for n <= 0."""
    if n > 0:
        return (x + (1 << (n - 1))) >> n
    return x << (-n)


def mul(a: int, b: int, shift: int, sat: SatCounter | None) -> int:
    """The product of two Q numbers in a third format: requant(a * b, shift)."""
    return requant(a * b, shift, sat)


def requant(x: int, shift: int, sat: SatCounter | None) -> int:
    """sat32(rshift_round(x, shift)): x in a format with ``shift`` fewer fraction bits.

    (rshift_round and sat32 are written out here: this is the hot path of the model.)"""
    if shift > 0:
        x = (x + (1 << (shift - 1))) >> shift
    elif shift < 0:
        x <<= -shift
    if INT32_MIN <= x <= INT32_MAX:
        return x
    return sat32(x, sat)


def clamp(x: int, lo: int, hi: int) -> int:
    return lo if x < lo else hi if x > hi else x


def bitlen(x: int) -> int:
    """Number of significant bits of x >= 0 (0 for 0), as bitlen64 in C."""
    return x.bit_length()


def normalise31(x: int) -> tuple[int, int]:
    """(m, b) with m = x scaled into [2**30, 2**31) and b = bitlen(x); x > 0.

    Scaling up is exact; scaling down truncates (floor), as the C twin."""
    b = bitlen(x)
    return (x << (31 - b) if b <= 31 else x >> (b - 31)), b


def recip_table() -> tuple[int, ...]:
    """Start values of recip_q30: 1/D at the midpoints of 2**RECIP_TABLE_BITS segments of [0.5, 1)."""
    n = 1 << RECIP_TABLE_BITS
    return tuple(round((1 << 30) / (0.5 + (i + 0.5) / (2 * n))) for i in range(n))


def rsqrt_table() -> tuple[int, ...]:
    """Start values of rsqrt_q30: 1/sqrt(u) at the midpoints of [i/16, (i+1)/16), i = 16..63."""
    return tuple(round((1 << 30) / ((i + 0.5) / 16) ** 0.5) for i in range(16, 64))


# immutable start tables (the kernel header carries the same numbers)
RECIP_TABLE = recip_table()
RSQRT_TABLE = rsqrt_table()


def recip_q30(d: int) -> int:
    """1/D in Q30 for D = d / 2**31, d in [2**30, 2**31): table start + Newton."""
    x = RECIP_TABLE[(d >> (30 - RECIP_TABLE_BITS)) - (1 << RECIP_TABLE_BITS)]
    for _ in range(RECIP_ITERATIONS):
        err = ONE_Q30 - ((d * x) >> 31)          # 1 - D x, Q30
        x = x + ((x * err) >> 30)
    return x


def rsqrt_q30(u: int) -> int:
    """1/sqrt(U) in Q30 for U = u / 2**30 in [1, 4): table start + Newton y (3 - U y^2) / 2."""
    y = RSQRT_TABLE[(u >> RSQRT_TABLE_SHIFT) - 16]
    for _ in range(RSQRT_ITERATIONS):
        uy2 = (u * ((y * y) >> 30)) >> 30        # U y^2, Q30
        y = (y * (3 * ONE_Q30 - uy2)) >> 31
    return y


def qdiv(num: int, den: int, shift: int, sat: SatCounter | None) -> int:
    """num / den * 2**shift, rounded (half up in magnitude), saturated to int32.

    num and den are int64 values; den == 0 saturates (counted).  The quotient is
    formed from the normalised Newton reciprocal of den, so no divide is used.
    """
    if den == 0:
        if sat is not None:
            sat.n += 1
        return INT32_MIN if num < 0 else INT32_MAX
    if num == 0:
        return 0
    negative = (num < 0) != (den < 0)
    n_m, n_b = normalise31(-num if num < 0 else num)
    d_m, d_b = normalise31(-den if den < 0 else den)
    p = n_m * recip_q30(d_m)                      # < 2**62
    sh = 61 + d_b - n_b - shift
    if sh <= 29:                                   # p >= 2**60: the result exceeds int32
        if sat is not None:
            sat.n += 1
        q = INT32_MAX
    elif sh >= 63:
        q = 0
    else:
        q = (p + (1 << (sh - 1))) >> sh
        if q > INT32_MAX:
            if sat is not None:
                sat.n += 1
            q = INT32_MAX
    return -q if negative else q


def tanh_table() -> tuple[int, ...]:
    """The Q30 table of tanh on [0, TANH_X_MAX] used by tanh_q30 (built once per export)."""
    step = 1.0 / (1 << TANH_STEP_BITS)
    return tuple(round(math.tanh(i * step) * ONE_Q30) for i in range(TANH_SEGMENTS + 1))


def tanh_q30(x: int, table: tuple[int, ...]) -> int:
    """tanh of a Q24 argument, Q30 result: odd symmetry + linear interpolation."""
    ax = -x if x < 0 else x
    shift = TANH_ARG_FRAC - TANH_STEP_BITS
    idx = ax >> shift
    if idx >= TANH_SEGMENTS:
        r = table[TANH_SEGMENTS]
    else:
        frac = ax & ((1 << shift) - 1)
        lo = table[idx]
        r = lo + rshift_round((table[idx + 1] - lo) * frac, shift)
    return -r if x < 0 else r


def hypot_ratio_q30(x: int, c: int) -> int:
    """x / sqrt(x**2 + c**2) in Q30 for int32 x and c >= 0, scale-free.

    Both are scaled by the same power of two so that the larger lies in
    [2**30, 2**31); then S = x**2 + c**2 lies in [2**60, 2**63) and
    x / sqrt(S) = x rsqrt(S / 2**(60 + e)) / 2**((60 + e) / 2), e in {0, 2}."""
    ax = -x if x < 0 else x
    big = ax if ax > c else c
    if big == 0:
        return 0
    b = bitlen(big)
    if b <= 31:
        ax, c = ax << (31 - b), c << (31 - b)
    else:
        ax, c = ax >> (b - 31), c >> (b - 31)
    s = ax * ax + c * c
    e = 2 if s >= 1 << 62 else 0
    q = (ax * rsqrt_q30(s >> (30 + e)) + (1 << (29 + e // 2))) >> (30 + e // 2)
    return -q if x < 0 else q
