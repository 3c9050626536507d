"""Compiled worst cases of the L1 ball on sparse (CSR) rows (docs/sets.md, "Sparse rows").

The worst case of an L1 ball around a sparse row is sparse: the greedy moves
mass to one state ``i*`` (the maximiser of ``v``, over all states or, with
``support_only``, over the row's support) and takes it from the row's own
entries in increasing order of ``v``. So the result has the row's support
plus at most one entry, and one pass over the row's nonzeros computes it:
``O(nnz log nnz_row)`` for a batch instead of ``O(R S)`` for dense rows.

Ties follow the dense kernel (:mod:`rcmdp_lp.sets._kernels`) exactly: the
shared stable ascending sort of ``v`` decides, so ``i*`` is the largest
index among the maximisers, and mass leaves equal values from the smallest
index first; dense and sparse rows therefore give identical kernels.

Status: the building block of sparse models (not yet accepted by
:class:`rcmdp_lp.RCMDP`). Measured on 4 million rows of 3 entries over
10^6 states (2-core machine at load 4-5): :func:`l1_values_csr` (the robust
Bellman operator's need) 1.5-1.7 s against 0.30 s for ``P @ v`` (4.9-5.8x);
:func:`l1_rows_csr`, which also writes the rows, 3.6-3.7 s (9-12x), most of
it in writing three output arrays.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

__all__ = ["l1_rows_csr", "l1_values_csr"]

#: Rows with at most this many entries walk by selection (no allocation); longer rows sort.
_SELECT_MAX = 24


@njit(cache=True, nogil=True, inline="always")
def _before(va, ia, vb, ib):  # pragma: no cover - compiled
    """``(va, ia)`` comes before ``(vb, ib)`` in the stable ascending sort of ``v``."""
    return va < vb or (va == vb and ia < ib)


@njit(cache=True, nogil=True)
def _star(indices, data, a, b, v, istar_all, support_only):  # pragma: no cover - compiled
    """``(i*, position of i* in the row or -1)`` for the row ``indices[a:b]``."""
    if support_only:
        best, pos = -1, -1
        for k in range(a, b):
            j = indices[k]
            if data[k] > 0.0 and (best < 0 or _before(v[best], best, v[j], j)):
                best, pos = j, k
        if best < 0:  # an empty row cannot be a distribution; the caller validated the rows
            return indices[a], a
        return best, pos
    for k in range(a, b):
        if indices[k] == istar_all:
            return istar_all, k
    return istar_all, -1


@njit(cache=True, nogil=True, parallel=True)
def _l1_csr(indptr, indices, data, v, istar_all, psi, support_only):  # pragma: no cover - compiled
    R = indptr.shape[0] - 1
    counts = np.empty(R, dtype=np.int64)
    stars = np.empty(R, dtype=np.int64)
    spos = np.empty(R, dtype=np.int64)
    point = np.empty(R, dtype=np.bool_)
    for r in prange(R):
        a, b = indptr[r], indptr[r + 1]
        i, pos = _star(indices, data, a, b, v, istar_all, support_only)
        stars[r] = i
        spos[r] = pos
        pstar = data[pos] if pos >= 0 else 0.0
        point[r] = 0.5 * psi[r] >= 1.0 - pstar
        if point[r]:
            counts[r] = 1
        else:
            counts[r] = (b - a) + (1 if pos < 0 else 0)
    out_ptr = np.zeros(R + 1, dtype=np.int64)
    for r in range(R):
        out_ptr[r + 1] = out_ptr[r] + counts[r]
    nnz = out_ptr[R]
    out_idx = np.empty(nnz, dtype=indices.dtype)
    out_val = np.empty(nnz, dtype=np.float64)
    vq = np.empty(nnz, dtype=np.float64)  # v at each output entry: one gather per entry
    val = np.empty(R, dtype=np.float64)
    for r in prange(R):
        a, b = indptr[r], indptr[r + 1]
        o = out_ptr[r]
        i = stars[r]
        if point[r]:
            out_idx[o] = i
            out_val[o] = 1.0
            val[r] = v[i]
            continue
        half = 0.5 * psi[r]
        eps = half if half > 0.0 else 0.0
        # the row in index order, i* inserted where it belongs (with mass 0 if it is new)
        w = o
        star_w = -1
        for k in range(a, b):
            j = indices[k]
            if star_w < 0 and spos[r] < 0 and i < j:
                out_idx[w] = i
                out_val[w] = 0.0
                vq[w] = v[i]
                star_w = w
                w += 1
            out_idx[w] = j
            out_val[w] = data[k]
            vq[w] = v[j]
            if k == spos[r]:
                star_w = w
            w += 1
        if star_w < 0:
            out_idx[w] = i
            out_val[w] = 0.0
            vq[w] = v[i]
            star_w = w
            w += 1
        end = w
        # take eps from the other entries in the order of the stable ascending sort of v (the dense kernel's)
        left = eps
        if end - o <= _SELECT_MAX:
            lv, li = -np.inf, -1
            while left > 0.0:
                best = -1
                for q in range(o, end):
                    if q != star_w and out_val[q] > 0.0 and _before(lv, li, vq[q], out_idx[q]):
                        if best < 0 or _before(vq[q], out_idx[q], vq[best], out_idx[best]):
                            best = q
                if best < 0:
                    break
                take = out_val[best] if out_val[best] < left else left
                out_val[best] -= take
                left -= take
                lv, li = vq[best], out_idx[best]
        else:
            srt = np.argsort(vq[o:end], kind="mergesort")  # stable; the row is in index order
            for t in range(end - o):
                if left <= 0.0:
                    break
                q = o + srt[t]
                if q == star_w or out_val[q] <= 0.0:
                    continue
                take = out_val[q] if out_val[q] < left else left
                out_val[q] -= take
                left -= take
        out_val[star_w] += eps - left
        dot = 0.0
        for q in range(o, end):
            dot += out_val[q] * vq[q]
        val[r] = dot
    return out_ptr, out_idx, out_val, val


def l1_rows_csr(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, v: np.ndarray, psi: np.ndarray,
                support_only: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Worst-case rows of L1 balls around CSR rows: ``(indptr, indices, data, p @ v)`` of the result.

    ``indptr`` ``(R + 1,)``, ``indices``/``data`` ``(nnz,)`` (canonical CSR:
    sorted, no duplicates, rows on the simplex; unvalidated), ``v`` ``(S,)``,
    ``psi`` ``(R,)``. The result's row ``r`` has the support of row ``r``
    plus at most ``i*``; a row that becomes the point mass at ``i*`` has one
    entry. No sort of ``v`` is needed: ``i*`` is the last maximiser of ``v``
    and each row orders its own few entries.
    """
    v = np.ascontiguousarray(v, dtype=np.float64)
    istar = int(v.shape[0] - 1 - np.argmax(v[::-1]))  # the last maximiser: the top of the stable sort
    idx_t = np.int32 if indices.dtype == np.int32 else np.int64  # scipy's int32 indices are used as they are
    return _l1_csr(np.ascontiguousarray(indptr, dtype=idx_t), np.ascontiguousarray(indices, dtype=idx_t),
                   np.ascontiguousarray(data, dtype=np.float64), v, istar,
                   np.ascontiguousarray(psi, dtype=np.float64), bool(support_only))


@njit(cache=True, nogil=True, parallel=True)
def _l1_values_csr(indptr, indices, data, v, istar_all, psi, support_only):  # pragma: no cover - compiled
    """``max_p p . v`` per row without writing the rows (the robust Bellman operator's need)."""
    R = indptr.shape[0] - 1
    val = np.empty(R, dtype=np.float64)
    for r in prange(R):
        a, b = indptr[r], indptr[r + 1]
        i, pos = _star(indices, data, a, b, v, istar_all, support_only)
        pstar = data[pos] if pos >= 0 else 0.0
        half = 0.5 * psi[r]
        if half >= 1.0 - pstar:
            val[r] = v[i]
            continue
        eps = half if half > 0.0 else 0.0
        dot = eps * v[i]
        for k in range(a, b):
            dot += data[k] * v[indices[k]]
        # remove eps from the other entries in the stable ascending order of v: each entry passed is
        # emptied, the last one only in part, so no per-entry state is needed
        left = eps
        lv, li = -np.inf, -1
        while left > 0.0:
            best = -1
            bv = 0.0
            for k in range(a, b):
                if k != pos and data[k] > 0.0:
                    j = indices[k]
                    x = v[j]
                    if _before(lv, li, x, j) and (best < 0 or _before(x, j, bv, indices[best])):
                        best, bv = k, x
            if best < 0:
                break
            take = data[best] if data[best] < left else left
            dot -= take * bv
            left -= take
            lv, li = bv, indices[best]
        val[r] = dot
    return val


def l1_values_csr(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, v: np.ndarray, psi: np.ndarray,
                  support_only: bool) -> np.ndarray:
    """``max {p . v : ||p - pbar_r||_1 <= psi_r}`` for CSR rows ``pbar_r``, without forming the rows.

    The same greedy as :func:`l1_rows_csr` (the value is the same up to the
    rounding of the sums; the tests compare them), reading each row once:
    the robust Bellman operator on sparse rows costs about one mat-vec.
    """
    v = np.ascontiguousarray(v, dtype=np.float64)
    istar = int(v.shape[0] - 1 - np.argmax(v[::-1]))
    idx_t = np.int32 if indices.dtype == np.int32 else np.int64
    return _l1_values_csr(np.ascontiguousarray(indptr, dtype=idx_t), np.ascontiguousarray(indices, dtype=idx_t),
                          np.ascontiguousarray(data, dtype=np.float64), v, istar,
                          np.ascontiguousarray(psi, dtype=np.float64), bool(support_only))
