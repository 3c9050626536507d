"""The weighted L1 ball ``{p in simplex : sum_i w_i |p_i - pbar_i| <= psi}``, ``w > 0`` (docs/sets.md).

The class, the second float implementation (one batched HiGHS LP,
``method="numpy"``), the cvxpy constraints, the certificate builder's exact
rows (projection, dual bound, kink and pattern reconstructions) and,
separately, the verifier's exact dual bound. The compiled kernel is in
:mod:`rcmdp_lp.sets._kernels`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, ClassVar

import numpy as np
from scipy import optimize, sparse

from .. import _exact as _ex
from .._errors import RcmdpError, SolverError
from .._exact import QA, RowQ, _fracs
from .._validation import as_float_array
from . import _kernels
from .base import AmbiguitySet, _readonly
from .l1 import _l1_dual_constraints

__all__ = ["WeightedL1Ball", "weighted_l1_worst", "weighted_project", "weighted_dual", "weighted_exact_rows",
           "weighted_kink_rows"]


@dataclass(frozen=True, eq=False, repr=False)
class WeightedL1Ball(AmbiguitySet):
    """``{p in simplex : sum_i w_i |p_i - pbar_i| <= psi}`` with ``w > 0`` (docs/sets.md).

    Parameters
    ----------
    radius : float or array_like
        ``psi >= 0``, broadcasting against the nominal's ``shape[:-1]``.
    weights : array_like
        Positive weights; in a model they have shape ``(S, A, S)`` (or
        ``(S,)``, shared by all rows), in :func:`rcmdp_lp.worst_case` they
        broadcast against the nominal.
    support_only : bool, default False

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import WeightedL1Ball
    >>> WeightedL1Ball(0.3, np.ones((2, 1, 2)))
    WeightedL1Ball(radius=0.3, support_only=False)
    """

    weights: Any = field(default=None)
    kind: ClassVar[str] = "weighted_l1"
    extra_fields: ClassVar[tuple[str, ...]] = ("weights",)
    needs_multipliers: ClassVar[bool] = True

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.weights is None:
            raise ValueError("`weights` is required for WeightedL1Ball, expected positive weights of shape (S, A, S)")
        w = as_float_array(self.weights, "weights", positive=True)
        if w.ndim == 0:
            raise ValueError("`weights` must be an array with a last axis over next states, got a scalar")
        object.__setattr__(self, "weights", _readonly(w))

    @classmethod
    def _field_doc(cls, name: str) -> str:
        return "positive weights of shape (S, A, S)"

    def weights_for(self, shape: tuple[int, ...]) -> np.ndarray:
        try:
            return np.broadcast_to(self.weights, shape)
        except ValueError:
            raise ValueError(
                f"`weights` has shape {self.weights.shape}, expected a shape that broadcasts to {tuple(shape)}"
            ) from None

    def row_weights(self, shape: tuple[int, ...]) -> np.ndarray:
        return np.ascontiguousarray(self.weights_for(tuple(shape))).reshape(-1, shape[-1])

    def validate(self, S: int, A: int) -> None:
        super().validate(S, A)
        if self.weights.shape not in ((S, A, S), (S,)):
            raise ValueError(f"`weights` must have shape ({S}, {A}, {S}) (per row) or ({S},) (shared by "
                             f"all rows), got shape {self.weights.shape}")
        self.weights_for((S, A, S))

    def norm(self, diff: np.ndarray) -> np.ndarray:
        return (self.weights_for(diff.shape) * np.abs(diff)).sum(axis=-1)

    # -- float ----------------------------------------------------------------
    def worst_rows(self, P, v, psi, W, method="fast"):
        if method == "fast":
            return _kernels.weighted_l1_rows(P, v, psi, W, self.support_only)[:2]
        p = weighted_l1_worst(P, v, psi, W, self.support_only)[0]
        return p, p @ v

    # -- sparse rows --
    def check_sparse(self, what):
        if not self.support_only:
            raise ValueError(f"{what} with WeightedL1Ball on sparse transitions needs support_only=True (without "
                             "it the receiver of every row ranges over all S states: an O(S) scan per row); use "
                             "model.to_dense() or WeightedL1Ball(..., support_only=True) (docs/sparse.md)")

    def csr_weights(self, P, shape):
        return _csr_gather(self.weights_for(tuple(shape)), P, shape)

    def worst_rows_csr(self, P, v, psi, W):
        from ._sparse_kernels import weighted_l1_rows_csr

        self.check_sparse("the worst case")
        return weighted_l1_rows_csr(P, v, psi, W)[:2]

    def norm_csr(self, D, shape):
        w = _csr_gather(self.weights_for(tuple(shape)), D, shape)
        return np.asarray(sparse.csr_array((w * np.abs(D.data), D.indices, D.indptr), shape=D.shape).sum(axis=1)).reshape(-1)

    def lp_cap(self, W, R):
        return 2.0 * W.max(axis=1)

    def lp_constraints(self, cp, p, P, psi, W):
        t = cp.Variable(P.shape, nonneg=True)
        Wu, psiu, _ = unit_weights(W, psi)  # the same set, with weights of order 1 (solver tolerances are absolute)
        return [p - P <= t, P - p <= t, cp.sum(cp.multiply(Wu, t), axis=1) <= psiu]

    def lp_dual_constraints(self, cp, z, alpha, diff, P, psi, W):
        Wu, psiu, _ = unit_weights(W, psi)  # an equivalent dual (its budget multiplier scales with s)
        return _l1_dual_constraints(cp, z, alpha, diff, P, psiu, Wu, self.support_only)

    # -- exact, builder -----------------------------------------------------------
    def exact_bound_and_kernel(self, X, v, vq):
        so = self.support_only
        p_rows, lam = _weighted_float_rows(X.Pf, v, X.psif, X.Wf, so)
        B = weighted_dual(X.NP, X.psi, X.W, vq, QA.from_float(lam), so)
        K = weighted_project(X.NP, X.psi, X.W, p_rows, so)
        return B, K, lam

    def exact_rows(self, X, v, vq):
        so = self.support_only
        vf = np.array([float(x) for x in v])
        err: Exception | None = None
        try:  # the exact kink of the 1-D dual: complete for exact inputs
            _, lam_k = _weighted_float_rows(X.Pf, vf, X.psif, X.Wf, so)
            return weighted_kink_rows(X.NP, X.psi, X.W, v, lam_k, so)
        except ArithmeticError as exc:
            err = exc
        for highs in (False, True):  # the kernel's vertex, then HiGHS' vertex
            try:
                p_rows, lam = _weighted_float_rows(X.Pf, vf, X.psif, X.Wf, so, highs=highs)
                return weighted_exact_rows(X.NP, X.psi, X.W, v, p_rows, lam, so)
            except (ArithmeticError, RuntimeError) as exc:
                err = exc
        raise RcmdpError(
            f"exact decision for the WeightedL1Ball failed ({err}); the float bracket does not separate "
            "the value from the threshold"
        ) from None

    # -- exact, verifier ----------------------------------------------------------
    def _verify_weights(self, S: int, A: int) -> tuple[np.ndarray, int]:
        from .._verify import _floats  # the verifier's float -> rational conversion

        return _floats(np.ascontiguousarray(self.weights_for((S, A, S))).reshape(S * A, S))

    def verify_row_values(self, NP, Npsi, Dpsi, Nu, Du, lam, S, A):
        Nl, Dl = lam
        NW, DW = self._verify_weights(S, A)
        return _weighted_bound(NP, Npsi, Dpsi, NW, DW, Nu, Du, Nl, Dl, self.support_only)

    def verify_sizes(self, dev, unit, S, A):
        NW, DW = self._verify_weights(S, A)
        return (NW * dev).sum(axis=1), unit * DW


def _csr_gather(Wb: np.ndarray, P: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``Wb[row index..., j]`` at every stored entry of the CSR rows ``P`` (``Wb`` of the nominal's ``shape``)."""
    rows = np.repeat(np.arange(P.shape[0]), np.diff(P.indptr))
    batch = tuple(shape[:-1])
    return np.ascontiguousarray(Wb[(*np.unravel_index(rows, batch), P.indices)], dtype=np.float64)


def _weighted_float_rows(P: np.ndarray, v: np.ndarray, psi: np.ndarray, W: np.ndarray, support_only: bool, *, highs: bool = False):
    """Float weighted-L1 maximisers and multipliers: the compiled exact-kink kernel, or HiGHS.

    The values are scaled to ``max |v| = 1`` first: the maximiser does not
    change under a positive scaling of ``v``, the multiplier scales with it.
    Rows of radius 0 get the multiplier of :func:`_radius_zero_lam` from
    either route: the compiled kernel returns ``lam = 0`` there (any
    ``lam`` is optimal for its primal), and the dual bound at ``lam = 0``
    is the whole simplex's ``max v``, so one such row made a certificate
    loose (an upper end of 12.33 for a value of 5.55).
    """
    s = float(np.max(np.abs(v))) if v.size else 0.0
    s = s if s > 0 else 1.0
    if highs:
        p_rows, lam = weighted_l1_worst(P, v / s, psi, W, support_only)
    else:
        p_rows, _, lam = _kernels.weighted_l1_rows(P, v / s, psi, W, support_only)
        zero = np.asarray(psi) <= 0
        if zero.any():
            lam = np.array(lam, copy=True)
            lam[zero] = _radius_zero_lam(P[zero], v / s, W[zero], support_only)
    return p_rows, lam * s




# ---------------------------------------------------------------------------
# float: one batched HiGHS LP (the second implementation, method="numpy")
# ---------------------------------------------------------------------------
#: HiGHS methods tried in turn by :func:`weighted_l1_worst`: dual simplex, then
#: the interior point with crossover (also a vertex), then HiGHS' own choice.
_HIGHS_METHODS = ("highs-ds", "highs-ipm", "highs")


def _radius_zero_lam(P: np.ndarray, v: np.ndarray, W: np.ndarray, support_only: bool) -> np.ndarray:
    """A multiplier that makes ``pbar`` dual-optimal in a ball of radius 0.

    With ``psi = 0`` the dual bound ``g(lam)`` of docs/sets.md equals
    ``pbar . v`` as soon as ``v_j - lam w_j <= v_i + lam w_i`` for every
    allowed receiver ``j`` and every ``i`` on the support, i.e. for
    ``lam >= max (v_j - v_i) / (w_j + w_i)``. The bound
    ``(max_j v_j - min_i v_i) / (min_j w_j + min_i w_i)`` (maxima and minima
    over the same index sets) is at least that, plus a few ulps of margin.
    """
    sup = P > 0
    allowed = sup if support_only else np.ones_like(sup)
    vmax = np.where(allowed, v[None, :], -np.inf).max(axis=1)
    vmin = np.where(sup, v[None, :], np.inf).min(axis=1)
    wa = np.where(allowed, W, np.inf).min(axis=1)
    ws = np.where(sup, W, np.inf).min(axis=1)
    lam = np.maximum(vmax - vmin, 0.0) / (wa + ws)
    return lam * (1.0 + 16 * np.finfo(float).eps)


def unit_weights(W: np.ndarray, psi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(W / s, psi / s, s)`` per row: rows whose largest weight is below 1/2 scaled up by the power of two
    ``1 / s`` that brings it into ``[1/2, 1)``; other rows as they are (``s = 1``).

    The set ``sum_i w_i |p_i - pbar_i| <= psi`` is the same for every ``s > 0``, and a power of two changes
    no float (away from the ends of the range). Solvers' tolerances are absolute, so weights of ``1e-9``
    with a radius of ``1e-10`` were below them: HiGHS and Clarabel returned rows that were not the worst
    case (a relative error of 7%) or left the ball 22 times over. Large weights are not scaled down: that
    would put a small radius below the tolerances instead (weights of ``1e6`` and a radius of ``1e-6``: the
    movable mass, ``1e-12``, is what the solvers cannot resolve either way, and the numpy route's pull back
    onto the radius handles it). The budget's multiplier of the scaled row is ``s`` times the original's.
    """
    W = np.asarray(W, dtype=np.float64)
    psi = np.asarray(psi, dtype=np.float64)
    top = W.max(axis=-1)
    e = np.where(top > 0, np.minimum(np.frexp(np.where(top > 0, top, 1.0))[1], 0), 0)
    return np.ldexp(W, -e[..., None]), np.ldexp(psi, -e), np.ldexp(np.ones_like(top), e)


def weighted_l1_worst(
    P: np.ndarray, v: np.ndarray, psi: np.ndarray, W: np.ndarray, support_only: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Weighted L1 rows by one batched simplex LP (HiGHS), exact to its tolerances.

    ``max p.v`` s.t. ``p >= 0, sum p = 1, -t <= p - pbar <= t, w.t <= psi``
    for every row, solved as one block-diagonal sparse LP by HiGHS' dual
    simplex, which returns a vertex. Returns ``(p, lam)`` where ``lam >= 0``
    is the multiplier of each row's budget constraint, in the units of ``v``
    (used as evidence in certificates, docs/certificates.md). The homotopy
    of Ho, Petrik and Wiesemann (2018) would be O(S log S) per row; it is
    not implemented.

    Rows of radius 0 need no LP: ``p = pbar`` with a multiplier that makes
    it dual-optimal (:func:`_radius_zero_lam`); so does a constant ``v``
    (``lam = 0``). The LP is solved with ``v`` shifted and scaled to
    ``[-1, 1]`` (the maximiser does not change, ``lam`` scales back) and
    the radii capped at ``2 max_i w_i`` (the whole simplex); if the dual
    simplex does not return an optimal vertex, the interior point with
    crossover and then HiGHS' default are tried before :class:`SolverError`.
    """
    P = np.asarray(P, dtype=np.float64)
    p_out = np.array(P, copy=True)
    lam_out = np.zeros(P.shape[0])
    mid = 0.5 * (float(v.max()) + float(v.min()))
    half = 0.5 * (float(v.max()) - float(v.min()))
    if half <= 0:
        return p_out, lam_out
    zero = psi <= 0
    if zero.any():
        lam_out[zero] = _radius_zero_lam(P[zero], v, W[zero], support_only)
    rows = np.nonzero(~zero)[0]
    if rows.size == 0:
        return p_out, lam_out
    rad = np.minimum(psi[rows], 2.0 * W[rows].max(axis=1))
    Wu, radu, scale = unit_weights(W[rows], rad)  # weights of order 1: HiGHS' tolerances are absolute
    p, lam = _weighted_l1_highs(P[rows], (v - mid) / half, radu, Wu, support_only)
    lam = lam / scale  # the multiplier of w.t <= psi from that of (w / s).t <= psi / s
    # HiGHS meets `t >= |p - pbar|` to its absolute tolerance (about 1e-9), which large weights magnify: with
    # w ~ 7e5 and psi ~ 1e-6 a row left the ball 2.7 times over (the 2026-12-17 cross-check). A row beyond its
    # radius is pulled back towards pbar (a convex combination: still a distribution) onto the radius.
    dist = np.sum(W[rows] * np.abs(p - P[rows]), axis=1)
    over = dist > rad * (1.0 + 1e-9)  # beyond rounding (the set's own `contains` tolerance): the vertex is kept
    if over.any():
        p[over] = P[rows][over] + (p[over] - P[rows][over]) * (rad[over] / dist[over])[:, None]
    p_out[rows] = p
    lam_out[rows] = lam * half
    return p_out, lam_out


def _weighted_l1_highs(
    P: np.ndarray, v: np.ndarray, psi: np.ndarray, W: np.ndarray, support_only: bool
) -> tuple[np.ndarray, np.ndarray]:
    R, S = P.shape
    n = R * S
    # variables x = [p (n), t (n)]
    c = np.concatenate([-np.tile(v, R), np.zeros(n)])
    I = sparse.identity(n, format="csr")
    # p - t <= pbar ; -p - t <= -pbar
    A1 = sparse.hstack([I, -I])
    A2 = sparse.hstack([-I, -I])
    rows_w = np.repeat(np.arange(R), S)
    Aw = sparse.csr_matrix((W.reshape(-1), (rows_w, n + np.arange(n))), shape=(R, 2 * n))
    A_ub = sparse.vstack([A1, A2, Aw], format="csr")
    b_ub = np.concatenate([P.reshape(-1), -P.reshape(-1), psi])
    A_eq = sparse.csr_matrix((np.ones(n), (rows_w, np.arange(n))), shape=(R, 2 * n))
    ub_p = np.ones(n)
    if support_only:
        ub_p = np.where(P.reshape(-1) > 0, 1.0, 0.0)
    bounds = np.column_stack([np.zeros(2 * n), np.concatenate([ub_p, np.full(n, np.inf)])])
    tried = []
    for method in _HIGHS_METHODS:
        res = optimize.linprog(
            c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=np.ones(R), bounds=bounds, method=method,
            options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10},
        )
        if res.status == 0:
            p = np.clip(res.x[:n].reshape(R, S), 0.0, None)
            lam = np.clip(-res.ineqlin.marginals[2 * n:], 0.0, None)
            return p, lam
        tried.append(f"{method}: {res.message}")
    raise SolverError(f"HiGHS failed on the weighted L1 worst case of {R} rows ({'; '.join(tried)})")


# ---------------------------------------------------------------------------
# exact, certificate BUILDER side (rcmdp_lp._certify)
# ---------------------------------------------------------------------------
def weighted_project(NP: np.ndarray, psi: QA, W: QA, p_float: np.ndarray, support_only: bool, bits: int = 60) -> RowQ:
    """Exactly feasible weighted-L1 rows close to the float rows ``p_float``.

    Clip to ``>= 0`` (and to the support), put the rounding error of the
    row sum on the row's largest entry, then shrink towards the exact
    nominal row by a dyadic factor ``t <= 1`` until ``sum w |p - pbar| <=
    psi`` holds exactly. A row that cannot be repaired falls back to the
    nominal row (always feasible).
    """
    p = np.clip(np.asarray(p_float, dtype=np.float64), 0.0, None)
    if support_only:
        p = np.where(np.asarray(NP != 0, dtype=bool), p, 0.0)
    Q = QA.from_float(p)
    R, S = NP.shape
    ar = np.arange(R)
    tot0 = NP.sum(axis=1)
    # common unit per row: 1 / (Q.D * tot0)
    q = Q.N * tot0[:, None]
    b = NP * Q.D
    tot = tot0 * Q.D
    j = np.argmax(p, axis=1)
    q[ar, j] = q[ar, j] + (tot - q.sum(axis=1))
    bad = np.asarray(q[ar, j] < 0, dtype=bool)
    q[bad] = b[bad]
    diff = q - b
    absd = np.where(np.asarray(diff < 0, dtype=bool), -diff, diff)
    lhs = (W.N * absd).sum(axis=1) * psi.D
    rhs = psi.N.reshape(-1) * tot * W.D
    over = np.asarray(lhs > rhs, dtype=bool)
    scale = 1 << bits
    t = np.full(R, scale, dtype=object)
    if over.any():
        t[over] = (rhs[over] * scale) // lhs[over]
    K = b * scale + t[:, None] * diff
    return RowQ(K, tot * scale)


def weighted_dual(NP: np.ndarray, psi: QA, W: QA, v: QA, lam: QA, support_only: bool) -> np.ndarray:
    """Upper bounds ``g(lam)`` on ``max p.v`` over each weighted-L1 row set (Fractions, ``(R,)``).

    ``g(lam) = pbar.v + psi lam + sum_i pbar_i max(0, alpha - v_i - lam w_i)``
    with ``alpha = max_i (v_i - lam w_i)`` (over the support with
    ``support_only``); weak duality of the dual of docs/sets.md (``alpha``
    free, ``lam >= 0``) makes it an upper bound for every ``lam >= 0``.
    """
    Nl = lam.N.reshape(-1, 1)
    a = v.N[None, :] * (lam.D * W.D)
    b = Nl * W.N * v.D
    Xm = a - b
    Xp = a + b
    Dx = v.D * lam.D * W.D
    if support_only:
        sup = np.asarray(NP != 0, dtype=bool)
        floor = Xm.min() - 1
        alpha = np.where(sup, Xm, floor).max(axis=1)
    else:
        alpha = Xm.max(axis=1)
    t = np.maximum(alpha[:, None] - Xp, 0)
    tot0 = NP.sum(axis=1)
    # pbar.v + pbar.t over tot0 * Dx ; psi * lam over psi.D * lam.D
    num1 = NP.dot(v.N) * (lam.D * W.D) + (NP * t).sum(axis=1)
    g1 = _fracs(num1, tot0 * Dx)
    g2 = _fracs(psi.N.reshape(-1) * lam.N.reshape(-1), np.full(len(tot0), psi.D * lam.D, dtype=object))
    return g1 + g2


def _g_exact(pb: list[Fraction], w: list[Fraction], v: list[Fraction], psi: Fraction, lam: Fraction,
             sup: list[bool]) -> Fraction:
    alpha = max(vi - lam * wi for vi, wi, si in zip(v, w, sup) if si)
    zero = lam - lam  # Fraction or fmpq
    return (sum((p * x for p, x in zip(pb, v)), zero) + psi * lam
            + sum((p * max(zero, alpha - x - lam * wi) for p, x, wi in zip(pb, v, w)), zero))


def weighted_exact_rows(NP: np.ndarray, psi: QA, W: QA, v: list[Fraction], p_float: np.ndarray,
                        lam_float: np.ndarray, support_only: bool, tol: float = 1e-9) -> tuple[RowQ, list[Fraction]]:
    """Exactly optimal weighted-L1 rows and exact multipliers, from a float (HiGHS) solution.

    For each row, the float solution fixes a pattern (each entry at 0, at
    ``pbar`` or free); the at most two free entries are solved exactly from
    ``sum p = 1`` and ``sum w |p - pbar| = psi``; the multiplier is taken
    among the breakpoints the pattern implies (plus 0 and the float
    multiplier), and the row is accepted only when the dual bound equals the
    row value exactly, ``g(lam) == p.v``, which proves optimality (weak
    duality, docs/sets.md). A row whose pattern is degenerate (more than
    two free entries) or fails the exact check raises :class:`ArithmeticError`.
    One Python loop over rows: this runs only on the exact route, for ties.
    """
    R, S = NP.shape
    rows_N = np.empty((R, S), dtype=object)
    rows_D = np.empty(R, dtype=object)
    lams: list[Fraction] = []
    Wf = [[Fraction(int(x), W.D) for x in row] for row in W.N]
    for r in range(R):
        tot = int(NP[r].sum())
        pb = [Fraction(int(x), tot) for x in NP[r]]
        w = Wf[r]
        ps = Fraction(int(psi.N.reshape(-1)[r]), psi.D)
        sup = [x > 0 for x in pb] if support_only else [True] * S
        pf = p_float[r]
        Delta: list[Fraction | None] = []
        free: list[int] = []
        for i in range(S):
            dz, dn = abs(pf[i]), abs(pf[i] - float(pb[i]))
            if dn <= tol and dn <= dz:
                Delta.append(Fraction(0))
            elif dz <= tol:
                Delta.append(-pb[i])
            else:
                Delta.append(None)
                free.append(i)
        fixed = [d for d in Delta if d is not None]
        Rm = -sum(fixed, Fraction(0))
        Bm = ps - sum((wi * abs(d) for wi, d in zip(w, Delta) if d is not None), Fraction(0))
        sgn = {i: (1 if pf[i] > float(pb[i]) else -1) for i in free}
        if len(free) == 1:
            Delta[free[0]] = Rm
        elif len(free) == 2:
            a, b = free
            det = sgn[b] * w[b] - sgn[a] * w[a]
            if det == 0:
                raise ArithmeticError(f"row {r}: degenerate weighted-L1 pattern")
            # Delta_a + Delta_b = Rm ; s_a w_a Delta_a + s_b w_b Delta_b = Bm
            Delta[b] = (Bm - sgn[a] * w[a] * Rm) / det
            Delta[a] = Rm - Delta[b]
        elif len(free) > 2:
            raise ArithmeticError(f"row {r}: {len(free)} free entries in the weighted-L1 pattern")
        p = [pbi + d for pbi, d in zip(pb, Delta)]
        ok = all(x >= 0 for x in p) and sum(p) == 1 and all(s or x == 0 for s, x in zip(sup, p))
        ok = ok and sum((wi * abs(x - y) for wi, x, y in zip(w, p, pb)), Fraction(0)) <= ps
        if not ok:
            raise ArithmeticError(f"row {r}: the exact weighted-L1 pattern is infeasible")
        val = sum((x * y for x, y in zip(p, v)), Fraction(0))
        cands = [Fraction(0), Fraction(float(lam_float[r]))]
        if len(free) == 2:
            a, b = free
            den = sgn[a] * w[a] - sgn[b] * w[b]
            if den != 0:
                cands.append((v[a] - v[b]) / den)
        # breakpoints with the main receiver: nearest ones to the float multiplier
        rec = max(range(S), key=lambda i: (p[i] - pb[i]) if sup[i] else Fraction(-2))
        bps = []
        for i in range(S):
            if i != rec and sup[i]:
                bps.append((v[rec] - v[i]) / (w[rec] + w[i]))
                if w[i] != w[rec]:
                    bps.append((v[rec] - v[i]) / (w[rec] - w[i]))
        bps = [x for x in bps if x >= 0]
        bps.sort(key=lambda x: abs(float(x) - float(lam_float[r])))
        cands.extend(bps[:6])
        for lam in cands:
            if lam >= 0 and _g_exact(pb, w, v, ps, lam, sup) == val:
                break
        else:
            raise ArithmeticError(f"row {r}: no exact multiplier closes the weighted-L1 duality gap")
        lams.append(lam)
        L = math.lcm(*[x.denominator for x in p])
        rows_N[r] = [x.numerator * (L // x.denominator) for x in p]
        rows_D[r] = L
    return RowQ(rows_N, rows_D), lams


def _wl1_primal_at(pb: list[Fraction], w: list[Fraction], v: list[Fraction], ps: Fraction, lam: Fraction,
                   sup: list[bool]) -> list[Fraction] | None:
    """The optimal weighted-L1 row if ``lam`` is an optimal multiplier, else None (exact).

    Complementary slackness at ``lam`` (docs/sets.md, the dual with
    ``alpha`` eliminated): strict donors (``v_i + lam w_i < alpha``) are
    emptied, receivers are the maximisers of ``v_j - lam w_j``, donors on
    the boundary may be emptied partly, and for ``lam > 0`` the radius is
    used exactly. The two linear conditions (mass and radius) are solved
    with the cheapest and dearest receivers and the boundary donors.
    """
    S = len(pb)
    idx = [i for i in range(S) if sup[i]]
    alpha = max(v[i] - lam * w[i] for i in idx)
    J = [i for i in idx if v[i] - lam * w[i] == alpha]
    Jset = set(J)
    D = [i for i in range(S) if pb[i] > 0 and i not in Jset and v[i] + lam * w[i] < alpha]
    E = [i for i in range(S) if pb[i] > 0 and i not in Jset and v[i] + lam * w[i] == alpha]
    zero = lam - lam  # Fraction or fmpq
    RD = sum((pb[i] for i in D), zero)
    BD = sum((w[i] * pb[i] for i in D), zero)
    jlo = min(J, key=lambda i: w[i])
    jhi = max(J, key=lambda i: w[i])
    p = list(pb)
    if lam == 0:
        if BD + w[jlo] * RD > ps:
            return None
        for i in D:
            p[i] = zero
        p[jlo] += RD
        return p
    if ps < BD + w[jlo] * RD:
        return None
    x: dict = {}
    need = ps - (BD + w[jhi] * RD)
    for i in E:
        if need <= 0:
            break
        c = w[i] + w[jhi]
        take = min(pb[i], need / c)
        x[i] = take
        need -= take * c
    if need > 0:
        return None
    R = RD + sum(x.values(), zero)
    B = BD + sum((w[i] * xi for i, xi in x.items()), zero)
    if w[jhi] == w[jlo]:
        if B + w[jlo] * R != ps:
            return None
        dlo, dhi = R, zero
    else:
        dhi = (ps - B - w[jlo] * R) / (w[jhi] - w[jlo])
        dlo = R - dhi
        if dhi < 0 or dlo < 0:
            return None
    for i in D:
        p[i] = zero
    for i, xi in x.items():
        p[i] -= xi
    p[jlo] += dlo
    p[jhi] += dhi
    return p


def weighted_kink_rows(NP: np.ndarray, psi: QA, W: QA, v: list[Fraction], lam_float: np.ndarray,
                       support_only: bool) -> tuple[RowQ, list[Fraction]]:
    """Exactly optimal weighted-L1 rows from the exact kink of the 1-D dual (builder only).

    The optimal multiplier ``lam*`` of ``g(lam)`` (see ``_kernels.weighted_l1_rows``)
    is a breakpoint: ``0``, a donor threshold ``(v_j - v_i) / (w_i + w_j)``
    or a change of receiver ``(v_j - v_k) / (w_j - w_k)``. Candidates are
    tried nearest to the float multiplier first, then all of them; a
    candidate is accepted only when the row built from complementary
    slackness is exactly feasible and ``g(lam) == p.v`` exactly, which
    proves optimality by weak duality. Raises :class:`ArithmeticError` if
    no candidate passes (it cannot, for exact inputs: ``lam*`` is among them).
    """
    R, S = NP.shape
    rows_N = np.empty((R, S), dtype=object)
    rows_D = np.empty(R, dtype=object)
    lams: list[Fraction] = []
    Wf = [[Fraction(int(x), W.D) for x in row] for row in W.N]
    # python-flint's fmpq runs the same rational arithmetic with fast gcds
    Q = (lambda n, d=1: _ex._flint.fmpq(int(n), int(d))) if _ex._flint is not None else Fraction
    vq = [Q(x.numerator, x.denominator) for x in v]
    zero = Q(0)
    for r in range(R):
        tot = int(NP[r].sum())
        pb = [Q(int(x), tot) for x in NP[r]]
        w = [Q(x.numerator, x.denominator) for x in Wf[r]]
        ps = Q(int(psi.N.reshape(-1)[r]), psi.D)
        sup = [x > 0 for x in pb] if support_only else [True] * S
        lf = float(lam_float[r])
        v = vq

        def accept(lam):
            if lam < 0:
                return None
            p = _wl1_primal_at(pb, w, v, ps, lam, sup)
            if p is None or any(x < 0 for x in p) or sum(p, zero) != 1:
                return None
            if sum((wi * abs(x - y) for wi, x, y in zip(w, p, pb)), zero) > ps:
                return None
            val = sum((x * y for x, y in zip(p, v)), zero)
            return p if _g_exact(pb, w, v, ps, lam, sup) == val else None

        idx = [i for i in range(S) if sup[i]]
        vf = [float(x) for x in v]
        wf = [float(x) for x in w]
        # candidate breakpoints as (float estimate, j, i, kind); the exact value is built only when tried
        near = sorted(idx, key=lambda j: -(vf[j] - lf * wf[j]))

        def cand_list(receivers):
            out = []
            for j in receivers:
                for i in range(S):
                    if i != j:
                        out.append(((vf[j] - vf[i]) / (wf[i] + wf[j]), j, i, 0))
                        if sup[i] and wf[i] != wf[j]:
                            out.append(((vf[j] - vf[i]) / (wf[j] - wf[i]), j, i, 1))
            out.sort(key=lambda t: abs(t[0] - lf))
            return out

        def exact(t):
            _, j, i, kind = t
            return (v[j] - v[i]) / (w[i] + w[j]) if kind == 0 else (v[j] - v[i]) / (w[j] - w[i])

        found = None
        if lf == 0.0:  # the float solution says the radius does not bind
            p0 = accept(zero)
            if p0 is not None:
                found = (zero, p0)
        for pool_ in (near[:3], near):  # the nearest receivers first, then every one
            if found is not None:
                break
            for t in cand_list(pool_):
                if t[0] < -1e-300:
                    continue
                lam = exact(t)
                p = accept(lam)
                if p is not None:
                    found = (lam, p)
                    break
        if found is None and lf != 0.0:
            p0 = accept(zero)
            if p0 is not None:
                found = (zero, p0)
        if found is None:
            raise ArithmeticError(f"row {r}: no breakpoint of the weighted-L1 dual is optimal")
        lam, p = found
        if _ex._flint is not None:  # back to Fractions
            lam = Fraction(int(lam.p), int(lam.q))
            p = [Fraction(int(x.p), int(x.q)) for x in p]
        lams.append(lam)
        L = math.lcm(*[x.denominator for x in p])
        rows_N[r] = [x.numerator * (L // x.denominator) for x in p]
        rows_D[r] = L
    return RowQ(rows_N, rows_D), lams


# ---------------------------------------------------------------------------
# exact, VERIFIER side (rcmdp_lp._verify): independent of the builder's code.
# ---------------------------------------------------------------------------
def _matvec(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    from .._verify import _matvec as mv  # the verifier's exact mat-vec (imported late: _verify imports the sets)

    return mv(M, v)


def _weighted_bound(NP, Npsi, Dpsi, NW, DW, Nu, Du, Nl, Dl, support_only):
    """Dual bound ``g(lam) >= max_p p.u`` over weighted-L1 rows, exact.

    ``g = pbar.u + psi lam + sum_i pbar_i max(0, alpha - u_i - lam w_i)``,
    ``alpha = max_i (u_i - lam w_i)`` (over the support with support_only).
    """
    mass = NP.sum(axis=1)
    base = Nu[None, :] * (Dl * DW)  # unit of z: 1 / (Du Dl DW)
    lw = Nl[:, None] * NW * Du
    zm = base - lw
    zp = base + lw
    if support_only:
        on = np.asarray(NP > 0, dtype=bool)
        low = min(zm.min(), 0) - 1
        alpha = np.where(on, zm, low).max(axis=1)
    else:
        alpha = zm.max(axis=1)
    slack = np.maximum(alpha[:, None] - zp, 0)
    Dz = Du * Dl * DW
    a = _matvec(NP, Nu) * (Dl * DW) + (NP * slack).sum(axis=1)  # over mass * Dz
    b = Npsi * Nl  # over Dpsi * Dl
    return a * (Dpsi * Dl) + b * (mass * Dz), mass, Dz * Dpsi * Dl
