"""A vectorisable ``exp`` for the IRL passes' numba kernels.

libm's ``exp`` is scalar, and numpy has no SIMD double ``exp`` for AVX2: a backward pass takes
one exponential per state and action at every step, and these loops, written without calls,
are the ones LLVM vectorises. Within 1 ulp of numpy's over the range the passes meet (tested).
"""

from __future__ import annotations

import numba

_SHIFT = 6755399441055744.0  # 1.5 * 2^52: adding it rounds to an integer in the low bits
_SHIFT_BITS = 0x4338000000000000  # its bit pattern
_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01  # ln 2 in two parts: k * _LN2_HI is exact
_LN2_LO = 1.90821492927058770002e-10


@numba.njit(cache=True, nogil=True)
def exp_nonpositive(x, n, fb, ib):
    """``x[:n] <- exp(x[:n])`` for ``x <= 0``; 0 at or below ``-700`` (a probability of 0
    for every purpose here, and subnormal floats downstream would slow every pass
    several-fold). ``fb``, ``ib``: one scratch buffer seen as float64 and as int64.
    ``exp(0) = 1`` exactly.

    The Cody-Waite reduction ``x = k ln2 + r``, ``|r| <= ln2/2``; ``e^r`` by its Taylor
    polynomial of degree 13 (truncation below 5e-18); ``2^k`` from the exponent bits."""
    for i in range(n):  # (clamped: 2^k stays a normal float where the result is 0)
        fb[i] = max(x[i], -708.0) * _LOG2E + _SHIFT
    for i in range(n):
        k = fb[i] - _SHIFT
        r = (max(x[i], -708.0) - k * _LN2_HI) - k * _LN2_LO
        p = 1.0 / 6227020800.0
        p = p * r + 1.0 / 479001600.0
        p = p * r + 1.0 / 39916800.0
        p = p * r + 1.0 / 3628800.0
        p = p * r + 1.0 / 362880.0
        p = p * r + 1.0 / 40320.0
        p = p * r + 1.0 / 5040.0
        p = p * r + 1.0 / 720.0
        p = p * r + 1.0 / 120.0
        p = p * r + 1.0 / 24.0
        p = p * r + 1.0 / 6.0
        p = p * r + 0.5
        p = p * r + 1.0
        p = p * r + 1.0
        x[i] = p if x[i] > -700.0 else 0.0
    for i in range(n):  # 2^k: k + 1023 in the exponent field (k >= -1021)
        ib[i] = (ib[i] - _SHIFT_BITS + 1023) << 52
    for i in range(n):
        x[i] *= fb[i]
