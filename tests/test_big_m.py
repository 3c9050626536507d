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
    8.39 and ok() True, for a robust optimum of 9.615 (the exact worst case of its policy: 10). ok() now measures
    against the states the policy reaches and asks the value to agree with the policy's exact certificate."""
    m = with_unreachable_state(F)
    r = solve_robust_mdp(m)
    exact = float(r.certificate.upper)
    if r.ok():
        assert abs(r.value - 9.615384615384615) <= 1e-9 and abs(exact - r.value) <= 1e-9, (F, r.value, exact)
    assert r.cost_scale <= 30.0, r.cost_scale
    if F == 10.0:
        assert r.ok()


@pytest.mark.parametrize("F", [10.0, 1e9, 1e11])
@pytest.mark.parametrize("method", ["pi", "lp", "auto"])
def test_solve_cmdp_ok_beside_an_unreachable_state_of_huge_costs(F, method):
    """Second big-M review: with an unreachable state of cost 1e11 the routes' 8.39 and 11.83 passed ok() (scales
    over every state); the scales are now those of the states the solution reaches."""
    _cmdp_ok_means_right(with_unreachable_state(F), method, 2e-6)


# Known defects of the same kind, not fixed yet (the second big-M review): each test states the right answer
# and fails today; strict, so that a fix shows up as an unexpected pass and the marker is removed.


@pytest.mark.xfail(strict=True, reason="known defect: default_tol's floor (model_scale) is not capped from below "
                   "nor blind to unreachable states, so tol = 10 on values near 10")
def test_reference_default_tol_beside_a_cheap_forbidden_action():
    from rcmdp_lp import reference_optimum

    m = RCMDP(transitions=np.concatenate([P, P[:, :1]], axis=1), costs=[[1.0, 2.0, 2.0], [3.0, 0.5, -1e8]],
              constraint_costs=[[0.0, 1.0, 2.0], [1.0, 0.0, 1e11]], **BASE)
    r = reference_optimum(m, exact_worker=False, time_limit=20)
    assert r.tol <= 1e-3 and (r.status != "optimal" or abs(r.upper - OPT) <= 1e-3), (r.status, r.tol, r.upper)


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
