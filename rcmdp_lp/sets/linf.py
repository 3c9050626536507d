"""The L-infinity ball ``{p in simplex : |p_i - pbar_i| <= psi for all i}`` (docs/sets.md).

The class, the numpy greedy (``method="numpy"``), the cvxpy constraints,
the builder's exact greedy and, separately, the verifier's exact row
values. The compiled kernel is in :mod:`rcmdp_lp.sets._kernels`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from .._exact import QA, RowQ
from . import _kernels
from ._greedy import _prefix_index, _walk
from .base import AmbiguitySet

__all__ = ["LInfBall", "linf_worst", "linf_rows"]


@dataclass(frozen=True, eq=False, repr=False)
class LInfBall(AmbiguitySet):
    """``{p in simplex : |p_i - pbar_i| <= psi for all i}`` (docs/sets.md).

    Examples
    --------
    >>> from rcmdp_lp import LInfBall
    >>> LInfBall(0.1, support_only=True)
    LInfBall(radius=0.1, support_only=True)
    """

    kind: ClassVar[str] = "linf"

    def norm(self, diff: np.ndarray) -> np.ndarray:
        return np.abs(diff).max(axis=-1)

    def worst_rows(self, P, v, psi, W, method="fast"):
        if method == "fast":
            return _kernels.linf_rows(P, v, psi, self.support_only)
        p = linf_worst(P, v, psi, self.support_only)
        return p, p @ v

    # -- sparse rows --
    def check_sparse(self, what):
        return None

    def worst_rows_csr(self, P, v, psi, W):
        from ._sparse_kernels import linf_rows_csr

        return linf_rows_csr(P, v, psi, self.support_only)

    def norm_csr(self, D, shape):
        return np.asarray(abs(D).max(axis=1).toarray()).reshape(-1)

    def lp_cap(self, W, R):
        return np.ones(R)

    def lp_constraints(self, cp, p, P, psi, W):
        return [cp.abs(p - P) <= psi[:, None] * np.ones((1, P.shape[1]))]

    def lp_dual_constraints(self, cp, z, alpha, diff, P, psi, W):
        """``z >= alpha + lo.(u - alpha) + (hi - lo).max(u - alpha, 0)``, ``lo = max(pbar - psi, 0)``,
        ``hi = min(pbar + psi, 1)`` (docs/evaluation.md)."""
        R, S = P.shape
        lo = np.maximum(P - psi[:, None], 0.0)
        hi = np.minimum(P + psi[:, None], 1.0)
        if self.support_only:
            hi = np.where(P > 0, hi, 0.0)
        y = cp.Variable((R, S), nonneg=True)
        return [y >= diff,
                z >= alpha + cp.sum(cp.multiply(lo, diff), axis=1) + cp.sum(cp.multiply(hi - lo, y), axis=1)]

    def exact_greedy_rows(self, NP, psi, order):
        return linf_rows(NP, psi, order, self.support_only)

    def verify_row_values(self, NP, Npsi, Dpsi, Nu, Du, lam, S, A):
        return _linf_value(NP, Npsi, Dpsi, Nu, Du, self.support_only)

    def verify_sizes(self, dev, unit, S, A):
        return dev.max(axis=1), unit


# ---------------------------------------------------------------------------
# float, numpy (the second implementation, method="numpy")
# ---------------------------------------------------------------------------
def linf_worst(
    P: np.ndarray, v: np.ndarray, psi: np.ndarray, support_only: bool = False, out: np.ndarray | None = None
) -> np.ndarray:
    """Exact greedy for ``max {p.v : p in simplex, |p_i - pbar_i| <= psi}``.

    Start from ``lo = max(pbar - psi, 0)`` and give the remaining mass
    ``1 - sum(lo)`` to the states in decreasing order of ``v``, each up to
    ``hi = min(pbar + psi, 1)`` (docs/sets.md). With ``support_only``,
    ``lo = hi = 0`` off the support.
    """
    R, S = P.shape
    order = np.argsort(v, kind="stable")[::-1].copy()  # decreasing value
    p = np.empty_like(P) if out is None else out
    np.subtract(P, psi[:, None], out=p)
    np.maximum(p, 0.0, out=p)  # p = lo
    rest = np.clip(1.0 - p.sum(axis=1), 0.0, None)

    def hi_of(Pg, psig):
        h = np.minimum(Pg + psig, 1.0)
        if support_only:
            h = np.where(Pg > 0, h, 0.0)
        return h

    def G_of(rows, a, b):
        cols = order[None, a:b]
        Pg = P[rows[:, None], cols]
        return hi_of(Pg, psi[rows][:, None]) - np.maximum(Pg - psi[rows][:, None], 0.0)

    cut, before = _walk(G_of, rest, S)
    flat, frows = _prefix_index(order, cut, S)
    p.reshape(-1)[flat] = hi_of(P.reshape(-1)[flat], psi[frows])
    part = cut >= 0
    rows = np.nonzero(part)[0]
    ccol = order[cut[part]]
    lo_c = np.maximum(P[rows, ccol] - psi[rows], 0.0)
    p[rows, ccol] = np.minimum(lo_c + (rest[part] - before[part]), hi_of(P[rows, ccol], psi[rows]))
    return p


# ---------------------------------------------------------------------------
# exact, certificate BUILDER side (rcmdp_lp._certify)
# ---------------------------------------------------------------------------
def linf_rows(NP: np.ndarray, psi: QA, order: np.ndarray, support_only: bool) -> RowQ:
    """Exact L-infinity greedy rows; ``order`` sorts the values increasingly.

    Masses in units of ``1 / (sum(NP[r]) * psi.D)``: ``lo = max(pbar - psi,
    0)``, ``hi = min(pbar + psi, 1)``, the rest ``1 - sum(lo)`` filled in
    decreasing value order.
    """
    tot0 = NP.sum(axis=1)
    m = NP * psi.D
    tot = tot0 * psi.D
    r = (tot0 * psi.N.reshape(-1))[:, None]
    lo = np.maximum(m - r, 0)
    hi = np.minimum(m + r, tot[:, None])
    if support_only:
        sup = np.asarray(NP != 0, dtype=bool)
        hi = np.where(sup, hi, 0)
        lo = np.where(sup, lo, 0)
    rest = (tot - lo.sum(axis=1))[:, None]
    dec = order[::-1]
    G = (hi - lo)[:, dec]
    C = np.cumsum(G, axis=1)
    add = np.minimum(C, rest) - np.minimum(C - G, rest)
    K = lo.copy()
    K[:, dec] = lo[:, dec] + add
    return RowQ(K, tot)


# ---------------------------------------------------------------------------
# exact, VERIFIER side (rcmdp_lp._verify): independent of the builder's code.
# ---------------------------------------------------------------------------
def _matvec(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    from .._verify import _matvec as mv  # the verifier's exact mat-vec (imported late: _verify imports the sets)

    return mv(M, v)


def _linf_value(NP, Npsi, Dpsi, Nu, Du, support_only):
    """Exact ``max_p p.u`` over L-infinity rows: lower bounds, then fill by decreasing ``u``."""
    mass = NP.sum(axis=1)
    m = NP * Dpsi  # unit: 1 / (mass * Dpsi)
    one = mass * Dpsi
    r = (mass * Npsi)[:, None]
    lo = np.maximum(m - r, 0)
    hi = np.minimum(m + r, one[:, None])
    if support_only:
        on = np.asarray(m > 0, dtype=bool)
        lo = np.where(on, lo, 0)
        hi = np.where(on, hi, 0)
    free = one - lo.sum(axis=1)
    idx = np.argsort(Nu, kind="stable")[::-1]
    cum = np.minimum(np.cumsum((hi - lo)[:, idx], axis=1), free[:, None])
    R = m.shape[0]
    given = np.diff(np.concatenate([np.zeros((R, 1), dtype=object), cum], axis=1), axis=1)
    row = lo.copy()
    row[:, idx] = lo[:, idx] + given
    return _matvec(row, Nu), one, Du
