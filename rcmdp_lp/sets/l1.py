"""The L1 ball ``{p in simplex : ||p - pbar||_1 <= psi}``, the paper's set (docs/sets.md).

One module holds everything the algorithms need from this set: the class,
the numpy greedy (``method="numpy"``, the second implementation), the cvxpy
constraints, the certificate builder's exact greedy and, separately, the
verifier's exact row values. The compiled kernel is in
:mod:`rcmdp_lp.sets._kernels`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .._exact import QA, RowQ, _rank
from . import _kernels
from ._greedy import _prefix_index, _walk
from .base import AmbiguitySet

__all__ = ["L1Ball", "l1_worst", "l1_rows"]


@dataclass(frozen=True, eq=False, repr=False)
class L1Ball(AmbiguitySet):
    """The paper's set ``{p in simplex : ||p - pbar||_1 <= psi}`` (docs/sets.md).

    ``psi >= 2`` is the whole simplex.

    Examples
    --------
    >>> from rcmdp_lp import L1Ball
    >>> L1Ball(0.5)
    L1Ball(radius=0.5, support_only=False)
    """

    kind: ClassVar[str] = "l1"
    exact_csr: ClassVar[bool] = True

    def norm(self, diff: np.ndarray) -> np.ndarray:
        return np.abs(diff).sum(axis=-1)

    def radius_violation(self, K, P, radius):
        # compiled, one pass over K and P (the numpy norm builds two temporaries of K's size)
        S = P.shape[-1]
        d = _kernels.l1_distances(np.ascontiguousarray(K, dtype=np.float64).reshape(-1, S),
                                  np.ascontiguousarray(P, dtype=np.float64).reshape(-1, S))
        return float(np.max(d - np.broadcast_to(radius, P.shape[:-1]).reshape(-1)))

    def kernel_violation(self, K, P, radius):
        # sign, sums, radius and support in one compiled pass over K and P
        S = P.shape[-1]
        return _kernels.l1_kernel_violation(np.ascontiguousarray(K, dtype=np.float64).reshape(-1, S),
                                            np.ascontiguousarray(P, dtype=np.float64).reshape(-1, S),
                                            np.broadcast_to(radius, P.shape[:-1]).reshape(-1), self.support_only)

    def worst_rows(self, P, v, psi, W, method="fast"):
        if method == "fast":
            return _kernels.l1_rows(P, v, psi, self.support_only)
        p = l1_worst(P, v, psi, self.support_only)
        return p, p @ v

    def worst_rows_checked(self, P, v, psi, W):
        # The paper's set: the input check (row sums and minima) runs in the
        # same pass over the data as the greedy and the value.
        return _kernels.l1_rows_checked(P, v, psi, self.support_only)

    def worst_rows_into(self, P, v, psi, W, rows, out):
        _kernels.l1_rows_into(P, v, psi, self.support_only, rows, out)

    def worst_values(self, P, v, psi, W):
        return _kernels.l1_values(P, v, psi, self.support_only)

    def worst_values_checked(self, P, v, psi, W):
        return _kernels.l1_values_checked(P, v, psi, self.support_only)

    # -- sparse rows --
    def check_sparse(self, what):
        return None

    def exact_rows_csr(self, indptr, indices, data, S, v, psi):
        from .._sparse_cert import l1_exact_rows_csr

        return l1_exact_rows_csr(indptr, indices, data, S, v, psi, self.support_only)

    def verify_row_values_csr(self, indptr, indices, NP, Npsi, Dpsi, Nu, Du, S, A):
        from .._sparse_verify import l1_values  # the verifier's own greedy, not the builder's

        num, one = l1_values(indptr, indices, NP, Npsi, Dpsi, Nu, self.support_only)
        return num, one, Du

    def verify_outside_csr(self, indptr, indices, NP, Kptr, Kidx, NK, DK, Npsi, Dpsi, S, A):
        from .._sparse_verify import kernel_l1_excess

        return kernel_l1_excess(indptr, indices, NP, Kptr, Kidx, NK, DK, Npsi, Dpsi)

    def worst_rows_csr(self, P, v, psi, W):
        from scipy import sparse

        from ._sparse_kernels import l1_rows_csr

        ptr, idx, dat, val = l1_rows_csr(P.indptr, P.indices, P.data, v, psi, self.support_only)
        K = sparse.csr_array((dat, idx, ptr), shape=P.shape)
        K.has_sorted_indices = True
        K.eliminate_zeros()
        return K, val

    def worst_values_csr(self, P, v, psi, W):
        from ._sparse_kernels import l1_values_csr

        return l1_values_csr(P.indptr, P.indices, P.data, v, psi, self.support_only)

    def worst_values_csr_checked(self, P, v, psi, S, tol):
        from ._sparse_kernels import l1_values_csr_checked

        return l1_values_csr_checked(P, v, psi, self.support_only, S, tol)

    def norm_csr(self, D, shape):
        return np.asarray(abs(D).sum(axis=1)).reshape(-1)

    def lp_constraints(self, cp, p, P, psi, W):
        t = cp.Variable(P.shape, nonneg=True)
        return [p - P <= t, P - p <= t, cp.sum(t, axis=1) <= psi]

    def lp_dual_constraints(self, cp, z, alpha, diff, P, psi, W):
        return _l1_dual_constraints(cp, z, alpha, diff, P, psi, np.ones(P.shape), self.support_only)

    def exact_greedy_rows(self, NP, psi, order):
        return l1_rows(NP, psi, order, self.support_only)

    def verify_row_values(self, NP, Npsi, Dpsi, Nu, Du, lam, S, A):
        return _l1_value(NP, Npsi, Dpsi, Nu, Du, self.support_only)

    def verify_sizes(self, dev, unit, S, A):
        return dev.sum(axis=1), unit


def _l1_dual_constraints(cp: Any, z, alpha, diff, P: np.ndarray, psi: np.ndarray, W: np.ndarray,
                         support_only: bool) -> list:
    """``z >= alpha + psi*lam + pbar . max(u - alpha, -lam*w)``, ``u - alpha <= lam*w`` (weighted) L1 dual.

    ``alpha`` is free, ``lam >= 0``; with ``support_only`` the last constraint
    holds on the support only (docs/evaluation.md).
    """
    R, S = P.shape
    lam = cp.Variable(R, nonneg=True)
    lamW = cp.multiply(cp.reshape(lam, (R, 1), order="C") @ np.ones((1, S)), W)
    y = cp.Variable((R, S))
    cons = [y >= diff, y >= -lamW]
    if support_only:
        on = (P > 0).astype(float)
        cons += [cp.multiply(on, diff - lamW) <= 0]
    else:
        cons += [diff <= lamW]
    cons += [z >= alpha + cp.multiply(psi, lam) + cp.sum(cp.multiply(P, y), axis=1)]
    return cons


# ---------------------------------------------------------------------------
# float, numpy (the second implementation, method="numpy")
# ---------------------------------------------------------------------------
def l1_worst(
    P: np.ndarray, v: np.ndarray, psi: np.ndarray, support_only: bool = False, out: np.ndarray | None = None
) -> np.ndarray:
    """Exact greedy for ``max {p.v : p in simplex, ||p - pbar||_1 <= psi}``.

    One ``argsort(v)`` serves all rows. Each row moves
    ``eps = min(psi/2, 1 - pbar[i*])`` to ``i* = argmax v`` (over the
    support with ``support_only``) and removes ``eps`` from the other
    entries in increasing order of ``v``, each down to 0 (docs/sets.md).
    The walk from the lowest values stops as soon as ``eps`` is used up, so
    beyond one copy of ``P`` into ``out`` the work is proportional to the
    entries actually changed.
    """
    R, S = P.shape
    p = np.empty_like(P) if out is None else out
    np.copyto(p, P)
    order = np.argsort(v, kind="stable")
    ar = np.arange(R)
    if support_only:
        rank = np.empty(S, dtype=np.intp)
        rank[order] = np.arange(S)
        top = np.where(P > 0, rank[None, :], -1).max(axis=1)
        istar = order[top]
    else:
        istar = np.full(R, order[-1])
    pstar = P[ar, istar]
    eps = np.clip(np.minimum(0.5 * psi, 1.0 - pstar), 0.0, None)
    full = 0.5 * psi >= 1.0 - pstar  # everything moves to i*
    need = np.where(full, 0.0, eps)

    if support_only:
        def G_of(rows, lo, hi):
            cols = order[lo:hi]
            G = P[rows[:, None], cols[None, :]]
            G[cols[None, :] == istar[rows][:, None]] = 0.0
            return G
    else:
        def G_of(rows, lo, hi):
            return P[rows[:, None], order[None, lo:hi]]

    cut, before = _walk(G_of, need, S - 1 if not support_only else S)
    flat, _ = _prefix_index(order, cut, S)
    p.reshape(-1)[flat] = 0.0
    part = cut >= 0
    rows = ar[part]
    ccol = order[cut[part]]
    p[rows, ccol] = np.maximum(P[rows, ccol] - (need[part] - before[part]), 0.0)
    p[ar, istar] = pstar + need
    if full.any():
        p[full] = 0.0
        p[ar[full], istar[full]] = 1.0
    return p



# ---------------------------------------------------------------------------
# exact, certificate BUILDER side (rcmdp_lp._certify)
# ---------------------------------------------------------------------------
def l1_rows(NP: np.ndarray, psi: QA, order: np.ndarray, support_only: bool) -> RowQ:
    """Exact L1 greedy rows ``(R, S)``; ``order`` sorts the values increasingly.

    ``NP`` are integer numerators of the nominal rows (any common scale: the
    exact nominal row is ``NP[r] / sum(NP[r])``). Moves ``eps = min(psi/2,
    1 - pbar[i*])`` to ``i*`` (top of ``order``, within the support with
    ``support_only``) and removes it from the other entries in increasing
    value order, each down to 0. All masses are integers in units of
    ``1 / (sum(NP[r]) * 2 * psi.D)``.
    """
    R, S = NP.shape
    tot0 = NP.sum(axis=1)
    m = NP * (2 * psi.D)
    tot = tot0 * (2 * psi.D)
    half = tot0 * psi.N.reshape(-1)
    ar = np.arange(R)
    rank = _rank(order)
    if support_only:
        top = np.where(np.asarray(NP != 0, dtype=bool), rank[None, :], -1).max(axis=1)
    else:
        top = np.full(R, S - 1)
    istar = order[top]
    pstar = m[ar, istar]
    eps = np.minimum(half, tot - pstar)
    G = m[:, order]
    G[ar, top] = 0
    C = np.cumsum(G, axis=1)
    e = eps[:, None]
    removed = np.minimum(C, e) - np.minimum(C - G, e)
    Ks = G - removed
    K = np.empty_like(Ks)
    K[:, order] = Ks
    K[ar, istar] = pstar + eps
    return RowQ(K, tot)


# ---------------------------------------------------------------------------
# exact, VERIFIER side (rcmdp_lp._verify): written independently of the
# builder's code above; uses only the verifier's helpers.
# ---------------------------------------------------------------------------
def _matvec(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    from .._verify import _matvec as mv  # the verifier's exact mat-vec (imported late: _verify imports the sets)

    return mv(M, v)


def _l1_value(NP, Npsi, Dpsi, Nu, Du, support_only):
    """Exact ``max_p p.u`` over L1 rows, by the greedy of docs/sets.md."""
    R, S = NP.shape
    mass = NP.sum(axis=1)
    m = NP * (2 * Dpsi)  # unit: 1 / (mass * 2 * Dpsi)
    one = mass * (2 * Dpsi)
    half = mass * Npsi  # psi / 2 in that unit
    idx = np.argsort(Nu, kind="stable")
    if support_only:
        pos = np.empty(S, dtype=np.intp)
        pos[idx] = np.arange(S)
        on = np.asarray(m > 0, dtype=bool)
        best = np.where(on, pos[None, :], -1).max(axis=1)
    else:
        best = np.full(R, S - 1, dtype=np.intp)
    star = idx[best]
    rows = np.arange(R)
    eps = np.minimum(half, one - m[rows, star])
    srt = m[:, idx]
    srt[rows, best] = 0
    cut = np.minimum(np.cumsum(srt, axis=1), eps[:, None])
    taken = np.diff(np.concatenate([np.zeros((R, 1), dtype=object), cut], axis=1), axis=1)
    kept = m.copy()
    kept[:, idx] = m[:, idx] - taken  # the maximising row without the added mass, in original order
    value = _matvec(kept, Nu) + eps * Nu[star]
    return value, one, Du
