"""Reference optima: solve_mdp, solve_cmdp, solve_robust_mdp and the Lagrangian bounds (issue 4, items 1-4, 7).

Each solver is compared against an independent route: scipy's HiGHS LPs
(written here from the textbook formulations), brute-force enumeration of
deterministic policies, and a robust evaluator written in this file on top
of the numpy greedy (``rcmdp_lp._worst_fast``), which shares no code with
``rcmdp_lp._mdp``.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from rcmdp_lp import (
    RCMDP,
    L1Ball,
    LInfBall,
    best_lagrangian_bound,
    evaluate,
    lagrangian_bound,
    solve_cmdp,
    solve_mdp,
    solve_robust_mdp,
)
from rcmdp_lp._worst_fast import l1_worst, linf_worst


# ---------------------------------------------------------------------------
# instances and independent routes
# ---------------------------------------------------------------------------
def random_model(rng: np.random.Generator, S: int, A: int, *, radius: float = 0.0, gamma: float = 0.9,
                 budget: float = 0.0, sparse: bool = False, linf: bool = False) -> RCMDP:
    P = rng.dirichlet(np.full(S, 0.5), size=(S, A))
    if sparse:
        mask = rng.random((S, A, S)) < 0.5
        mask[..., 0] = True
        P = np.where(mask, P, 0.0)
        P /= P.sum(axis=2, keepdims=True)
    amb = LInfBall(radius) if linf else L1Ball(radius)
    return RCMDP(transitions=P, costs=rng.uniform(0, 1, (S, A)), constraint_costs=rng.uniform(0, 1, (S, A)),
                 budget=budget, gamma=gamma, initial=rng.dirichlet(np.ones(S)), ambiguity=amb)


@st.composite
def models(draw, max_S: int = 4, max_A: int = 3, robust: bool = False):
    S = draw(st.integers(2, max_S))
    A = draw(st.integers(1, max_A))
    seed = draw(st.integers(0, 2**32 - 1))
    gamma = draw(st.sampled_from([0.5, 0.8, 0.9, 0.95]))
    radius = draw(st.sampled_from([0.0, 0.1, 0.3, 0.8])) if robust else 0.0
    sparse = draw(st.booleans())
    linf = robust and draw(st.booleans())
    return random_model(np.random.default_rng(seed), S, A, radius=radius, gamma=gamma, sparse=sparse, linf=linf)


def deterministic_policies(S: int, A: int):
    for acts in itertools.product(range(A), repeat=S):
        pi = np.zeros((S, A))
        pi[np.arange(S), acts] = 1.0
        yield pi


def ref_robust_value(model: RCMDP, pi: np.ndarray, which: str = "cost") -> float:
    """Robust value by robust value iteration with the numpy greedy, to 1e-12 (independent of _mdp)."""
    S, A = model.S, model.A
    c = model.stage_costs(which)
    P = model.transitions.reshape(S * A, S)
    psi = np.broadcast_to(model.radius, (S, A)).reshape(-1)
    worst = linf_worst if isinstance(model.ambiguity, LInfBall) else l1_worst
    v = np.zeros(S)
    g = model.gamma
    for _ in range(100_000):
        K = worst(P, v, psi, model.ambiguity.support_only)
        Tv = (pi * (c + g * (K @ v).reshape(S, A))).sum(axis=1)
        if np.max(np.abs(Tv - v)) <= 1e-13 * (1 - g):
            return float(model.initial @ Tv)
        v = Tv
    raise AssertionError("reference robust VI did not converge")


def highs_mdp(model: RCMDP, which: str = "cost") -> float:
    """Primal LP of the nominal MDP: max sum_s v_s s.t. v_s <= c(s,a) + gamma P[s,a] . v (HiGHS)."""
    S, A = model.S, model.A
    c = model.stage_costs(which)
    A_ub = np.repeat(np.eye(S), A, axis=0) - model.gamma * model.transitions.reshape(S * A, S)
    res = linprog(-np.ones(S), A_ub=A_ub, b_ub=c.reshape(-1), bounds=[(None, None)] * S, method="highs")
    assert res.status == 0, res.message
    return float(model.initial @ res.x)


def highs_cmdp(model: RCMDP):
    """Occupancy LP written independently (dense, einsum) and solved by HiGHS: (status, value, lam)."""
    S, A = model.S, model.A
    # flow[s', (s,a)] = 1[s == s'] - gamma P[s, a, s']
    flow = np.einsum("ts,a->tsa", np.eye(S), np.ones(A)) - model.gamma * np.einsum("sat->tsa", model.transitions)
    res = linprog(model.costs.reshape(-1), A_ub=model.constraint_costs.reshape(1, -1), b_ub=[model.budget],
                  A_eq=flow.reshape(S, S * A), b_eq=model.initial, bounds=(0, None), method="highs")
    if res.status == 2:
        return "infeasible", np.inf, np.nan
    assert res.status == 0, res.message
    return "optimal", float(res.fun), float(-res.ineqlin.marginals[0])


def with_budget(model: RCMDP, frac: float) -> RCMDP:
    """Budget between the nominal minimum of d (frac=0) and d of the cost-optimal policy (frac=1)."""
    lo = solve_mdp(model, which="constraint").value
    hi = evaluate(model, solve_mdp(model).policy, which="constraint").value
    return model.replace(budget=lo + frac * (hi - lo))


# ---------------------------------------------------------------------------
# 1. nominal MDP
# ---------------------------------------------------------------------------
@given(models(max_S=6, max_A=4), st.sampled_from(["cost", "constraint"]))
def test_solve_mdp_matches_highs_lp(model, which):
    r = solve_mdp(model, which=which)
    lp = highs_mdp(model, which)
    assert abs(r.value - lp) <= 1e-7 * (1 + abs(lp)), (model.to_dict(), r.value, lp)
    # the policy attains it (exact evaluation) and is deterministic
    assert abs(evaluate(model, r.policy, which=which).value - r.value) <= 1e-9 * (1 + abs(lp))
    assert np.all((r.policy == 0) | (r.policy == 1)), r.policy
    assert r.ok(1e-9) and r.status == "optimal" and r.method == "howard-pi"


def test_solve_mdp_matches_brute_force():
    rng = np.random.default_rng(3)
    m = random_model(rng, 4, 3, gamma=0.95)
    best = min(evaluate(m, pi).value for pi in deterministic_policies(4, 3))
    assert abs(solve_mdp(m).value - best) <= 1e-10, best


# ---------------------------------------------------------------------------
# 2. nominal CMDP
# ---------------------------------------------------------------------------
@settings(max_examples=40)
@given(models(max_S=5, max_A=3), st.floats(-0.2, 1.2), st.sampled_from(["lp", "pi", "auto"]))
def test_solve_cmdp_matches_highs(model, frac, method):
    m = with_budget(model, frac)
    r = solve_cmdp(m, method=method)
    st_, val, lam = highs_cmdp(m)
    assert r.status == st_, (m.to_dict(), method, r.status, st_)
    assert r.method.startswith("occupancy-lp/" if method == "lp" else "lagrangian-pi" if method == "pi" else ""), r.method
    if st_ == "infeasible":
        # smallest achievable constraint value = the nominal MDP optimum of d
        dmin = solve_mdp(m, which="constraint").value
        assert abs(r.min_constraint - dmin) <= 1e-7 * (1 + abs(dmin)), (r.min_constraint, dmin)
        assert r.min_constraint > m.budget and np.isinf(r.value) and np.isnan(r.multiplier)
        return
    assert abs(r.value - val) <= 1e-6 * (1 + abs(val)), (m.to_dict(), r.value, val)
    # the recovered policy attains the LP value and meets the budget (nominal, exact evaluation)
    ev = evaluate(m, r.policy)
    assert abs(ev.value - r.value) <= 1e-6 * (1 + abs(val)), (ev.value, r.value)
    assert evaluate(m, r.policy, which="constraint").value <= m.budget + 1e-6
    assert abs(float(m.initial @ r.values) - r.value) <= 1e-6 * (1 + abs(val))
    assert r.multiplier >= 0 and r.flow_residual <= 1e-7 and r.ok()
    # the multiplier is a dual optimum: LP duality makes the Lagrangian bound at it tight
    lb = lagrangian_bound(m, r.multiplier).value
    assert abs(lb - r.value) <= 1e-5 * (1 + abs(val) + r.multiplier), (lb, r.value, r.multiplier, lam)


@settings(max_examples=30)
@given(models(max_S=4, max_A=3), st.floats(0.0, 1.2), st.sampled_from(["lp", "pi"]))
def test_solve_cmdp_vs_deterministic_enumeration(model, frac, method):
    m = with_budget(model, frac)
    r = solve_cmdp(m, method=method)
    feas = [evaluate(m, pi).value for pi in deterministic_policies(m.S, m.A)
            if evaluate(m, pi, which="constraint").value <= m.budget]
    best_det = min(feas) if feas else np.inf
    # randomised policies can only do better...
    assert r.value <= best_det + 1e-7, (m.to_dict(), r.value, best_det)
    # ...and where a deterministic policy is optimal, the LP finds that value
    if np.all((r.policy < 1e-7) | (r.policy > 1 - 1e-7)):
        assert abs(r.value - best_det) <= 1e-6 * (1 + abs(best_det)), (r.value, best_det)
    if frac >= 1.0:  # budget not binding: the unconstrained optimum
        assert abs(r.value - solve_mdp(m).value) <= 1e-6 * (1 + abs(r.value))


@pytest.mark.parametrize("method", ["lp", "pi"])
def test_solve_cmdp_zero_occupancy_state_is_uniform_and_irrelevant(method):
    rng = np.random.default_rng(5)
    S, A = 4, 3
    P = rng.dirichlet(np.ones(S - 1), size=(S, A))
    P = np.concatenate([P, np.zeros((S, A, 1))], axis=2)  # state 3 is never entered
    m = RCMDP(transitions=P, costs=rng.uniform(0, 1, (S, A)), constraint_costs=rng.uniform(0, 1, (S, A)),
              budget=0.0, gamma=0.9, initial=[0.5, 0.5, 0.0, 0.0])
    m = with_budget(m, 0.5)
    r = solve_cmdp(m, method=method)
    assert r.status == "optimal"
    if method == "lp":  # the LP's policy is uniform there; the Lagrangian route keeps its first policy's action
        assert np.allclose(r.policy[3], 1.0 / A), r.policy[3]
    else:
        assert np.isin(r.policy[3], (0.0, 1.0)).all(), r.policy[3]
    assert r.occupancy[3].sum() <= 1e-9
    for a in range(A):  # any action there: same value and constraint
        pi = r.policy.copy()
        pi[3] = np.eye(A)[a]
        assert abs(evaluate(m, pi).value - r.value) <= 1e-7, a
        assert abs(evaluate(m, pi, which="constraint").value - r.constraint_value) <= 1e-7, a


@pytest.mark.parametrize("method", ["auto", "lp", "pi"])
def test_solve_cmdp_known_example(method):
    P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.0, 1.0]]])
    m = RCMDP(transitions=P, costs=[[1.0, 2.0], [0.0, 0.5]], constraint_costs=[0.0, 1.0],
              budget=5.0, gamma=0.9, initial=[1.0, 0.0])
    r = solve_cmdp(m, method=method)
    assert r.ok() and r.method.startswith("occupancy-lp/" if method == "lp" else "lagrangian-pi"), r.method
    # the optimum randomises in state 0: (0.984127, 0.015873) = (62/63, 1/63), value 7.579365... = 955/126
    assert abs(r.value - 955 / 126) <= 1e-7 and abs(r.policy[0, 1] - 1 / 63) <= 1e-7, (r.value, r.policy)
    assert abs(r.constraint_value - 5.0) <= 1e-7 and abs(r.multiplier - 25 / 126) <= 1e-6


# ---------------------------------------------------------------------------
# 3. robust MDP
# ---------------------------------------------------------------------------
@given(models(max_S=5, max_A=3), st.sampled_from(["cost", "constraint"]))
def test_robust_mdp_at_radius_zero_is_the_mdp(model, which):
    r = solve_robust_mdp(model, which=which, certified=False)
    n = solve_mdp(model, which=which)
    assert abs(r.value - n.value) <= 1e-9 * (1 + abs(n.value)), (model.to_dict(), r.value, n.value)
    assert r.certificate is None and r.ok()


@settings(max_examples=8)
@given(models(max_S=3, max_A=3, robust=True), st.sampled_from(["cost", "constraint"]))
def test_robust_mdp_matches_enumeration(model, which):
    r = solve_robust_mdp(model, which=which, certified=False)
    vals = [ref_robust_value(model, pi, which) for pi in deterministic_policies(model.S, model.A)]
    best = min(vals)
    assert abs(r.value - best) <= 1e-8 * (1 + abs(best)), (model.to_dict(), r.value, best)
    assert r.lower <= best + 1e-9 and r.residual <= 1e-8, (r.lower, r.residual)
    # randomised policies are no better (s,a-rectangular: a deterministic optimum exists)
    rng = np.random.default_rng(0)
    for _ in range(3):
        pi = rng.dirichlet(np.ones(model.A), size=model.S)
        assert ref_robust_value(model, pi, which) >= r.value - 1e-8


def test_robust_mdp_certificate_brackets_value():
    m = random_model(np.random.default_rng(7), 5, 3, radius=0.3, budget=10.0)
    r = solve_robust_mdp(m)
    assert r.certificate is not None, "certificate module missing"
    from rcmdp_lp._verify import verify

    assert float(r.certificate.lower) - 1e-12 <= r.value <= float(r.certificate.upper) + 1e-12
    assert r.certificate.which == "cost" and verify(m, r.certificate)
    assert np.array_equal(r.certificate.policy, r.policy)


# ---------------------------------------------------------------------------
# 4. Lagrangian bounds
# ---------------------------------------------------------------------------
@settings(max_examples=20)
@given(models(max_S=3, max_A=3, robust=True), st.integers(0, 2**32 - 1), st.floats(0.0, 1.0),
       st.floats(0.0, 20.0))
def test_lagrangian_bound_below_every_feasible_policy(model, seed, slack, lam):
    rng = np.random.default_rng(seed)
    pi = rng.dirichlet(np.full(model.A, 0.7), size=model.S)
    u = ref_robust_value(model, pi, "constraint")
    m = model.replace(budget=u + slack * 0.1)  # pi is feasible by construction
    v = ref_robust_value(m, pi, "cost")
    lb = lagrangian_bound(m, lam)
    assert lb.value <= v + 1e-9, (m.to_dict(), pi.tolist(), lam, lb.value, v)
    best = best_lagrangian_bound(m, grid=9, refine=10)
    assert best.value <= v + 1e-9, (m.to_dict(), pi.tolist(), best.value, best.lam, v)
    assert best.status == "optimal" and best.value >= lagrangian_bound(m, 0.0).value - 1e-12


def test_lagrangian_bound_fields_and_shared_kernel_identity():
    m = with_budget(random_model(np.random.default_rng(11), 4, 2, radius=0.2), 0.4)
    lb = lagrangian_bound(m, 0.7)
    # LB = v_K(c) + lam (v_K(d) - d0) under the shared kernel, up to the deflation (residual ~ 1e-14)
    assert abs(lb.cost_value + 0.7 * (lb.constraint_value - m.budget) - lb.value) <= 1e-9
    assert 0 <= float(m.initial @ lb.values) - lb.value <= 1e-10 and lb.lam == 0.7  # the rounding allowance
    assert lb.trace == ((0.7, lb.value),) and lb.evaluations == 1


@given(models(max_S=4, max_A=3), st.floats(0.05, 0.95))
def test_best_lagrangian_bound_is_tight_at_radius_zero(model, frac):
    m = with_budget(model, frac)
    r = solve_cmdp(m)
    b = best_lagrangian_bound(m)
    # LP duality: max_lam LB(lam) equals the CMDP optimum
    assert b.value <= r.value + 1e-6 * (1 + abs(r.value)), (b.value, r.value)
    assert b.value >= r.value - 1e-5 * (1 + abs(r.value)), (m.to_dict(), b.value, b.lam, r.value, r.multiplier)
    assert all(lb <= b.value for _, lb in b.trace)


def test_best_lagrangian_bound_infeasible():
    m = random_model(np.random.default_rng(2), 3, 2, radius=0.2)
    umin = solve_robust_mdp(m, which="constraint", certified=False).value
    b = best_lagrangian_bound(m.replace(budget=umin - 0.01))
    assert b.status == "infeasible" and b.value == np.inf and b.lam == np.inf
    assert abs(b.constraint_value - umin) <= 1e-12


# ---------------------------------------------------------------------------
# input validation
# ---------------------------------------------------------------------------
def test_errors():
    m = random_model(np.random.default_rng(0), 2, 2)
    with pytest.raises(ValueError, match="`model` must be an RCMDP, got dict"):
        solve_mdp({})
    with pytest.raises(ValueError, match="`model` must be an RCMDP"):
        solve_cmdp(None)
    with pytest.raises(ValueError, match="`method` must be one of 'auto', 'lp', 'pi', got 'simplex'"):
        solve_cmdp(m, method="simplex")
    with pytest.raises(ValueError, match="`which` must be one of 'cost', 'constraint', got 'reward'"):
        solve_mdp(m, which="reward")
    with pytest.raises(ValueError, match="`which` must be one of"):
        solve_robust_mdp(m, which="x")
    with pytest.raises(ValueError, match="`certified` must be a bool"):
        solve_robust_mdp(m, certified="yes")
    with pytest.raises(ValueError, match=r"`lam` is -1.0, expected >= 0"):
        lagrangian_bound(m, -1.0)
    with pytest.raises(ValueError, match=r"`lam` is nan, expected a finite number"):
        lagrangian_bound(m, float("nan"))
    with pytest.raises(ValueError, match="`grid` must be an integer >= 3, got 2"):
        best_lagrangian_bound(m, grid=2)
    with pytest.raises(ValueError, match="`lam_max` is 0.0, expected > 0"):
        best_lagrangian_bound(m, lam_max=0.0)
    with pytest.raises(ValueError, match="`refine` must be an integer >= 0"):
        best_lagrangian_bound(m, refine=-1)
