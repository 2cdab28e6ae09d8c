"""Compiled (numba) numeric helpers shared by the simulator's and the recognition's kernels.

:func:`pairwise_sum` adds an array in the order numpy's ``sum`` / ``mean`` does, so that a compiled
kernel reproduces numpy's results bit for bit."""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray


@njit(cache=True, nogil=True)
def _block_sum(a: NDArray[np.float64], lo: int, n: int) -> float:
    """Σ a[lo : lo + n], n ≤ 128, as numpy sums a block: one by one below 8 terms, else eight running
    sums (every 8th term) combined pairwise, then the remainder one by one."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    end = n - n % 8
    while i < end:
        j = lo + i
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True, nogil=True)
def pairwise_sum(a: NDArray[np.float64]) -> float:
    """Σ a (N,) in the order of numpy's ``sum`` / ``mean`` of a contiguous float64 array (numpy's
    ``pairwise_sum``): blocks of ≤ 128 terms (:func:`_block_sum`); a longer range is cut at half its
    length rounded down to a multiple of 8 and the sums of the two parts are added. The recursion
    runs on an explicit stack (numba's cache does not reload recursive functions)."""
    n = a.shape[0]
    if n <= 128:
        return _block_sum(a, 0, n)
    lo_s = np.empty(64, dtype=np.int64)  # ranges halve at each level: 64 levels hold any array
    n_s = np.empty(64, dtype=np.int64)
    state = np.empty(64, dtype=np.int64)  # 0: first part next, 1: second part next, 2: add them
    vals = np.empty(65)
    lo_s[0], n_s[0], state[0] = 0, n, 0
    sp = 1
    nv = 0
    while sp > 0:
        t = sp - 1
        m = n_s[t]
        if m <= 128:
            vals[nv] = _block_sum(a, lo_s[t], m)
            nv += 1
            sp -= 1
            continue
        m2 = m // 2
        m2 -= m2 % 8
        if state[t] == 0:
            state[t] = 1
            lo_s[sp], n_s[sp], state[sp] = lo_s[t], m2, 0
            sp += 1
        elif state[t] == 1:
            state[t] = 2
            lo_s[sp], n_s[sp], state[sp] = lo_s[t] + m2, m - m2, 0
            sp += 1
        else:
            vals[nv - 2] = vals[nv - 2] + vals[nv - 1]
            nv -= 1
            sp -= 1
    return vals[0]
