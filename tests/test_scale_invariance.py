"""The same problem in other units gets the same answer (regressions from a differential review).

Three defects, each rebuilt here on instances of this file's own:

- policy iteration and the budget margins had absolute floors (``1e-11 (1 + max|v|)``,
  ``1e-9 (1 + |d0|)``): with constraint costs of order 1e-9 the constraint's minimiser was missed and
  ``reference_optimum`` found no feasible policy, while the same model with ``d`` and ``d0`` scaled by
  1e9 closed its bracket;
- a candidate whose float ``uhat`` is a rounding above ``d0`` but whose certificate meets ``d0`` was
  dropped ("upper is never worse than the best certified-feasible candidate");
- s-rectangular sets with costs of order 1e8 and the budget at ``min uhat`` (an unbounded multiplier
  range, ``lam`` up to 1e16) crashed HiGHS with coefficients above its infinity.

Independent routes: the scaled model (the answers must scale with it), ``certify``.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest

from rcmdp_lp import RCMDP, L1Ball, SRectL1Ball, WeightedL1Ball, certify, reference_optimum, solve_robust_mdp

from test_bnb import instance


def _scaled(m: RCMDP, k: float) -> RCMDP:
    return m.replace(constraint_costs=np.asarray(m.constraint_costs) * k, budget=m.budget * k)


@pytest.mark.parametrize("k", [1e-9, 1e-12, 1e9])
@pytest.mark.parametrize("seed", [0, 4])
def test_constraint_units_do_not_change_the_answer(seed, k):
    """d and d0 times k: the constraint's minimum scales by k and the reference bracket does not move."""
    base = instance(seed, gamma=0.5)
    small = _scaled(base, k)
    u_base = solve_robust_mdp(base, which="constraint", certified=False).value
    u_small = solve_robust_mdp(small, which="constraint", certified=False).value
    assert abs(u_small / k - u_base) <= 1e-9 * abs(u_base), (seed, k, u_small / k, u_base)
    a = reference_optimum(base, time_limit=20)
    b = reference_optimum(small, time_limit=20)
    assert a.status == b.status == "optimal", (a, b)
    assert b.check(small) and a.check(base)
    # both brackets hold OPT (the same number): they overlap, and each closed to tol = 1e-4
    assert max(a.lower, b.lower) <= min(a.upper, b.upper) + 1e-12, (a.lower, a.upper, b.lower, b.upper)


def test_tiny_constraint_costs_with_a_weighted_set():
    """Constraint costs near 1e-9 and a weighted L1 ball: the minimiser is found and the bracket closes."""
    rng = np.random.default_rng(5)
    S, A = 2, 2
    P = rng.dirichlet(np.ones(S), size=(S, A))
    d = np.repeat(rng.uniform(4e-9, 5e-9, (S, 1)), A, axis=1) + rng.uniform(0, 1e-12, (S, A))
    m = RCMDP(transitions=P, costs=rng.uniform(-4, 2, (S, A)), constraint_costs=d, budget=0.0, gamma=0.05,
              initial=rng.dirichlet(np.ones(S)), ambiguity=WeightedL1Ball(0.3, rng.uniform(0.8, 2.4, (S, A, S))))
    umin = solve_robust_mdp(m, which="constraint", certified=False).value
    m = m.replace(budget=umin * (1 + 2e-4))
    big = _scaled(m, 1e8)
    assert abs(solve_robust_mdp(big, which="constraint", certified=False).value / 1e8 - umin) <= 1e-9 * umin
    a, b = reference_optimum(m, time_limit=20), reference_optimum(big, time_limit=20)
    assert a.policy is not None and certify(m, a.policy).verdict == "meets", a
    assert a.status == b.status == "optimal" and a.check(m) and b.check(big), (a, b)
    assert max(a.lower, b.lower) <= min(a.upper, b.upper) + 1e-12, (a.lower, a.upper, b.lower, b.upper)


def _on_the_budget_by_rounding():
    """A model and a deterministic policy whose float uhat exceeds d0 while its exact uhat meets it."""
    for seed in range(300):
        rng = np.random.default_rng(seed)
        S, A = 2, 2
        m = RCMDP(transitions=rng.dirichlet(np.ones(S), size=(S, A)), costs=rng.uniform(0, 1, (S, A)),
                  constraint_costs=rng.uniform(1e7, 9e7, (S, A)), budget=1.0, gamma=0.01,
                  initial=rng.dirichlet(np.ones(S)), ambiguity=L1Ball(0.05))
        sol = solve_robust_mdp(m, which="constraint", certified=False)
        pi, u = sol.policy, sol.value
        up = certify(m.replace(budget=u), pi).upper  # an exact upper bound on uhat^pi(p0)
        d0 = float(up)
        if Fraction(d0) < up:
            d0 = math.nextafter(d0, math.inf)
        if d0 < u:  # the float value is above a budget that the exact value meets
            m = m.replace(budget=d0)
            if certify(m, pi).verdict == "meets":
                return m, pi
    # the search is deterministic and finds one today: if it stops finding any, the regression test must not
    # switch itself off silently
    pytest.fail("no instance with a float uhat a rounding above its exact value in 300 seeds")


def test_a_certified_candidate_a_rounding_over_the_budget_is_kept():
    m, pi = _on_the_budget_by_rounding()
    ref = reference_optimum(m, time_limit=10, candidates=[pi])
    assert ref.policy is not None and math.isfinite(ref.upper), ref
    assert certify(m, ref.policy).verdict == "meets" and ref.check(m), ref


def test_s_rectangular_large_costs_at_the_minimum_budget_do_not_crash_the_lp():
    rng = np.random.default_rng(8)
    S, A = 2, 2
    for scale in (1e6, 1e8):
        m = RCMDP(transitions=rng.dirichlet(np.ones(S), size=(S, A)), costs=rng.uniform(0, 1, (S, A)) * scale,
                  constraint_costs=rng.uniform(0, 1, (S, A)) * scale, budget=0.0, gamma=0.9,
                  initial=rng.dirichlet(np.ones(S)), ambiguity=SRectL1Ball(2.0))
        m = m.replace(budget=solve_robust_mdp(m, which="constraint", certified=False).value)
        ref = reference_optimum(m, time_limit=5)  # raised SolverError ("Model error") before
        assert ref.status in ("optimal", "time_limit", "no_feasible_policy"), ref
        assert ref.check(m), ref
        if ref.policy is not None:
            assert certify(m, ref.policy).verdict == "meets"


@pytest.mark.parametrize("k", [1e-9, 1e9])
def test_s_rectangular_policy_iteration_is_scale_free(k):
    """Costs times k: the s-rectangular robust optimum scales by k (docs review: the improvement threshold
    was ``1e-11 (1 + max|v|)``, so at costs of order 1e-9 policy iteration stopped at its start, a
    non-minimiser, 0.65% above the optimum on an instance like this one). Independent route: the same
    model in units where the threshold never mattered."""
    rng = np.random.default_rng(3)
    S, A = 4, 3
    m = RCMDP(transitions=rng.dirichlet(np.ones(S), size=(S, A)), costs=rng.uniform(0, 1, (S, A)),
              constraint_costs=np.zeros((S, A)), budget=1.0, gamma=0.9, initial=rng.dirichlet(np.ones(S)),
              ambiguity=SRectL1Ball(0.6))
    base = solve_robust_mdp(m, certified=False)
    scaled = solve_robust_mdp(m.replace(costs=np.asarray(m.costs) * k), certified=False)
    assert abs(scaled.value / k - base.value) <= 1e-9 * abs(base.value), (k, scaled.value / k, base.value)
    # the optimum is not the greedy start (the old threshold stopped there): both take an improvement step
    assert base.iterations == scaled.iterations >= 1, (base.iterations, scaled.iterations)


def test_epigraph_check_is_relative_to_the_values_scale():
    """EpigraphSolution.check compares vhat and uhat on their own scale: with costs of order 1e-9 a vhat
    off by 0.1% passed the old ``rtol (1 + |vhat|)`` test (an absolute 1e-9); now it fails, in any units."""
    import dataclasses

    from rcmdp_lp._epigraph import epigraph_solve

    P = np.array([[[0.5, 0.5], [0.9, 0.1]], [[0.2, 0.8], [0.6, 0.4]]])
    for k in (1.0, 1e-9):
        m = RCMDP(transitions=P, costs=np.array([[1.0, 3.0], [2.0, 0.5]]) * k, constraint_costs=[0.0, 1.0],
                  budget=4.0, gamma=0.9, initial=[1.0, 0.0], ambiguity=L1Ball(0.2))
        sol = epigraph_solve(m, rng=0)
        assert sol.check(m), k
        assert not dataclasses.replace(sol, vhat=sol.vhat * 1.001).check(m), k
        assert not dataclasses.replace(sol, uhat=sol.uhat * 1.001 + 1e-3).check(m), k


@pytest.mark.parametrize("k", [1e-13, 1e9])
def test_sparse_lagrangian_lower_is_scale_free(k):
    """The CMDP's Lagrangian lower bound on CSR rows (Howard iteration, minus its residual and its rounding):
    costs times k give the bound times k (the sparse route's own iteration had an improvement threshold of
    1e-12 (1 + |Q|): at costs of order 1e-13 it stopped at the greedy start, a valid but loose bound)."""
    from scipy import sparse

    from rcmdp_lp._reference import _lagrangian_lower

    rng = np.random.default_rng(0)  # an instance where the greedy start is not optimal (seed 2's is)
    S, A = 30, 3
    P = sparse.csr_matrix(rng.dirichlet(np.full(S, 0.3), size=S * A))
    L = rng.uniform(0, 1, (S, A))
    m = RCMDP(transitions=P, costs=L, constraint_costs=np.zeros((S, A)), budget=0.0, gamma=0.95,
              initial=rng.dirichlet(np.ones(S)))
    base = _lagrangian_lower(m, 0.0)
    scaled = _lagrangian_lower(m.replace(costs=L * k), 0.0)
    assert abs(scaled / k - base) <= 1e-9 * abs(base), (k, scaled / k, base)
    assert m.is_sparse


def test_epigraph_solve_is_scale_free():
    """The epigraph solver in other units of either cost ends at the same policy value, to its bisection
    tolerance (docs review and the audit after it: with kappa = 1 and the stopping floor max(1, |b|), the
    quick Garnet model with costs times 1e-9 ended 2.2% higher, 5.7877 against 5.6631)."""
    from rcmdp_lp._epigraph import epigraph_solve
    from rcmdp_pg.study import study_data
    from rcmdp_pg.study.config import default_config

    m0 = study_data(default_config("garnet", quick=True))[2]
    base = epigraph_solve(m0, rng=0)
    assert base.status == "converged" and base.feasible
    for k, kd in ((1e-9, 1.0), (1e6, 1e-9), (1.0, 1e7)):
        m = m0.replace(costs=np.asarray(m0.costs) * k, constraint_costs=np.asarray(m0.constraint_costs) * kd,
                       budget=m0.budget * kd)
        s = epigraph_solve(m, rng=0)
        assert s.status == "converged" and s.feasible, (k, kd, s.status)
        # rtol 1e-6 on each bracket: two runs agree to a few of it
        assert abs(s.vhat / k - base.vhat) <= 5e-6 * abs(base.vhat), (k, kd, s.vhat / k, base.vhat)


@pytest.mark.parametrize("k, kd", [(1e-9, 1.0), (1e6, 1.0), (1.0, 1e-9)])
def test_reference_search_is_the_same_in_other_units(k, kd):
    """The branch and bound takes the same steps in any units of either cost: the same number of boxes and
    the bracket times k (the multipliers' floor and cap were 1e-6 (1 + |v0|) and 1e8 (1 + |v0|), and the
    disagreement cut's "agree" test had an absolute floor: with costs times 1e-9, 631 boxes against 391)."""
    base = instance(1)
    m = base.replace(costs=np.asarray(base.costs) * k, constraint_costs=np.asarray(base.constraint_costs) * kd,
                     budget=base.budget * kd)
    # the heuristics start on wall time (after min(3 s, 5% of the limit)): off, so that a loaded machine
    # cannot change the box count
    a = reference_optimum(base, time_limit=30, tol=1e-4, epigraph=False, polish=False)
    b = reference_optimum(m, time_limit=30, tol=1e-4 * k, epigraph=False, polish=False)
    assert a.status == b.status == "optimal" and a.boxes == b.boxes, (a.boxes, b.boxes)
    for x, y in ((a.lower, b.lower / k), (a.upper, b.upper / k)):
        assert abs(x - y) <= 1e-9 * abs(x), (k, kd, a.lower, a.upper, b.lower / k, b.upper / k)


@pytest.mark.parametrize("k, kd", [(2.0 ** 40, 1.0), (1.0, 2.0 ** -40), (2.0 ** -30, 2.0 ** 20)])
def test_powers_of_two_take_bit_for_bit_the_same_steps(k, kd):
    """Costs times a power of two are exact in floating point, so unit-free code takes bit-for-bit the same
    steps (re-review: the epigraph solver's retry test compared F_b without kappa, 86 against 179 inner
    iterations; the multiplier search's tolerances had absolute floors, a looser root bound): the epigraph
    solver's iterations, bisection trace and values, and the reference search's boxes and bracket."""
    from rcmdp_lp._epigraph import epigraph_solve
    from rcmdp_pg.study import study_data
    from rcmdp_pg.study.config import default_config

    def scaled(m):
        return m.replace(costs=np.asarray(m.costs) * k, constraint_costs=np.asarray(m.constraint_costs) * kd,
                         budget=m.budget * kd)

    m0 = study_data(default_config("garnet", quick=True))[2]
    a, b = epigraph_solve(m0, rng=0), epigraph_solve(scaled(m0), rng=0)
    assert (a.iterations, len(a.trace)) == (b.iterations, len(b.trace)), (a.iterations, b.iterations)
    assert b.vhat / k == a.vhat and b.lower_bound / k == a.lower_bound and b.uhat / kd == a.uhat
    for seed in (1, 5):
        base = instance(seed)
        # the heuristics start on wall time: off, as above (the epigraph solver's own steps are checked above)
        r0 = reference_optimum(base, time_limit=60, tol=1e-4, epigraph=False, polish=False)
        r1 = reference_optimum(scaled(base), time_limit=60, tol=1e-4 * k, epigraph=False, polish=False)
        assert r0.boxes == r1.boxes and r0.status == r1.status == "optimal", (seed, r0.boxes, r1.boxes)
        assert (r1.lower / k, r1.upper / k, r1.lagrangian_lower / k) == (r0.lower, r0.upper, r0.lagrangian_lower)


@pytest.mark.parametrize("k", [2.0 ** -40, 2.0 ** 30])
def test_reference_default_tol_is_relative(k):
    """``reference_optimum``'s default gap is relative (rcmdp_lp._bnb.default_tol): with costs times 2^-40
    an absolute default of 1e-4 declared the root's bracket "optimal" without a box. Now the scaled model
    takes the same steps as the original, its ``tol`` is the original's times k, and the default is
    1e-5 of the root bracket's larger end (independent route: the root's own bound and incumbent)."""
    from rcmdp_lp._bnb import DEFAULT_RTOL

    base = instance(1)
    m = base.replace(costs=np.asarray(base.costs) * k)
    kw = dict(time_limit=60, epigraph=False, polish=False)  # the heuristics start on wall time: off
    a, b = reference_optimum(base, **kw), reference_optimum(m, **kw)
    assert a.boxes > 1, a  # the instance branches: a default that closed at the root would show here
    assert a.status == b.status == "optimal" and a.boxes == b.boxes, (k, a.boxes, b.boxes, b.status)
    assert b.tol / k == a.tol and (b.lower / k, b.upper / k) == (a.lower, a.upper), (k, a, b)
    root = reference_optimum(base, branch=False, epigraph=False, polish=False)
    assert a.tol >= DEFAULT_RTOL * abs(root.lagrangian_lower) and a.tol <= DEFAULT_RTOL * max(
        abs(root.lagrangian_lower), abs(root.upper_float), 1e-3 * float(np.ptp(base.costs)) / (1 - base.gamma)
    ) * (1 + 1e-12), (a.tol, root.lagrangian_lower, root.upper_float)
    assert a.gap <= a.tol and a.check(base) and b.check(m)


def test_monte_carlo_epigraph_takes_the_same_steps_in_other_constraint_units():
    """The Monte Carlo epigraph compared ``vhat - b`` with ``uhat - d0`` in their own units to choose the
    active term (and near-ties): the constraint times 2^20 changed the path. Both terms are now in cost
    units (``kappa' = max|c| / max|d|``), so the same seed takes the same steps: the same policies, and the
    history's ``uhat`` times 2^20 (independent route: the unscaled run)."""
    from rcmdp_pg import PGConfig, train

    k = 2.0 ** 20
    base = instance(4)
    m = _scaled(base, k)
    kw = dict(variant="robust-constrained", gradient="monte-carlo", iterations=60, rng=3, algorithm="epigraph",
              config=PGConfig(batch_size=16, epigraph_inner=20))
    a, b = train(base, **kw), train(m, **kw)
    assert np.array_equal(a.policy, b.policy), np.max(np.abs(a.policy - b.policy))
    assert np.array_equal(a.history["uhat"] * k, b.history["uhat"]) and np.array_equal(a.history["F"], b.history["F"])


@pytest.mark.parametrize("e", [-1000, -1060, 1000])
def test_dense_gmres_is_the_same_at_the_ends_of_the_float_range(e):
    """Regression (found with an attacker's sparse model, S = 320, costs of order 1e-300): GMRES's 2-norm of
    the residual underflowed to 0 and divided by it (``RuntimeWarning``, an error in this suite), and near
    1e300 it overflows. The data are now scaled by a power of two first: the answer at ``2^e`` times the
    data is the answer at scale 1 times ``2^e``, bit for bit where the result is a normal float."""
    from rcmdp_lp._adversary import dense_krylov

    S = 320
    rng = np.random.default_rng(5)
    P = rng.dirichlet(np.ones(S) * 0.5, size=S)
    M = np.eye(S) - 0.95 * P
    b = rng.random(S)
    one = dense_krylov(M, b, None, 200)
    assert one is not None and np.max(np.abs(M @ one - b)) <= 1e-13, one
    got = dense_krylov(M, np.ldexp(b, e), None, 200)
    assert got is not None
    want = np.ldexp(one, e)
    if e > -1000:  # every entry a normal float: exact
        assert np.array_equal(got, want), np.max(np.abs(got - want))
    else:  # partly subnormal: within the subnormals' spacing
        assert np.max(np.abs(got - want)) <= 2.0 ** -1074 * 4, np.max(np.abs(got - want))
    assert np.array_equal(dense_krylov(M, np.zeros(S), None, 200), np.zeros(S))


def _sparse_gmres_model(S: int = 1200, A: int = 3, k: int = 5, seed: int = 3) -> RCMDP:
    """Random sparse rows (``k`` next states each): above 1,000 states and with a large LU fill, so that
    every sparse solve takes the GMRES route (``sparse_solver_for``)."""
    from scipy import sparse

    rng = np.random.default_rng(seed)
    R = S * A
    cols = rng.integers(0, S, size=(R, k))
    P = sparse.csr_array((rng.dirichlet(np.ones(k), size=R).reshape(-1), (np.repeat(np.arange(R), k), cols.reshape(-1))),
                         shape=(R, S))
    P.sum_duplicates()
    return RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random((S, A)), budget=1e6,
                 gamma=0.95, initial=np.full(S, 1.0 / S), ambiguity=L1Ball(0.1))


@pytest.mark.parametrize("e", [990, -1000, -600, 700])
def test_sparse_gmres_values_scale_bit_for_bit_to_the_ends_of_the_float_range(e):
    """Regression: the sparse GMRES's 2-norms overflowed for constraint costs near 2^990 (``certify`` and
    ``robust_evaluate`` raised "array must not contain infs or NaNs") and underflowed near 2^-1000
    (``robust_evaluate`` returned 0.0 for a value of 1.04e-300). With ``d`` times ``2^e`` the value is
    ``2^e`` times the unscaled one, bit for bit (a power of two is exact), and the certificate still decides."""
    from rcmdp_lp import robust_evaluate
    from rcmdp_lp._adversary import policy_matrix_csr, sparse_solver_for

    m = _sparse_gmres_model()
    pi = np.random.default_rng(1).dirichlet(np.ones(m.A), size=m.S)
    assert sparse_solver_for(policy_matrix_csr(m.transitions, pi)) == "gmres"
    scaled = m.replace(constraint_costs=np.ldexp(np.asarray(m.constraint_costs), e),
                       budget=math.ldexp(float(np.max(m.constraint_costs)), e) / (1 - m.gamma) * 2)
    base = robust_evaluate(m, pi, which="constraint")
    big = robust_evaluate(scaled, pi, which="constraint")
    assert base.value > 1.0 and big.value == math.ldexp(base.value, e), (e, base.value, big.value)
    assert certify(scaled, pi).verdict == "meets"


@pytest.mark.parametrize("k", [2.0**-40, 1.0, 2.0**20, 2.0**30])
def test_mdp_and_robust_mdp_self_checks_are_relative_to_the_costs(k):
    """Regression: MDPSolution.ok() compared the Bellman residual with an absolute 1e-8 and
    RobustMDPSolution.ok() the gap with an absolute 1e-7. With costs of order 1e6-1e9 correct solutions
    failed their own check (gap 7.4e-7 at 1e6, gamma 0.99), and with costs of order 1e-12 a residual 1e5
    times the costs passed it. Both are now relative (max|c|, and max|c| / (1 - gamma) for the gap); powers
    of two give bit-for-bit the same steps, so the verdicts must agree across units."""
    import dataclasses

    from rcmdp_lp import solve_mdp

    rng = np.random.default_rng(0)
    S, A = 30, 4
    m = RCMDP(transitions=rng.dirichlet(np.ones(S), size=(S, A)), costs=k * rng.uniform(0, 1, (S, A)),
              constraint_costs=rng.uniform(0, 1, (S, A)), budget=1.0, gamma=0.99, initial=np.ones(S) / S,
              ambiguity=L1Ball(0.2))
    a, b = solve_mdp(m), solve_robust_mdp(m, certified=False)
    assert a.ok() and b.ok(), (k, a.residual, b.value - b.lower)
    scale = float(np.max(np.abs(m.costs)))
    # a residual, or a gap, of a thousandth of the costs' own scale is not an optimum, in any units
    assert not dataclasses.replace(a, residual=1e-3 * scale).ok()
    assert not dataclasses.replace(b, lower=b.value - 1e-3 * scale / (1 - m.gamma)).ok()


@pytest.mark.parametrize("e", [560, -500])
def test_training_and_the_epigraph_solver_scale_to_the_ends_of_the_float_range(e):
    """Regression: with costs near 2^560 (1e168) train raised OverflowError (d_scale**2 in the multiplier's
    step), the epigraph solver's prox step divided by zero (G . G overflowed), and the gradient norms of the
    history and of check_saddle were inf (numpy's 2-norm squares its entries). Near 2^-300 and 2^300 the
    epigraph solver's value moved by 1e-8. Scaled by a power of two, every run now takes bit for bit the same
    steps: the same policy and the history's gradient norms times the scale."""
    from rcmdp_lp._epigraph import epigraph_solve
    from rcmdp_pg import check_saddle, train

    from test_pg import random_model

    m = random_model(0)
    k = 2.0**e
    mk = m.replace(costs=m.costs * k, constraint_costs=m.constraint_costs * k, budget=m.budget * k)
    base, scaled = epigraph_solve(m, rng=0), epigraph_solve(mk, rng=0)
    assert scaled.status == base.status and scaled.vhat == base.vhat * k, (scaled.vhat / k, base.vhat)
    assert np.array_equal(scaled.policy, base.policy)
    for alg in ("lagrangian", "epigraph"):
        a = train(m, variant="robust-constrained", algorithm=alg, iterations=50, rng=0)
        b = train(mk, variant="robust-constrained", algorithm=alg, iterations=50, rng=0)
        ga, gb = np.asarray(a.history["grad_norm"]), np.asarray(b.history["grad_norm"])
        assert np.all(np.isfinite(gb)) and np.allclose(gb / k, ga, rtol=1e-12, atol=0.0), (alg, gb[:3] / k, ga[:3])
        assert np.array_equal(a.policy, b.policy), alg
    ra, rb = check_saddle(m, a), check_saddle(mk, b)
    assert ra.ok == rb.ok and math.isfinite(rb.grad_norm), (str(ra), str(rb))


def test_training_sees_the_worst_case_of_small_costs():
    """Regression: train's adversary policy iteration had an absolute floor of 1 in its improvement threshold
    (1e-10 (1 + max|v|)), so with costs of order 1e-12 no kernel row ever improved and the 'robust' values
    of the history were the nominal ones. The first iterate's vhat must be robust_evaluate's."""
    from rcmdp_lp import robust_evaluate
    from rcmdp_pg import train

    from test_pg import random_model

    m = random_model(0)
    m = m.replace(costs=m.costs * 1e-12, constraint_costs=m.constraint_costs * 1e-12, budget=m.budget * 1e-12)
    r = train(m, variant="robust-constrained", algorithm="lagrangian", iterations=1, rng=0)
    pi0 = np.full((m.S, m.A), 1.0 / m.A)  # theta0 = 0
    want = robust_evaluate(m, pi0).value
    nominal = float(m.initial @ np.linalg.solve(np.eye(m.S) - m.gamma * np.einsum("sa,sat->st", pi0, m.transitions),
                                                (pi0 * m.costs).sum(axis=1)))
    assert abs(want - nominal) > 1e-3 * abs(want)  # the set matters here
    assert abs(r.history["vhat"][0] - want) <= 1e-9 * abs(want), (r.history["vhat"][0], want, nominal)


@pytest.mark.parametrize("e", [600, -600])
def test_the_multiplier_step_and_the_monte_carlo_tie_weight_in_any_units(e):
    """Regression (helper-73): the multiplier's step (1 - gamma) C0 / D**2 was 0 with constraint costs near 2^600
    (lam stayed 0 and the policy broke the budget) and inf near 2^-600 (theta became non-finite); the Monte
    Carlo epigraph's tie weight squared its differences (NaN near 2^600, 0.5 near 2^-600). With the plain
    gradient direction (the natural direction's weights depend on the units: docs/policy_gradient.md) the
    scaled runs take bit for bit the same steps."""
    from rcmdp_pg import PGConfig, train

    from test_pg import random_model

    m = random_model(0)
    k = 2.0**e
    md = m.replace(constraint_costs=m.constraint_costs * k, budget=m.budget * k)
    kw = dict(variant="robust-constrained", algorithm="lagrangian", iterations=60, rng=0,
              config=PGConfig(direction="gradient"))
    a, b = train(m, **kw), train(md, **kw)
    assert np.array_equal(a.policy, b.policy) and b.lam * k == a.lam, (a.lam, b.lam * k)
    mc = dict(variant="robust-constrained", gradient="monte-carlo", algorithm="epigraph", iterations=15, rng=0)
    a, b = train(m, **mc), train(m.replace(costs=m.costs * k), **mc)
    assert np.array_equal(np.asarray(b.history["vhat"]) / k, np.asarray(a.history["vhat"]))
    assert np.all(np.isfinite(b.history["grad_norm"]))


def _scenario_instance() -> RCMDP:
    """Two states, two actions, four kernels, gamma 0.9, a budget inside the achievable range."""
    from rcmdp_lp import ScenarioSet, robust_evaluate, solve_mdp

    rng = np.random.default_rng(1)
    S, A = 2, 2
    P = rng.dirichlet(np.ones(S), size=(S, A))
    c, d, p0 = rng.uniform(0, 1, (S, A)), rng.uniform(0, 1, (S, A)), rng.dirichlet(np.ones(S))
    rng.uniform(0.05, 0.5)
    amb = ScenarioSet(np.stack([P] + [rng.dirichlet(np.ones(S), size=(S, A)) for _ in range(3)]))
    m = RCMDP(transitions=P, costs=c, constraint_costs=d, budget=1.0, gamma=0.9, initial=p0, ambiguity=amb)
    umin = solve_mdp(m, which="constraint").value
    uc = robust_evaluate(m, solve_mdp(m).policy, which="constraint").value
    lo, hi = min(umin, uc), max(umin, uc)
    return m.replace(budget=lo + float(rng.uniform(0.2, 0.8)) * (hi - lo))


@pytest.mark.parametrize("e", [-40, 40])
def test_scenario_search_depends_on_no_ratio_of_units(e):
    """Review defect: the scenario search's multiplier range had an absolute "+ 1.0" (units of c per d): with c
    times 2^-40 it took 109 boxes against 21 and a looser bracket. Now c x k and d, d0 x 1/k take the steps of
    the model itself, bit for bit, and the bracket scales by k."""
    m = _scenario_instance()
    kw = dict(time_limit=60, epigraph=False, polish=False, exact_worker=False)  # no wall-clock heuristics
    base = reference_optimum(m, **kw)
    k = 2.0**e
    for mk, kc in ((m.replace(costs=m.costs * k), k),
                   (m.replace(constraint_costs=m.constraint_costs / k, budget=m.budget / k), 1.0)):
        ref = reference_optimum(mk, **kw)
        assert (ref.status, ref.boxes) == (base.status, base.boxes), (e, ref, base)
        assert (ref.lower / kc, ref.upper / kc, ref.tol / kc) == (base.lower, base.upper, base.tol), (e, ref, base)


@pytest.mark.parametrize("method", ["auto", "pi", "lp"])
def test_a_multiplier_beyond_the_float_range_is_a_solver_error(method):
    """Review defect: with d and d0 times 2^-1030 the multiplier (0.2 x 2^1030) is not a float, and solve_cmdp
    raised a raw OverflowError (Fraction(inf)); at 2^-1020 every route returns the model's own answer."""
    from rcmdp_lp import SolverError, solve_cmdp

    P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.0, 1.0]]])
    base = RCMDP(transitions=P, costs=[[1.0, 2.0], [0.0, 0.5]], constraint_costs=[0.0, 1.0], budget=5.0, gamma=0.9,
                 initial=[1.0, 0.0])
    r0 = solve_cmdp(base, method=method)
    k = 2.0**-1020
    r = solve_cmdp(base.replace(constraint_costs=np.asarray(base.constraint_costs) * k, budget=5.0 * k),
                   method=method)
    assert r.value == pytest.approx(r0.value, rel=1e-12) and r.ok() and r0.ok(), (r, r0)
    k = 2.0**-1030
    with pytest.raises(SolverError, match="multiplier is not a finite float"):
        solve_cmdp(base.replace(constraint_costs=np.asarray(base.constraint_costs) * k, budget=5.0 * k),
                   method=method)
