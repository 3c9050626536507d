"""First-order model of the two robust terms at a policy: the stationarity LP of docs/optimality.md.

For a policy ``pi`` and each term (the cost ``c``, the constraint ``d``), the kernels met so far give
linear pieces ``v_K(p0) + g_K . E`` of its robust value at ``pi + E``, ``g_K`` the fixed-kernel policy
gradient (the policy-gradient theorem) and ``v_K <= vhat`` the kernel's value. The LP over the policy
simplex minimises the cost's first-order model subject to the constraint's staying within the budget's
slack (or, for an infeasible policy, both at once: the Fritz John form); :func:`first_order` grows the
pieces as a bundle, probing the worst-case kernels along the LP's direction. Floats only: a local test.

Used by :func:`rcmdp_pg.check_optimality` (the stationarity test and the direction of its certified-
improvement search) and by :func:`rcmdp_lp._epigraph.epigraph_solve` (the polish after the bisection).
"""

from __future__ import annotations

from dataclasses import dataclass

import math

import numpy as np

from ._adversary import policy_values
from ._mdp import occupancy, robust_values
from ._model import RCMDP

__all__ = ["FirstOrder", "first_order", "value_scale", "model_scale"]

#: Rounds of the stationarity LP, each adding the maximising kernels that break its prediction (ties, Danskin).
_BUNDLE_ROUNDS = 12
#: Steps ``eps`` along the LP direction at which the worst-case kernels are probed.
_PROBE_STEPS = (1e-7, 1e-5, 1e-3, 1e-2, 1e-1, 1.0)
#: The value scale is never below this fraction of the data's (:func:`_value_scale`).
_SCALE_FLOOR = 1e-6
#: Actions whose stationarity-LP entries exceed this many value scales get a scaled column (:func:`_stat_lp`).
_LP_CAP = 1e12
#: :func:`model_scale` is at most this many times the span of the costs capped at the largest per-state minimum.
_FORBIDDEN_RATIO = 1e3


def _data_scale(c: np.ndarray, gamma: float) -> float:
    """``(max c - min c) / (1 - gamma)`` over every pair: the largest difference between two policies' values.

    ``max |c| / (1 - gamma)`` when ``c`` is constant, ``1 / (1 - gamma)`` when it is 0.
    """
    span = float(np.max(c) - np.min(c)) if c.size else 0.0
    if not span > 0:
        span = float(np.max(np.abs(c))) if c.size else 0.0
    return (span if span > 0 else 1.0) / (1.0 - gamma)


def model_scale(c: np.ndarray, gamma: float) -> float:
    """:func:`_data_scale`, blind to "forbidden" actions: at most ``1e3`` times the capped span (internal).

    ``min(D, 1e3 D_cap)`` with ``D`` the span over every pair and ``D_cap = (max c' - min c') / (1 -
    gamma)`` the span of ``c' = min(c, max_s min_a c(s, a))``, the costs capped at what the cheapest action
    costs at the worst state. One action of cost ``1e11`` beside costs of order 1 (a "big M" that forbids
    it) made ``D`` and every floor derived from it eleven orders too large: the epigraph solver's
    bisection stopped 0.08% above the optimum and called it converged. Where no action is that far out
    (``D <= 1e3 D_cap``, every packaged domain) this is ``D`` itself; when ``D_cap = 0`` too.
    """
    full = _data_scale(c, gamma)
    if c.ndim != 2 or c.size == 0:
        return full
    capped = np.minimum(c, float(np.max(np.min(c, axis=1))))
    span = float(np.max(capped) - np.min(capped))
    if not span > 0:
        return full
    return min(full, _FORBIDDEN_RATIO * span / (1.0 - gamma))


def value_floor(model: RCMDP, costs: np.ndarray | None = None, sols: tuple = ()) -> float:
    """A thousandth of a cost's value scale :func:`model_scale` (default: ``model.costs``; internal).

    Where a relative test would divide by a value near 0, this is the smallest scale it uses, so that the
    same model in other units takes the same steps (the epigraph solver's floors and stopping rule, the
    reference search's default ``tol``, the study's rounding slacks).

    ``sols`` (box solutions, e.g. the minimiser of ``uhat``): where :func:`model_scale` exceeds ``1e3``
    times what they pay where they go (``max |c_pi| / (1 - gamma)`` over the states they reach), the
    latter. :func:`model_scale` caps only costs far *above* the others; a cheap action that a huge
    constraint cost forbids (cost ``-1e8``, constraint ``1e11``) made it ``1e9``, the reference's default
    ``tol`` 10 on values near 10 and the epigraph solver's stop 1e-4 above the optimum. No packaged domain
    has such an action: there it is :func:`model_scale` itself.
    """
    from ._reference import _unless_far_out

    c = np.asarray(model.costs if costs is None else costs)
    return 1e-3 * _unless_far_out(model, model_scale(c, model.gamma), sols, c)


def _value_scale(c: np.ndarray, gamma: float, pi: np.ndarray, reached: np.ndarray, size: float = 0.0) -> float:
    """The tolerances' scale for the cost ``c``: the spread of the costs the policy pays where it goes.

    ``V = max(V_pi, SCALE_FLOOR * V_paid)`` with ``c_pi(s) = sum_a pi(s, a) c(s, a)`` and, over the
    ``reached`` states,

    ``V_pi = [max_s c_pi(s) - min_s c_pi(s) + max_s sum_a pi(s, a) |c(s, a) - c_pi(s)|] / (1 - gamma)``

    (between states, and within a state between the actions the policy mixes), and ``V_paid`` the span
    (:func:`_data_scale`) of the costs clipped to the range ``[lo, hi]`` of those the policy pays at the
    reached states (``pi(s, a) > 0``); when it pays one cost ``k`` only, ``|k| / (1 - gamma)``, else ``size``
    (a value of the term's own, e.g. ``|d0|`` for the constraint), else the span over every pair. Neither changes
    when the costs are shifted, nor when an action the policy does not use is added, however expensive or
    cheap: with the span over every pair, a "forbidden" action of cost ``1e10`` (or ``-1e10`` with a
    prohibitive constraint cost) made every tolerance a billion times looser, and a feasible policy 1%
    above the optimum passed. The floor keeps the tolerances above the floats' resolution of the costs
    the policy pays (about ``1e-12 V_paid``); in the stationarity LP an action whose entries exceed
    :data:`_LP_CAP` scales gets a scaled column (:func:`_stat_lp`).
    """
    if not np.any(reached):
        return _SCALE_FLOOR * _data_scale(c, gamma)
    cr, pr = c[reached], pi[reached]
    cpi = np.sum(pr * cr, axis=1)
    mix = np.sum(pr * np.abs(cr - cpi[:, None]), axis=1)
    v_pi = (float(np.max(cpi) - np.min(cpi)) + float(np.max(mix))) / (1.0 - gamma)
    paid = cr[pr > 0]
    lo, hi = float(np.min(paid)), float(np.max(paid))
    if hi > lo or hi != 0.0:
        floor = _SCALE_FLOOR * _data_scale(np.clip(c, lo, hi), gamma)
    elif size > 0.0 and math.isfinite(size):
        floor = _SCALE_FLOOR * size
    else:
        floor = _SCALE_FLOOR * _data_scale(c, gamma)
    return max(v_pi, floor)


def _stat_lp(cost: "_Term", con: "_Term", sigma: float | None, pi: np.ndarray
             ) -> tuple[np.ndarray, float, float, float]:
    """The stationarity LP over the simplex with one row per kernel piece found.

    ``sigma`` given (a feasible policy): ``min_{pi', t} t`` s.t.
    ``g . (pi' - pi) - delta <= t`` for every cost piece and ``g . (pi' - pi)
    - delta <= sigma`` for every constraint piece (``delta`` its value gap,
    0 for a maximising kernel). ``sigma=None`` (infeasible): the Fritz John
    form, every piece ``<= t``. Returns ``(pi', t, w_c, w_u)``: the policy, the
    LP value (``<= 0``: ``pi' = pi`` is feasible) and the summed duals of the
    cost and the constraint rows (``w_c = 1`` when feasible and normal).
    """
    S, A = pi.shape
    if A == 1:
        return pi.copy(), 0.0, 1.0, 0.0
    n = S * A
    rows, offs = cost.rows + con.rows, cost.offsets + con.offsets
    nc, nu = len(cost.rows), len(con.rows)
    cobj = np.zeros(n + 1)
    cobj[-1] = 1.0
    G = np.stack([g.reshape(-1) for g in rows])
    tcol = -np.ones((nc + nu, 1))
    b_ub = G @ pi.reshape(-1) + np.asarray(offs, dtype=np.float64)
    if sigma is not None:
        tcol[nc:] = 0.0
        b_ub[nc:] += sigma
    # an action whose gradient entries exceed _LP_CAP scales ("forbidden", cost 1e50: HiGHS refuses entries
    # above 1e15 as a model error) gets the variable x = pi' / f, f = _LP_CAP / max |entry|: its column is
    # scaled by f, the ratio of its cost and constraint entries kept, and it leaves the simplex row (mass at
    # no expense to the others: a relaxation, so the decrease can only grow, by at most f x times the
    # other entries). Its share of the LP's policy is f x.
    big = np.max(np.abs(G), axis=0)
    f = np.where(big > _LP_CAP, _LP_CAP / np.where(big > _LP_CAP, big, 1.0), 1.0)
    res = _highs(cobj, np.hstack([G * f, tcol]), b_ub, S, A, extra_free=1, col_scale=f)
    res.x[:n] *= f
    duals = np.clip(-np.asarray(res.ineqlin.marginals, dtype=np.float64), 0.0, None)
    w_c, w_u = float(duals[:nc].sum()), float(duals[nc:].sum())
    if sigma is None:
        tot = w_c + w_u
        w_c, w_u = (w_c / tot, w_u / tot) if tot > 0 else (0.5, 0.5)
    return _clean(res.x[:n].reshape(S, A)), min(float(res.x[-1]), 0.0), w_c, w_u


class _Term:
    """One robust term (cost or constraint) of the first-order test: the linear pieces of its kernels.

    ``g_K(s, a) = d_K(s) (c + gamma K v_K - v_K)(s, a)`` is the policy gradient
    of ``v_K^pi(p0)`` for the fixed kernel ``K`` (the policy-gradient theorem).
    The robust value is ``max_K v_K^pi(p0)``, so to first order
    ``vhat(pi + E) ~ vhat(pi) + max_K [g_K . E - delta_K]`` with
    ``delta_K = vhat(pi) - v_K^pi(p0) >= 0`` over the kernels found: a piece
    with ``delta_K = 0`` is a maximising kernel (Danskin: the one-sided
    derivative is the maximum of ``g_K . E`` over them), one with ``delta_K >
    0`` a kernel that becomes worst after a step, whose own linear model bounds
    how far the step can go. A kernel counts as maximising when ``v_K^pi(p0)
    >= value - stat_tol * V`` (the test's own resolution). Rows and offsets
    are in units of the scale ``V``.
    """

    def __init__(self, model: RCMDP, pi: np.ndarray, c: np.ndarray, scale: float, value: float, K: np.ndarray,
                 v: np.ndarray, stat_tol: float):
        self.model, self.pi, self.c, self.scale, self.value = model, pi, c, scale, value
        self.tie = stat_tol * scale
        self.rows: list[np.ndarray] = []
        self.offsets: list[float] = []
        self.occ: list[np.ndarray] = []
        self.add(K, v)

    def add(self, K: np.ndarray, v: np.ndarray, offset: float = 0.0) -> None:
        """Add the piece of kernel ``K`` with ``v = v_K^pi`` and value gap ``offset`` (relative)."""
        occ = occupancy(self.model, K, self.pi)
        A = self.c + self.model.gamma * np.reshape(K @ v, self.c.shape) - v[:, None]  # CSR K: (S*A,)
        self.rows.append(occ[:, None] * A / self.scale)
        self.offsets.append(offset)
        self.occ.append(occ)

    def slope(self, D: np.ndarray) -> float:
        """``max_K [g_K . D - delta_K]`` in value units over the pieces found: the first-order change along ``D``."""
        return max(float(np.sum(r * D)) - o for r, o in zip(self.rows, self.offsets)) * self.scale

    def offer(self, K: np.ndarray, D: np.ndarray, bar: float) -> bool:
        """Add the piece of ``K`` if its linear model along ``D`` exceeds ``bar`` (relative): it breaks the prediction.

        A maximising kernel (within the tie tolerance) joins with offset 0,
        any other with its value gap: it then limits the step only where its
        own first-order model passes the bar.
        """
        v = policy_values(K, self.c, self.pi, self.model.gamma)
        gap = self.value - float(self.model.initial @ v)
        offset = 0.0 if gap <= self.tie else gap / self.scale
        occ = occupancy(self.model, K, self.pi)
        A = self.c + self.model.gamma * np.reshape(K @ v, self.c.shape) - v[:, None]  # CSR K: (S*A,)
        row = occ[:, None] * A / self.scale
        if not float(np.sum(row * D)) - offset > bar:
            return False
        self.rows.append(row)
        self.offsets.append(offset)
        self.occ.append(occ)
        return True


def _probe(model: RCMDP, pi: np.ndarray, D: np.ndarray, terms: dict, t: float, sigma: float | None) -> bool:
    """Look for kernels whose pieces break the LP's prediction along ``D``; True if one was added.

    The worst-case kernel of ``pi + eps D`` (``eps`` = 1e-7, 1e-5, 1e-3 of
    the full step) is, for small ``eps``, a kernel attaining the robust value
    at ``pi`` that is worst in the direction ``D``, and for larger ``eps`` one
    that becomes worst on the way. It is added when its piece (slope along
    ``D`` minus its value gap) breaks the LP's prediction: above ``t`` for the
    cost, above ``sigma`` (feasible) or ``t`` (Fritz John) for the constraint,
    by more than 1e-3 of ``|t|``.
    """
    margin = 1e-3 * abs(t)
    added = False
    for eps in _PROBE_STEPS:
        q = np.clip(pi + eps * D, 0.0, None)
        q /= q.sum(axis=1, keepdims=True)
        for name, term in terms.items():
            bar = (t if (name == "cost" or sigma is None) else sigma) + margin
            _, K = robust_values(model, term.c, q, None)
            added |= term.offer(K, D, bar)
        if added:
            return True
    return False


def _highs(cobj, A_ub, b_ub, S, A, extra_free, col_scale=None):
    import contextlib

    from scipy.optimize import OptimizeWarning, linprog
    from scipy.sparse import csr_matrix, eye, hstack, kron
    from scipy.sparse import diags as sparse_diags

    from ._warnings import quiet

    simplex = kron(eye(S), np.ones((1, A)))
    bounds = [(0.0, 1.0)] * (S * A)
    if col_scale is not None and np.any(np.asarray(col_scale) < 1.0):
        scaled = np.asarray(col_scale) < 1.0
        simplex = simplex @ sparse_diags((~scaled).astype(np.float64))  # scaled columns leave the simplex rows
        for j in np.flatnonzero(scaled):  # at most a whole share, and below HiGHS's infinity 1e20
            bounds[j] = (0.0, min(1.0 / float(col_scale[j]), 1e9))
    bounds += [(None, None)] * extra_free
    blocks = [simplex]
    if extra_free:
        blocks.append(csr_matrix((S, extra_free)))
    A_eq = hstack(blocks).tocsr()
    A_eq.eliminate_zeros()
    opts = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}
    # Both LPs are feasible (pi itself) and bounded (a simplex), so a failure is HiGHS's presolve: it drops
    # coefficients below `small_matrix_value` (1e-9), and a gradient row of a rarely useful action can hold
    # 1e6 beside 6e-10 (a regression of the 2026-12-17 cross-check: "infeasible" on a one-state model).
    # Retried once with the smallest value HiGHS accepts before giving up.
    for extra in ({}, {"small_matrix_value": 1e-12}):
        # the retry: scipy passes the HiGHS option through, with an OptimizeWarning; the first attempt touches
        # no warning filter (the process's filters are shared by every thread: rcmdp_lp._warnings)
        with quiet(OptimizeWarning) if extra else contextlib.nullcontext():
            res = linprog(cobj, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=np.ones(S), bounds=bounds, method="highs",
                          options={**opts, **extra})
        if res.status == 0:
            return res
    from ._errors import SolverError

    raise SolverError(f"the stationarity LP failed (HiGHS status {res.status}): {res.message}")


def _clean(target: np.ndarray) -> np.ndarray:
    target = np.clip(target, 0.0, None)
    return target / target.sum(axis=1, keepdims=True)


@dataclass
class FirstOrder:
    """Result of :func:`first_order` (internal).

    terms : ``{"cost": _Term, "constraint": _Term}``, the pieces found.
    target : (S, A) the LP's policy ``pi'``; direction : ``pi' - pi`` (zero at unreached states).
    decrease : the LP's predicted first-order decrease (relative to the value scale, ``>= 0``).
    w_c, w_u : the summed duals of the cost and the constraint rows.
    reached : (S,) states whose occupancy under any piece's kernel exceeds 1e-12 of the largest.
    """

    terms: dict
    target: np.ndarray
    direction: np.ndarray
    decrease: float
    w_c: float
    w_u: float
    reached: np.ndarray


def first_order(model: RCMDP, pi: np.ndarray, cost: tuple, con: tuple, sigma: float | None,
                stat_tol: float) -> FirstOrder:
    """The stationarity LP at ``pi`` with its bundle of kernel pieces (docs/optimality.md).

    ``cost`` and ``con`` are ``(value, K, v, scale)``: the robust value, a worst-case kernel, its values
    and the term's value scale. ``sigma`` is the relative slack ``(d0 - uhat) / scale_u`` of a feasible
    policy, ``None`` for the Fritz John form. The bundle grows (at most :data:`_BUNDLE_ROUNDS` rounds)
    until the decrease is at most ``stat_tol`` or no probe adds a piece; the last solve has every piece.
    """
    terms = {
        "cost": _Term(model, pi, model.costs, cost[3], cost[0], cost[1], cost[2], stat_tol),
        "constraint": _Term(model, pi, model.constraint_costs, con[3], con[0], con[1], con[2], stat_tol),
    }
    for k in range(_BUNDLE_ROUNDS):
        reached = np.zeros(model.S, dtype=bool)
        for o in terms["cost"].occ + terms["constraint"].occ:
            reached |= o > 1e-12 * max(float(np.max(o)), np.finfo(float).tiny)
        target, t, w_c, w_u = _stat_lp(terms["cost"], terms["constraint"], sigma, pi)
        target = np.where(reached[:, None], target, pi)
        D = target - pi
        decrease = max(-t, 0.0) + 0.0  # + 0.0: no negative zero
        # Danskin: where worst cases tie, the one-sided derivative is the max over the maximising kernels;
        # probe pi + eps D for the kernels that are worst in the direction D and add their pieces (a bundle)
        if decrease <= stat_tol or k == _BUNDLE_ROUNDS - 1 or not _probe(model, pi, D, terms, t, sigma):
            break
    return FirstOrder(terms=terms, target=target, direction=D, decrease=decrease, w_c=w_c, w_u=w_u, reached=reached)


value_scale = _value_scale
