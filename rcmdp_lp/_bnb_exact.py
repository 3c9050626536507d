"""Exact rational re-evaluation of the branch and bound's lower bounds (internal; docs/reference.md).

Every lower bound of :func:`rcmdp_lp.reference_optimum` is a *deflated*
value of a box-restricted robust MDP: for a box ``B``, a cost ``c' = c + lam d``
and any vector ``v``, the operator

``(T_B v)(s) = min_{pi_s in B_s} sum_a pi_s(a) [c'(s, a) + gamma max_{p in P_sa} p . v]``

is monotone and a ``gamma``-contraction, so with ``r = max_s (v - T_B v)(s)``
its fixed point ``v*_B = min_{pi in B} max_K v^pi_K(c')`` satisfies
``v*_B >= v - max(r, 0) / (1 - gamma)`` (``v - k`` with ``k = r+/(1-gamma)`` is
a sub-solution: ``T_B(v - k) = T_B v - gamma k >= v - r - gamma k >= v - k``).
The claim "``LB_B(lam) = p0 . v*_B - lam d0 >= L``" therefore only needs
``T_B v`` at *one* vector ``v`` (the float solution), and this module
computes it in exact rational arithmetic:

* ``v`` is taken literally (every float is a dyadic rational);
* the worst rows ``argmax_{p in P_sa} p . v`` are the exact greedy rows of the
  exact model (nominal rows divided by their exact sums, radii taken
  literally: the same exact model that :func:`rcmdp_lp.certify` uses),
  ordered by the exact order of ``v`` (ties do not change the maximum).
  The set provides them (``AmbiguitySet.exact_box_row_values``); an
  s-rectangular set, whose worst case couples the actions of a state and
  depends on the policy, provides instead one kernel exactly inside the
  set, the adversary's max-min choice for the box (any kernel of the set
  gives a lower bound: the adversary may always play it);
* ``c' = c + lam d`` with ``lam`` the float multiplier, both exact;
* the minimum over ``B_s = {lo_s <= pi_s <= hi_s, sum = 1}`` is the exact
  greedy fill (an empty ``B_s`` makes the box empty: bound ``+inf``).

A box pruned as infeasible is re-checked the same way with ``c' = d``:
``p0 . (v - r+/(1-gamma)) > d0`` exactly.
"""

from __future__ import annotations

import math
import sys
from fractions import Fraction
from typing import Any

import numpy as np

from ._exact import QA, exact_initial
from ._model import RCMDP

__all__ = ["ExactBoxChecker", "ExactCertificates", "MC", "exact_root_bound_csr", "exact_box", "box_min",
           "round_down"]

try:  # python-flint's rationals are about five times faster than Fraction here
    from flint import fmpq as _fmpq
except ImportError:  # pragma: no cover - python-flint is a dependency
    _fmpq = Fraction


def _q(x: Fraction):
    return _fmpq(x.numerator, x.denominator)


class ExactBoxChecker:
    """Exact deflated bounds of box-restricted robust MDPs for one model (internal)."""

    def __init__(self, model: RCMDP) -> None:
        from ._certify import _Exact

        self.m = model
        self.X = _Exact(model, np.full((model.S, model.A), 1.0 / model.A), "cost")
        self.c = [[Fraction(x) for x in row] for row in np.asarray(model.costs, dtype=np.float64).tolist()]
        self.d = [[Fraction(x) for x in row] for row in np.asarray(model.constraint_costs, dtype=np.float64).tolist()]
        self.g = Fraction(model.gamma)
        q0 = exact_initial(model.initial)  # divided by its exact sum, as certify does
        self.p0 = [Fraction(int(n), q0.D) for n in q0.N.reshape(-1)]
        self.d0 = Fraction(model.budget)
        self.cq = [[_q(x) for x in row] for row in self.c]
        self.dq = [[_q(x) for x in row] for row in self.d]
        self.p0q = [_q(x) for x in self.p0]

    def deflated(self, lo: np.ndarray, hi: np.ndarray, lam: float, v: np.ndarray, constraint: bool = False) -> Fraction | None:
        """``p0 . (v - max(r, 0)/(1 - gamma))`` exactly, for the cost ``c + lam d`` (``d`` if ``constraint``).

        A lower bound on ``p0 . min_{pi in B} max_K v^pi_K(cost)``; None when
        the box is empty in exact arithmetic (it holds no policy). ``T_B v``
        is bounded below state by state through the dual of the box-simplex
        LP: ``pi_s . q_s = mu + sum_a pi_sa (q_sa - mu) >= mu + sum_a
        min(lo_sa (q_sa - mu), hi_sa (q_sa - mu))`` for every ``mu`` and every
        ``pi_s in B_s`` (equality at the greedy fill's last action, the
        ``mu`` used), so the bound is valid whatever the float order of ``q``.
        """
        S, A = self.m.S, self.m.A
        Q = _fmpq
        vq = QA.from_float(np.asarray(v, dtype=np.float64))
        lo = np.asarray(lo, dtype=np.float64)
        hi = np.asarray(hi, dtype=np.float64)
        m = self.m
        # an empty box first, in exact arithmetic: a set's own row values (an LP for s-rectangular sets) need
        # not exist on it, and a tree read from a file may hold any box (a child on an empty side of its split)
        box = exact_box(lo, hi)
        if box is None:
            return None
        los_all, his_all = box
        cost_f = m.constraint_costs if constraint else m.costs + lam * m.constraint_costs
        # one kernel exactly inside the set (row-wise sets: the exact worst rows; s-rectangular: docs/reference.md)
        num, den = m.ambiguity.exact_box_row_values(self.X, m, np.asarray(cost_f, dtype=np.float64), lo, hi,
                                                    np.asarray(v, dtype=np.float64), vq)
        g = Q(self.g.numerator, self.g.denominator)
        lamq = _q(Fraction(lam))
        cost = self.dq if constraint else [[c + lamq * d for c, d in zip(cr, dr)] for cr, dr in zip(self.cq, self.dq)]
        vf = [Q(int(n), vq.D) for n in vq.N.reshape(-1)]
        qf = np.empty((S, A))
        qx = []
        for s in range(S):
            row = [cost[s][a] + g * Q(int(num[s * A + a]), int(den[s * A + a])) for a in range(A)]
            qx.append(row)
            qf[s] = [int(x.p) / int(x.q) for x in row]
        r = None
        for s in range(S):
            gap = vf[s] - box_min(qx[s], qf[s], lo[s], hi[s], los_all[s], his_all[s])
            r = gap if r is None or gap > r else r
        k = max(r, Q(0)) / (1 - g)
        tot = sum((p * (x - k) for p, x in zip(self.p0q, vf)), Q(0))
        return Fraction(int(tot.p), int(tot.q))

    def lagrangian_bound(self, lo: np.ndarray, hi: np.ndarray, lam: float, v: np.ndarray) -> Fraction | None:
        """The exact ``LB_B(lam)`` lower bound at ``v``: :meth:`deflated` minus ``lam d0`` (None: empty box)."""
        w = self.deflated(lo, hi, lam, v)
        return None if w is None else w - Fraction(lam) * self.d0

    def infeasible(self, lo: np.ndarray, hi: np.ndarray, v_d: np.ndarray) -> bool:
        """True when ``min_{pi in B} uhat^pi(p0) > d0`` is proven exactly (or the box is empty)."""
        w = self.deflated(lo, hi, 0.0, v_d, constraint=True)
        return w is None or w > self.d0


#: The multiplier slot of a McCormick certificate ``(lo, hi, MC, data)`` of the search (a Lagrangian one is
#: ``(lo, hi, lam, values)``).
MC = "mccormick"


class ExactCertificates:
    """The exact values of the search's certificates for one model (internal).

    :meth:`bound` of a Lagrangian ``(lo, hi, lam, values)`` or McCormick ``(lo, hi, MC, data)`` certificate is
    its exact lower bound rounded down to a float (``inf`` when the box holds no policy, exactly);
    :meth:`prune` of ``(lo, hi, constraint values)`` is whether the box is proven infeasible. The one
    function that the exact pass (``rcmdp_lp._bnb._exact_lower``) and its second process
    (:mod:`rcmdp_lp._bnb_prefetch`) both evaluate.
    """

    def __init__(self, model: RCMDP) -> None:
        self.m = model
        self.box = ExactBoxChecker(model)
        self._mc: Any = None  # the McCormick checker, made on first use

    def bound(self, cert: tuple) -> float:
        lo, hi, lam, data = cert
        if isinstance(lam, str):  # MC (compared by type: a pickled string is another object)
            if self._mc is None:
                from ._bnb_mccormick import ExactMcCormick

                self._mc = ExactMcCormick(self.m)
            b = self._mc.bound(lo, hi, data)
        else:
            b = self.box.lagrangian_bound(lo, hi, lam, data)
        return math.inf if b is None else round_down(b)

    def prune(self, prune: tuple) -> bool:
        return bool(self.box.infeasible(*prune))


def exact_box(lo: np.ndarray, hi: np.ndarray) -> tuple[list, list] | None:
    """The box's bounds as exact rationals (``fmpq``), per state; None when it holds no policy, exactly
    (``lo > hi`` somewhere, or a state with ``sum lo > 1`` or ``sum hi < 1``). ``ValueError`` when a bound
    is not finite (it proves nothing: callers give False)."""
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError("a box's bounds must be finite")
    if np.any(lo > hi):
        return None
    los_all = [[_fmpq(*x.as_integer_ratio()) for x in row] for row in lo.tolist()]
    his_all = [[_fmpq(*x.as_integer_ratio()) for x in row] for row in hi.tolist()]
    for los, his in zip(los_all, his_all):
        if sum(los, _fmpq(0)) > 1 or sum(his, _fmpq(0)) < 1:
            return None
    return los_all, his_all


def box_min(qx: list, qf: np.ndarray, lo: np.ndarray, hi: np.ndarray, los: list, his: list) -> Any:
    """Exact lower bound on ``min {pi . q : lo <= pi <= hi, sum pi = 1}`` for one state (a nonempty box row).

    The dual of the box-simplex LP: ``pi . q = mu + sum_a pi_a (q_a - mu) >= mu + sum_a min(lo_a (q_a -
    mu), hi_a (q_a - mu))`` for every ``mu``; with ``mu`` the value of the action where the float greedy fill
    stops it is the minimum itself. ``qx``: the exact values (``fmpq``), ``qf`` their floats; ``los``/``his``
    the bounds as ``fmpq``. Valid whatever the float order of ``q``.
    """
    rest = 1.0 - float(lo.sum())
    mu_a = int(np.argmin(qf))
    for a in np.argsort(qf, kind="stable"):
        w = hi[a] - lo[a]
        if w > 0:
            mu_a = int(a)
            rest -= w
            if rest <= 0:
                break
    mu = qx[mu_a]
    t = mu
    for a in range(len(qx)):
        diff = qx[a] - mu
        t += (los[a] if diff >= 0 else his[a]) * diff
    return t


def round_down(F: Fraction) -> float:
    """The largest float ``<= F`` (``-inf`` below the floats' range, the largest float above it)."""
    try:
        f = float(F)
    except OverflowError:  # |F| beyond the largest float
        return sys.float_info.max if F > 0 else -math.inf
    return f if Fraction(f) <= F else math.nextafter(f, -math.inf)


def exact_root_bound_csr(model: RCMDP, lam: float, v: np.ndarray) -> Fraction:
    """The exact ``LB(lam)`` lower bound of the full policy box at ``v`` for a sparse (CSR) model.

    The root of :func:`rcmdp_lp.reference_optimum` on a sparse model
    (docs/reference.md, "Sparse models"): the same deflation as
    :meth:`ExactBoxChecker.deflated` for the full box, where the minimum
    over ``B_s`` is the minimum over actions, with the exact worst rows
    computed on the CSR rows by the set (``AmbiguitySet.exact_rows_csr``;
    the L1 ball: :func:`rcmdp_lp._sparse_cert.l1_exact_rows_csr`, its exact
    greedy, the nominal rows divided by their exact sums, as
    :func:`rcmdp_lp.certify` does): ``p0 . (v - max(r, 0) / (1 -
    gamma)) - lam d0`` with ``r = max_s (v - T v)(s)`` exactly. Work grows
    with ``nnz``, not ``S^2``. The caller checks ``sparse_supported``.
    """
    S, A = model.S, model.A
    amb = model.ambiguity
    P = model.transitions
    v = np.asarray(v, dtype=np.float64)
    psi = np.ascontiguousarray(amb.radius_for((S, A)), dtype=np.float64).reshape(-1)
    K, num = amb.exact_rows_csr(P.indptr, P.indices, P.data, S, v, psi)
    vq = QA.from_float(v)
    Q = _fmpq
    g = Fraction(model.gamma)
    gq = Q(g.numerator, g.denominator)
    lamq = _q(Fraction(lam))
    c = np.asarray(model.costs, dtype=np.float64).reshape(-1).tolist()
    d = np.asarray(model.constraint_costs, dtype=np.float64).reshape(-1).tolist()
    den = (K.denom * vq.D).tolist()
    qx = [Q(*ci.as_integer_ratio()) + lamq * Q(*di.as_integer_ratio()) + gq * Q(int(n), int(dd))
          for ci, di, n, dd in zip(c, d, num.tolist(), den)]
    vf = [Q(int(n), vq.D) for n in vq.N.reshape(-1).tolist()]
    r = None
    for s in range(S):
        t = min(qx[s * A: (s + 1) * A])
        gap = vf[s] - t
        r = gap if r is None or gap > r else r
    k = max(r, Q(0)) / (1 - gq)
    q0 = exact_initial(model.initial)  # divided by its exact sum, as certify does
    p0 = [Q(int(n), q0.D) for n in q0.N.reshape(-1)]
    tot = sum((p * (x - k) for p, x in zip(p0, vf) if p != 0), Q(0))
    w = Fraction(int(tot.p), int(tot.q))
    return w - Fraction(lam) * Fraction(model.budget)
