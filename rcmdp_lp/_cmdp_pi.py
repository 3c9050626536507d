"""The nominal CMDP by its Lagrangian dual and policy iteration: :func:`rcmdp_lp.solve_cmdp` with ``method="pi"``.

The occupancy LP is the default route, but its data are badly scaled when the
horizon is long: in the units ``y = (1 - gamma) x`` the flow equations'
right-hand side is ``(1 - gamma) p0``, about ``1e-7`` at ``gamma = 1 -
1e-7``, which is the size of the solvers' own feasibility tolerances. There the
LP's policy misses its own value (``ok()`` is False) and from about ``1 -
2^-30`` on the solvers report the LP unbounded. Policy iteration's linear
solves do not have this problem, and with one budget row the constrained
optimum is a mixture of two policies that are optimal for one multiplier:

1. ``pi_c`` minimises the cost alone (Howard's policy iteration). If it meets
   the budget it is optimal, with multiplier 0.
2. ``pi_d`` minimises the constraint cost; its deflated lower bound above
   ``d0`` proves the budget infeasible (up to the LP route's boundary
   tolerance, ``1e-9`` of the constraint's half-range per step).
3. Otherwise ``a = pi_c`` breaks the budget and ``b = pi_d`` meets it. The
   Lagrangian values ``L_pi(lam) = v_pi + lam u_pi`` of the two (from ``p0``)
   cross at ``lam = (v_b - v_a) / (u_a - u_b)``. Policy iteration on ``c +
   lam d`` either finds a policy below both, which replaces ``a`` or ``b`` by
   the side of the budget it is on (a cutting-plane step on the concave,
   piecewise linear dual function), or finds none: then ``a`` and ``b`` are
   both optimal for ``lam``.
4. The occupancy ``x = theta x_a + (1 - theta) x_b`` with ``theta = (d0 -
   u_b) / (u_a - u_b)`` meets the budget exactly and minimises ``c.x + lam
   d.x`` over the flow polytope, so it is optimal for the CMDP (complementary
   slackness). Its policy ``x(s, a) / sum_b x(s, b)`` is randomised only where
   ``a`` and ``b`` differ.

Everything runs on ``d - d_mid`` (``d`` shifted by its midpoint, exact for a
near-constant ``d``) with the budget in the same units computed exactly, so
that a large ``lam`` cannot swamp ``c``; a constant ``d`` is decided as the LP
route decides it; when the smallest constraint value found exceeds ``d0`` but
its proven lower bound does not, the route raises :class:`SolverError`
(feasibility cannot be decided in floats).

The result is a :class:`rcmdp_lp.CMDPSolution` with ``method =
"lagrangian-pi"`` whose :meth:`~rcmdp_lp.CMDPSolution.ok` re-checks it exactly
as it re-checks the LP's: the policy's own values by linear solves, and the
Lagrangian lower bound at ``lam`` by a separate policy iteration with the
Bellman residual and the float rounding subtracted. Dense and sparse models alike (the solves are the
ones :func:`rcmdp_lp.solve_mdp` uses).

References
----------
Altman (1999), Constrained Markov Decision Processes, Ch. 3 and 12 (the
optimum of a CMDP with one constraint mixes two deterministic policies);
Beutler and Ross (1985), "Optimal policies for controlled Markov chains with a
constraint"; docs/reference.md, "Nominal CMDP".
"""

from __future__ import annotations

import math
import time
from fractions import Fraction
from typing import Any

import numpy as np

from ._errors import ConvergenceError, SolverError
from ._mdp import occupancy, policy_values
from ._reference import howard_lower

__all__ = ["solve_cmdp_pi"]

#: Cutting-plane steps on the multiplier before giving up (each is one policy iteration); the dual
#: function has at most one piece per deterministic policy, but in practice a handful are visited.
MAX_STEPS = 500


def _values(model: Any, pi: np.ndarray, d: np.ndarray) -> tuple[float, float, np.ndarray]:
    """``(v(p0), u(p0), X)``: the policy's cost value, its value for the constraint cost ``d``, its state occupancy."""
    K = model.transitions if model.is_sparse else np.array(model.transitions)
    v = float(model.initial @ policy_values(K, model.costs, pi, model.gamma))
    u = float(model.initial @ policy_values(K, d, pi, model.gamma))
    return v, u, np.asarray(occupancy(model, K, pi), dtype=np.float64)


def solve_cmdp_pi(model: Any) -> Any:
    """:func:`rcmdp_lp.solve_cmdp` by the Lagrangian dual and policy iteration (module docstring)."""
    from ._reference import CMDPSolution, _flow_matrix, _lagrangian_lower, _lp_units, paid_scales

    t0 = time.perf_counter()
    S, A, g = model.S, model.A, model.gamma
    c, d = model.costs, model.constraint_costs
    _, _, d0, _, _, _, d_half, cost_scale, constraint_scale, _, _ = _lp_units(model)
    if model.is_sparse:
        from ._sparse_cmdp import flow_matrix_csr

        M = flow_matrix_csr(model.rows_csr(), S, A, g)
    else:
        M = _flow_matrix(model)

    def flow_residual(x: np.ndarray) -> float:
        return float(np.max(np.abs(M @ x.reshape(-1) - model.initial)))

    def result(pi: np.ndarray, x: np.ndarray, value: float, cval: float, lam: float, status: str,
               min_constraint: float | None, lower: float) -> Any:
        K = model.transitions if model.is_sparse else np.array(model.transitions)
        vd = policy_values(K, d, pi, g)
        if status == "optimal":
            v = policy_values(K, c, pi, g)
            pv = float(model.initial @ v)
        else:
            v, pv = np.full(S, math.inf), math.inf
        cs, ds = paid_scales(model, pi) if status == "optimal" else (cost_scale, constraint_scale)
        return CMDPSolution(
            value=float(value), values=v, policy=pi, occupancy=x, multiplier=float(lam), status=status,
            method="lagrangian-pi", constraint_value=float(cval), min_constraint=min_constraint,
            flow_residual=flow_residual(x), seconds=time.perf_counter() - t0, policy_value=pv,
            policy_constraint=float(model.initial @ vd), lower=float(lower), cost_scale=cs, constraint_scale=ds,
            budget=d0,
        )

    # the constraint cost shifted by its midpoint: exact for a near-constant d (Sterbenz), so that lam d cannot
    # swamp c and the values' differences are not lost to rounding; the budget in the same units, exactly
    d_mid = 0.5 * (float(d.min()) + float(d.max()))
    dd = d - d_mid
    shift = Fraction(d_mid) / (1 - Fraction(g))
    budget_s = float(Fraction(d0) - shift)
    u_of = float(shift)  # u = u_shifted + u_of (for the reported constraint values)
    if d_half == 0.0:  # every policy has u = d_mid / (1 - gamma): feasible or not, as the LP route decides
        pc, _ = howard_lower(model, c)
        va, _, Xa = _values(model, pc, dd)
        if d_mid <= (1.0 - g) * d0 + 1e-12 * max(abs(d_mid), (1.0 - g) * abs(d0)):
            return result(pc, pc * Xa[:, None], va, u_of, 0.0, "optimal", None, _lagrangian_lower(model, 0.0))
        return result(pc, pc * Xa[:, None], math.inf, u_of, math.nan, "infeasible", u_of, math.nan)

    # a constraint value within rounding of the budget meets it (1e-12 of the constraint's spread)
    ftol = 1e-12 * d_half / (1.0 - g) + 4 * np.finfo(float).eps * abs(budget_s)
    boundary = max(1e-9 * d_half / (1.0 - g), ftol)  # the LP route's _BOUNDARY_TOL (scaled units) in the data's

    # 2. the smallest achievable constraint value, and infeasibility
    pd, u_lower = howard_lower(model, dd)
    vb, ub, Xb = _values(model, pd, dd)
    if ub > budget_s + boundary:
        if u_lower > budget_s + boundary:
            return result(pd, pd * Xb[:, None], math.inf, ub + u_of, math.nan, "infeasible", ub + u_of, math.nan)
        raise SolverError("the Lagrangian route of solve_cmdp cannot decide in floats whether the budget is "
                          f"achievable (the smallest constraint value found exceeds d0 by {ub - budget_s:.3g}, its "
                          f"proven lower bound by {u_lower - budget_s:.3g} only); use method='lp'")
    budget = max(budget_s, ub)  # on the boundary of what is achievable: the budget at that minimum, as the LP does

    # 1. the cost alone
    pc, _ = howard_lower(model, c)
    va, ua, Xa = _values(model, pc, dd)
    if ua <= budget + ftol:
        return result(pc, pc * Xa[:, None], va, ua + u_of, 0.0, "optimal", None, _lagrangian_lower(model, 0.0))

    # 3. cutting planes on the dual function between a (breaks the budget) and b (meets it)
    pa, pb = pc, pd
    pn = pc
    lam = 0.0
    eps = np.finfo(float).eps
    for _ in range(MAX_STEPS):
        if ua - ub <= 0.0:  # cannot happen with ua > budget >= ub; kept finite for float safety
            break
        lam = max((vb - va) / (ua - ub), 0.0)
        if not math.isfinite(lam):  # constraint costs near the float range's bottom: lam beyond its top
            raise SolverError(f"the Lagrange multiplier is not a finite float ({lam!r}): the constraint costs are "
                              "too small against the costs for float arithmetic (rescale the constraint costs and d0)")
        pn, _ = howard_lower(model, c + lam * dd, start=pn)  # warm: the last step's policy, optimal nearby
        vn, un, Xn = _values(model, pn, dd)
        La = va + lam * ua
        Ln = vn + lam * un
        floor = 8 * eps * (abs(va) + lam * abs(ua) + abs(vn) + lam * abs(un)) / (1.0 - g)
        if Ln >= La - floor or np.array_equal(pn, pa) or np.array_equal(pn, pb):
            break
        if un > budget + ftol:
            pa, va, ua, Xa = pn, vn, un, Xn
        else:
            pb, vb, ub, Xb = pn, vn, un, Xn
    else:
        raise ConvergenceError(f"the Lagrangian route of solve_cmdp did not settle its multiplier in {MAX_STEPS} "
                               "steps; use method='lp'")

    # 4. the mixture of the two occupancies that meets the budget exactly
    theta = min(max((budget - ub) / (ua - ub), 0.0), 1.0)
    wa, wb = theta * Xa, (1.0 - theta) * Xb
    x = wa[:, None] * pa + wb[:, None] * pb
    # x / sum_a x, taken literally: where a and b agree the row is theirs, bit for bit, and no probability is
    # cleaned away (at gamma = 1 - 2^-30 a probability of 1e-10 moves the values by a third)
    tot = wa + wb
    mixed = (pa != pb).any(axis=1) & (tot > 0.0)
    pi = pa.copy()
    pi[mixed] = x[mixed] / tot[mixed, None]
    pi[mixed] /= pi[mixed].sum(axis=1, keepdims=True)
    value = theta * va + (1.0 - theta) * vb
    cval = theta * ua + (1.0 - theta) * ub + u_of
    return result(pi, x, value, cval, lam, "optimal", None, _lagrangian_lower(model, lam))

