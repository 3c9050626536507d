"""solve_cmdp at long horizons: the Lagrangian route (method="pi") against an exact rational brute force.

At gamma = 1 - 1e-7 the occupancy LP's policy missed its own value (ok() False, 136 too far below the budget
on the cycle below) and at gamma = 1 - 2^-30 both LP solvers called the LP unbounded (SolverError). The
reference here is independent of both routes: with one budget row the optimum is a feasible deterministic
policy or the mixture, on the budget, of the occupancies of two deterministic policies; every pair is tried
with exact rational values (python-flint).
"""

from __future__ import annotations

import itertools

import flint
import numpy as np
import pytest
from fractions import Fraction

from rcmdp_lp import RCMDP, solve_cmdp


def _exact_values(P, c, d, p0, g, acts):
    """Exact ``(v(p0), u(p0))`` of the deterministic policy ``acts`` (rationals of the floats)."""
    S = len(acts)
    M = flint.fmpq_mat(S, S)
    bc, bd = flint.fmpq_mat(S, 1), flint.fmpq_mat(S, 1)
    G = flint.fmpq(*Fraction(g).as_integer_ratio())
    for s, a in enumerate(acts):
        for t in range(S):
            M[s, t] = (1 if s == t else 0) - G * flint.fmpq(*Fraction(P[s, a, t]).as_integer_ratio())
        bc[s, 0] = flint.fmpq(*Fraction(c[s, a]).as_integer_ratio())
        bd[s, 0] = flint.fmpq(*Fraction(d[s, a]).as_integer_ratio())
    vc, vd = M.solve(bc), M.solve(bd)
    q0 = [flint.fmpq(*Fraction(x).as_integer_ratio()) for x in p0]
    return sum(q0[s] * vc[s, 0] for s in range(S)), sum(q0[s] * vd[s, 0] for s in range(S))


def exact_cmdp_optimum(m: RCMDP) -> Fraction:
    """The CMDP optimum by brute force over deterministic policies and their pairwise mixtures on the budget."""
    P, c, d = np.asarray(m.transitions), m.costs, m.constraint_costs
    d0 = flint.fmpq(*Fraction(m.budget).as_integer_ratio())
    vals = [_exact_values(P, c, d, m.initial, m.gamma, acts)
            for acts in itertools.product(range(m.A), repeat=m.S)]
    best = None
    for v, u in vals:
        if u <= d0 and (best is None or v < best):
            best = v
    for (va, ua), (vb, ub) in itertools.combinations(vals, 2):
        if (ua - d0) * (ub - d0) < 0:  # one on each side: the mixture of occupancies on the budget
            t = (d0 - ub) / (ua - ub)
            v = t * va + (1 - t) * vb
            if best is None or v < best:
                best = v
    return Fraction(int(best.p), int(best.q))


def cycle_model(gamma: float, seed: int = 1, S: int = 4) -> RCMDP:
    """A deterministic cycle (action 0 moves on, action 1 stays), costs in [0, 1], the budget mid-range."""
    rng = np.random.default_rng(seed)
    P = np.zeros((S, 2, S))
    for s in range(S):
        P[s, 0, (s + 1) % S] = 1.0
        P[s, 1, s] = 1.0
    c, d = rng.uniform(0, 1, (S, 2)), rng.uniform(0, 1, (S, 2))
    return RCMDP(transitions=P, costs=c, constraint_costs=d, budget=0.5 * (d.min() + d.max()) / (1 - gamma),
                 gamma=gamma, initial=np.ones(S) / S)


@pytest.mark.parametrize("gamma", [0.9, 1 - 1e-4, 1 - 1e-7, 1 - 2.0**-30])
@pytest.mark.parametrize("method", ["auto", "pi"])
def test_long_horizon_cmdp_matches_the_exact_optimum(gamma, method):
    m = cycle_model(gamma)
    opt = float(exact_cmdp_optimum(m))
    r = solve_cmdp(m, method=method)
    # ok() re-checks the policy's own values and the Lagrangian lower bound, to 1e-7 of the data's scale
    assert r.status == "optimal" and r.ok(), (gamma, method, r.method, r.value, r.policy_value, r.lower,
                                               r.policy_constraint - m.budget)
    scale = float(np.max(np.abs(m.costs))) / (1 - gamma)
    assert abs(r.value - opt) <= 1e-7 * scale, (gamma, method, r.value, opt)
    assert abs(r.policy_value - opt) <= 1e-7 * scale, (gamma, method, r.policy_value, opt)
    assert r.lower <= opt + 1e-9 * scale, (r.lower, opt)
    if gamma >= 1 - 1e-7:  # the LP does not re-check there (or fails): auto took the Lagrangian route
        assert r.method == "lagrangian-pi", r.method


@pytest.mark.parametrize("seed", range(6))
def test_lagrangian_route_matches_the_exact_optimum_on_random_models(seed):
    rng = np.random.default_rng(100 + seed)
    S, A = int(rng.integers(2, 4)), int(rng.integers(2, 4))
    P = rng.dirichlet(np.full(S, 0.5), size=(S, A))
    g = [0.5, 0.9, 0.99, 1 - 1e-6, 0.9, 0.99][seed]
    c, d = rng.uniform(0, 1, (S, A)), rng.uniform(0, 1, (S, A))
    m0 = RCMDP(transitions=P, costs=c, constraint_costs=d, budget=0.0, gamma=g, initial=rng.dirichlet(np.ones(S)))
    us = [int(u.p) / int(u.q) for _, u in (_exact_values(P, c, d, m0.initial, g, acts)
                                           for acts in itertools.product(range(A), repeat=S))]
    m = m0.replace(budget=min(us) + 0.4 * (max(us) - min(us)))
    opt = float(exact_cmdp_optimum(m))
    r = solve_cmdp(m, method="pi")
    scale = 1 / (1 - g)
    assert r.ok() and abs(r.value - opt) <= 1e-9 * scale and abs(r.policy_value - opt) <= 1e-9 * scale, (
        seed, r.value, r.policy_value, opt)
    assert r.policy_constraint <= m.budget + 1e-9 * scale


def test_lagrangian_route_infeasible_and_on_the_boundary():
    m = cycle_model(0.95)
    umin = solve_cmdp(m.replace(budget=1e9), method="pi")  # not binding: the cost's own optimum
    assert umin.ok() and umin.multiplier == 0.0
    from rcmdp_lp import solve_mdp

    dmin = solve_mdp(m, which="constraint").value
    r = solve_cmdp(m.replace(budget=dmin - 0.01), method="pi")
    assert r.status == "infeasible" and abs(r.min_constraint - dmin) <= 1e-12 * abs(dmin), (r.min_constraint, dmin)
    assert np.isinf(r.value) and np.isnan(r.multiplier) and not r.ok()
    lp = solve_cmdp(m.replace(budget=dmin - 0.01), method="lp")
    assert lp.status == "infeasible" and abs(lp.min_constraint - r.min_constraint) <= 1e-7 * abs(dmin)
    # the budget on the smallest achievable value: the optimum is the cheapest policy there
    b = solve_cmdp(m.replace(budget=dmin), method="pi")
    exact = float(exact_cmdp_optimum(m.replace(budget=dmin)))
    assert b.status == "optimal" and b.ok() and abs(b.value - exact) <= 1e-9 * abs(exact), (b.value, exact)


def test_lagrangian_route_on_a_sparse_model_equals_the_dense_one():
    m = cycle_model(1 - 1e-7, seed=3, S=5)
    dense = solve_cmdp(m, method="pi")
    sp = solve_cmdp(m.to_sparse(), method="pi")
    assert sp.ok() and dense.ok() and sp.method == dense.method == "lagrangian-pi"
    assert abs(sp.value - dense.value) <= 1e-9 * abs(dense.value), (sp.value, dense.value)
    assert np.array_equal(sp.policy > 0, dense.policy > 0)
