"""A "big M": one unused action whose cost is many orders above the others (a common way to forbid it).

Review defect: the adversary's improvement threshold was ``1e-11 (max|c| + max|v|)`` over every pair, so an
action of cost 1e11 beside costs of order 1 made it 1, the adversary ignored gains of 0.3, and the internal
robust values of a policy were its nominal ones (8.39 against 10). The epigraph solver then started from an
incumbent below its own lower bound and stopped at once, "converged" 0.08% above the optimum. The
independent route: the same model without the action (its optimum 9.625, the documented two-state example)
and the public ``robust_evaluate``.
"""

from __future__ import annotations

import numpy as np
import pytest

from rcmdp_lp import RCMDP, L1Ball, robust_evaluate, solve_robust_mdp
from rcmdp_lp._epigraph import epigraph_solve
from rcmdp_lp._firstorder import model_scale, value_floor
from rcmdp_lp._mdp import robust_values

P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.1, 0.9]]])
BASE = dict(budget=3.0, gamma=0.9, initial=[1.0, 0.0], ambiguity=L1Ball(0.2))
OPT = 9.625  # the two-state example's certified optimum (docs/optimality.md)


def with_big_m(F: float) -> RCMDP:
    """The two-state example plus a third action: action 0's rows, cost ``F``, constraint cost 0."""
    return RCMDP(transitions=np.concatenate([P, P[:, :1]], axis=1),
                 costs=[[1.0, 2.0, F], [3.0, 0.5, F]], constraint_costs=[[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]], **BASE)


@pytest.mark.parametrize("F", [1e10, 1e11, 1e50, 1e200])
def test_the_internal_adversary_is_not_blunted_by_an_unused_big_m(F):
    m = with_big_m(F)
    pi = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    want = robust_evaluate(m, pi).value  # 10 (to rounding), the public route
    v, _ = robust_values(m, m.costs, pi)
    assert abs(float(m.initial @ v) - want) <= 1e-12 * abs(want), (F, float(m.initial @ v), want)
    assert abs(want - 10.0) < 1e-9


@pytest.mark.parametrize("F", [1e10, 1e11, 1e50])
def test_the_epigraph_solver_reaches_the_optimum_beside_a_big_m(F):
    sol = epigraph_solve(with_big_m(F), time_limit=20, rng=0)
    assert sol.status == "converged" and sol.certified, sol
    assert abs(sol.vhat - OPT) <= 1e-8 * OPT and sol.b_lo <= OPT + 1e-9, (F, sol.vhat, sol.b_lo)
    assert np.max(sol.policy[:, 2]) == 0.0


@pytest.mark.parametrize("F", [1e11, 1e50])
def test_the_robust_mdp_and_the_floors_ignore_a_big_m(F):
    m, base = with_big_m(F), with_big_m(10.0)
    r, r0 = solve_robust_mdp(m), solve_robust_mdp(base)
    assert abs(r.value - r0.value) <= 1e-12 * abs(r0.value) and r.ok(), (r.value, r0.value)
    # the floors of the epigraph solver and the reference search: at most a thousand capped spans (here 5)
    assert model_scale(np.asarray(m.costs), m.gamma) == pytest.approx(5000.0)
    assert value_floor(m) == pytest.approx(5.0)


CMDP_OPT = 8.131868131868137  # the nominal CMDP of the model without the action (solve_cmdp, both routes agree)


@pytest.mark.parametrize("F", [10.0, 1e6, 1e11, 1e50])
@pytest.mark.parametrize("method", ["pi", "lp", "auto"])
def test_solve_cmdp_ok_never_passes_a_wrong_answer_beside_a_big_m(F, method):
    """Review defect: ok()'s tolerance was 1e-7 max|c| / (1 - gamma) over every pair, so at F = 1e11 the LP's
    value 0.85 (optimum 8.13) and the Lagrangian route's 8.39 passed. The scale is now the costs the returned
    policy pays: a wrong answer is flagged (the routes do not yet resolve the optimum beside such an action)."""
    r = _cmdp_ok_means_right(with_big_m(F), method, 1e-7 * 20)
    if F <= 10.0 and method != "lp":
        assert r is not None and r.ok(), r  # the plain model: the check passes the right answer


def _cmdp_ok_means_right(m: RCMDP, method: str, tol: float):
    """``solve_cmdp(m, method=method)``; if its ``ok()`` holds, its value and its policy's are ``CMDP_OPT`` within
    ``tol`` and the policy meets the budget. None on a ``SolverError``."""
    from rcmdp_lp import SolverError, evaluate, solve_cmdp

    try:
        r = solve_cmdp(m, method=method)
    except SolverError:
        return None
    if r.ok():
        true = evaluate(m, r.policy).value
        assert abs(true - CMDP_OPT) <= tol and abs(r.value - CMDP_OPT) <= tol, (method, r.value, true)
        assert evaluate(m, r.policy, which="constraint").value <= m.budget + tol, (method, r)
    return r


@pytest.mark.parametrize("F", [1e11, 1e50])
def test_mdp_solutions_check_against_the_costs_their_policy_pays(F):
    from rcmdp_lp import solve_mdp

    m = with_big_m(F)
    r, rr = solve_mdp(m), solve_robust_mdp(m)
    assert r.stage_scale == pytest.approx(2.0) and rr.cost_scale == pytest.approx(20.0), (r.stage_scale, rr.cost_scale)
    assert abs(r.value - solve_mdp(with_big_m(10.0)).value) <= 1e-12 * abs(r.value) and r.ok()


def with_unreachable_state(F: float, G: float = 0.0, ambiguity=None) -> RCMDP:
    """The two-state example plus an absorbing state 2 that p0 never reaches, stage costs ``F``, constraint ``G``."""
    P3 = np.zeros((3, 2, 3))
    P3[:2, :, :2] = P
    P3[2, :, 2] = 1.0
    return RCMDP(transitions=P3, costs=[[1.0, 2.0], [3.0, 0.5], [F, F]],
                 constraint_costs=[[0.0, 1.0], [1.0, 0.0], [G, G]], budget=3.0, gamma=0.9, initial=[1.0, 0.0, 0.0],
                 ambiguity=L1Ball(0.2, support_only=True) if ambiguity is None else ambiguity)


@pytest.mark.parametrize("F", [10.0, 1e11, -1e11])
def test_robust_mdp_ok_beside_an_unreachable_state_of_huge_costs(F):
    """Review defect (second big-M review): an unreachable state with costs 1e11 still blunted the adversary
    (its values enter max|v| in the improvement threshold) and solve_robust_mdp returned 8.39, its lower bound
    8.39 and ok() True, for a robust optimum of 9.615 (the exact worst case of its policy: 10). ok() then
    measured against the states the policy reaches and asked the value to agree with the policy's exact
    certificate, which flagged it; the adversary's threshold is now local to each row
    (rcmdp_lp._adversary.gain_threshold), so the solve itself is right and ok() passes it.

    Tolerance: the value to 1e-9 of the optimum 9.615384615...; the certificate's bracket must hold it. The
    bracket's far end is wider beside the unreachable state (2.2e-5 at F = -1e11: one inflation constant for
    every state, from that state's rounding), which is valid and left as it is.
    """
    m = with_unreachable_state(F)
    r = solve_robust_mdp(m)
    lo, hi = float(r.certificate.lower), float(r.certificate.upper)
    assert r.ok(), (F, r.value, lo, hi)
    assert abs(r.value - 9.615384615384615) <= 1e-9, (F, r.value)
    assert lo - 1e-12 <= r.value <= hi + 1e-12 and hi - lo <= 1e-4, (F, r.value, lo, hi)
    assert r.cost_scale <= 30.0, r.cost_scale
    np.testing.assert_array_equal(np.argmax(r.policy[:2], axis=1), [1, 1])


@pytest.mark.parametrize("F", [10.0, 1e9, 1e11])
@pytest.mark.parametrize("method", ["pi", "lp", "auto"])
def test_solve_cmdp_ok_beside_an_unreachable_state_of_huge_costs(F, method):
    """Second big-M review: with an unreachable state of cost 1e11 the routes' 8.39 and 11.83 passed ok() (scales
    over every state); the scales are now those of the states the solution reaches."""
    _cmdp_ok_means_right(with_unreachable_state(F), method, 2e-6)


def with_constraint_big_m(G: float, shift: float = 0.0, d0: float = 3.0) -> RCMDP:
    """The two-state example plus a dominated third action (action 0's rows, cost 10) of constraint cost ``G``;
    every constraint cost ``+ shift``."""
    return RCMDP(transitions=np.concatenate([P, P[:, :1]], axis=1), costs=[[1.0, 2.0, 10.0], [3.0, 0.5, 10.0]],
                 constraint_costs=np.array([[0.0, 1.0, G], [1.0, 0.0, G]]) + shift,
                 **{**BASE, "budget": d0})


@pytest.mark.parametrize("G", [1e11, 1e50])
def test_the_lagrangian_bound_and_the_reference_ignore_a_huge_constraint_cost(G):
    """Second big-M review: the constraint's scale ``|d0| + max|d| / (1 - gamma)`` over every pair was 1e12, so
    the multipliers' cap (1e8 of its unit) fell to 0.011 below the optimum's 0.125 (bound 9.6162 for 9.625) and
    the reference's incumbents had to lie 1,000 below the budget (time limit, upper 9.6316). The independent
    route: the same model with G = 2, where the action is just as unused (bound 9.625 at 0.125, bracket closed)."""
    from rcmdp_lp import best_lagrangian_bound, reference_optimum

    want, got = best_lagrangian_bound(with_constraint_big_m(2.0)), best_lagrangian_bound(with_constraint_big_m(G))
    assert got.status == want.status == "optimal", (got.status, want.status)
    assert abs(got.value - want.value) <= 1e-9 * abs(want.value) and abs(got.value - OPT) <= 1e-9, (got.value, want.value)
    r = reference_optimum(with_constraint_big_m(G), exact_worker=False, time_limit=30)
    assert r.status == "optimal" and r.lower <= OPT + 1e-12 and r.upper - OPT <= 1e-6, (r.status, r.lower, r.upper)
    assert r.check(with_constraint_big_m(G), exact_worker=False)


@pytest.mark.parametrize("G", [1e11, 1e50])
def test_an_infeasible_budget_is_proven_beside_a_huge_constraint_cost(G):
    """Second big-M review: with every constraint cost raised by 1 (so min uhat = 10 > d0 = 9), the feasibility
    slack ``1e-10 s_d`` was 100: best_lagrangian_bound called the budget feasible ("optimal", 9.66) and
    reference_optimum searched to its time limit ("no_feasible_policy"). Both now prove it infeasible at once."""
    from rcmdp_lp import best_lagrangian_bound, reference_optimum

    m = with_constraint_big_m(G, shift=1.0, d0=9.0)
    b = best_lagrangian_bound(m)
    assert b.status == "infeasible" and b.value == np.inf, (b.status, b.value)
    r = reference_optimum(m, exact_worker=False, time_limit=30)
    assert r.status == "infeasible" and r.lower == np.inf and r.seconds < 10.0, (r.status, r.lower, r.seconds)
    assert abs(r.min_constraint - 10.0) <= 1e-9, r.min_constraint


@pytest.mark.parametrize("F", [1e50, 1e200])
@pytest.mark.parametrize("name, kw", [("river_swim", dict(S=4)), ("machine_replacement", dict(ages=4))])
def test_the_budget_rule_ignores_a_dominated_copy_of_an_action(name, kw, F):
    """Second big-M review: the budget rule's policy iteration took ``1e-12 max|c|`` over every pair as its
    floor, so a copy of action 0 of cost 1e50 (never worth taking) stopped it at action 0 everywhere and moved
    the midpoint budget (0 on river swim, 0.97 against 2.46 on machine replacement). The independent route: the
    rule on the same model without the copy."""
    from rcmdp_lp import domains

    m0 = getattr(domains, name)(**kw)
    m0 = getattr(m0, "model", m0)
    Pm, c, d = np.asarray(m0.transitions), np.asarray(m0.costs), np.asarray(m0.constraint_costs)
    m = m0.replace(transitions=np.concatenate([Pm, Pm[:, :1]], axis=1), costs=np.hstack([c, np.full((m0.S, 1), F)]),
                   constraint_costs=np.hstack([d, d[:, :1]]))
    want, got = domains.midpoint_budget(m0), domains.midpoint_budget(m)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * max(abs(want[2]), 1.0), err_msg=f"{name} {F}")


def test_the_adversary_threshold_is_local_to_each_row():
    """The threshold (rcmdp_lp._adversary.gain_threshold): each row's own rounding scale, plus the solves'
    float floor ``64 eps max|v|``; a state of value 1e12 that the row does not reach adds only the floor."""
    from rcmdp_lp._adversary import gain_threshold

    v = np.array([10.0, 8.0, 1e12])
    K = np.array([[0.5, 0.5, 0.0], [0.0, 1.0, 0.0]])  # two rows that do not reach state 2
    mag, Kv = K @ np.abs(v), np.array([9.5, 8.5])
    thr = gain_threshold(1e-11, np.array([1.0, 2.0]), mag.reshape(2, 1), Kv.reshape(2, 1), v)
    floor = 64 * np.finfo(float).eps * 1e12
    np.testing.assert_allclose(thr[:, 0], 1e-11 * (np.array([1.0, 2.0]) + mag + Kv) + floor, rtol=1e-15)
    assert np.all(thr < 0.02) and np.all(thr > floor), thr  # the old rule: 1e-11 (max|c_pi| + max|v|) = 10


CHEAP = dict(transitions=np.concatenate([P, P[:, :1]], axis=1), costs=[[1.0, 2.0, 2.0], [3.0, 0.5, -1e8]],
             constraint_costs=[[0.0, 1.0, 2.0], [1.0, 0.0, 1e11]])  # a cheap action a huge constraint cost forbids


def test_reference_default_tol_beside_a_cheap_forbidden_action():
    """Second big-M review: the value floor (model_scale) caps only costs far above the others, so a cheap action
    that a huge constraint cost forbids made it 1e9 and the default tol 10 on values near 10 (reported
    "optimal" with upper 10 for 9.625). The floor now also comes from what pi_d (the uhat minimiser) pays where it
    goes when model_scale is more than 1e3 times that (value_floor(sols=...)). Was a strict xfail until then."""
    from rcmdp_lp import reference_optimum

    m = RCMDP(**CHEAP, **BASE)
    r = reference_optimum(m, exact_worker=False, time_limit=20)
    assert r.tol <= 1e-3 and (r.status != "optimal" or abs(r.upper - OPT) <= 1e-3), (r.status, r.tol, r.upper)
    assert r.lower <= OPT + 1e-12 <= r.upper + 2e-12 and r.check(m, exact_worker=False), (r.lower, r.upper)


def with_cheap_forbidden_action(m0: RCMDP) -> RCMDP:
    """``m0`` plus a copy of action 0 of cost ``-1e8 max|c|`` and constraint cost ``d(s, 0) + 1e14 max|d|``."""
    Pm, c, d = np.asarray(m0.transitions), np.asarray(m0.costs), np.asarray(m0.constraint_costs)
    return m0.replace(transitions=np.concatenate([Pm, Pm[:, :1]], axis=1),
                      costs=np.hstack([c, np.full((m0.S, 1), -1e8 * max(np.abs(c).max(), 1.0))]),
                      constraint_costs=np.hstack([d, d[:, :1] + 1e14 * max(np.abs(d).max(), 1.0)]))


def test_the_epigraph_solver_does_not_call_a_short_stop_converged_beside_a_cheap_forbidden_action():
    """Second big-M review: with the same floor the epigraph solver's bisection stopped short and called it
    "converged" (here a 4-state river swim plus a cheap forbidden action: 2.5% above the optimum). The
    bisection's floor now comes from pi_d's costs, so "converged" means the bracket closed. What is not fixed:
    beside such an action the inner solver stalls at its first step (its steps are swamped by the action's
    entries), so the solver does not reach the optimum there; its status and check_optimality say so.
    The independent route: the reference optimum of the model without the action (the action is never used)."""
    from rcmdp_lp import domains, reference_optimum

    m0 = domains.river_swim(S=4)
    m0 = getattr(m0, "model", m0)
    ref = reference_optimum(m0, exact_worker=False, time_limit=30)
    sol = epigraph_solve(with_cheap_forbidden_action(m0), time_limit=20, rng=0)
    assert sol.certified and sol.vhat >= ref.lower - 1e-9 * abs(ref.lower), (sol.vhat, ref.lower)
    if sol.status == "converged":
        assert sol.vhat - ref.lower <= 1e-6 * abs(ref.lower), (sol.status, sol.vhat, ref.lower, ref.upper)


def test_robust_evaluate_ok_beside_an_unreachable_state():
    """Second big-M review: ok() measured the error bound against max|values| over every state, so beside an
    unreachable state of constraint cost -1e20 the pi route's 2.019 (its nominal value; the adversary's
    threshold is blunted too, not fixed yet) and value iteration's 2.11 passed for an exact 2.975. ok() now
    counts the states the policy reaches (a graph search) and flags them."""
    from rcmdp_lp import certify

    m = with_unreachable_state(10.0, -1e20)
    pi = np.array([[0.1, 0.9], [0.0, 1.0], [1.0, 0.0]])
    exact = float(certify(m, pi, which="constraint").upper)  # 2.975206611570
    for method in ("pi", "vi"):
        e = robust_evaluate(m, pi, which="constraint", method=method)
        assert not e.ok() or abs(e.value - exact) <= 1e-6, (method, e.value, exact, e.error_bound)
