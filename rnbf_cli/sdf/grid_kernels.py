"""The feature grid's table reads and gradient writes on a CPU, compiled with numba.

Why: every step reads each sample's 8 corners on every level, one feature at a time, and adds
the table's gradient back the same way; torch's index_select and index_add_ take 2-3x as long
as these plain loops for the same pass on a CPU (D25 in docs/decisions.md). The loops move the same
numbers in the same order: the gathered features are copies, and every table entry receives
its gradient's terms in the order index_add_ adds them, so the sums are the same to the bit.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True, nogil=True)
def gather(flat, idx, out):
    """out[k, m] = flat[idx[m] + k] for the F features k (out: (F, M), idx: (M,), flat indices of feature 0)."""
    for k in range(out.shape[0]):  # a feature at a time: one output stream, the corners' rows then in cache
        o = out[k]
        for i in range(idx.size):
            o[i] = flat[idx[i] + k]


@njit(cache=True, nogil=True)
def scatter_add(flat, idx, coef):
    """flat[idx[m] + k] += coef[k, m], in order of m for every k (coef: (F, M)): index_add_'s sums."""
    for k in range(coef.shape[0]):
        c = coef[k]
        for i in range(idx.size):
            flat[idx[i] + k] += c[i]
