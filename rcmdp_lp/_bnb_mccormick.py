"""Two-kernel McCormick bounds on boxes of policies for the branch and bound (internal; docs/reference.md).

The shared-adversary Lagrangian bound of :mod:`rcmdp_lp._bnb` lets one kernel
serve the cost and the constraint. When their worst cases differ (the study's
inventory: the cost's adversary lowers demand, the constraint's raises it),
it stays below the optimum however small the box: at the inventory's optimum
itself it is 0.73 low. This module bounds a box ``B`` with **separate** fixed
kernels instead.

For any kernels ``Kc, Kd`` in the ambiguity set and any policy ``pi``,
``vhat^pi(p0) >= v^pi_Kc(c)(p0) = c . x`` and ``uhat^pi(p0) >= d . y`` with
``x``, ``y`` the discounted state-action occupancies of ``pi`` under ``Kc`` and
``Kd``. So every feasible ``pi in B`` with ``vhat^pi(p0) < t`` gives a point of

* flow: ``sum_a x(s', a) - gamma sum_{s, a} Kc[s, a, s'] x(s, a) = p0(s')``
  (likewise ``y`` with ``Kd``);
* coupling: ``x(s, a) = pi(s, a) X(s)``, ``X(s) = sum_a x(s, a)`` (likewise
  ``y``, ``Y``): one policy for both chains;
* ``d . y <= d0``, ``pi in B``,

and ``min c . x`` over a relaxation of this set is a lower bound on
``min {vhat^pi(p0) : pi in B, uhat^pi(p0) <= d0}``. The bilinear coupling is
relaxed by McCormick's envelopes over ``lo <= pi <= hi`` and
``Xlo <= X <= Xhi``, with the state-occupancy ranges over the box computed by
policy iteration over the box for each state's indicator cost (a minimum and a
maximum per state and kernel, deflated to valid bounds). The relaxation is
exact at a point box and tightens quadratically as the box shrinks, with the
two kernels kept apart; it is a linear program (HiGHS).

Kernels: the worst cases of one reference policy, each for its own cost: the
exact greedy rows of the set against the reference's float values (the rows
:func:`rcmdp_lp.certify` uses), so that they lie exactly inside the set; the
LP sees their floats.

**The bound is proven by its dual.** For any multipliers ``lam`` of the
equalities and ``mu >= 0`` of the inequalities, every feasible point ``z`` of
the LP has ``c . x >= lam . b_eq - mu . b_ub + sum_i min(r_i l_i, r_i u_i)``
with ``r = c_obj - A_eq^T lam + A_ub^T mu`` the reduced costs and ``[l, u]``
the variables' bounds (all finite). The search evaluates this formula at
HiGHS's duals in floats (less ``1e-9`` of the cost scale and a term for the multipliers' size); the exact pass
(:class:`ExactMcCormick`) evaluates it in rational arithmetic from the kept
certificate ``(vc, vd, W, lam, mu)``: the kernels are rebuilt exactly from
``vc`` and ``vd``, the occupancy ranges are re-proven from ``W`` (the
deflation argument of :mod:`rcmdp_lp._bnb_exact` for the fixed kernel and the
indicator costs, rounded outward to floats), and the LP's data are taken
from those. No LP tolerance enters: a poor dual gives a weaker bound, never a
wrong one.

Where it pays: a box narrow in the states the optimum reaches. On the study's
inventory the optimum reaches 7 of the 20 states; a box of half-width 0.03
around it in those 7 states alone (``[0, 1]`` in the other 13) has a
McCormick bound of -256.417 against the shared bound's -257.087 (optimum
-256.343). :func:`rcmdp_lp.reference_optimum` uses it on the boxes of its
search when the shared adversary loses much at the incumbent
(docs/reference.md, "Separate kernels in the search").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import sparse
from scipy.optimize import linprog

from ._mdp import greedy_fill, robust_values
from ._model import RCMDP

__all__ = ["McCormickBound", "McCormickKernels", "occupancy_ranges", "reference_kernels", "mccormick_box",
           "mccormick_bound", "ExactMcCormick", "MC_KERNEL", "mc_dim", "supported"]

#: ``LowerProof.cert_kernel`` of a McCormick certificate (its data in ``LowerProof.mc_data``).
MC_KERNEL = -2


def mc_dim(S: int, A: int) -> int:
    """Length of one certificate's data: ``vc, vd`` (``S`` each), the four ``W`` (``S * S`` each), the
    equality duals (``5 S``) and the inequality duals (``8 S A + 1``)."""
    return 2 * S + 4 * S * S + 5 * S + 8 * S * A + 1


def supported(model: RCMDP) -> bool:
    """Whether the bound applies: dense transitions, a row-wise (``"sa"``) set, and python-flint (its exact
    re-derivation uses flint's integer matrices)."""
    try:
        import flint  # noqa: F401
    except ImportError:  # pragma: no cover - python-flint is a dependency
        return False
    return (not model.is_sparse) and model.ambiguity.rectangularity == "sa"


@dataclass(frozen=True)
class McCormickBound:
    """A two-kernel McCormick bound of one box (internal).

    ``bound`` is the float value of the dual formula (module docstring) less ``1e-9`` of the cost scale;
    ``-inf`` when the LP failed or the relaxation is infeasible (no certificate for that: the search keeps
    its other bound). ``data`` is the certificate (:func:`mc_dim` floats) that :class:`ExactMcCormick`
    re-derives; ``split`` the coupling ``(s, a, value)`` most violated by the LP's solution (None at a
    point box).
    """

    bound: float
    data: np.ndarray | None = None
    split: tuple | None = None
    basis: Any = None  # the final simplex basis (highspy), to warm-start the children's LPs


@dataclass(frozen=True)
class McCormickKernels:
    """The two kernels of the bound: float values ``vc``, ``vd`` (S,) whose exact worst rows they are, and
    those rows' floats ``Kc``, ``Kd`` (S, A, S)."""

    vc: np.ndarray
    vd: np.ndarray
    Kc: np.ndarray
    Kd: np.ndarray


def _batched_box_dp(K: np.ndarray, C: np.ndarray, lo: np.ndarray, hi: np.ndarray, g: float,
                    max_iter: int = 200) -> np.ndarray:
    """``min_{pi in B} v^pi_K(C_t)`` for a batch of costs ``C (T, S, A)`` (fixed kernel), deflated values ``(T, S)``."""
    T, S, A = C.shape
    loT = np.broadcast_to(lo, (T, S, A)).reshape(T * S, A)
    hiT = np.broadcast_to(hi, (T, S, A)).reshape(T * S, A)
    pi = greedy_fill(C.reshape(T * S, A), loT, hiT).reshape(T, S, A)
    eye = np.eye(S)
    for _ in range(max_iter):
        P = np.einsum("tsa,sap->tsp", pi, K)
        v = np.linalg.solve(eye[None] - g * P, (pi * C).sum(axis=2)[:, :, None])[:, :, 0]
        q = C + g * np.einsum("sap,tp->tsa", K, v)
        new = greedy_fill(q.reshape(T * S, A), loT, hiT).reshape(T, S, A)
        cur = (pi * q).sum(axis=2)
        best = (new * q).sum(axis=2)
        imp = cur - best > 1e-11 * (np.abs(C).max(axis=(1, 2))[:, None] + np.abs(v).max(axis=1, keepdims=True))
        if not imp.any():
            break
        pi = np.where(imp[:, :, None], new, pi)
    r = np.max(v - best, axis=1)
    return v - np.maximum(r, 0.0)[:, None] / (1.0 - g)


def occupancy_ranges(model: RCMDP, K: np.ndarray, lo: np.ndarray, hi: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(Xlo, Xhi, Wmin, Wmax)``: bounds on the state occupancy ``X^pi_K(s)`` over ``pi in B``.

    ``X^pi_K(s) = p0 . v^pi_K(e_s)`` with ``e_s`` the indicator cost of state
    ``s``; ``Wmin[t]`` (deflated) bounds ``min_B v^pi_K(e_t)`` from below and
    ``-Wmax[t]`` bounds the maximum from above (the minimum of ``-e_t``).
    """
    S, A, g = model.S, model.A, model.gamma
    C = np.zeros((S, S, A))
    C[np.arange(S), np.arange(S), :] = 1.0
    Wmin = _batched_box_dp(K, C, lo, hi, g)
    Wmax = _batched_box_dp(K, -C, lo, hi, g)
    p0 = model.initial
    Xlo = np.maximum(Wmin @ p0, 0.0)
    Xhi = np.minimum(-(Wmax @ p0), 1.0 / (1.0 - g))
    return Xlo, Xhi, Wmin, Wmax


def _lp(model: RCMDP, lo: np.ndarray, hi: np.ndarray, Kc: np.ndarray, Kd: np.ndarray,
        ranges: tuple) -> tuple[sparse.csc_matrix, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """The McCormick LP ``min c.x``: ``(M, row_lo, row_hi, cost, bounds, n_eq)``, ``M`` column-wise, its
    first ``n_eq`` rows the equalities.

    Variables, in this order: ``x, y, pi`` (each ``S*A``), ``X, Y`` (each ``S``).
    Rows, in this order (the certificate's multipliers follow it, :func:`_unpack`):
    the equalities ``X - E x = 0``, ``X - gamma Kc^T x = p0`` (likewise ``Y``,
    ``y``, ``Kd``), ``E pi = 1``; then the inequalities, the four McCormick
    envelopes of ``x_sa = pi_sa X_s``, then those of ``y_sa = pi_sa Y_s``,

    ``-x + Xl pi + lo X <= lo Xl``, ``-x + Xh pi + hi X <= hi Xh``,
    ``x - Xl pi - hi X <= -hi Xl``, ``x - Xh pi - lo X <= -lo Xh``,

    and ``d . y <= d0``. Bounds: ``0 <= x_sa <= Xhi_s``, ``lo <= pi <= hi``,
    ``Xlo <= X <= Xhi``. Built as one sparse matrix from index arrays.
    """
    S, A, g = model.S, model.A, model.gamma
    n = S * A
    N = 3 * n + 2 * S
    sa = np.arange(n)
    st = np.repeat(np.arange(S), A)  # the state of each (s, a)
    lo_f, hi_f = lo.ravel(), hi.ravel()
    R, C, V = [], [], []

    def put(r, c, v):
        R.append(np.asarray(r, dtype=np.int64).ravel())
        C.append(np.asarray(c, dtype=np.int64).ravel())
        V.append(np.broadcast_to(np.asarray(v, dtype=np.float64), np.shape(r)).ravel())

    row = 0
    for k, K in enumerate((Kc, Kd)):
        xcol, Xcol = k * n, 3 * n + k * S
        put(row + np.arange(S), Xcol + np.arange(S), 1.0)  # X - E x = 0
        put(row + st, xcol + sa, -1.0)
        row += S
        put(row + np.arange(S), Xcol + np.arange(S), 1.0)  # X - gamma K^T x = p0
        Kf = K.reshape(n, S)
        r_, c_ = np.nonzero(Kf)
        put(row + c_, xcol + r_, -g * Kf[r_, c_])
        row += S
    put(row + st, 2 * n + sa, 1.0)  # E pi = 1
    row += S
    n_eq = row
    rhs = []
    for k, (Xlo, Xhi) in enumerate(ranges):
        xcol, Xcol = k * n, 3 * n + k * S
        Xl, Xh = Xlo[st], Xhi[st]
        for sx, cp, cX, b in ((-1.0, Xl, lo_f, lo_f * Xl), (-1.0, Xh, hi_f, hi_f * Xh),
                              (1.0, -Xl, -hi_f, -hi_f * Xl), (1.0, -Xh, -lo_f, -lo_f * Xh)):
            r = row + sa
            put(r, xcol + sa, sx)
            put(r, 2 * n + sa, cp)
            put(r, Xcol + st, cX)
            rhs.append(b)
            row += n
    put(np.full(n, row), n + sa, model.constraint_costs.ravel())
    rhs.append(np.array([model.budget]))
    row += 1
    M = sparse.coo_matrix((np.concatenate(V), (np.concatenate(R), np.concatenate(C))), shape=(row, N)).tocsc()
    M.eliminate_zeros()
    p0 = model.initial
    beq = np.concatenate([np.zeros(S), p0, np.zeros(S), p0, np.ones(S)])
    row_lo = np.concatenate([beq, np.full(row - n_eq, -np.inf)])
    row_hi = np.concatenate([beq, np.concatenate(rhs)])
    cost = np.zeros(N)
    cost[:n] = model.costs.ravel()
    (Xlc, Xhc), (Xld, Xhd) = ranges
    lb = np.concatenate([np.zeros(2 * n), lo_f, Xlc, Xld])
    ub = np.concatenate([Xhc[st], Xhd[st], hi_f, Xhc, Xhd])
    return M, row_lo, row_hi, cost, np.column_stack([lb, ub]), n_eq


def _exact_view(model: RCMDP):
    from ._certify import _Exact

    return _Exact(model, np.full((model.S, model.A), 1.0 / model.A), "cost")


def _exact_kernel(X, v: np.ndarray):
    """The bound's kernel for the float values ``v`` (``RowQ``, rows ``s * A + a``), exactly inside the set:
    the set's exact greedy rows against ``v``, moved onto a dyadic grid (:func:`_dyadic_kernel`). A function
    of ``v`` alone, so the search and the exact check use the same kernel."""
    from ._exact import QA

    v = np.asarray(v, dtype=np.float64)
    _, K, _ = X.amb.exact_bound_and_kernel(X, v, QA.from_float(v))
    return _dyadic_kernel(X, K)


_GRID = 50  # the dyadic kernel's entries are multiples of 2**-_GRID (exact floats)
_SHRINK = 2.0 ** -30  # its pull towards the nominal row, the room left for the rounding


def _dyadic_kernel(X, K):
    """A kernel exactly inside the set with entries on a dyadic grid, near ``K`` (a ``RowQ``), row by row.

    On the support of ``K``, ``(1 - 2^-30) K + 2^-30 pbar`` (a convex combination of two members of the
    set, so inside it, at ``2^-30 psi`` or more from its boundary), rounded to multiples of ``2^-50``; the
    rounding's deficit of each row goes to the entry furthest below ``pbar`` (the greedy row's partly
    emptied state), so that the row sums to 1 exactly. Entries where ``K`` is 0 stay 0 (a denser kernel
    makes the LP slower). Each row is then checked exactly with the set's own norm (its certificate
    verifier, ``AmbiguitySet.verify_sizes``), for non-negativity and (``support_only``) its support; a
    row that fails keeps ``K``'s exact row. A common denominator of 50 bits keeps the exact
    re-derivation's integers small: the exact greedy rows have one denominator per row, whose least
    common multiple ran to 2,668 bits on the study's inventory.
    """
    from ._exact import RowQ

    NP = X.NP
    mass = NP.sum(axis=1)
    n, S = NP.shape
    one = 2 ** _GRID
    Kf = K.to_float()
    Pf = np.array([[int(x) / int(t) for x in row] for row, t in zip(NP.tolist(), mass.tolist())])
    M = np.where(Kf > 0, (1.0 - _SHRINK) * Kf + _SHRINK * Pf, 0.0)
    N = np.rint(M * float(one)).astype(np.int64)
    below = np.where(Kf > 0, Pf - M, -np.inf)
    to = np.where(np.max(below, axis=1) > 0, np.argmax(below, axis=1), np.argmax(N, axis=1))
    N[np.arange(n), to] += one - N.sum(axis=1)
    NK = N.astype(object)
    DK = np.full(n, one, dtype=object)
    dev = NK * mass[:, None] - NP * DK[:, None]
    dev = np.where(np.asarray(dev < 0, dtype=bool), -dev, dev)
    size, scale = X.amb.verify_sizes(dev, DK * mass, X.S, X.A)
    Npsi, Dpsi = X.psi.N.reshape(-1), X.psi.D
    bad = np.asarray(size * Dpsi > Npsi * scale, dtype=bool) | np.any(N < 0, axis=1)
    if X.amb.support_only:
        bad |= np.any(np.asarray(NP == 0, dtype=bool) & (N != 0), axis=1)
    if np.any(bad):  # those rows keep their exact greedy row
        NK[bad] = K.N[bad]
        DK[bad] = K.D[bad]
    return RowQ(NK, DK)


def reference_kernels(model: RCMDP, ref: np.ndarray) -> McCormickKernels:
    """The kernels of the bound for the reference policy ``ref``: each term's own worst case, exactly in the set."""
    S, A = model.S, model.A
    vc, _ = robust_values(model, model.costs, ref, None)
    vd, _ = robust_values(model, model.constraint_costs, ref, None)
    X = _exact_view(model)
    Kc = _exact_kernel(X, vc).to_float().reshape(S, A, S)
    Kd = _exact_kernel(X, vd).to_float().reshape(S, A, S)
    return McCormickKernels(np.array(vc, dtype=np.float64), np.array(vd, dtype=np.float64), Kc, Kd)


def _dual_value(c, d, p0, lo, hi, ranges, KB, lam, mu, g, d0, minimum, total):
    """The dual formula of the module docstring: ``lam . b_eq - mu . b_ub + sum min(r l, r u)``.

    Written once for both number systems: float arrays (the search) or object arrays of exact rationals
    (:class:`ExactMcCormick`); ``minimum``/``total`` are the elementwise minimum and the sum. ``ranges``:
    ``((Xl_c, Xh_c), (Xl_d, Xh_d))`` (S,) each; ``KB``: ``(Kc @ beta_c, Kd @ beta_d)`` (S, A) each; ``lam``:
    ``(alpha_c, beta_c, alpha_d, beta_d, rho)`` (S,) each; ``mu``: ``(mu_c (4, S, A), mu_d (4, S, A), mu_b)``.
    """
    alpha = (lam[0], lam[2])
    beta = (lam[1], lam[3])
    rho = lam[4]
    r_pi = -rho[:, None] + 0 * lo
    bound = total(beta[0] * p0) + total(beta[1] * p0) + total(rho) - mu[2] * d0
    for k in (0, 1):
        Xl, Xh = ranges[k]
        m1, m2, m3, m4 = mu[k]
        r_x = alpha[k][:, None] + g * KB[k] - m1 - m2 + m3 + m4
        r_x = r_x + (c if k == 0 else mu[2] * d)
        r_pi = r_pi + Xl[:, None] * m1 + Xh[:, None] * m2 - Xl[:, None] * m3 - Xh[:, None] * m4
        r_X = -(alpha[k] + beta[k]) + (lo * m1 + hi * m2 - hi * m3 - lo * m4).sum(axis=1)
        bound = bound - total(lo * Xl[:, None] * m1 + hi * Xh[:, None] * m2 - hi * Xl[:, None] * m3
                              - lo * Xh[:, None] * m4)
        bound = bound + total(minimum(0 * r_x, r_x * Xh[:, None])) + total(minimum(r_X * Xl, r_X * Xh))
    return bound + total(minimum(r_pi * lo, r_pi * hi))


def _unpack(data: np.ndarray, S: int, A: int):
    """Certificate data -> ``(vc, vd, W (4, S, S), lam (5, S), mu_c (4, S, A), mu_d (4, S, A), mu_b)``."""
    n = S * A
    o = [0]

    def take(k):
        o[0] += k
        return data[o[0] - k:o[0]]
    vc, vd = take(S), take(S)
    W = take(4 * S * S).reshape(4, S, S)
    lam = take(5 * S).reshape(5, S)
    mu = take(8 * n + 1)
    return vc, vd, W, lam, mu[:4 * n].reshape(4, S, A), mu[4 * n:8 * n].reshape(4, S, A), float(mu[-1])


def mccormick_box(model: RCMDP, lo: np.ndarray, hi: np.ndarray, kern: McCormickKernels,
                  basis: Any = None) -> McCormickBound:
    """The McCormick bound of the box ``[lo, hi]`` with the kernels ``kern`` and its certificate.

    ``basis``: a simplex basis of the same LP on another box (the parent's, ``McCormickBound.basis``), to
    warm-start HiGHS (5-8 times fewer seconds on the study's inventory than from scratch); the bound does
    not depend on it beyond the solver's tolerance, and the certificate never does.
    """
    m = model
    S, A, g = m.S, m.A, m.gamma
    n = S * A
    Kc, Kd = kern.Kc, kern.Kd
    rc = occupancy_ranges(m, Kc, lo, hi)
    rd = occupancy_ranges(m, Kd, lo, hi)
    if np.any(rc[0] > rc[1]) or np.any(rd[0] > rd[1]):
        return McCormickBound(-math.inf)
    M, row_lo, row_hi, cost, bounds, n_eq = _lp(m, lo, hi, Kc, Kd, ((rc[0], rc[1]), (rd[0], rd[1])))
    from ._highs import highs_direct

    fast = highs_direct(cost, (M.indptr, M.indices, M.data, M.shape[0], M.shape[1]), row_lo, row_hi,
                        bounds[:, 0], bounds[:, 1], basis=basis, want_basis=True)
    if fast is not None:
        z, duals, new_basis = fast
    elif _has_highspy():  # no optimum (an infeasible relaxation, mostly): no certificate, the other bound stays
        return McCormickBound(-math.inf)
    else:  # pragma: no cover - highspy is a dependency: scipy's HiGHS from scratch
        Ms = M.tocsr()
        res = linprog(cost, A_ub=Ms[n_eq:], b_ub=row_hi[n_eq:], A_eq=Ms[:n_eq], b_eq=row_hi[:n_eq], bounds=bounds,
                      method="highs")
        if res.status != 0 or res.eqlin is None:
            return McCormickBound(-math.inf)
        z, duals, new_basis = res.x, np.concatenate([res.eqlin.marginals, res.ineqlin.marginals]), None
    lam = np.asarray(duals[:n_eq], dtype=np.float64)
    mu = np.maximum(-np.asarray(duals[n_eq:], dtype=np.float64), 0.0)
    if not (np.all(np.isfinite(lam)) and np.all(np.isfinite(mu))):
        return McCormickBound(-math.inf)
    W = np.stack([rc[2], rc[3], rd[2], rd[3]])
    W = np.where(np.abs(W) < 2.0 ** -200 * (1.0 + np.abs(W).max()), 0.0, W)  # no 1000-bit numerators (any W is valid)
    data = np.concatenate([kern.vc, kern.vd, W.ravel(), lam, mu])
    _, _, _, L, mc, md, mb = _unpack(data, S, A)
    KB = (np.einsum("sap,p->sa", Kc, L[1]), np.einsum("sap,p->sa", Kd, L[3]))
    value = _dual_value(m.costs, m.constraint_costs, m.initial, lo, hi, ((rc[0], rc[1]), (rd[0], rd[1])), KB,
                        L, (mc, md, mb), g, m.budget, np.minimum, np.sum)
    x, pi = z[:n].reshape(S, A), z[2 * n:3 * n].reshape(S, A)
    y = z[n:2 * n].reshape(S, A)
    X, Y = z[3 * n:3 * n + S], z[3 * n + S:]
    qc = np.abs(m.costs + g * (Kc @ kern.vc))
    qd = np.abs(m.constraint_costs + g * (Kd @ kern.vd))
    viol = np.abs(x - pi * X[:, None]) * (1.0 + qc) + np.abs(y - pi * Y[:, None]) * (1.0 + qd)
    viol = np.where(hi - lo > 1e-9, viol, -1.0)
    s_, a_ = np.unravel_index(int(np.argmax(viol)), viol.shape)
    split = None
    if viol[s_, a_] > 0:
        w = hi[s_, a_] - lo[s_, a_]
        split = (int(s_), int(a_), float(min(max(pi[s_, a_], lo[s_, a_] + 0.1 * w), hi[s_, a_] - 0.1 * w)))
    scale = float(np.abs(m.costs).max()) / (1.0 - g)
    if not math.isfinite(value):
        return McCormickBound(-math.inf)
    # the float formula's rounding grows with the multipliers' size times the variables' bounds
    size = float(np.abs(lam).sum() + np.abs(mu).sum()) * (1.0 + 1.0 / (1.0 - g))
    return McCormickBound(float(value) - 1e-9 * scale - 1e-12 * size, data, split, new_basis)


def _has_highspy() -> bool:
    try:
        import highspy  # noqa: F401
    except ImportError:  # pragma: no cover - a dependency
        return False
    return True


def mccormick_bound(model: RCMDP, lo: np.ndarray, hi: np.ndarray, ref: np.ndarray) -> McCormickBound:
    """The McCormick bound of the box ``[lo, hi]`` with the kernels of the policy ``ref``
    (:func:`reference_kernels`, then :func:`mccormick_box`)."""
    return mccormick_box(model, lo, hi, reference_kernels(model, ref))


class ExactMcCormick:
    """Exact re-derivation of McCormick certificates for one model (internal; module docstring).

    :meth:`bound` returns the exact dual value of a certificate on a box (a ``Fraction``), None when the box
    holds no policy (exactly), and raises ``ValueError`` on data of the wrong shape or a set it does not
    support (callers count that as not proven). The exact kernels are cached by their values.
    """

    def __init__(self, model: RCMDP) -> None:
        from ._bnb_exact import ExactBoxChecker

        if not supported(model):
            raise ValueError("McCormick certificates need dense transitions and a row-wise set")
        self.m = model
        self.box = ExactBoxChecker(model)  # exact p0, costs, gamma (as certify's exact model)
        self.X = self.box.X
        from ._exact import exact_initial

        q0 = exact_initial(model.initial)
        self.p0q_int = (np.asarray(q0.N, dtype=object).reshape(-1), int(q0.D))  # p0 = N / D, exact
        self._kernels: dict[bytes, object] = {}

    def _kernel_int(self, v: np.ndarray):
        """The exact kernel of ``v`` over one common denominator: ``(NK (S*A, S) as fmpz_mat, D_K, floats)``."""
        key = np.asarray(v, dtype=np.float64).tobytes()
        if key not in self._kernels:
            from flint import fmpz_mat

            if len(self._kernels) > 64:
                self._kernels.clear()
            K = _exact_kernel(self.X, v)
            D = math.lcm(*(int(x) for x in K.D.tolist()))
            NK = [[int(x) * (D // int(d)) for x in row] for row, d in zip(K.N.tolist(), K.D.tolist())]
            self._kernels[key] = (K, fmpz_mat(NK), D, K.to_float())
        return self._kernels[key]

    def _range(self, kern, W: np.ndarray, sign: int, lo: np.ndarray, hi: np.ndarray) -> list:
        """Exact ``p0 . (W[t] - max(r_t, 0) / (1 - gamma))`` for every target ``t`` (``Fraction`` s): a lower
        bound on ``min_{pi in B} v^pi_K(sign * e_t)(p0)`` by the deflation argument with the fixed kernel ``K``,
        ``r_t = max_s (W[t] - T W[t])(s)`` and ``(T w)(s)`` bounded below by :func:`rcmdp_lp._bnb_exact.box_min`'s
        formula. Integer arithmetic over one common denominator per target (``g_d D_K D_W D_B``)."""
        from fractions import Fraction

        from flint import fmpz_mat

        from ._exact import QA

        S, A = self.m.S, self.m.A
        _, NK, DK, Kf = kern
        g = self.box.g
        gn, gd = g.numerator, g.denominator
        WQ = QA.from_float(W)
        DW = WQ.D
        NW = WQ.N  # (S targets, S states)
        P = NK * fmpz_mat([[int(x) for x in row] for row in NW.T.tolist()])  # (S*A, S): NK @ NW^T
        qn = np.array([int(x) for x in P.entries()], dtype=object).reshape(S, A, S) * gn  # [s, a, t]
        unit = gd * DK * DW  # q = qn / unit
        for t in range(S):
            qn[t, :, t] += sign * unit
        B = QA.from_float(np.stack([lo, hi]))
        DB = B.D
        LO, HI = B.N[0], B.N[1]  # (S, A)
        # mu: the action where the float greedy fill stops, per (s, t) (any mu is valid; this one is tight)
        qf = g.numerator / g.denominator * np.einsum("sap,tp->sat", Kf.reshape(S, A, S), W)
        qf[np.arange(S), :, np.arange(S)] += sign
        order = np.argsort(qf, axis=1, kind="stable")  # (S, A, T)
        width = (hi - lo)[:, :, None]
        wo = np.take_along_axis(np.broadcast_to(width, qf.shape), order, axis=1)
        rest = (1.0 - lo.sum(axis=1))[:, None]  # (S, 1)
        cum = np.cumsum(np.where(wo > 0, wo, 0.0), axis=1)
        stop = np.argmax(cum >= rest[:, :, None], axis=1)  # (S, T)
        mu_a = np.take_along_axis(order, stop[:, None, :], axis=1)[:, 0, :]  # (S, T)
        mu = np.take_along_axis(qn, mu_a[:, None, :], axis=1)[:, 0, :]  # (S, T) object
        diff = qn - mu[:, None, :]
        sel = np.where(diff >= 0, LO[:, :, None], HI[:, :, None])
        Tn = mu * DB + (sel * diff).sum(axis=1)  # (S, T): (T w)(s) >= Tn / (unit DB)
        gap = NW.T * (gd * DK * DB) - Tn  # (S, T) over unit * DB
        r = gap.max(axis=0)  # (T,)
        q0 = self.p0q_int
        out = []
        for t in range(S):
            pw = Fraction(int(np.dot(q0[0], NW[t])), q0[1] * DW)
            out.append(pw - Fraction(max(int(r[t]), 0), unit * DB) / (1 - g))
        return out

    def bound(self, lo: np.ndarray, hi: np.ndarray, data: np.ndarray):
        """The exact dual value of the certificate ``data`` (:func:`mc_dim` floats) on the box ``[lo, hi]``.

        A lower bound on ``min {vhat^pi(p0) : pi in B, uhat^pi(p0) <= d0}`` for every ``data`` (module
        docstring); None when the box holds no policy (exactly). ``ValueError`` on data of the wrong
        shape, non-finite values or a negative inequality multiplier.
        """
        from fractions import Fraction

        from flint import fmpq

        from ._bnb import _round_up
        from ._bnb_exact import exact_box, round_down

        m = self.m
        S, A = m.S, m.A
        data = np.asarray(data, dtype=np.float64)
        lo = np.asarray(lo, dtype=np.float64)
        hi = np.asarray(hi, dtype=np.float64)
        if data.shape != (mc_dim(S, A),) or not np.all(np.isfinite(data)):
            raise ValueError("a McCormick certificate must hold mc_dim(S, A) finite floats")
        if lo.shape != (S, A) or hi.shape != (S, A):
            raise ValueError("a box's bounds must be (S, A) arrays")
        if exact_box(lo, hi) is None:
            return None
        vc, vd, W, L, mc, md, mb = _unpack(data, S, A)
        if np.any(mc < 0) or np.any(md < 0) or mb < 0:
            raise ValueError("a McCormick certificate's inequality multipliers must be >= 0")
        g = self.box.g
        cap = _round_up(1 / (1 - g))  # sum_s X(s) = 1 / (1 - gamma): no state's occupancy is larger
        ranges, kernels = [], []
        for v, Wmin, Wmax in ((vc, W[0], W[1]), (vd, W[2], W[3])):
            kern = self._kernel_int(v)
            K = kern[0]
            low = self._range(kern, Wmin, 1, lo, hi)
            high = self._range(kern, Wmax, -1, lo, hi)
            Xl = np.array([max(round_down(x), 0.0) for x in low])
            Xh = np.array([min(_round_up(-x), cap) for x in high])
            if np.any(Xl > Xh):
                return None  # the exact ranges are empty: no policy of the box
            ranges.append((Xl, Xh))
            kernels.append(K)

        def Q(a):
            a = np.asarray(a, dtype=np.float64)
            out = np.empty(a.size, dtype=object)
            out[:] = [fmpq(*x.as_integer_ratio()) for x in a.ravel().tolist()]
            return out.reshape(a.shape)

        from ._exact import QA

        KB = []
        for K, beta in zip(kernels, (L[1], L[3])):
            bq = QA.from_float(beta)
            num = K.N.dot(bq.N)
            KB.append(np.array([fmpq(int(x), int(dd) * bq.D) for x, dd in zip(num.tolist(), K.D.tolist())],
                               dtype=object).reshape(S, A))
        gq = fmpq(g.numerator, g.denominator)
        rq = tuple((Q(a), Q(b)) for a, b in ranges)
        p0 = np.array(self.box.p0q, dtype=object)
        val = _dual_value(Q(m.costs), Q(m.constraint_costs), p0, Q(lo), Q(hi), rq, tuple(KB), Q(L),
                          (Q(mc), Q(md), fmpq(*mb.as_integer_ratio())), gq, fmpq(*float(m.budget).as_integer_ratio()),
                          lambda a, b: np.where(a < b, a, b), lambda a: sum(np.ravel(a).tolist(), fmpq(0)))
        return Fraction(int(val.p), int(val.q))
