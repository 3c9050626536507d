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


def _q(x) -> "flint.fmpq":
    return flint.fmpq(*Fraction(float(x)).as_integer_ratio())


def _exact_values(P, c, d, p0, g, acts):
    """Exact ``(v(p0), u(p0))`` of the deterministic policy ``acts``: the model's exact meaning, as certificates
    read it (the rationals of the floats, each row and ``p0`` divided by its exact sum)."""
    S = len(acts)
    M = flint.fmpq_mat(S, S)
    bc, bd = flint.fmpq_mat(S, 1), flint.fmpq_mat(S, 1)
    G = _q(g)
    for s, a in enumerate(acts):
        row = [_q(P[s, a, t]) for t in range(S)]
        tot = sum(row)
        for t in range(S):
            M[s, t] = (1 if s == t else 0) - G * row[t] / tot
        bc[s, 0] = _q(c[s, a])
        bd[s, 0] = _q(d[s, a])
    vc, vd = M.solve(bc), M.solve(bd)
    q0 = [_q(x) for x in p0]
    t0 = sum(q0)
    return sum(q0[s] * vc[s, 0] for s in range(S)) / t0, sum(q0[s] * vd[s, 0] for s in range(S)) / t0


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
    assert r.status == "optimal", r
    scale = float(np.max(np.abs(m.costs))) / (1 - gamma)
    assert abs(r.value - opt) <= 1e-7 * scale, (gamma, method, r.value, opt)
    assert abs(r.policy_value - opt) <= 1e-7 * scale, (gamma, method, r.policy_value, opt)
    assert r.lower <= opt, (r.lower, opt)  # a bound, rounding included
    # ok() re-checks the policy's own values and the Lagrangian lower bound, to 1e-7 of the data's scale; at
    # gamma = 1 - 2^-30 the bound's float rounding alone (about 3e-6 of the scale) is above that, so ok() cannot
    # prove what is true there (docs/reference.md, "Nominal CMDP")
    if gamma <= 1 - 1e-7:
        assert r.ok(), (gamma, method, r.gap() / scale)
    else:
        assert not r.ok() and r.gap() <= 1e-4 * scale, (gamma, method, r.gap() / scale)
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


# ---------------------------------------------------------------------------
# helper-72's review: wrong answers that passed ok(), rebuilt on instances of this file's own
# ---------------------------------------------------------------------------
def test_near_constant_constraint_costs_are_solved_in_shifted_units():
    """Constraint costs that differ only at 1e-11 (multiplier about 1e11): c + lam d lost c to rounding and the
    route returned a policy 3e-3 of the scale above the optimum with ok() True. d is now shifted by its
    midpoint (exact for such d) and the answer is the exact optimum."""
    rng = np.random.default_rng(11)
    P = rng.dirichlet(np.ones(2), size=(2, 2))
    d = 1.0 + rng.uniform(0, 1e-11, (2, 2))
    m0 = RCMDP(transitions=P, costs=rng.uniform(0, 1, (2, 2)), constraint_costs=d, budget=0.0, gamma=0.9,
               initial=[0.5, 0.5])
    us = sorted(float(u.p) / float(u.q) for _, u in (_exact_values(P, m0.costs, d, m0.initial, 0.9, acts)
                                                      for acts in itertools.product(range(2), repeat=2)))
    m = m0.replace(budget=0.5 * (us[0] + us[-1]))
    opt = float(exact_cmdp_optimum(m))
    r = solve_cmdp(m, method="pi")
    assert r.ok() and abs(r.value - opt) <= 1e-9 * r.cost_scale, (r.value, opt, r.multiplier)


def test_constant_constraint_costs_take_the_lp_routes_rule():
    """A constant d (every policy meets the budget): the multiplier came from rounding noise (4.5e8) and the
    value was half the scale off; now the cost's own optimum, multiplier 0, as the LP route decides."""
    from rcmdp_lp import solve_mdp

    m = cycle_model(1 - 1e-9).replace(constraint_costs=np.full((4, 2), 0.3), budget=0.31 / 1e-9)
    r = solve_cmdp(m, method="pi")
    assert r.status == "optimal" and r.multiplier == 0.0
    assert abs(r.value - solve_mdp(m).value) <= 1e-12 * r.cost_scale, (r.value, solve_mdp(m).value)
    inf = solve_cmdp(m.replace(budget=0.29 / 1e-9), method="pi")
    assert inf.status == "infeasible" and inf.min_constraint == pytest.approx(0.3 / (1 - m.gamma), rel=1e-12)


def test_the_lp_reports_a_failed_solve_of_the_flow_polytope_as_a_solver_error():
    """With constant constraint costs the LP has no budget row; a solver that calls the flow polytope
    infeasible (HiGHS at gamma = 1 - 1e-9) raised ValueError (a reshape of no solution). It is a SolverError
    now, and the default route still answers."""
    from rcmdp_lp import SolverError

    rng = np.random.default_rng(3)
    P = rng.dirichlet(np.ones(4), size=(4, 4))
    P[3] = np.eye(4)[3]
    m = RCMDP(transitions=P, costs=rng.uniform(-1e3, 1e3, (4, 4)), constraint_costs=np.zeros(4), budget=0.0,
              gamma=1 - 1e-9, initial=[0.0, 0.0, 0.0, 1.0])
    try:
        lp = solve_cmdp(m, method="lp")
    except SolverError as exc:
        assert "use method='pi'" in str(exc) or "Clarabel" in str(exc), exc
    else:
        assert lp.status == "optimal"
    assert solve_cmdp(m).status == "optimal"


@pytest.mark.parametrize("gamma", [0.9, 0.99, 1 - 1e-6, 1 - 1e-8])
def test_ok_never_passes_a_wrong_answer(gamma):
    """Property (seeded, 60 instances per horizon): whatever the route returns, ok() True means the value is
    the exact optimum to 2e-7 of the scale, and `lower` is a lower bound. Deterministic and random rows,
    near-constant and integer costs, budgets on the smallest achievable value, inside and near the top."""
    rng = np.random.default_rng(int(1e6 * (1 - gamma)) + 17)
    for i in range(60):
        S, A = int(rng.integers(2, 4)), int(rng.integers(2, 4))
        if i % 3 == 0:
            P = np.eye(S)[rng.integers(0, S, (S, A))]
        else:
            P = rng.dirichlet(np.full(S, 0.5), size=(S, A))
        c = rng.integers(0, 3, (S, A)).astype(float) if i % 2 else rng.uniform(-1, 1, (S, A))
        if i % 4 == 1:
            d = rng.integers(0, 3, (S, A)).astype(float)
        else:  # near-constant: differences from 1e-1 down to 1e-11
            d = 1.0 + rng.uniform(0, 10.0 ** -rng.integers(1, 12), (S, A))
        p0 = rng.dirichlet(np.ones(S))
        us = sorted(int(u.p) / int(u.q) for _, u in (_exact_values(P, c, d, p0, gamma, acts)
                                                     for acts in itertools.product(range(A), repeat=S)))
        budget = [us[0], us[0] + 0.3 * (us[-1] - us[0]), us[-1] - 1e-3 * (us[-1] - us[0])][i % 3]
        m = RCMDP(transitions=P, costs=c, constraint_costs=d, budget=budget, gamma=gamma, initial=p0)
        exact = exact_cmdp_optimum_or_none(m)
        if exact is None:
            continue
        opt = float(exact)
        r = solve_cmdp(m)
        if r.status != "optimal":
            continue
        scale = r.cost_scale
        assert r.lower <= opt + 1e-12 * scale, (i, gamma, r.method, r.lower, opt)
        if r.ok():
            v, u = _exact_policy_values(m, r.policy)
            # not worse than the optimum, and the budget met, each to ok()'s tolerance; a value below the optimum
            # is the budget's tolerance at work (worth multiplier x 1e-7 of the constraint's scale)
            assert v <= opt + 2e-7 * scale, (i, gamma, r.method, v, opt, r.multiplier)
            assert u <= m.budget + 1e-7 * r.constraint_scale, (i, gamma, r.method, u - m.budget)
            assert v >= opt - 2e-7 * scale - r.multiplier * max(u - m.budget, 0.0), (i, gamma, r.method, v, opt)


def exact_cmdp_optimum_or_none(m: RCMDP):
    try:
        return exact_cmdp_optimum(m)
    except AttributeError:  # no feasible policy (a float budget a rounding below the exact minimum)
        return None


def _exact_policy_values(m: RCMDP, pi: np.ndarray) -> tuple[float, float]:
    """Exact ``(v(p0), u(p0))`` of a randomised policy (the policy's rows normalised exactly), as floats."""
    P, S, A = np.asarray(m.transitions), m.S, m.A
    M = flint.fmpq_mat(S, S)
    bc, bd = flint.fmpq_mat(S, 1), flint.fmpq_mat(S, 1)
    G = _q(m.gamma)
    for s in range(S):
        w = [_q(x) for x in pi[s]]
        tw = sum(w)
        rows = [[_q(P[s, a, t]) for t in range(S)] for a in range(A)]
        for t in range(S):
            M[s, t] = (1 if s == t else 0) - G * sum(w[a] / tw * rows[a][t] / sum(rows[a]) for a in range(A))
        bc[s, 0] = sum(w[a] / tw * _q(m.costs[s, a]) for a in range(A))
        bd[s, 0] = sum(w[a] / tw * _q(m.constraint_costs[s, a]) for a in range(A))
    vc, vd = M.solve(bc), M.solve(bd)
    q0 = [_q(x) for x in m.initial]
    t0 = sum(q0)
    v = sum(q0[s] * vc[s, 0] for s in range(S)) / t0
    u = sum(q0[s] * vd[s, 0] for s in range(S)) / t0
    return int(v.p) / int(v.q), int(u.p) / int(u.q)
