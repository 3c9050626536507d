"""``Reference.check`` and incumbents on the budget's boundary (``reference_optimum``; docs/reference.md).

Independent routes: ``rcmdp_lp.verify`` / ``certify`` for the certificates,
``solve_robust_mdp`` (robust policy iteration on the cost alone) for the
optimum of instances whose constraint cannot bind, and tampered copies of
real results for the checks that must fail.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy import sparse

from rcmdp_lp import RCMDP, L1Ball, ScenarioSet, SRectL1Ball, certify, reference_optimum, solve_robust_mdp

from test_bnb import instance


def _sparse(m: RCMDP) -> RCMDP:
    return m.replace(transitions=sparse.csr_array(np.asarray(m.transitions).reshape(m.S * m.A, m.S)))


def _scenario(m: RCMDP, seed: int) -> RCMDP:
    rng = np.random.default_rng(seed)
    other = rng.dirichlet(np.ones(m.S), size=(m.S, m.A))
    return m.replace(ambiguity=ScenarioSet([np.asarray(m.transitions), other]))


ROUTES = {
    "dense": (lambda: instance(1), {}),
    "dense-float-lower": (lambda: instance(1), {"exact_lower": False}),
    "root-only": (lambda: instance(2), {"branch": False}),
    "sparse": (lambda: _sparse(instance(3)), {"branch": False}),
    "scenario": (lambda: _scenario(instance(4), 4), {}),
    "s-rectangular": (lambda: instance(5).replace(ambiguity=SRectL1Ball(0.3)), {}),
    "infeasible": (lambda: instance(6).replace(budget=-1.0), {}),
}


@pytest.mark.parametrize("route", list(ROUTES))
def test_check_holds_on_every_route(route):
    make, kw = ROUTES[route]
    m = make()
    ref = reference_optimum(m, time_limit=10, **kw)
    assert ref.check(m), (route, ref)
    if route == "infeasible":
        assert ref.status == "infeasible"
    else:
        assert ref.policy is not None and ref.lower <= ref.upper, (route, ref)
        assert ref.root_values is None if route == "scenario" else ref.root_values.shape == (m.S,)


def test_check_fails_on_tampered_results():
    m = instance(1)
    ref = reference_optimum(m, time_limit=10)
    assert ref.check(m) and ref.lower_check.startswith("exact"), ref
    up = math.nextafter(ref.upper, math.inf)
    bad = {
        "lower above upper": dataclasses.replace(ref, lower=up, gap=ref.upper - up),
        "root bound not the exact one": dataclasses.replace(
            ref, lagrangian_lower=math.nextafter(ref.lagrangian_lower, math.inf)),
        # scaled, so that the values prove a different bound (a uniform shift need not: below)
        "root certificate edited": dataclasses.replace(ref, root_values=ref.root_values * 0.999),
        "root certificate zeroed": dataclasses.replace(ref, root_values=0.0 * ref.root_values),
        "upper below the cost certificate": dataclasses.replace(
            ref, upper=math.nextafter(float(ref.cost_certificate.upper), -math.inf)),
        "another policy": dataclasses.replace(ref, policy=np.full((m.S, m.A), 1.0 / m.A)),
        "gap not upper - lower": dataclasses.replace(ref, gap=ref.gap + 1.0),
        "uncertified": dataclasses.replace(ref, status="optimal_uncertified"),
        "no certificate": dataclasses.replace(ref, certificate=None),
    }
    for name, r in bad.items():
        assert not r.check(m), name
    # the model's own budget: a certificate for d0 does not prove a smaller one
    assert not ref.check(m.replace(budget=ref.certificate.lower * 0.5)), "another d0"
    # The check is about what the values prove, not their bits: with a positive residual r = max(v - T v),
    # the deflated bound v(p0) - r / (1 - gamma) is unchanged by v + k (T(v + k) = T v + gamma k), so a
    # shifted certificate proves the same root bound and must still check when it does. (This instance's
    # residual is positive in some environments and not in others: the shift's verdict must follow the
    # exact re-derivation either way.)
    from rcmdp_lp._bnb import full_box
    from rcmdp_lp._bnb_exact import ExactBoxChecker, round_down

    shifted = ref.root_values + 1e-3
    same = round_down(ExactBoxChecker(m).lagrangian_bound(*full_box(m.S, m.A), ref.lam, shifted)) == ref.lagrangian_lower
    assert dataclasses.replace(ref, root_values=shifted).check(m) == same


def test_check_fails_on_tampering_that_keeps_the_bracket_consistent():
    """Regression (differential review): tampered results whose lower <= upper and gap still held passed.

    Each copy below keeps ``gap == upper - lower``; before the fix ``check`` accepted all of them, although
    their lower ends are far above the optimum (at most the genuine ``upper``).
    """
    m = instance(1)
    ref = reference_optimum(m, time_limit=10)
    assert ref.check(m) and ref.policy is not None, ref
    big = ref.upper + 10.0
    bad = {
        "upper and lower raised together": dataclasses.replace(ref, upper=big, lower=big, gap=0.0),
        "root certificate dropped (dense L1)": dataclasses.replace(
            ref, root_values=None, lagrangian_lower=ref.upper, lower=ref.upper, gap=0.0),
        "relabelled exact-root, lower above the root bound": dataclasses.replace(
            ref, lower_check="exact-root", lower=ref.upper, gap=0.0),
        "relabelled float, root bound raised": dataclasses.replace(
            ref, lower_check="float", lagrangian_lower=ref.upper, lower=ref.upper, gap=0.0),
        "unknown lower_check": dataclasses.replace(ref, lower_check="proven"),
        "no policy, a lower end no policy can reach": dataclasses.replace(
            ref, policy=None, certificate=None, cost_certificate=None, upper=math.inf, lower=1e300,
            gap=math.inf, status="no_feasible_policy"),
        "no policy, lower end inf without the infeasible status": dataclasses.replace(
            ref, policy=None, certificate=None, cost_certificate=None, upper=math.inf, lower=math.inf,
            gap=math.nan, status="no_feasible_policy"),
    }
    for name, r in bad.items():
        assert not r.check(m), name
    # a genuine no-policy result keeps its finite lower end: dropping the policy alone still checks
    assert dataclasses.replace(ref, policy=None, certificate=None, cost_certificate=None, upper=math.inf,
                               gap=math.inf, status="no_feasible_policy").check(m)


@pytest.mark.parametrize("kind", ["dense", "sparse", "scenario"])
def test_zero_constraint_with_zero_budget_is_feasible(kind):
    """Regression: with ``uhat = 0 = d0`` for every policy, the search's float margin found no incumbent and
    the reference returned "no_feasible_policy" (upper inf) although every policy is certified feasible."""
    rng = np.random.default_rng(11)
    S, A = 3, 2
    m = RCMDP(transitions=rng.dirichlet(np.ones(S), size=(S, A)), costs=rng.uniform(0, 1, (S, A)),
              constraint_costs=np.zeros((S, A)), budget=0.0, gamma=0.9, initial=np.ones(S) / S,
              ambiguity=L1Ball(0.3))
    if kind == "sparse":
        m = _sparse(m)
    if kind == "scenario":
        m = _scenario(m, 11)
    ref = reference_optimum(m, time_limit=5, branch=kind != "sparse")
    assert ref.policy is not None and certify(m, ref.policy).verdict == "meets", ref
    assert ref.check(m) and ref.status == "optimal", ref
    if kind != "scenario":  # the constraint cannot bind: OPT is the robust cost optimum (robust policy iteration)
        opt = solve_robust_mdp(m, certified=False).value
        assert abs(ref.upper - opt) <= 1e-9 * (1 + abs(opt)), (ref, opt)
        assert ref.lower <= opt + 1e-12 * (1 + abs(opt)), (ref, opt)


def test_budget_at_min_uhat_uses_the_certified_minimiser():
    """Regression: ``d0 = min_pi uhat`` (what ``choose_budget`` gives for a budget that does not bind) left the
    constraint's minimiser out of the incumbents, so the reference said "no_feasible_policy" even when that
    policy is certified to meet d0."""
    met = 0
    for seed in range(8):
        m = instance(seed, frac=0.0)
        pi_d = solve_robust_mdp(m, which="constraint", certified=False).policy
        if certify(m, pi_d).verdict != "meets":  # its exact uhat is above the float d0 by rounding
            continue
        met += 1
        ref = reference_optimum(m, time_limit=5)
        assert ref.policy is not None and ref.status != "no_feasible_policy", (seed, ref)
        assert certify(m, ref.policy).verdict == "meets" and ref.check(m), (seed, ref)
    assert met >= 1, "no seed had a certified-feasible constraint minimiser: the test checked nothing"
