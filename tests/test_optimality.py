"""Tests of rcmdp_pg.check_optimality, check_saddle's policy-space test and regression_check (issue 10, items 2, 4, 5).

Independent routes: exact certificates (rcmdp_lp.certify / verify) for every
claimed proof, robust_evaluate for values and finite differences of the
directional derivatives, rcmdp_lp.reference_optimum for the optima.
"""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from rcmdp_lp import RCMDP, L1Ball, certify, reference_optimum, robust_evaluate, verify
from rcmdp_pg import PGConfig, PGResult, check_optimality, check_saddle, regression_check, train
from rcmdp_pg._optimality import reference_bounds
from rcmdp_pg._policy import _softmax
from strategies import binding_instance




def two_state() -> RCMDP:
    P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.1, 0.9]]])
    return RCMDP(transitions=P, costs=[[1.0, 2.0], [3.0, 0.5]], constraint_costs=[[0.0, 1.0], [1.0, 0.0]],
                 budget=3.0, gamma=0.9, initial=[1.0, 0.0], ambiguity=L1Ball(0.2))


#: (seed, S) of binding_instance(seed, S, radius=[0.05, 0.2, 0.4][seed % 3], frac=0.2 + 0.05 seed) whose
#: certified optimum is randomised and on the budget, with a bracket that closes in seconds
OPTIMUM_CASES = [(0, 2), (2, 3), (5, 3), (8, 3)]


def case(seed: int, S: int) -> RCMDP:
    return binding_instance(seed, S=S, radius=[0.05, 0.2, 0.4][seed % 3], frac=0.2 + 0.05 * seed)


def saturated(model: RCMDP, policy: np.ndarray, lam: float = 0.0, scale: float = 60.0) -> PGResult:
    """A PGResult whose softmax logits are saturated at a deterministic policy (``theta = scale * policy``)."""
    theta = scale * np.asarray(policy, dtype=np.float64)
    return PGResult(theta=theta, lam=lam, policy=_softmax(theta), history={}, config=PGConfig(), seed=None,
                    variant="robust-constrained", gradient="exact", status="completed", iterations=0,
                    model_digest=model.digest(), seconds=0.0)


def _lagrangian_config(**kw) -> PGConfig:
    """The Lagrangian method of the issue's table ("defaults-PG"), whatever the package's default algorithm."""
    if "algorithm" in PGConfig.__dataclass_fields__:
        kw["algorithm"] = "lagrangian"
    return PGConfig(**kw)


def vars_of(cfg: PGConfig) -> dict:
    """The fields of a PGConfig (without ``algorithm``), to rebuild it with :func:`_lagrangian_config`."""
    import dataclasses

    return {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.name != "algorithm"}


def deterministic(model: RCMDP):
    for acts in itertools.product(range(model.A), repeat=model.S):
        yield np.eye(model.A)[list(acts)]


def assert_proof(model: RCMDP, rep) -> None:
    """The report's certified improvement is a proof: re-verified exactly, and the values agree in floats."""
    imp = rep.improvement
    assert imp is not None, str(rep)
    assert rep.verify(model), str(rep)
    assert verify(model, imp.certificate, policy=imp.policy) and imp.certificate.verdict == "meets"
    # independent float route: the better policy is feasible and cheaper
    assert robust_evaluate(model, imp.policy, which="constraint").value <= model.budget + 1e-9 * abs(model.budget)
    assert robust_evaluate(model, imp.policy).value < robust_evaluate(model, rep.policy).value - imp.decrease / 2


# ---------------------------------------------------------------------------
# the flags
# ---------------------------------------------------------------------------
def test_saturated_bad_policy_passes_the_logit_test_but_not_the_policy_space_test():
    """The defect of issue 10 on a small instance: the worst feasible deterministic policy with saturated
    logits and lam = 0 has a vanishing logit gradient (the old check passed it); the new one fails it with
    a certified better policy."""
    m = case(2, 3)
    feas = [p for p in deterministic(m) if certify(m, p).verdict == "meets"]
    worst = max(feas, key=lambda p: robust_evaluate(m, p).value)
    res = saturated(m, worst)
    rep = check_saddle(m, res)
    assert rep.grad_norm <= 1e-3 * rep.grad_scale and rep.slackness == 0.0, str(rep)  # the old criteria pass
    assert rep.feasible and not rep.ok, str(rep)
    assert any(f.startswith("not stationary:") for f in rep.failures), rep.failures
    opt = check_optimality(m, res.policy)
    assert not opt.ok and not opt.stationary and opt.decrease > 1e-3, str(opt)
    assert_proof(m, opt)
    assert "certified improvement (proof of non-optimality)" in str(opt)


def test_flags_the_saturated_inventory_policies():
    """Study data (inventory S = 20): the minimum-stock-out policy and "always order the maximum", saturated
    logits and lam = 0, both fail; each check takes a few seconds (measured and printed)."""
    from rcmdp_lp._reference import solve_robust_mdp
    from rcmdp_pg.study import StudyConfig, study_data

    m = study_data(StudyConfig())[2]
    pmin = solve_robust_mdp(m, which="constraint", certified=False).policy
    pmax = np.zeros((m.S, m.A))
    pmax[:, -1] = 1.0
    for name, p, v_expected in (("min stock-out", pmin, 603.95), ("order the maximum", pmax, 686.33)):
        res = saturated(m, p)
        t = time.perf_counter()
        rep = check_optimality(m, res.policy)
        secs = time.perf_counter() - t
        print(f"{name}: check_optimality {secs:.2f} s, decrease {rep.decrease:.3g}")
        assert rep.vhat == pytest.approx(v_expected, abs=0.01) and rep.feasible, str(rep)
        assert not rep.ok and not rep.stationary, str(rep)
        assert_proof(m, rep)
        sad = check_saddle(m, res)
        assert sad.grad_norm <= 1e-3 * sad.grad_scale and not sad.ok, str(sad)


def test_flags_five_iteration_runs():
    """Five iterations of the Lagrangian PG (the paper's method) from the uniform policy."""
    m = case(2, 3)
    for gradient, seed in (("exact", 0), ("monte-carlo", 1), ("monte-carlo", 2)):
        r = train(m, variant="robust-constrained", gradient=gradient, iterations=5, rng=seed, config=_lagrangian_config())
        rep = check_optimality(m, r.policy)
        assert not rep.ok, f"{gradient}:\n{rep}"
        # a 5-iteration run is near the uniform start: it is either infeasible or not stationary
        assert (not rep.feasible) or rep.decrease > 1e-6, str(rep)
        assert not check_saddle(m, r).ok


def test_flags_a_five_iteration_inventory_run():
    from rcmdp_pg.study import StudyConfig, study_data

    cfg = StudyConfig()
    _, _, m, _, budget = study_data(cfg)
    r = train(m, variant="robust-constrained", config=_lagrangian_config(**vars_of(cfg.pg_config(budget.u_hi - budget.u_lo))),
              iterations=5, rng=0)
    t = time.perf_counter()
    rep = check_optimality(m, r.policy)
    secs = time.perf_counter() - t
    assert not rep.ok and rep.decrease > 1e-2, str(rep)
    if rep.feasible:
        assert_proof(m, rep)
    print(f"5-iteration inventory run: check_optimality {secs:.2f} s")


def test_flags_an_infeasible_policy():
    m = case(2, 3)
    infeas = [p for p in deterministic(m) if certify(m, p).verdict == "violates"]
    assert infeas
    for p in infeas:
        rep = check_optimality(m, p)
        assert not rep.ok and not rep.feasible and rep.improvement is None, str(rep)
        assert robust_evaluate(m, p, which="constraint").value > m.budget  # independent route
        assert rep.failures[0].startswith("infeasible (certified): worst-case constraint"), rep.failures
        assert rep.verify(m)


# ---------------------------------------------------------------------------
# passes at certified optima (randomised, on the budget)
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("seed,S", OPTIMUM_CASES)
def test_passes_at_the_certified_optimum(seed, S):
    m = case(seed, S)
    ref = reference_optimum(m, time_limit=30, tol=1e-7)  # stops when closed (about 1 s on a quiet machine)
    assert ref.upper - ref.lower <= 1e-6 * abs(ref.lower), ref
    mixed = (ref.policy > 1e-9) & (ref.policy < 1 - 1e-9)
    assert mixed.any(), ref.policy  # randomised optimum
    rep = check_optimality(m, ref.policy, reference=ref)
    assert rep.ok, str(rep)
    assert rep.feasible and rep.active and rep.multiplier > 0, str(rep)  # on the budget, with a KKT multiplier
    assert rep.decrease <= 1e-6 and rep.gap <= 1e-6, str(rep)
    assert rep.improvement is None
    # the same at the check_saddle level and for regression_check
    out = regression_check(m, ref.policy, ref)
    assert out.ok


def test_passes_at_the_documented_two_state_optimum_with_its_multiplier():
    """Budget 3 on the docstring instance: the optimum randomises in state 0 and mu = 1/8, which the
    Lagrangian c + mu d confirms independently: both actions mixed at state 0 have equal robust Q."""
    m = two_state()
    ref = reference_optimum(m, time_limit=10, tol=1e-8)
    rep = check_optimality(m, ref.policy, reference=ref)
    assert rep.ok and rep.multiplier == pytest.approx(0.125, rel=1e-6), str(rep)
    # independent: KKT for a policy randomised at s0: Q_c(s0, a) + mu Q_d(s0, a) equal for both actions
    ec, ed = robust_evaluate(m, ref.policy), robust_evaluate(m, ref.policy, which="constraint")
    qc = m.costs + m.gamma * ec.kernel @ ec.values
    qd = m.constraint_costs + m.gamma * ed.kernel @ ed.values
    lag = qc[0] + rep.multiplier * qd[0]
    assert abs(lag[0] - lag[1]) <= 1e-8 * np.max(np.abs(lag)), lag


def test_directional_derivatives_agree_with_finite_differences():
    """The first-order test's derivative formula against central differences of robust_evaluate."""
    m = case(5, 3)
    rng = np.random.default_rng(3)
    pi = rng.dirichlet(np.ones(m.A), m.S)
    rep = check_optimality(m, pi, improve=False)
    D = rep.direction
    h = 1e-6
    for which, key in (("cost", "cost"), ("constraint", "constraint")):
        f = lambda x: robust_evaluate(m, pi + x * D, which=which).value  # noqa: E731
        fd = (f(h) - f(-h)) / (2 * h) if np.all(pi - h * np.abs(D) >= 0) else (f(h) - f(0.0)) / h
        assert fd == pytest.approx(rep.predicted[key], rel=1e-5, abs=1e-7), (which, fd, rep.predicted)


# ---------------------------------------------------------------------------
# property: never passes a policy that a certified-feasible mixture improves
# ---------------------------------------------------------------------------
@st.composite
def instances_and_policies(draw):
    S = draw(st.sampled_from([2, 3]))
    A = draw(st.sampled_from([2, 3]))
    seed = draw(st.integers(0, 2**31 - 1))
    m = binding_instance(seed, S=S, A=A, gamma=draw(st.sampled_from([0.8, 0.9])),
                         radius=draw(st.sampled_from([0.05, 0.2, 0.4])), frac=draw(st.floats(0.1, 0.9)))
    kind = draw(st.sampled_from(["interior", "deterministic", "optimum", "near-optimum", "near-optimum"]))
    weight = draw(st.sampled_from([0.003, 0.03, 0.3]))  # of the random policy mixed into the optimum
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    return m, kind, weight, rng


@settings(max_examples=8)
@given(instances_and_policies())
def test_never_passes_a_policy_with_a_certified_improving_mixture(data):
    """Mix the tested policy with the reference optimum, random and deterministic policies; a mixture that is
    certified feasible and certified cheaper by more than twice the check's resolution must make the report
    fail. With a bracket closed to the resolution this is implied by the check's certified search along the
    reference's policy; without one it is asserted for generic interior policies only (the problem is not
    convex: a local test cannot see a better policy far away from a deterministic local optimum)."""
    m, kind, weight, rng = data
    ref = reference_optimum(m, time_limit=3, tol=1e-7)
    if not np.isfinite(ref.upper):
        return  # an infeasible budget: nothing to improve on
    if kind == "interior":
        pi = rng.dirichlet(np.ones(m.A), m.S)
    elif kind == "deterministic":
        pi = np.eye(m.A)[rng.integers(0, m.A, m.S)]
    elif kind == "optimum":
        pi = ref.policy
    else:
        pi = (1 - weight) * ref.policy + weight * rng.dirichlet(np.ones(m.A), m.S)
    rep = check_optimality(m, pi, reference=ref)
    bare = check_optimality(m, pi)  # without the reference: a local test only
    resolution = rep.tolerances["stat_tol"] * rep.scales["V_c"]
    margin = 2 * resolution
    # closed to the check's resolution: a mixture better than pi by 2 resolutions makes the reference's own
    # (certified) policy better than pi by more than one, which the check's search along it must prove
    closed = ref.upper - ref.lower <= resolution
    lower_pi = float(certify(m, pi, which="cost").lower)
    partners = [ref.policy] + [rng.dirichlet(np.ones(m.A), m.S) for _ in range(2)] + [np.eye(m.A)[rng.integers(0, m.A, m.S)]]
    for q in partners:
        for a in (0.05, 0.25, 0.5, 0.75, 1.0):
            mix = (1 - a) * pi + a * q
            if certify(m, mix).verdict != "meets":
                continue
            if float(certify(m, mix, which="cost").upper) < lower_pi - margin:
                event("a certified-feasible mixture improves")
                if closed:
                    assert not rep.ok, f"a certified mixture (a={a}) improves:\n{rep}"
                if kind == "interior":  # generic interior policies are not first-order stationary
                    assert not bare.ok and not rep.ok, str(bare)
                break
    event(f"{kind}, feasible={rep.feasible}, ok={rep.ok}, bracket closed={closed}")
    if kind == "optimum" and closed:
        assert rep.ok, str(rep)


# ---------------------------------------------------------------------------
# regression_check and check_saddle
# ---------------------------------------------------------------------------
def test_regression_check_fails_short_and_margin_runs_and_passes_the_optimum():
    m = two_state()
    ref = reference_optimum(m, time_limit=10, tol=1e-8)
    r5 = train(m, variant="robust-constrained", iterations=5, config=_lagrangian_config())
    with pytest.raises(AssertionError, match=r"worst-case constraint|gap to reference|not optimal"):
        regression_check(m, r5, ref)
    # a run within the 1% gap that is not first-order optimal still fails, with the reason
    r = train(m, variant="robust-constrained", iterations=400, config=_lagrangian_config(budget_margin=1e-3))
    rep = check_optimality(m, r.policy, reference=ref)
    if rep.feasible and rep.gap <= 0.01:
        assert not rep.ok
        with pytest.raises(AssertionError, match=r"^not optimal: (not stationary|not optimal \(proof\))"):
            regression_check(m, r, ref)
    else:
        with pytest.raises(AssertionError, match=r"worst-case constraint|gap to reference"):
            regression_check(m, r, ref)
    out = regression_check(m, ref.policy, (ref.lower, ref.upper))  # a bare policy and a pair
    assert out.ok and out.reference_lower == ref.lower


def test_regression_check_fails_a_lagrangian_saddle_point_that_is_not_the_optimum():
    """The shared-adversary Lagrangian minimiser at the best multiplier (a deterministic policy, saturated
    logits): a saddle point of the Lagrangian, not the RCMDP optimum; regression_check must fail it."""
    from rcmdp_lp._reference import best_lagrangian_bound

    m = case(2, 3)
    ref = reference_optimum(m, time_limit=10, tol=1e-7)
    lb = best_lagrangian_bound(m)
    res = saturated(m, lb.policy, lam=lb.lam)
    with pytest.raises(AssertionError, match=r"worst-case constraint|gap to reference|not optimal"):
        regression_check(m, res, ref)
    assert not check_saddle(m, res, reference=ref).ok


def test_check_saddle_reports_the_policy_space_test():
    m = two_state()
    ref = reference_optimum(m, time_limit=10, tol=1e-8)
    res = saturated(m, np.array([[1.0, 0.0], [0.0, 1.0]]))
    rep = check_saddle(m, res, reference=ref)
    assert rep.optimality is not None and not rep.optimality.stationary and not rep.ok, str(rep)
    assert "policy-space stationarity (Fritz John on the simplex)" in str(rep)


def test_reference_forms_and_errors():
    m = two_state()
    pi = np.full((2, 2), 0.5)
    assert reference_bounds(3.0) == (3.0, 3.0, None)
    assert reference_bounds((1.0, 2.0))[:2] == (1.0, 2.0)
    rep = check_optimality(m, pi, reference=(9.0, 9.7))
    assert rep.reference_lower == 9.0 and rep.gap == pytest.approx((rep.vhat_bracket[1] - 9.0) / 9.0)
    with pytest.raises(ValueError, match=r"`reference` must have lower <= upper, got \(2.0, 1.0\)"):
        check_optimality(m, pi, reference=(2.0, 1.0))
    with pytest.raises(ValueError, match=r"`reference` must be a reference_optimum result .* got str"):
        check_optimality(m, pi, reference="x")
    with pytest.raises(ValueError, match=r"`reference` must be finite, got nan"):
        check_optimality(m, pi, reference=float("nan"))
    with pytest.raises(ValueError, match=r"`stat_tol` is -1.0, expected >= 0"):
        check_optimality(m, pi, stat_tol=-1)
    with pytest.raises(ValueError, match=r"`policy` must have shape \(2, 2\), got shape \(3, 2\)"):
        check_optimality(m, np.full((3, 2), 0.5))
    with pytest.raises(ValueError, match=r"`model` must be an RCMDP, got int"):
        check_optimality(3, pi)
    with pytest.raises(ValueError, match=r"`improve` must be a bool, got 1"):
        check_optimality(m, pi, improve=1)
    with pytest.raises(ValueError, match=r"`towards` must be a sequence of \(S, A\) policies"):
        check_optimality(m, pi, towards=pi)
    with pytest.raises(ValueError, match=r"`result` must have shape \(2, 2\)"):
        regression_check(m, np.ones(3), 9.0)


# ---------------------------------------------------------------------------
# the issue's table: regression_check fails every row (slow: each trains thousands of iterations)
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("domain", ["inventory", "river_swim", "machine_replacement"])
def test_flags_five_iteration_runs_on_the_study_domains(domain):
    from rcmdp_pg.study import StudyConfig, study_data

    cfg = StudyConfig(domain=domain)
    _, _, m, _, budget = study_data(cfg)
    r = train(m, variant="robust-constrained", config=_lagrangian_config(**vars_of(cfg.pg_config(budget.u_hi - budget.u_lo))),
              iterations=5, rng=0)
    rep = check_optimality(m, r.policy)
    assert not rep.ok and ((not rep.feasible) or rep.decrease > 1e-6), str(rep)


@pytest.mark.slow
def test_regression_check_fails_defaults_pg_on_a_binding_three_state_instance():
    m = case(2, 3)
    ref = reference_optimum(m, time_limit=10, tol=1e-7)
    assert ((ref.policy > 1e-9) & (ref.policy < 1 - 1e-9)).any()  # randomised optimum
    r = train(m, variant="robust-constrained", config=_lagrangian_config())
    with pytest.raises(AssertionError, match=r"worst-case constraint|gap to reference|not optimal"):
        regression_check(m, r, ref)


@pytest.mark.slow
@pytest.mark.parametrize("domain,iterations", [("machine_replacement", 3000), ("river_swim", 3000),
                                               ("inventory", 3000), ("inventory", 20000)])
def test_regression_check_fails_the_issue_table(domain, iterations):
    """The study's data, the Lagrangian PG of the issue's table, a 60 s reference: regression_check raises.
    (Inventory at 20,000 iterations is within 1% of the bracket's lower end; the first-order test and a
    certified improvement catch it.)"""
    from rcmdp_pg.study import StudyConfig, study_data

    cfg = StudyConfig(domain=domain)
    _, _, m, _, budget = study_data(cfg)
    r = train(m, variant="robust-constrained", config=_lagrangian_config(**vars_of(cfg.pg_config(budget.u_hi - budget.u_lo))),
              iterations=iterations, rng=0)
    ref = reference_optimum(m, time_limit=60, candidates=[r.policy])
    with pytest.raises(AssertionError, match=r"worst-case constraint|gap to reference|not optimal") as exc:
        regression_check(m, r, ref)
    print(f"{domain} ({iterations} it.): {str(exc.value).splitlines()[0][:200]}")



def test_check_saddle_judges_an_epigraph_run_by_the_policy_space_test():
    """An epigraph result has no multiplier (lam = 0): the logit and slackness conditions of the Lagrangian
    pair do not apply, the policy-space test, feasibility and the gap decide."""
    m = two_state()
    ref = reference_optimum(m, time_limit=10, tol=1e-8)
    r = train(m, variant="robust-constrained", config=PGConfig(algorithm="epigraph"))
    rep = check_saddle(m, r, reference=ref)
    assert not any("in logits" in f or f.startswith("complementary slackness: lam") for f in rep.failures), rep.failures
    opt = check_optimality(m, r.policy, stat_tol=1e-3)
    expect = opt.feasible and opt.stationary and opt.improvement is None and rep.gap <= 0.01
    assert rep.ok == expect, (str(rep), str(opt))


def _tied_scenario_instance():
    """3 states, 2 actions, 3 scenario kernels; the min-max optimum ties two kernels (built for this test)."""
    from rcmdp_lp import ScenarioSet

    rng = np.random.default_rng(6)
    Ks = rng.dirichlet(np.ones(3), size=(3, 3, 2))
    c, d = rng.uniform(0, 1, (3, 2)), rng.uniform(0, 1, (3, 2))
    return RCMDP(transitions=Ks.mean(0), costs=c, constraint_costs=d, budget=100.0, gamma=0.9,
                 initial=np.ones(3) / 3, ambiguity=ScenarioSet(Ks))


def test_tied_worst_cases_pass_at_the_certified_min_max_optimum():
    # regression: with one worst kernel the stationarity LP predicted a decrease of 1.7e-3 at the certified
    # optimum of a scenario set whose maximum is attained by two kernels (Danskin: the derivative is the max)
    from rcmdp_lp._evaluate import robust_evaluate
    from rcmdp_pg._optimality import _stat_lp

    m = _tied_scenario_instance()
    ref = reference_optimum(m, time_limit=30, tol=1e-7)
    assert ref.status == "optimal", ref
    ev = robust_evaluate(m, ref.policy, which="cost")
    top = np.sort(np.asarray(ev.per_kernel) @ m.initial)[::-1] if ev.per_kernel is not None else None
    # two kernels tie at the maximum, to the bracket's own tolerance (tol = 1e-7: the reference policy is optimal
    # to that, and which near-optimal policy it returns moves the two values within it)
    assert top is not None and top[0] - top[1] < 1e-7 * abs(top[0]), top
    rep = check_optimality(m, ref.policy, reference=ref)
    assert rep.ok, str(rep)
    assert rep.kernels["cost"] >= 2, rep.kernels
    # the single-kernel LP at the same point predicts a decrease the kinked value does not have
    Vc = rep.scales["V_c"]
    from rcmdp_lp._mdp import occupancy

    K, v = ev.kernel, ev.values
    row = occupancy(m, K, ref.policy)[:, None] * (m.costs + m.gamma * (K @ v) - v[:, None]) / Vc
    from types import SimpleNamespace

    one = SimpleNamespace(rows=[row], offsets=[0.0])
    _, t, _, _ = _stat_lp(one, SimpleNamespace(rows=[np.zeros_like(row)], offsets=[0.0]), 1.0, ref.policy)
    assert -t > 1e-4, t
    # and a policy a certified step away from the optimum still fails, with a certified improvement
    q = 0.7 * ref.policy + 0.3 * np.full((3, 2), 0.5)
    bad = check_optimality(m, q, reference=ref)
    assert not bad.ok and not bad.stationary, str(bad)


def _zero_optimum() -> RCMDP:
    """State 0 loops on itself under both actions (L1 radius 0.2 lets the adversary leak mass to the
    cost-free absorbing state 1); c(0) = [-3, 3], d(0) = [1, 0], d0 = 2.5, gamma 0.8. With p = pi(0, a0):
    uhat = 5 p (the adversary keeps the mass at 0), so p <= 1/2, and vhat = max(0, (3 - 6 p) / 0.2):
    the optimum is 0 at p = 1/2, on the budget."""
    P = np.array([[[1.0, 0.0], [1.0, 0.0]], [[0.0, 1.0], [0.0, 1.0]]])
    return RCMDP(transitions=P, costs=[[-3.0, 3.0], [0.0, 0.0]], constraint_costs=[[1.0, 0.0], [0.0, 0.0]],
                 budget=2.5, gamma=0.8, initial=[1.0, 0.0], ambiguity=L1Ball(0.2))


def test_gap_near_an_optimum_of_zero_is_relative_to_the_value_scale():
    """Review defect: a lower end that is a rounding error near 0 (-8e-10) made the relative gap 3,900% and
    failed the package's own certified optimum. The denominator is now max(|lower|, 1e-3 V_c)."""
    from rcmdp_pg import relative_gap

    m = _zero_optimum()
    ref = reference_optimum(m, time_limit=20, tol=1e-7)
    assert ref.status == "optimal" and ref.check(m) and abs(ref.lower) < 1e-6 and abs(ref.upper) < 1e-6, ref
    rep = check_optimality(m, ref.policy, reference=ref)
    assert rep.ok and rep.gap <= 1e-4, str(rep)
    assert rep.gap == relative_gap(rep.vhat_bracket[1], ref.lower, scale=1e-3 * rep.scales["V_c"])
    assert regression_check(m, ref.policy, ref).ok
    # a policy that is worse by 0.3 / 0.2 = 1.5 (of a value scale 6 / 0.2 = 30) still fails, by its gap
    q = np.array([[0.45, 0.55], [1.0, 0.0]])
    bad = check_optimality(m, q, reference=ref, improve=False, stat_tol=1.0)
    assert bad.feasible and bad.gap > 1.0 and not bad.ok, str(bad)
    with pytest.raises(AssertionError, match=r"gap to reference .*the reference is near 0"):
        regression_check(m, q, ref, stat_tol=1.0)
    # relative_gap itself: the floor only matters below it, and a zero denominator gives the difference
    assert relative_gap(10.5, 10.0, scale=1.0) == 0.05 and relative_gap(3.0, 0.0, scale=0.5) == 6.0
    assert relative_gap(3.0, 0.0) == 3.0
    with pytest.raises(ValueError, match="scale"):
        relative_gap(1.0, 1.0, scale=-1.0)


def _with_forbidden_action(m: RCMDP, cost: float, shift: float = 0.0) -> RCMDP:
    """A third action at every state: action 0's transitions, stage cost ``cost``, constraint cost 0."""
    P = np.asarray(m.transitions)
    P3 = np.concatenate([P, P[:, :1]], axis=1)
    c = np.concatenate([m.costs, np.full((m.S, 1), cost)], axis=1) + shift
    d = np.concatenate([m.constraint_costs, np.zeros((m.S, 1))], axis=1)
    return RCMDP(transitions=P3, costs=c, constraint_costs=d, budget=m.budget, gamma=m.gamma, initial=m.initial,
                 ambiguity=L1Ball(0.3))


def test_an_unused_expensive_action_or_a_cost_shift_does_not_loosen_the_tolerances():
    """Review defect: V_c = (max c - min c) / (1 - gamma) over every pair, so one "forbidden" action of cost 1e6
    made every tolerance 1e6 times looser and a feasible policy 4% above the certified optimum passed. The
    scale is now the spread of the costs the policy pays: the verdicts agree with the model without it."""
    base = case(2, 3).replace(ambiguity=L1Ball(0.3))
    pad = lambda pi: np.concatenate([pi, np.zeros((base.S, 1))], axis=1)  # noqa: E731
    ref0 = reference_optimum(base, time_limit=20, tol=1e-7)
    assert ref0.status == "optimal", ref0
    # a feasible deterministic policy that is clearly worse than the optimum (brute force over them)
    worst = None
    for pi in deterministic(base):
        ev_u = robust_evaluate(base, pi, which="constraint")
        v = robust_evaluate(base, pi, which="cost").value
        if ev_u.value < base.budget - 1e-6 and v > ref0.upper + 0.02 * abs(ref0.upper) and (worst is None or v < worst[0]):
            worst = (v, pi)
    assert worst is not None
    bad = worst[1]
    assert not check_optimality(base, bad).ok
    for cost, shift in ((1e6, 0.0), (1e6, 100.0), (2e4, -50.0)):
        m = _with_forbidden_action(base, cost, shift)
        rep = check_optimality(m, pad(bad))
        assert rep.feasible and not rep.ok and rep.scales["V_c"] < 1e3, (cost, shift, str(rep))
        ref = reference_optimum(m, time_limit=20, tol=1e-7)
        assert ref.status == "optimal" and abs(ref.upper - (ref0.upper + shift / (1 - m.gamma))) < 1e-5, (ref, ref0)
        assert np.max(ref.policy[:, 2]) < 1e-9, ref.policy
        good = check_optimality(m, ref.policy, reference=ref)
        assert good.ok, (cost, shift, str(good))
        with pytest.raises(AssertionError, match="not optimal|gap to reference"):
            regression_check(m, pad(bad), ref)


@pytest.mark.parametrize("cost,constraint", [(1e10, 0.0), (1e11, 0.0), (1e50, 0.0), (1e200, 0.0),
                                             (-1e10, 1e14), (-1e50, 1e60)])
def test_an_unused_action_of_any_size_does_not_loosen_the_tolerances(cost, constraint):
    """Review defect: the scale's floor was a millionth of the span over every pair, so an unused action of cost
    1e10 (values near 10) set every tolerance, and a feasible policy 0.96% above the certified optimum passed
    check_optimality and regression_check (with the model's own reference: a gap of 0.092% reported); at 1e11 one
    3.9% above passed too, and at 1e50 the stationarity LP was a HiGHS model error. The floor now comes from the
    costs the policy pays, and the LP scales the columns of such actions: the verdicts are those of the model
    without the action, for expensive actions and for cheap ones that the constraint forbids."""
    base = two_state()
    ref0 = reference_optimum(base, time_limit=20, tol=1e-9)
    assert ref0.status == "optimal", ref0
    bad = np.array([[1.0, 0.0], [0.0, 1.0]])  # feasible, vhat 10 against 9.625
    mid = 0.5 * ref0.policy + 0.5 * bad  # 0.96% above the optimum
    P = np.asarray(base.transitions)
    m = RCMDP(transitions=np.concatenate([P, P[:, :1]], axis=1),
              costs=np.concatenate([base.costs, np.full((2, 1), cost)], axis=1),
              constraint_costs=np.concatenate([base.constraint_costs, np.full((2, 1), constraint)], axis=1),
              budget=base.budget, gamma=base.gamma, initial=base.initial, ambiguity=base.ambiguity)
    pad = lambda pi: np.concatenate([pi, np.zeros((2, 1))], axis=1)  # noqa: E731
    good = check_optimality(m, pad(ref0.policy), reference=(ref0.lower, ref0.upper))
    assert good.ok and good.scales["V_c"] < 100, (cost, str(good))
    for name, pi, gap in (("mid", mid, 0.0095), ("bad", bad, 0.038)):
        rep = check_optimality(m, pad(pi), reference=(ref0.lower, ref0.upper))
        assert rep.feasible and not rep.stationary and rep.improvement is not None, (cost, name, str(rep))
        assert rep.gap > gap and rep.scales["V_c"] < 100, (cost, name, rep.gap, rep.scales)
        with pytest.raises(AssertionError, match="not optimal"):
            regression_check(m, pad(pi), (ref0.lower, ref0.upper), gap=0.05)


def test_a_reference_of_another_model_is_refused():
    m = two_state()
    ref = reference_optimum(m, time_limit=10, tol=1e-7)
    other = m.replace(budget=m.budget + 0.5)
    with pytest.raises(ValueError, match="`reference` was computed for another model"):
        check_optimality(other, ref.policy, reference=ref)
    with pytest.raises(ValueError, match="`reference` was computed for another model"):
        regression_check(other, ref.policy, ref)
    # the same model in sparse form is the same model
    assert check_optimality(m.to_sparse(), ref.policy, reference=ref).ok


def test_a_kink_on_the_way_limits_the_step_and_the_improvement_is_certified():
    """Regression (found on the study's Garnet model, S = 20, A = 4; the files are that model and the epigraph
    solver's policy on it, vhat 5.648920 on the budget). The constraint's worst case switches a small step
    along the first LP direction (uhat rises 1e-9 at step 1e-4, 9e-5 at 1e-3): with only the maximising
    kernels in the LP that direction looked like a full-step decrease of 4.9e-4 of the scale, its steps
    broke the budget, and no improvement was found. Each kernel met on the way now joins the LP as a
    linear piece offset by its value gap, and the LP's full step is a certified better feasible policy."""
    from pathlib import Path

    from rcmdp_lp import load_model, load_policy, verify

    here = Path(__file__).parent / "data"
    m = load_model(here / "garnet_near_kink.json")
    pi = load_policy(here / "garnet_near_kink_policy.json", m)
    rep = check_optimality(m, pi)
    assert rep.feasible and not rep.ok and not rep.stationary, str(rep)
    assert rep.kernels["constraint"] > 5, rep.kernels  # pieces beyond the maximising kernels
    imp = rep.improvement
    assert imp is not None, str(rep)
    assert imp.vhat_upper < rep.vhat_bracket[0] - 1e-3, (imp.vhat_upper, rep.vhat_bracket)  # 5.64705 < 5.64892
    assert verify(m, imp.certificate) and verify(m, imp.cost_certificate)
    assert imp.certificate.verdict == "meets" and float(imp.certificate.threshold) == m.budget


def _two_state(d0):
    P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.1, 0.9]]])
    return RCMDP(transitions=P, costs=[[1.0, 2.0], [3.0, 0.5]], constraint_costs=[[0.0, 1.0], [1.0, 0.0]],
                 budget=d0, gamma=0.9, initial=[1.0, 0.0], ambiguity=L1Ball(0.2))


def test_a_reference_of_another_model_or_refuted_by_a_certified_policy_is_refused():
    """Regression (the PG review): check_saddle took a reference bracket of another model (check_optimality
    refused it), and every check accepted a bracket whose lower end is above the certified worst-case cost of
    a certified-feasible policy (a tuple carries no digest): regression_check passed with a gap of -50%."""
    A, B = _two_state(3.0), _two_state(2.0)
    rA = train(A, variant="robust-constrained", algorithm="epigraph", rng=0)
    refB = reference_optimum(B, time_limit=10, tol=1e-8, exact_worker=False)
    with pytest.raises(ValueError, match="computed for another model"):
        check_optimality(A, rA.policy, reference=refB)
    with pytest.raises(ValueError, match="computed for another model"):
        check_saddle(A, rA, reference=refB)
    vmax = certify(A, rA.policy, which="cost").upper
    bad = (float(vmax) * 2, float(vmax) * 2 + 1)
    for call in (lambda: check_optimality(A, rA.policy, reference=bad), lambda: check_saddle(A, rA, reference=bad),
                 lambda: regression_check(A, rA, bad)):
        with pytest.raises(ValueError, match="`reference` is inconsistent with this model: its lower end"):
            call()
    refA = reference_optimum(A, time_limit=10, tol=1e-8, exact_worker=False)  # a true bracket still passes
    assert check_optimality(A, rA.policy, reference=refA).feasible and check_saddle(A, rA, reference=refA).feasible


def test_messages_print_the_digits_that_tell_the_two_sides_apart():
    """Review finding: "worst-case constraint 3 > d0 = 3 (by 3e-12)" and "gap to reference 1% > 1%" (1.04%)."""
    from fractions import Fraction

    from rcmdp_pg._optimality import _distinct

    assert _distinct(3.0 + 3e-12, 3.0) == ("3.000000000003", "3")
    assert _distinct(1.04, 1.0, 3) == ("1.04", "1")
    assert _distinct(2.5, 2.5) == ("2.5", "2.5")
    m = two_state()
    ref = reference_optimum(m, time_limit=10, tol=1e-8)
    with pytest.raises(AssertionError, match=r"gap to reference 1\.04% > 1% "):
        regression_check(m, ref.policy, ref.upper / 1.0104)
    U = Fraction(certify(m, ref.policy, threshold=Fraction(0)).upper)
    tight = m.replace(budget=float(U * (1 - Fraction(1, 10**12))))  # the optimum over d0 by 1e-12 relative
    with pytest.raises(AssertionError, match=r"worst-case constraint 2\.99999998333\d+ > d0 = 2\.99999998333\d+ "):
        regression_check(tight, ref.policy, ref.upper)
