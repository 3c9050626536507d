"""Reference routes that do not fail on valid input (issue 9, section 6).

* ``worst_case(method="lp")`` and the weighted ``method="numpy"`` route: rescale, fall back to a second
  solver, and need no solver at all for radius-0 rows;
* ``solve_cmdp``: invariant to the units of the costs, and ``ok()`` re-checks optimality;
* ``robust_evaluate(method="vi")``: a relative tolerance and a stop at the float floor.

Every instance here is this file's own; the literal ones made the previous code raise (or loop, or be off).
"""

from __future__ import annotations

import itertools
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import rcmdp_lp as r
from rcmdp_lp import _lp, _worst_fast
from strategies import prob_rows

LP_RTOL = 1e-7  # Clarabel/HiGHS at 1e-10 tolerances on values scaled to [-1, 1], relative to max|v|
NUMPY_RTOL = 1e-9  # HiGHS' vertex against the exact kernel, relative to max|v|


def _agree(P, v, amb, *, methods=("numpy", "lp")):
    """Every route returns a member of the set with the fast route's value (relative to max|v|)."""
    p_fast, val_fast = r.worst_case(P, v, amb)
    scale = float(np.max(np.abs(v)))
    for method in methods:
        p, val = r.worst_case(P, v, amb, method=method)
        tol = (LP_RTOL if method == "lp" else NUMPY_RTOL) * scale
        err = float(np.max(np.abs(val - val_fast)))
        assert err <= tol, f"{method}: |{val} - {val_fast}| = {err:.3g} > {tol:.3g}; P={P.tolist()} v={v.tolist()} {amb!r}"
        assert np.allclose(val, p @ v, rtol=0, atol=1e-12 * scale + 1e-300)
        assert amb.contains(p, P, tol=1e-7).all(), (method, p.tolist())


# ---------------------------------------------------------------------------
# worst-case rows
# ---------------------------------------------------------------------------
# Made Clarabel stop at "optimal_inaccurate" (a support entry of 7e-10 / 6e-10 with support_only).
V_A = np.array([-0.8886826642338096, 0.24099879084183448, -0.21337256996485748, 1.4573702168304246,
                0.35616388626182793, -0.6809917807293212, 1.123949713273058])
P_A = np.array([
    [7.3621236555285368e-10, 8.5708160939574967e-04, 9.3565717758084554e-01, 1.9257730161824830e-05,
     2.8242708450970538e-05, 4.6800644876338190e-03, 5.8758175147299731e-02],
    [3.9349510339531935e-02, 1.2428866750413238e-07, 2.0362709387748548e-01, 2.7391277495206279e-03,
     6.2929495450221351e-01, 1.2443444756093509e-01, 5.5474168164573842e-04],
])
W_A = np.array([
    [2.4875751911884145, 1.8219779817558084, 0.9342261455807574, 1.184358314912528, 2.0836425785689476,
     1.2000980465737694, 2.157345285409535],
    [0.5019782682154665, 0.8058567687003924, 1.7268415047289254, 1.107067538181967, 1.6475748426726586,
     0.38846353796602695, 1.9694296713250163],
])
V_B = np.array([-0.27296242847418395, 1.350005002810644, -1.0886385230176077, 0.8524836184069596, -2.1934327669385016])
P_B = np.array([1.3999522001544168e-02, 2.9892617242900710e-02, 6.4624261693476067e-10, 3.1374613913135119e-01,
                6.4236172097796129e-01])


def test_lp_route_on_rows_that_made_clarabel_inaccurate():
    _agree(P_A, V_A, r.WeightedL1Ball(0.05, W_A, support_only=True))
    # radius 0: the answer is the nominal row, bit for bit, on every route
    for amb in (r.LInfBall(0.0, support_only=True), r.L1Ball(0.0), r.WeightedL1Ball(0.0, np.ones(5))):
        for method in ("fast", "numpy", "lp"):
            p, val = r.worst_case(P_B, V_B, amb, method=method)
            assert np.array_equal(p, P_B), (method, amb)
            assert val == pytest.approx(float(P_B @ V_B), rel=1e-15, abs=0), (method, amb)


def test_radius_zero_and_constant_values_need_no_solver(monkeypatch):
    import cvxpy as cp

    def no_solver(self, *args, **kwargs):
        raise AssertionError("a solver was called")

    monkeypatch.setattr(cp.Problem, "solve", no_solver)
    monkeypatch.setattr(_worst_fast.optimize, "linprog", no_solver)
    P = np.array([[0.2, 0.3, 0.5], [0.0, 1.0, 0.0]])
    for amb in (r.L1Ball(0.0), r.LInfBall(0.0), r.WeightedL1Ball(0.0, np.full((2, 3), 7.0), support_only=True)):
        for method in ("numpy", "lp"):
            p, val = r.worst_case(P, [1e6, 0.0, 2e6], amb, method=method)
            assert np.array_equal(p, P) and np.array_equal(val, P @ np.array([1e6, 0.0, 2e6])), (method, amb)
    # constant values: every point is a maximiser, and the value is that constant
    p, val = r.worst_case(P, [3.0, 3.0, 3.0], r.WeightedL1Ball(0.5, np.ones(3)), method="lp")
    assert np.array_equal(val, [3.0, 3.0])


def test_radius_zero_multiplier_makes_the_nominal_row_dual_optimal():
    # the weighted numpy route returns (pbar, lam) at radius 0 without an LP; lam must be a dual certificate:
    # g(lam) = pbar.v + sum_i pbar_i max(0, alpha - v_i - lam w_i), alpha = max_j (v_j - lam w_j), equals pbar.v
    rng = np.random.default_rng(11)
    for support_only in (False, True):
        P = rng.dirichlet(np.ones(6), size=20)
        P[P < 0.1] = 0.0
        P /= P.sum(axis=1, keepdims=True)
        v = rng.choice([0.0, 1e6, 2e6], size=6) + rng.normal(size=6)
        W = 10.0 ** rng.uniform(-1, 2, size=(20, 6))
        p, lam = _worst_fast.weighted_l1_worst(P, v, np.zeros(20), W, support_only)
        assert np.array_equal(p, P)
        for row, w, lm in zip(P, W, lam):
            allowed = row > 0 if support_only else np.ones(6, bool)
            alpha = max(Fraction(x) - Fraction(lm) * Fraction(y) for x, y, a in zip(v, w, allowed) if a)
            g = sum(Fraction(q) * (Fraction(x) + max(Fraction(0), alpha - Fraction(x) - Fraction(lm) * Fraction(y)))
                    for q, x, y in zip(row, v, w) if q > 0)
            assert g == sum(Fraction(q) * Fraction(x) for q, x in zip(row, v)), (row, lm)


@st.composite
def million_rows(draw):
    """Tiny weighted-L1 batches: values from {0, 1e6, 2e6} (plus noise), weights spanning 1e-1..1e2."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    S = draw(st.integers(2, 4))
    R = draw(st.integers(1, 3))
    P = draw(prob_rows((R, S)))
    v = rng.choice([0.0, 1e6, 2e6], size=S)
    if draw(st.booleans()):
        v = v + rng.normal(size=S)
    W = 10.0 ** rng.uniform(-1, 2, size=(R, S))
    radius = draw(st.sampled_from([0.0, 0.01, 0.1, 0.5, 1.0, 5.0]))
    return P, v, r.WeightedL1Ball(radius, W, support_only=draw(st.booleans()))


# Each made HiGHS (the weighted numpy route) stop with "Not Set" before the values were rescaled.
MILLION_CASES = [
    (np.array([[0.0509813184195821, 0.8884553912521895, 0.06056329032822846],
               [0.04779274341404069, 0.7456286398721628, 0.2065786167137966]]),
     np.array([0.0, 0.0, 2e6]),
     np.array([[0.9754278461230962, 23.189218369806532, 0.8120532108251917],
               [2.2934731937701525, 0.2524207726387186, 1.6193434141203458]]), 1.0, True),
    (np.array([[0.3173202965978969, 0.0, 0.0530816831071028, 0.6295980202950003]]),
     np.array([0.0, 0.0, 0.0, 2e6]),
     np.array([[83.01301083914454, 3.2860662993464613, 6.9616261609197405, 6.013459354264132]]), 1.0, False),
    (np.array([[1.0, 0.0, 0.0], [0.0, 0.8889135877054981, 0.11108641229450192]]),
     np.array([1e6, 0.0, 1e6]),
     np.array([[0.351664089212243, 78.93299886289823, 73.56946609635813],
               [0.13763103799501775, 52.03917268432087, 0.8857298527425619]]), 0.01, False),
]


@pytest.mark.parametrize("case", range(len(MILLION_CASES)))
def test_weighted_rows_with_values_near_1e6(case):
    P, v, W, radius, support_only = MILLION_CASES[case]
    _agree(P, v, r.WeightedL1Ball(radius, W, support_only=support_only))
    for rad in (0.0, 0.1, 5.0):  # and the same rows at other radii, with and without support_only
        for so in (False, True):
            _agree(P, v, r.WeightedL1Ball(rad, W, support_only=so))


@settings(max_examples=80)
@given(million_rows())
def test_weighted_routes_never_raise_near_1e6(problem):
    _agree(*problem)


@st.composite
def row_batches(draw):
    """Small batches of every set kind, radii including 0 (per row), values of any magnitude and offset."""
    S = draw(st.integers(2, 6))
    R = draw(st.integers(1, 4))
    P = draw(prob_rows((R, S)))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    if draw(st.booleans()):
        # a support entry of 1e-11..1e-8 per row: what made Clarabel stop at "optimal_inaccurate" (8% of such
        # batches before the fallback)
        P = P.copy()
        P[np.arange(R), rng.integers(0, S, size=R)] = 10.0 ** rng.uniform(-11, -8, size=R)
        P /= P.sum(axis=1, keepdims=True)
    v = rng.normal(size=S)
    if draw(st.booleans()):
        v = np.round(v)  # ties
    v = v * draw(st.sampled_from([1e-9, 1.0, 1e6])) + draw(st.sampled_from([0.0, 1e3, -1e7]))
    kind = draw(st.sampled_from(["l1", "linf", "weighted_l1"]))
    radius = draw(st.sampled_from([0.0, 0.05, 0.5, 2.5, "rows"]))
    if radius == "rows":
        radius = rng.choice([0.0, 0.0, 0.1, 0.7], size=R)
    so = draw(st.booleans())
    if kind == "l1":
        return P, v, r.L1Ball(radius, support_only=so)
    if kind == "linf":
        return P, v, r.LInfBall(np.asarray(radius) / 4, support_only=so)
    return P, v, r.WeightedL1Ball(radius, 10.0 ** rng.uniform(-1, 2, size=(R, S)), support_only=so)


@settings(max_examples=80)
@given(row_batches())
def test_reference_routes_agree_with_fast_and_never_raise(problem):
    P, v, amb = problem
    if float(np.max(v) - np.min(v)) <= 1e-9 * float(np.max(np.abs(v))):
        return  # values equal to float precision: nothing to compare beyond rounding
    _agree(P, v, amb)


def test_lp_route_on_batches_with_tiny_support_entries():
    # 60 fixed batches with one entry of 1e-11..1e-8 per row: the old route raised SolverError on about 8% of
    # such batches (25 of 300), on every set kind; now none raises and all agree with the fast route
    for seed in range(60):
        rng = np.random.default_rng(seed)
        S, R = int(rng.integers(2, 7)), int(rng.integers(1, 5))
        P = rng.dirichlet(np.ones(S), size=R)
        P[np.arange(R), rng.integers(0, S, size=R)] = 10.0 ** rng.uniform(-11, -8, size=R)
        P /= P.sum(axis=1, keepdims=True)
        v = rng.normal(size=S)
        kind, so = int(rng.integers(0, 3)), bool(rng.random() < 0.5)
        rad = rng.choice([0.0, 0.05, 0.5], size=R)
        amb = [r.L1Ball(rad, support_only=so), r.LInfBall(rad / 4, support_only=so),
               r.WeightedL1Ball(rad, 10.0 ** rng.uniform(-1, 2, (R, S)), support_only=so)][kind]
        _agree(P, v, amb, methods=("lp",))


def test_fallback_solver_is_used_when_clarabel_is_inaccurate(monkeypatch):
    import cvxpy as cp

    real = cp.Problem.solve

    def clarabel_inaccurate(self, *args, **kwargs):
        out = real(self, *args, **kwargs)
        if kwargs.get("solver") == cp.CLARABEL:
            self._status = "optimal_inaccurate"
        return out

    monkeypatch.setattr(cp.Problem, "solve", clarabel_inaccurate)
    _agree(P_A, V_A, r.WeightedL1Ball(0.05, W_A, support_only=True), methods=("lp",))
    m = r.RCMDP(transitions=np.full((2, 1, 2), 0.5), costs=[[3e6], [-1e6]], constraint_costs=[0.0, 1.0],
                budget=1.0, gamma=0.9, initial=[1.0, 0.0], ambiguity=r.L1Ball(0.3))
    ev = r.robust_evaluate(m, [[1.0], [1.0]], method="lp")
    assert ev.solver == "HiGHS" and ev.stop == "solver"
    assert ev.value == pytest.approx(r.robust_evaluate(m, [[1.0], [1.0]]).value, rel=1e-9)
    sol = r.solve_cmdp(CMDP_KNOWN, method="lp")
    assert sol.method == "occupancy-lp/highs" and sol.ok(), sol
    assert sol.value == pytest.approx(955 / 126, rel=1e-9)


def test_highs_method_chain_in_the_weighted_numpy_route(monkeypatch):
    from scipy import optimize

    real = optimize.linprog
    calls = []

    def dual_simplex_fails(*args, method="highs", **kwargs):
        calls.append(method)
        if method == "highs-ds":
            res = real(*args, method=method, **kwargs)
            res.status, res.message = 4, "simulated failure"
            return res
        return real(*args, method=method, **kwargs)

    monkeypatch.setattr(_worst_fast.optimize, "linprog", dual_simplex_fails)
    P, v, W, radius, so = MILLION_CASES[0]
    amb = r.WeightedL1Ball(radius, W, support_only=so)
    p, val = r.worst_case(P, v, amb, method="numpy")
    assert calls == ["highs-ds", "highs-ipm"]
    assert np.max(np.abs(val - r.worst_case(P, v, amb)[1])) <= NUMPY_RTOL * 2e6


def test_every_solver_failing_raises_solver_error(monkeypatch):
    import cvxpy as cp

    def inaccurate(self, *args, **kwargs):
        self._status = "optimal_inaccurate"

    monkeypatch.setattr(cp.Problem, "solve", inaccurate)
    with pytest.raises(r.SolverError, match=r"Clarabel returned status 'optimal_inaccurate' on the worst case of 1 rows; "
                                            r"then HiGHS returned status 'optimal_inaccurate' .*expected 'optimal'"):
        r.worst_case([0.5, 0.5], [0.0, 1.0], r.L1Ball(0.1), method="lp")
    with pytest.raises(r.SolverError, match=r"HiGHS returned status 'optimal_inaccurate' on the occupancy LP"):
        r.solve_cmdp(CMDP_KNOWN, method="lp")
    # the default route does not need an LP solver: the Lagrangian dual by policy iteration
    assert r.solve_cmdp(CMDP_KNOWN).method == "lagrangian-pi"


# ---------------------------------------------------------------------------
# solve_cmdp
# ---------------------------------------------------------------------------
P_KNOWN = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.0, 1.0]]])
CMDP_KNOWN = r.RCMDP(transitions=P_KNOWN, costs=[[1.0, 2.0], [0.0, 0.5]], constraint_costs=[0.0, 1.0],
                     budget=5.0, gamma=0.9, initial=[1.0, 0.0])


def _one_state_exact(c, d, d0, gamma):
    """Exact optimum of the 1-state CMDP: vertices of {x >= 0, sum x = 1/(1-gamma), d.x <= d0} in rationals."""
    n = 1 / (1 - Fraction(gamma))
    c, d, d0 = [Fraction(x) for x in c], [Fraction(x) for x in d], Fraction(d0)
    cand = [n * c[a] for a in range(len(c)) if n * d[a] <= d0]
    for a, b in itertools.combinations(range(len(c)), 2):
        if d[a] != d[b]:
            t = (d0 / n - d[b]) / (d[a] - d[b])
            if 0 <= t <= 1:
                cand.append(n * (t * c[a] + (1 - t) * c[b]))
    return min(cand)


@pytest.mark.parametrize("c, d, d0", [
    ([1e-6, -3e-7, 2e-7], [2e-7, 9e-7, 5e-7], 1.2e-6),  # was off by 2.5e-4 relative, ok() True
    ([-2.5e-7, 1.5e-7, -1.2e-7], [1e-6, 3e-7, 6e-7], 1.3e-6),  # was off by 7.9e-5 relative
])
def test_one_state_cmdp_with_costs_near_1e6_below_one(c, d, d0):
    m = r.RCMDP(transitions=np.ones((1, 3, 1)), costs=[c], constraint_costs=[d], budget=d0, gamma=0.5, initial=[1.0])
    sol = r.solve_cmdp(m)
    exact = float(_one_state_exact(c, d, d0, 0.5))
    assert sol.status == "optimal" and sol.ok(), sol
    assert sol.value == pytest.approx(exact, rel=1e-9), (sol.value, exact)
    assert sol.policy_value == pytest.approx(exact, rel=1e-9)
    # the Lagrangian bound is computed without the LP: below the exact optimum, and tight (LP duality)
    assert exact - 1e-9 * sol.cost_scale <= sol.lower <= exact + 1e-13 * sol.cost_scale, (sol.lower, exact)
    assert sol.policy_constraint <= d0 * (1 + 1e-9)


def test_ok_checks_optimality_not_only_feasibility(monkeypatch):
    import dataclasses

    from rcmdp_lp import _reference

    rng = np.random.default_rng(5)
    S, A = 6, 3
    m = r.RCMDP(transitions=rng.dirichlet(np.ones(S), (S, A)), costs=rng.normal(size=(S, A)),
                constraint_costs=rng.random((S, A)), budget=0.0, gamma=0.9, initial=np.ones(S) / S)
    m = m.replace(budget=1.3 * r.solve_mdp(m, which="constraint").value)
    good = r.solve_cmdp(m)
    assert good.ok() and good.gap() <= 1e-9 * good.cost_scale, good.gap()
    # the old route's answer on the first 1-state instance below (feasible, 2.5e-4 relative above the optimum)
    m1 = r.RCMDP(transitions=np.ones((1, 3, 1)), costs=[[1e-6, -3e-7, 2e-7]], constraint_costs=[[2e-7, 9e-7, 5e-7]],
                 budget=1.2e-6, gamma=0.5, initial=[1.0])
    sol = r.solve_cmdp(m1, method="lp")
    assert sol.ok()
    old = 1.5003729653054737e-07
    assert not dataclasses.replace(sol, value=old, policy_value=old).ok()
    # a recovered policy 1e-3 away from the occupancy's: the flows are as feasible as before (the old ok() only
    # looked at them), but the policy no longer attains the LP value
    real = _reference._policy_from_occupancy
    monkeypatch.setattr(_reference, "_policy_from_occupancy", lambda x: 0.999 * real(x) + 0.001 / x.shape[1])
    off = r.solve_cmdp(m, method="lp")
    assert off.flow_residual <= 1e-9 and not off.ok()
    assert abs(off.policy_value - off.value) > 1e-7 * off.cost_scale or off.gap() > 1e-7 * off.cost_scale


@st.composite
def scaled_cmdps(draw):
    S = draw(st.integers(1, 4))
    A = draw(st.integers(1, 3))
    P = draw(prob_rows((S, A, S)))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    g = draw(st.sampled_from([0.0, 0.5, 0.9]))
    m = r.RCMDP(transitions=P, costs=rng.normal(size=(S, A)), constraint_costs=rng.random((S, A)), budget=0.0,
                gamma=g, initial=draw(prob_rows((S,))))
    lo = r.solve_mdp(m, which="constraint").value
    hi = float(m.initial @ r.evaluate(m, r.solve_mdp(m).policy, which="constraint").values)
    frac = draw(st.sampled_from([0.0, 0.3, 0.7, 1.2]))
    # at frac 0 (the smallest achievable constraint) or a range of zero width the budget sits on a kink of
    # the value as a function of d0: the multiplier is then an interval, not a number
    unique_mu = frac > 0 and hi - lo > 1e-6 * (1 + abs(lo))
    return m.replace(budget=lo + frac * (hi - lo) + 1e-9 * (hi - lo)), unique_mu


@settings(max_examples=20)
@given(scaled_cmdps(), st.sampled_from([1e-6, 1e6]))
def test_solve_cmdp_is_invariant_to_units(problem, scale):
    m, unique_mu = problem
    ref = r.solve_cmdp(m)
    got = r.solve_cmdp(m.replace(costs=m.costs * scale, constraint_costs=m.constraint_costs * scale,
                                 budget=m.budget * scale))
    assert ref.status == got.status == "optimal" and ref.ok() and got.ok(), (ref, got)
    vs = max(ref.cost_scale, 1e-300)
    assert abs(got.value / scale - ref.value) <= 1e-8 * vs, (got.value / scale, ref.value)
    assert abs(got.constraint_value / scale - ref.constraint_value) <= 1e-8 * ref.constraint_scale
    # the multiplier is a ratio of cost to constraint units: unchanged when both scale together
    if unique_mu:
        assert abs(got.multiplier - ref.multiplier) <= 1e-6 * (1 + ref.multiplier), (got.multiplier, ref.multiplier)
    # the policies may differ only where the optimum is not unique: compare what they achieve, exactly evaluated
    for which, s in (("cost", ref.cost_scale), ("constraint", ref.constraint_scale)):
        a = r.evaluate(m, ref.policy, which=which).value
        b = r.evaluate(m, got.policy, which=which).value
        assert abs(a - b) <= 1e-7 * s, (which, a, b)
    # shifting the stage costs by a constant shifts the value by k / (1 - gamma), nothing else
    k = 1e3 * (1.0 + float(np.max(np.abs(m.costs))))
    sh = r.solve_cmdp(m.replace(costs=m.costs + k))
    assert sh.ok() and abs(sh.value - k / (1 - m.gamma) - ref.value) <= 1e-8 * (sh.cost_scale + vs)


def test_budgets_just_below_the_achievable_minimum():
    # the old route raised SolverError ('infeasible_inaccurate' / 'optimal_inaccurate') on 7 of 30 such budgets
    for seed in range(6):
        rng = np.random.default_rng(seed)
        S, A = 5, 3
        m = r.RCMDP(transitions=rng.dirichlet(np.ones(S), (S, A)), costs=rng.normal(size=(S, A)),
                    constraint_costs=rng.random((S, A)), budget=0.0, gamma=0.9, initial=np.ones(S) / S)
        dmin = r.solve_mdp(m, which="constraint").value
        at = r.solve_cmdp(m.replace(budget=dmin))
        assert at.status == "optimal" and at.ok(), (seed, at)
        below = r.solve_cmdp(m.replace(budget=dmin * (1 - 1e-6)))
        assert below.status == "infeasible" and not below.ok()
        assert below.min_constraint == pytest.approx(dmin, rel=1e-8) and below.min_constraint > below.budget


@pytest.mark.parametrize("method", ["lp", "pi"])
def test_constant_constraint_costs(method):
    m = CMDP_KNOWN.replace(constraint_costs=[0.5, 0.5])  # d.x = 0.5 / (1 - gamma) = 5 for every policy
    for budget, status in ((5.0, "optimal"), (4.999, "infeasible")):
        sol = r.solve_cmdp(m.replace(budget=budget), method=method)
        assert sol.status == status, (budget, sol)
        if status == "optimal":
            assert sol.ok() and sol.multiplier == 0.0
            assert sol.value == pytest.approx(r.solve_mdp(m).value, rel=1e-9)
        else:
            assert sol.min_constraint == pytest.approx(5.0, rel=1e-12)


# ---------------------------------------------------------------------------
# robust value iteration
# ---------------------------------------------------------------------------
CYCLE = np.zeros((3, 1, 3))
CYCLE[0, 0, 1] = CYCLE[1, 0, 2] = CYCLE[2, 0, 0] = 1.0


@pytest.mark.parametrize("tol", [1e-10, 1e-13, 1e-16])
def test_vi_on_a_deterministic_cycle_at_gamma_0999(tol):
    # values near 570: the old absolute threshold 1e-10 (1 - gamma) / gamma = 1e-13 is below their float
    # spacing (1.1e-13), so the old loop ran 10^6 sweeps and raised ConvergenceError
    m = r.RCMDP(transitions=CYCLE, costs=[[0.9225], [0.2541], [0.7382]], constraint_costs=[0.0, 0.0, 0.0],
                budget=0.0, gamma=0.999, initial=[1.0, 0.0, 0.0])
    pi = np.ones((3, 1))
    ev = r.robust_evaluate(m, pi, method="vi", tol=tol)
    exact = r.evaluate(m, pi).values
    assert ev.iterations <= 10 and ev.stop in ("tol", "float-floor"), ev
    assert np.max(np.abs(ev.values - exact)) <= max(tol, 1e-15) * 1000 * np.max(exact), (ev.values, exact)
    assert ev.ok() and ev.residual == pytest.approx(float(np.max(np.abs(ev.values - (m.costs[:, 0] + 0.999 * ev.values[[1, 2, 0]])))), abs=1e-12)


def test_vi_on_a_perturbed_cycle_at_gamma_0999_stops_at_the_float_floor():
    m = r.RCMDP(transitions=CYCLE, costs=[[0.9225], [0.2541], [0.7382]], constraint_costs=[0.0, 0.0, 0.0],
                budget=0.0, gamma=0.999, initial=[1.0, 0.0, 0.0], ambiguity=r.L1Ball(0.05))
    pi = np.ones((3, 1))
    ev = r.robust_evaluate(m, pi, method="vi", tol=1e-16)
    ref = r.robust_evaluate(m, pi)  # adversary policy iteration: exact
    # contraction from the first residual (~1) to 16 ulps of ~575 takes log(1/2e-12)/log(1/0.999) ~ 27,000 sweeps
    assert ev.stop == "float-floor" and ev.iterations <= 30_000, ev.iterations
    assert np.max(np.abs(ev.values - ref.values)) <= ev.error_bound + 1e-12 * np.max(ref.values)
    assert ev.error_bound <= 1e-10 * np.max(ref.values) and ev.ok(), ev.error_bound


def test_vi_with_costs_near_1e6_at_gamma_05():
    # old: 'did not reach tol=1e-10' after every sweep limit (residual stuck at the float spacing of 2e6)
    m = r.RCMDP(transitions=np.array([[[0.5, 0.5]], [[0.25, 0.75]]]), costs=[[1234567.0], [1.7e6]],
                constraint_costs=[0.0, 0.0], budget=0.0, gamma=0.5, initial=[1.0, 0.0], ambiguity=r.L1Ball(0.3))
    pi = np.ones((2, 1))
    ref = r.robust_evaluate(m, pi)
    for tol in (1e-10, 1e-14, 1e-18):
        ev = r.robust_evaluate(m, pi, method="vi", tol=tol)
        assert ev.iterations <= 100, (tol, ev.iterations)
        assert np.max(np.abs(ev.values - ref.values)) <= max(tol, 1e-15) * np.max(ref.values) + ev.error_bound
        assert ev.ok(), ev


@pytest.mark.parametrize("scale", [1e-9, 1e6])
def test_vi_tolerance_is_relative_to_the_values(scale):
    rng = np.random.default_rng(2)
    S, A = 4, 2
    m = r.RCMDP(transitions=rng.dirichlet(np.ones(S), (S, A)), costs=rng.normal(size=(S, A)),
                constraint_costs=np.zeros(S), budget=0.0, gamma=0.9, initial=np.ones(S) / S, ambiguity=r.L1Ball(0.4))
    pi = rng.dirichlet(np.ones(A), S)
    one = r.robust_evaluate(m, pi, method="vi", tol=1e-9)
    big = r.robust_evaluate(m.replace(costs=m.costs * scale), pi, method="vi", tol=1e-9)
    assert big.iterations == pytest.approx(one.iterations, abs=2)
    ref = r.robust_evaluate(m, pi).values
    assert np.max(np.abs(big.values / scale - ref)) <= 1e-9 * np.max(np.abs(ref)), (big.values / scale, ref)
    assert big.ok(rtol=1e-8) and one.ok(rtol=1e-8)


def test_vi_iteration_limit_still_raises():
    m = r.RCMDP(transitions=CYCLE, costs=[[0.9225], [0.2541], [0.7382]], constraint_costs=[0.0, 0.0, 0.0],
                budget=0.0, gamma=0.999, initial=[1.0, 0.0, 0.0], ambiguity=r.L1Ball(0.05))
    with pytest.raises(r.ConvergenceError, match=r"did not reach tol=1e-10 \(relative to max\|v\| = .*\) in 50 sweeps; last residual"):
        r.robust_evaluate(m, np.ones((3, 1)), method="vi", max_iter=50)


# ---------------------------------------------------------------------------
# robust evaluation LP
# ---------------------------------------------------------------------------
def test_lp_evaluation_is_invariant_to_a_cost_offset(monkeypatch):
    # vhat(c + k) = vhat(c) + k / (1 - gamma): the LP is solved on the shifted costs, so an offset of 1e6 no longer
    # swamps a variation of 0.5 (the old route was off by 2e-4 here, 1e-3 of the variation's scale)
    P = np.array([[[0.5, 0.5]], [[0.25, 0.75]]])
    m = r.RCMDP(transitions=P, costs=[[1e6 + 0.3], [1e6 - 0.2]], constraint_costs=[0.0, 0.0], budget=0.0, gamma=0.9,
                initial=[1.0, 0.0], ambiguity=r.L1Ball(0.3))
    pi = np.ones((2, 1))
    lp = r.robust_evaluate(m, pi, method="lp")
    ref = r.robust_evaluate(m, pi)
    variation = 0.25 / (1 - 0.9)  # max |c - mid| / (1 - gamma)
    assert np.max(np.abs(lp.values - ref.values)) <= 1e-7 * variation, lp.values - ref.values
    assert lp.solver in ("Clarabel", "HiGHS") and lp.stop == "solver"
    # constant costs: vhat = c / (1 - gamma) everywhere, whatever the adversary does; no solver is called
    import cvxpy as cp

    def no_solver(self, *args, **kwargs):
        raise AssertionError("a solver was called")

    monkeypatch.setattr(cp.Problem, "solve", no_solver)
    flat = r.robust_evaluate(m.replace(costs=[[2.0], [2.0]]), pi, method="lp")
    assert np.allclose(flat.values, 2.0 / (1 - 0.9), rtol=1e-15, atol=0) and flat.solver == ""


def test_vi_with_zero_costs_or_gamma_zero_stops_after_one_sweep():
    P = np.array([[[0.5, 0.5]], [[0.25, 0.75]]])
    for costs, gamma in (([[0.0], [0.0]], 0.0), ([[0.0], [0.0]], 0.9), ([[1e6], [-3.0]], 0.0)):
        m = r.RCMDP(transitions=P, costs=costs, constraint_costs=[0.0, 0.0], budget=0.0, gamma=gamma,
                    initial=[1.0, 0.0], ambiguity=r.L1Ball(0.3))
        ev = r.robust_evaluate(m, np.ones((2, 1)), method="vi", max_iter=5)
        assert ev.iterations == 1 and ev.stop == "tol" and ev.residual == 0.0, (costs, gamma, ev)
        assert np.array_equal(ev.values, np.asarray(costs, dtype=float)[:, 0]) if gamma == 0 else not ev.values.any()
