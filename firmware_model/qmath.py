"""Constants and start tables of the kernel's Q primitives (the C is the implementation).

The primitives themselves live once, in ``templates/ppaftc_kernel.c``:

* storage and product operands are int32 (32x32->64), sums are formed in int64;
* ``rshift_round`` rounds half up (towards +inf): ``floor((x + 2**(n-1)) / 2**n)``;
  a shift n <= 0 multiplies by 2**-n, saturated at +-2**62;
* ``sat32`` saturates to [INT32_MIN, INT32_MAX], never wraps, and counts each event;
* ``qdiv`` divides by a normalised Newton reciprocal (no division instruction);
* ``rsqrt_q30`` is 1/sqrt by a table start and Newton iterations;
* ``tanh_q30`` interpolates a table linearly.

This module holds what the generated header needs: the table parameters and the
tables, computed here once per export.  The tests reach the C primitives through
``ckernel.Kernel.primitive`` and compare them with apytypes and exact math.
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


def tanh_table() -> tuple[int, ...]:
    """The Q30 table of tanh on [0, TANH_X_MAX] used by tanh_q30 (built once per export)."""
    step = 1.0 / (1 << TANH_STEP_BITS)
    return tuple(round(math.tanh(i * step) * ONE_Q30) for i in range(TANH_SEGMENTS + 1))
