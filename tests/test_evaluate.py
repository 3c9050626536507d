"""Nominal and robust policy evaluation: pi vs vi vs lp, fixed point, bounds, hand-computed answers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import rcmdp_lp as r
from strategies import model_and_policy, rcmdps, policies

AGREE = 1e-7  # pi vs vi vs lp, relative to the scale of the values


def scale(m):
    return 1.0 + np.abs(m.costs).max() / (1.0 - m.gamma) + np.abs(m.constraint_costs).max() / (1.0 - m.gamma)


@settings(max_examples=40)
@given(model_and_policy(max_S=5, max_A=3), st.sampled_from(["cost", "constraint"]))
def test_pi_vi_lp_agree_and_fixed_point(mp, which):
    m, pi = mp
    res = {meth: r.robust_evaluate(m, pi, which=which, method=meth) for meth in ("pi", "vi", "lp")}
    sc = scale(m)
    info = f"model={m.to_dict()} pi={pi.tolist()}"
    for meth, rr in res.items():
        assert rr.method == meth and rr.which == which
        assert rr.values.shape == (m.S,) and rr.kernel.shape == (m.S, m.A, m.S)
        assert rr.value == pytest.approx(float(m.initial @ rr.values), abs=1e-12 * sc)
        # the kernel lies in its set
        tol = 1e-12 if meth != "lp" else 1e-7
        assert m.ambiguity.contains(rr.kernel, m.transitions, tol=tol).all(), f"{meth} kernel outside; {info}"
    assert np.max(np.abs(res["pi"].values - res["vi"].values)) <= AGREE * sc, info
    assert np.max(np.abs(res["pi"].values - res["lp"].values)) <= AGREE * sc, info
    # pi is exact: a fixed point of T^pi up to rounding; vi to its tolerance
    assert res["pi"].residual <= 1e-11 * sc, f"pi residual {res['pi'].residual}; {info}"
    assert res["vi"].residual <= 1e-9 * sc
    # an independent fixed-point check: T^pi v computed from worst_case directly
    v = res["pi"].values
    _, wv = r.worst_case(m.transitions, v, m.ambiguity)
    Tv = (pi * (m.stage_costs(which) + m.gamma * wv)).sum(axis=1)
    assert np.max(np.abs(Tv - v)) <= 1e-11 * sc, info
    # robust >= nominal; the kernel's own linear value equals the robust value
    nom = r.evaluate(m, pi, which=which)
    assert np.all(v >= nom.values - 1e-10 * sc), info
    under_k = r.evaluate(m, pi, which=which, transitions=res["pi"].kernel)
    np.testing.assert_allclose(under_k.values, v, rtol=0, atol=1e-10 * sc)


@settings(max_examples=25)
@given(rcmdps(max_S=4, max_A=2, radius=0.0), st.data())
def test_radius_zero_equals_nominal(m, data):
    pi = data.draw(policies(m.S, m.A))
    for meth in ("pi", "vi"):
        rr = r.robust_evaluate(m, pi, method=meth)
        nom = r.evaluate(m, pi)
        np.testing.assert_allclose(rr.values, nom.values, rtol=0, atol=1e-9 * scale(m))


@settings(max_examples=25)
@given(model_and_policy(max_S=4, max_A=2), st.floats(0.0, 1.0))
def test_robust_value_monotone_in_radius(mp, t):
    m, pi = mp
    amb = m.ambiguity
    kw = {"support_only": amb.support_only}
    smaller = (r.WeightedL1Ball(amb.radius * t, amb.weights, **kw) if isinstance(amb, r.WeightedL1Ball)
               else type(amb)(amb.radius * t, **kw))
    v_small = r.robust_evaluate(m.replace(ambiguity=smaller), pi).values
    v_big = r.robust_evaluate(m, pi).values
    assert np.all(v_big >= v_small - 1e-10 * scale(m)), (v_small, v_big)


def test_hand_computed_two_state_chain():
    # state 0 stays (cost 0), state 1 is absorbing with cost 1; radius 0.5 moves 0.25 of state 0's row to state 1:
    # v1 = 1/(1-g) = 2, v0 = g (0.75 v0 + 0.25 v1) -> v0 = 0.25 / 0.625 = 0.4 at g = 0.5.
    P = np.array([[[1.0, 0.0]], [[0.0, 1.0]]])
    m = r.RCMDP(transitions=P, costs=[[0.0], [1.0]], constraint_costs=[1.0, 0.0], budget=0.0, gamma=0.5,
                initial=[1.0, 0.0], ambiguity=r.L1Ball(0.5))
    for meth in ("pi", "vi", "lp"):
        rr = r.robust_evaluate(m, [[1.0], [1.0]], method=meth)
        np.testing.assert_allclose(rr.values, [0.4, 2.0], atol=1e-8)
        np.testing.assert_allclose(rr.kernel[0, 0], [0.75, 0.25], atol=1e-7)
    # the constraint cost is paid in state 0: the adversary keeps mass there (u0 = 1/(1-g) = 2) and moves
    # 0.25 of state 1's row to state 0: u1 = g (0.25 u0 + 0.75 u1) -> u1 = 0.25 / 0.625 = 0.4
    rc = r.robust_evaluate(m, [[1.0], [1.0]], which="constraint")
    np.testing.assert_allclose(rc.values, [2.0, 0.4], atol=1e-12)
    assert r.evaluate(m, [[1.0], [1.0]]).value == 0.0


def test_gamma_zero_and_single_state():
    m = r.RCMDP(transitions=np.ones((1, 2, 1)), costs=[[3.0, 1.0]], constraint_costs=[2.0], budget=1.0, gamma=0.0,
                initial=[1.0], ambiguity=r.L1Ball(1.0))
    rr = r.robust_evaluate(m, [[0.5, 0.5]], method="vi")
    assert rr.value == 2.0 and rr.iterations >= 1


def test_evaluate_errors():
    m = r.RCMDP(transitions=np.full((2, 1, 2), 0.5), costs=np.zeros((2, 1)), constraint_costs=[0.0, 1.0],
                budget=1.0, gamma=0.9, initial=[1.0, 0.0])
    with pytest.raises(ValueError, match=r"`policy` must have shape \(2, 1\), got shape \(2, 2\)"):
        r.robust_evaluate(m, np.full((2, 2), 0.5))
    with pytest.raises(ValueError, match=r"`policy\[1\]` sums to 0\.5, expected 1 within 1e-09"):
        r.evaluate(m, [[1.0], [0.5]])
    with pytest.raises(ValueError, match=r"`which` must be one of 'cost', 'constraint', got 'reward'"):
        r.robust_evaluate(m, [[1.0], [1.0]], which="reward")
    with pytest.raises(ValueError, match=r"`method` must be one of 'pi', 'vi', 'lp', got 'exact'"):
        r.robust_evaluate(m, [[1.0], [1.0]], method="exact")
    with pytest.raises(ValueError, match=r"`model` must be an RCMDP, got dict"):
        r.evaluate({}, [[1.0], [1.0]])
    with pytest.raises(ValueError, match=r"`max_iter` must be a positive integer, got 0"):
        r.robust_evaluate(m, [[1.0], [1.0]], max_iter=0)
    with pytest.raises(ValueError, match=r"`transitions\[0, 0\]` sums to 0\.9, expected 1 within 1e-09"):
        r.evaluate(m, [[1.0], [1.0]], transitions=[[[0.5, 0.4]], [[0.5, 0.5]]])
    with pytest.raises(r.ConvergenceError, match="did not reach"):
        r.robust_evaluate(m.replace(ambiguity=r.L1Ball(0.3), costs=[[1.0], [0.0]]), [[1.0], [1.0]], method="vi", max_iter=2, tol=1e-14)


def test_result_self_check():
    rng = np.random.default_rng(3)
    S, A = 8, 3
    m = r.RCMDP(transitions=rng.dirichlet(np.ones(S), size=(S, A)), costs=rng.normal(size=(S, A)),
                constraint_costs=rng.random(S), budget=2.0, gamma=0.95, initial=np.ones(S) / S, ambiguity=r.L1Ball(0.4))
    pi = rng.dirichlet(np.ones(A), size=S)
    rr = r.robust_evaluate(m, pi)
    assert rr.ok() and rr.kernel_violation <= 1e-15 and rr.seconds >= 0
    assert rr.iterations >= 1  # the nominal kernel is improved at least once at radius 0.4


def test_lp_route_rejects_non_optimal_status(monkeypatch):
    import cvxpy as cp

    def fake_solve(self, *args, **kwargs):
        self._status = "optimal_inaccurate"
        return None

    monkeypatch.setattr(cp.Problem, "solve", fake_solve)
    m = r.RCMDP(transitions=np.full((2, 1, 2), 0.5), costs=[[1.0], [0.0]], constraint_costs=[0.0, 1.0],
                budget=1.0, gamma=0.9, initial=[1.0, 0.0], ambiguity=r.L1Ball(0.2))
    with pytest.raises(r.SolverError, match=r"Clarabel returned status 'optimal_inaccurate' on the robust evaluation LP"):
        r.robust_evaluate(m, [[1.0], [1.0]], method="lp")
    with pytest.raises(r.SolverError, match=r"status 'optimal_inaccurate' on the worst case of 2 rows"):
        r.worst_case(np.full((2, 2), 0.5), [0.0, 1.0], r.L1Ball(0.1), method="lp")


@pytest.mark.parametrize("scale", [1e-9, 1e-6, 1.0, 1e6])
def test_pi_is_scale_invariant(scale):
    # review finding: an absolute improvement threshold made "pi" stop early on small costs (5-10% error).
    rng = np.random.default_rng(7)
    S, A = 5, 2
    P = rng.dirichlet(np.ones(S), (S, A))
    c = rng.normal(size=(S, A))
    pi = rng.dirichlet(np.ones(A), S)
    m = r.RCMDP(transitions=P, costs=c, constraint_costs=np.zeros(S), budget=0.0, gamma=0.9,
                initial=np.ones(S) / S, ambiguity=r.L1Ball(0.5))
    ref = r.robust_evaluate(m, pi).value
    got = r.robust_evaluate(m.replace(costs=c * scale), pi)
    assert got.value / scale == pytest.approx(ref, rel=1e-12)
    assert got.ok() and got.error_bound <= 1e-12 * abs(got.value)


def test_lp_routes_rescale_extreme_magnitudes():
    # review finding: Clarabel returned 'unbounded' / inaccurate values for values near 1e11 or 1e-9.
    for v in ([1e11, -1e11, 3e10], [1e-9, 0.0, 3e-10]):
        for amb in (r.L1Ball(0.5), r.LInfBall(0.1)):
            fast = float(r.worst_case([0.2, 0.3, 0.5], v, amb)[1])
            lp = float(r.worst_case([0.2, 0.3, 0.5], v, amb, method="lp")[1])
            assert lp == pytest.approx(fast, rel=1e-8), (v, amb)
    m = r.RCMDP(transitions=np.full((2, 1, 2), 0.5), costs=[[3e6], [-1e6]], constraint_costs=[0.0, 1.0],
                budget=1.0, gamma=0.9, initial=[1.0, 0.0], ambiguity=r.L1Ball(0.3))
    assert r.robust_evaluate(m, [[1.0], [1.0]], method="lp").value == pytest.approx(
        r.robust_evaluate(m, [[1.0], [1.0]]).value, rel=1e-8)


def test_ok_of_the_lp_route_uses_the_solvers_tolerance():
    """Regression: ok() was False for every LP-route result (kernel rows feasible to 1e-11, default ktol 1e-12)."""
    rng = np.random.default_rng(0)
    S, A = 6, 3
    m = r.RCMDP(transitions=rng.dirichlet(np.ones(S), size=(S, A)), costs=rng.random((S, A)),
              constraint_costs=rng.random((S, A)), budget=3.0, gamma=0.9, initial=np.full(S, 1 / S),
              ambiguity=r.L1Ball(0.3))
    pi = rng.dirichlet(np.ones(A), size=S)
    lp, exact = r.robust_evaluate(m, pi, method="lp"), r.robust_evaluate(m, pi)
    assert 0.0 < lp.kernel_violation <= 1e-9 and lp.ok(), lp.kernel_violation
    assert abs(lp.value - exact.value) <= 1e-8 * abs(exact.value)
    # the tolerance is the route's: an explicit ktol still applies, and exact routes keep 1e-12
    assert not lp.ok(ktol=1e-13)
    assert exact.ok() and exact.kernel_violation <= 1e-12


def test_error_bound_holds_at_a_horizon_of_a_billion():
    """Regression (gamma-near-1 review): a float residual of 0 gave error_bound 0 while the values were off
    by 37 (1.2e-7 relative) at gamma = 1 - 2^-30, and ok() passed it. Independent route: exact rational
    policy evaluation of the returned worst-case kernel (python-flint), whose values the float ones must
    be within error_bound of (the kernel is the adversary's, so its values are at most vhat; the float
    kernel is the exact greedy one here, checked by the bound on both sides)."""
    from fractions import Fraction

    import flint

    def q(x):
        return flint.fmpq(*Fraction(float(x)).as_integer_ratio())

    from rcmdp_lp import RCMDP, SRectL1Ball, robust_evaluate

    eps = 1e-3
    P = np.zeros((2, 2, 2))
    P[0, 0] = [1 - eps, eps]
    P[1, 0] = [eps, 1 - eps]
    P[0, 1] = P[1, 1] = [0.5, 0.5]
    c = np.array([[0.0, 0.25], [1.0, 0.75]])
    g = 1 - 2.0**-30
    m = RCMDP(transitions=P, costs=c, constraint_costs=c, budget=0.0, gamma=g, initial=[1.0, 0.0],
              ambiguity=SRectL1Ball(0.4))
    pi = np.array([[1.0, 0.0], [0.0, 1.0]])
    r = robust_evaluate(m, pi)
    K = r.kernel
    S = 2
    Ppi = [[sum(q(pi[s, a]) * q(K[s, a, t]) for a in range(2)) for t in range(S)] for s in range(S)]
    sums = [sum(row) for row in Ppi]
    M = flint.fmpq_mat(S, S, [(1 if s == t else 0) - q(g) * Ppi[s][t] / sums[s] for s in range(S) for t in range(S)])
    b = flint.fmpq_mat(S, 1, [sum(q(pi[s, a]) * q(c[s, a]) for a in range(2)) for s in range(S)])
    exact = M.solve(b)
    err = max(abs(float(q(r.values[s]) - exact[s, 0])) for s in range(S))
    assert err <= r.error_bound, (err, r.residual, r.error_bound)
    assert not r.ok() or err <= 1e-9 * float(np.max(np.abs(r.values))), (err, r.error_bound)  # ok() is honest


@pytest.mark.parametrize("S, gamma", [(20, 0.99), (200, 0.95), (30, 1 - 2.0**-30)])
def test_adversary_policy_iteration_does_not_chase_rounding_on_flat_values(S, gamma):
    """Constant costs: the values are flat up to the solve's rounding (a spread of ulps of max|v|), so no
    row can gain more than rounding and the first kernel is final. A threshold scaled by the spread rather
    than by max|v| (tried 2026-12-18 to recover gains at gamma = 1 - 2^-30) chased that noise and raised
    ConvergenceError after 1,000 improvements on every one of these. Independent route: the exact value
    1 / (1 - gamma) of a unit cost."""
    rng = np.random.default_rng(S)
    P = rng.dirichlet(np.ones(S), size=(S, 3))
    ones = np.ones((S, 3))
    m = r.RCMDP(transitions=P, costs=ones, constraint_costs=ones, budget=1.0, gamma=gamma, initial=np.ones(S) / S,
                ambiguity=r.L1Ball(0.3))
    e = r.robust_evaluate(m, rng.dirichlet(np.ones(3), size=S))
    assert e.iterations <= 1 and abs(e.value - 1 / (1 - gamma)) <= e.error_bound, (e.iterations, e.value, e.error_bound)


def test_messages_near_gamma_one_say_what_works():
    """Regression (gamma-near-1 review): value iteration's ConvergenceError and the LP route's SolverError
    near gamma = 1 named no way out (the LP's said "Try another solver" for a bounded, feasible program).
    Both now point to method='pi', which is exact at any gamma < 1."""
    S = 20
    P = np.zeros((S, 2, S))
    for s in range(S):
        P[s, 0, (s + 1) % S] = 1.0
        P[s, 1, s] = 1.0
    rng = np.random.default_rng(1)
    c = np.round(rng.random((S, 2)) * 8) / 8
    k = np.random.default_rng(0).integers(0, 9, size=(S, 2)).astype(float) + 1
    pi = np.floor(k / k.sum(1, keepdims=True) * 16) / 16
    pi[:, -1] = 1 - pi[:, :-1].sum(1)
    p0 = np.zeros(S)
    p0[0] = 1.0
    m = r.RCMDP(transitions=P, costs=c, constraint_costs=c, budget=0.0, gamma=1 - 2.0**-30, initial=p0,
                ambiguity=r.L1Ball(0.1))
    try:  # the solvers' own failure here (measured: Clarabel and HiGHS both, every run on this machine)
        r.robust_evaluate(m, pi, method="lp")
    except r.SolverError as exc:
        assert "method='pi' is exact" in str(exc), str(exc)
    import rcmdp_lp._lp as lp_mod

    def failing(prob, what, accept=("optimal",)):
        raise r.SolverError(f"Clarabel returned status 'infeasible' on {what}")

    with pytest.MonkeyPatch.context() as mp:  # deterministic: whatever the solvers do on another machine
        mp.setattr(lp_mod, "solve_lp", failing)
        with pytest.raises(r.SolverError, match=r"'infeasible'.*\(gamma = 0\.99999.*method='pi' is exact"):
            r.robust_evaluate(m, pi, method="lp")
        with pytest.raises(r.SolverError, match=r"'infeasible' on the robust evaluation LP \(S=20, A=2\)$"):
            r.robust_evaluate(m.replace(gamma=0.9), pi, method="lp")  # far from 1: the message as it was
    with pytest.raises(r.ConvergenceError, match=r"method='pi' is exact and needs no sweeps, or raise max_iter"):
        r.robust_evaluate(m, pi, method="vi", max_iter=50)
    exact = r.robust_evaluate(m, pi)  # the route the messages name works here
    assert np.isfinite(exact.value) and exact.value > 0


@given(rcmdps(max_S=6, max_A=3))
def test_the_robust_mdp_kernel_is_the_adversarys_for_its_values(m):
    """solve_robust_mdp returns the adversary's last kernel (not a fresh worst case against the values: one pass
    over the rows fewer, 0.26 of 2.2 ms at S = 200): its values are v^policy_kernel, the kernel lies in the set,
    and it is worst against the values up to the improvement threshold. Independent routes: the nominal
    evaluation under the returned kernel, the public worst case and the set's own membership check."""
    if m.ambiguity.rectangularity != "sa":
        return
    s = r.solve_robust_mdp(m, certified=False)
    scale = max(float(np.max(np.abs(s.values))), float(np.max(np.abs(m.costs))), 1e-300)
    K = np.asarray(s.kernel)
    v_K = r.evaluate(m, s.policy, transitions=K).values
    assert np.max(np.abs(v_K - s.values)) <= 1e-10 * scale, (m, v_K, s.values)
    viol = m.ambiguity.kernel_violation(K, np.asarray(m.transitions), m.ambiguity.radius_for((m.S, m.A)))
    assert viol <= 1e-12, (m, viol)
    worst = r.robust_evaluate(m, s.policy)
    assert np.max(np.abs(worst.values - s.values)) <= 1e-9 * scale, (m, worst.values, s.values)
    assert worst.ok() and s.ok(), (worst, s)
