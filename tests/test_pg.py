"""Tests of rcmdp_pg: softmax policy, exact and Monte Carlo gradients, training, saddle checks (issue 5)."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rcmdp_lp import RCMDP, L1Ball, evaluate, robust_evaluate
from rcmdp_pg import PGConfig, PGResult, check_saddle, regression_check, relative_gap, softmax_policy
from rcmdp_pg import train as _train
from rcmdp_pg._policy import _softmax
from strategies import binding_instance as random_model
from rcmdp_pg._train import _mc_estimate, _mc_kernels, lagrangian_gradient


def train(*args, **kw):
    """These tests are about the Lagrangian solver (the default for constrained variants is the epigraph)."""
    kw.setdefault("algorithm", "lagrangian")
    return _train(*args, **kw)




@pytest.fixture(scope="module")
def model0() -> RCMDP:
    return random_model(0)


# ---------------------------------------------------------------------------
# policy
# ---------------------------------------------------------------------------
def test_softmax_stable_and_matches_naive():
    th = np.array([[0.0, 1.0, -2.0], [800.0, 799.0, -1e300]])
    pi = softmax_policy(th)
    assert np.all(np.isfinite(pi)) and np.allclose(pi.sum(axis=1), 1.0, atol=1e-15), pi
    naive = np.exp(th[0]) / np.exp(th[0]).sum()
    assert np.allclose(pi[0], naive, rtol=1e-14, atol=0), (pi[0], naive)
    e = np.exp(-1.0)
    assert np.allclose(pi[1], [1 / (1 + e), e / (1 + e), 0.0], rtol=1e-14), pi[1]


def test_softmax_rejects_bad_input():
    with pytest.raises(ValueError, match=r"`theta` must have 2 dimension\(s\), got shape \(3,\)"):
        softmax_policy([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match=r"`theta\[0, 1\]` is nan"):
        softmax_policy([[0.0, np.nan]])


# ---------------------------------------------------------------------------
# exact gradient: Danskin vs central finite differences of robust values (independent route)
# ---------------------------------------------------------------------------
def _lagrangian_fd(model, theta, lam, variant, adversary):
    """L(theta) recomputed from rcmdp_lp.robust_evaluate / evaluate only."""
    pi = _softmax(theta)
    if variant.startswith("nonrobust"):
        return evaluate(model, pi).value + lam * (evaluate(model, pi, which="constraint").value - model.budget)
    if adversary == "separate":
        return robust_evaluate(model, pi).value + lam * (robust_evaluate(model, pi, which="constraint").value - model.budget)
    K = robust_evaluate(model, pi, which="cost" if adversary == "cost" else "constraint").kernel
    return (evaluate(model, pi, transitions=K).value
            + lam * (evaluate(model, pi, which="constraint", transitions=K).value - model.budget))


@pytest.mark.parametrize("variant,adversary", [("robust-constrained", "separate"), ("robust-constrained", "cost"),
                                               ("robust-constrained", "constraint"), ("nonrobust-constrained", "separate")])
def test_exact_gradient_matches_finite_differences(model0, variant, adversary):
    rng = np.random.default_rng(3)
    theta = rng.normal(size=(model0.S, model0.A))
    lam = 0.7
    g = lagrangian_gradient(model0, theta, lam, variant, adversary)["grad"]
    h = 1e-6
    fd = np.zeros_like(theta)
    for s, a in itertools.product(range(model0.S), range(model0.A)):
        e = np.zeros_like(theta)
        e[s, a] = h
        fd[s, a] = (_lagrangian_fd(model0, theta + e, lam, variant, adversary)
                    - _lagrangian_fd(model0, theta - e, lam, variant, adversary)) / (2 * h)
    # central differences: error O(h^2 * L''') + rounding O(eps * |L| / h) ~ 1e-8
    assert np.max(np.abs(g - fd)) < 1e-6, (variant, adversary, g, fd)


# ---------------------------------------------------------------------------
# Monte Carlo estimator vs the exact gradient (statistical)
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("variant,adversary", [("robust-constrained", "separate"), ("robust-constrained", "cost"),
                                               ("nonrobust-constrained", "separate")])
def test_monte_carlo_gradient_is_unbiased(variant, adversary):
    """Mean of m = 40 independent batch estimates (B = 500 episodes each) vs the exact gradient.

    gamma = 0.5 and T = 60 make the truncation bias gamma^T ~ 1e-18 negligible, so
    each batch mean is an unbiased estimate; by the CLT the mean of m batch means is
    within 5 standard errors (estimated from the batches) of the exact value in every
    coordinate, except with probability < 1e-5 per coordinate.
    """
    model = random_model(1, gamma=0.5)
    rng = np.random.default_rng(11)
    theta = rng.normal(size=(model.S, model.A))
    lam = 0.8
    pi = _softmax(theta)
    exact = lagrangian_gradient(model, theta, lam, variant, adversary)
    kernels = _mc_kernels(model, pi, variant, adversary, {})
    T = 60
    disc = model.gamma ** np.arange(T)
    gen = np.random.default_rng(5)
    ests, Jds = [], []
    for _ in range(40):
        gc, gd, Jc, Jd = _mc_estimate(model, pi, kernels, 500, T, gen, disc)
        ests.append(gc + lam * gd)
        Jds.append(Jd)
    ests = np.array(ests)
    mean, se = ests.mean(axis=0), ests.std(axis=0, ddof=1) / np.sqrt(len(ests))
    z = np.abs(mean - exact["grad"]) / np.maximum(se, 1e-12)
    assert np.all(z < 5.0), (variant, adversary, mean, exact["grad"], se)
    # the lambda step's estimate h_0 of J_d (uhat under the constraint's measure)
    zj = abs(np.mean(Jds) - exact["Jd"]) / (np.std(Jds, ddof=1) / np.sqrt(len(Jds)))
    assert zj < 5.0, (np.mean(Jds), exact["Jd"])


@pytest.mark.slow
def test_monte_carlo_training_agrees_with_exact(model0):
    """Monte Carlo training (plain gradient, 3000 iterations of 2 x 64 episodes) ends near the
    exact run. Stated tolerance: robust cost within 5% and robust constraint within 3% of d0.
    Measured on 8 seeds (2026-12-17): within 3.9% / 2.4% at 3000 iterations; at 1000 iterations
    (this test's earlier setting) the constraint was 3.2% over d0 on 2 of the 8 seeds, seed 3 among
    them, and the test failed (the iterate is not converged: the plain REINFORCE gradient at batch
    64 is noisy and slow). The exact run is within 0.01%."""
    ex = train(model0, variant="robust-constrained", iterations=1500)
    mc = train(model0, variant="robust-constrained", gradient="monte-carlo", rng=3, iterations=3000)
    v_ex = robust_evaluate(model0, ex.policy).value
    v_mc = robust_evaluate(model0, mc.policy).value
    u_mc = robust_evaluate(model0, mc.policy, which="constraint").value
    assert abs(v_mc - v_ex) <= 0.05 * abs(v_ex), (v_mc, v_ex)
    assert abs(u_mc - model0.budget) <= 0.03 * abs(model0.budget), (u_mc, model0.budget)


# ---------------------------------------------------------------------------
# exact PG reaches the certified reference (property test, bounded)
# ---------------------------------------------------------------------------
@st.composite
def small_rcmdps(draw):
    S = draw(st.sampled_from([2, 3]))
    seed = draw(st.integers(0, 2**31 - 1))
    gamma = draw(st.sampled_from([0.8, 0.9]))
    radius = draw(st.sampled_from([0.05, 0.2, 0.4]))
    frac = draw(st.floats(0.1, 0.9))
    return random_model(seed, S=S, A=2, gamma=gamma, radius=radius, frac=frac)


@settings(max_examples=3)  # 3 random models keep the default suite within its budget (6 took 20 s)
@given(small_rcmdps())
def test_exact_pg_certified_feasible_and_near_reference(model):
    from rcmdp_lp._bnb import reference_optimum

    margin = 1e-3 * max(abs(model.budget), 1.0)
    r = train(model, variant="robust-constrained", config=PGConfig(budget_margin=margin), iterations=3000)
    ref = reference_optimum(model, time_limit=10)
    rep = check_saddle(model, r, reference=ref)
    assert rep.feasible, f"not certified feasible:\n{rep}\nmodel={model.to_dict()}"
    tight = ref.status == "optimal" and ref.upper - ref.lower <= 1e-3 * abs(ref.lower)
    if tight:
        assert rep.gap <= 0.01, f"gap {rep.gap:.3%} to a tight reference:\n{rep}\nmodel={model.to_dict()}"


# ---------------------------------------------------------------------------
# lambda, saddle reports, duality gap
# ---------------------------------------------------------------------------
def test_lambda_goes_to_zero_when_budget_does_not_bind(model0):
    m = model0.replace(budget=1e3)
    r = train(m, variant="robust-constrained", config=PGConfig(lam0=5.0), iterations=800)
    assert r.history["lam"][0] == 5.0 and r.lam == 0.0, (r.history["lam"][:5], r.lam)
    ru = train(m, variant="robust-unconstrained", iterations=800)
    # with lam = 0 the run solves the robust MDP: same robust value as the unconstrained variant
    v, vu = robust_evaluate(m, r.policy).value, robust_evaluate(m, ru.policy).value
    assert abs(v - vu) <= 1e-6 * abs(vu), (v, vu)
    rep = check_saddle(m, r)
    assert rep.ok and rep.slackness == 0.0, str(rep)


def test_check_saddle_on_a_converged_binding_run(model0):
    from rcmdp_lp._bnb import reference_optimum

    r = train(model0, variant="robust-constrained", config=PGConfig(budget_margin=1e-3))
    ref = reference_optimum(model0, time_limit=20)
    rep = check_saddle(model0, r, reference=ref, slack_tol=1e-3)
    assert rep.ok, str(rep)
    assert r.lam > 0.1 and abs(rep.uhat - model0.budget) < 2e-3, str(rep)
    text = str(rep)
    assert "saddle-point check: OK" in text and "gap to lower bound" in text, text
    # at check_saddle's resolution (1e-3 of the value scale) the run passes regression_check too
    regression_check(model0, r, ref, gap=0.01, stat_tol=1e-3)  # must not raise
    # at the default resolution (1e-6) it does not: the run keeps slack (budget_margin) while the
    # multiplier is positive, so a certified better feasible policy exists (re-verified exactly)
    opt = rep.optimality
    assert opt.multiplier > 0 and opt.complementarity > 1e-6 and opt.lagrangian_gap <= 1e-3, str(opt)
    with pytest.raises(AssertionError, match=r"^not optimal: not stationary: .*complementary slackness"):
        regression_check(model0, r, ref, gap=0.01)


def test_saddle_point_that_is_not_the_rcmdp_optimum_is_reported_with_its_gap(model0):
    """The shared-adversary Lagrangian (docs/reference.md) of this instance has a duality gap.

    At the best multiplier lam*, the deterministic minimiser pi* of
    ``max_K v_K(c + lam* d)`` is a saddle point of that Lagrangian, and its bound
    LB(lam*) is below the certified RCMDP optimum by more than 1 percent; the
    paper's common-measure run (adversary="cost") converges to a stationary point
    of its own Lagrangian that is no RCMDP optimum either. check_saddle must say so.
    """
    from rcmdp_lp._bnb import reference_optimum
    from rcmdp_lp._reference import best_lagrangian_bound

    ref = reference_optimum(model0, time_limit=20)
    lb = best_lagrangian_bound(model0)
    assert ref.status == "optimal" and relative_gap(ref.lower, lb.value) > 0.01, (ref.lower, lb.value)
    # the Lagrangian minimiser at lam*, as a PGResult (deterministic logits)
    theta = 60.0 * lb.policy
    res = PGResult(theta=theta, lam=lb.lam, policy=_softmax(theta), history={}, config=PGConfig(adversary="cost"),
                   seed=None, variant="robust-constrained", gradient="exact", status="completed", iterations=0,
                   model_digest=model0.digest(), seconds=0.0)
    rep = check_saddle(model0, res, reference=ref)
    assert not rep.ok, str(rep)
    # it either breaks the budget (certified) or is worse than the reference by > 1%
    assert (not rep.feasible) or rep.gap > 0.01, str(rep)
    assert any("worst-case constraint" in f or "gap to reference" in f for f in rep.failures), rep.failures

    r = train(model0, variant="robust-constrained", config=PGConfig(adversary="cost"))
    rep2 = check_saddle(model0, r, reference=ref)
    assert rep2.grad_norm <= 1e-3 * rep2.grad_scale, str(rep2)  # stationary for its own Lagrangian
    assert not rep2.ok and ((not rep2.feasible) or rep2.gap > 0.01), str(rep2)
    with pytest.raises(AssertionError, match=r"worst-case constraint .* > d0 = .* under the witness kernel|gap to reference"):
        regression_check(model0, r, ref)


def test_regression_check_messages(model0):
    r = train(model0, variant="robust-constrained", iterations=500, config=PGConfig(budget_margin=1e-3))
    v = robust_evaluate(model0, r.policy).value
    with pytest.raises(AssertionError, match=r"gap to reference [0-9.]+% > 1% \(certified vhat <= "):
        regression_check(model0, r, v / 1.05)
    # within the gap: the gap line does not fire; the 500-iteration run fails the first-order test instead
    with pytest.raises(AssertionError, match=r"^not optimal: not stationary"):
        regression_check(model0, r, v * (1 - 1e-3))
    rep = regression_check(model0, r, v * (1 - 1e-3), stat_tol=1.0 / (1.0 - model0.gamma))  # every decrease allowed
    assert rep.gap == pytest.approx(relative_gap(rep.vhat_bracket[1], v * (1 - 1e-3)))
    tight = model0.replace(budget=model0.budget - 0.5)
    with pytest.raises(AssertionError, match=r"worst-case constraint [0-9.]+ > d0 = [0-9.]+ \(by [0-9.e-]+\) under the witness kernel"):
        regression_check(tight, r, v)
    # negative costs: |reference| in the denominator keeps "worse" positive
    assert relative_gap(-99.0, -100.0) == pytest.approx(0.01) and relative_gap(-101.0, -100.0) == pytest.approx(-0.01)
    with pytest.raises(ValueError, match=r"`reference` must be a reference_optimum result"):
        regression_check(model0, r, "x")


# ---------------------------------------------------------------------------
# reproducibility, persistence, errors
# ---------------------------------------------------------------------------
def test_same_seed_bit_identical_and_different_seed_differs(model0):
    kw = dict(variant="robust-constrained", gradient="monte-carlo", iterations=30)
    a, b = train(model0, rng=123, **kw), train(model0, rng=123, **kw)
    c = train(model0, rng=124, **kw)
    assert a.seed == 123 and a.same_as(b), (a, b)
    assert np.array_equal(a.theta, b.theta) and a.lam == b.lam
    assert not np.array_equal(a.theta, c.theta)
    g = train(model0, rng=np.random.default_rng(123), **kw)
    assert g.seed is None and np.array_equal(g.theta, a.theta)  # same stream as the int seed
    n = train(model0, rng=None, **kw)
    assert isinstance(n.seed, int) and train(model0, rng=n.seed, **kw).same_as(n)


@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_save_load_roundtrip_and_policy_file(tmp_path, model0, suffix):
    from rcmdp_lp import load_policy

    r = train(model0, variant="robust-constrained", gradient="monte-carlo", iterations=20, rng=1,
              config=PGConfig(theta0=np.ones((model0.S, model0.A))))
    p = tmp_path / f"res{suffix}"
    r.save(p)
    back = PGResult.load(p)
    assert back.same_as(r) and np.array_equal(back.history["time"], r.history["time"]), back
    assert back.config == r.config and back.config.horizon == r.config.horizon
    r.save_policy(tmp_path / "pi.json")
    assert np.array_equal(load_policy(tmp_path / "pi.json", model0), r.policy)
    with pytest.raises(ValueError, match=r"`path` must end in .json or .npz, got '.*res.txt'"):
        r.save(tmp_path / "res.txt")
    (tmp_path / "bad.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(ValueError, match=r"is not a PGResult file"):
        PGResult.load(tmp_path / "bad.json")


def test_interrupt_returns_partial_result(model0):
    def cb(k, rec):
        if k == 4:
            raise KeyboardInterrupt
        return False

    r = train(model0, variant="robust-constrained", iterations=100, callback=cb)
    assert r.status == "interrupted" and r.iterations == 5 and len(r.history["lam"]) == 5, r
    s = train(model0, variant="robust-constrained", iterations=100, callback=lambda k, rec: k == 9)
    assert s.status == "stopped" and s.iterations == 10, s


def test_variants_use_their_kernels_and_lambda(model0):
    for variant in ("nonrobust-unconstrained", "robust-unconstrained"):
        r = train(model0, variant=variant, iterations=20, config=PGConfig(lam0=3.0))
        assert r.lam == 0.0 and np.all(r.history["lam"] == 0.0), variant
    rn = train(model0, variant="nonrobust-constrained", iterations=5)
    pi0 = np.full((model0.S, model0.A), 1.0 / model0.A)
    assert rn.history["vhat"][0] == pytest.approx(evaluate(model0, pi0).value, rel=1e-12)
    rr = train(model0, variant="robust-constrained", iterations=5)
    assert rr.history["vhat"][0] == pytest.approx(robust_evaluate(model0, pi0).value, rel=1e-12)
    assert rr.history["uhat"][0] == pytest.approx(robust_evaluate(model0, pi0, which="constraint").value, rel=1e-12)


def test_error_messages(model0):
    with pytest.raises(ValueError, match=r"`variant` must be one of 'nonrobust-unconstrained', .* got 'robust'"):
        train(model0, variant="robust")
    with pytest.raises(ValueError, match=r"`gradient` must be one of 'exact', 'monte-carlo', got 'mc'"):
        train(model0, variant="robust-constrained", gradient="mc")
    with pytest.raises(ValueError, match=r"`iterations` must be a positive integer, got 0"):
        train(model0, variant="robust-constrained", iterations=0)
    with pytest.raises(ValueError, match=r"`config` must be a PGConfig or None, got dict"):
        train(model0, variant="robust-constrained", config={})
    with pytest.raises(ValueError, match=r"`model` must be an RCMDP, got str"):
        train("m", variant="robust-constrained")
    with pytest.raises(ValueError, match=r"`config.theta0` must have shape \(3, 2\), got shape \(2, 2\)"):
        train(model0, variant="robust-constrained", config=PGConfig(theta0=np.zeros((2, 2))))
    with pytest.raises(ValueError, match=r"`config.direction` 'natural' needs gradient='exact'"):
        train(model0, variant="robust-constrained", gradient="monte-carlo", config=PGConfig(direction="natural"))
    with pytest.raises(ValueError, match=r"`rng` must be a numpy Generator, an int seed or None, got str"):
        train(model0, variant="robust-constrained", rng="x")
    with pytest.raises(ValueError, match=r"`config.a` must be > 0, got -1.0"):
        PGConfig(a=-1)
    with pytest.raises(ValueError, match=r"`config.a_power` must be in \(0.5, 1\] \(Robbins-Monro\), got 0.5"):
        PGConfig(a_power=0.5)
    with pytest.raises(ValueError, match=r"`config.b_power` must be >= `config.a_power`"):
        PGConfig(a_power=0.9, b_power=0.8)
    with pytest.raises(ValueError, match=r"`config.adversary` must be one of 'separate', 'cost', 'constraint', got 'x'"):
        PGConfig(adversary="x")
    with pytest.raises(ValueError, match=r"`config` has unknown field\(s\) \['zz'\]"):
        PGConfig.from_dict({"zz": 1})
    with pytest.raises(ValueError, match=r"`result` must be a PGResult, got int"):
        check_saddle(model0, 3)
    r = train(model0, variant="robust-constrained", iterations=3)
    with pytest.raises(ValueError, match=r"`grad_tol\` is -1.0, expected >= 0"):
        check_saddle(model0, r, grad_tol=-1)


def test_one_raw_step_is_the_printed_update_with_the_slips_fixed(model0):
    """normalize=False, plain gradient, no damping: theta_1 = theta_0 - zeta2(0) grad L (descent),
    lam_1 = max(0, lam_0 + zeta1(0) (uhat - d0)) (projected), for both signs of uhat - d0."""
    theta0 = np.array([[0.3, -0.2], [0.0, 1.0], [-0.5, 0.4]])
    for budget, lam0 in ((model0.budget, 0.5), (model0.budget - 3.0, 0.5), (model0.budget + 50.0, 0.01)):
        m = model0.replace(budget=budget)
        cfg = PGConfig(normalize=False, direction="gradient", lam_damping=0.0, a=0.05, b=0.2, step_offset=1,
                       theta0=theta0, lam0=lam0)
        r = train(m, variant="robust-constrained", iterations=1, config=cfg)
        out = lagrangian_gradient(m, theta0, lam0, "robust-constrained", "separate")
        assert np.allclose(r.theta, theta0 - 0.05 * out["grad"], rtol=0, atol=1e-14), (r.theta, out["grad"])
        lam1 = max(0.0, lam0 + 0.2 * (robust_evaluate(m, _softmax(theta0), which="constraint").value - budget))
        assert r.lam == pytest.approx(lam1, abs=1e-12), (r.lam, lam1)
        assert r.history["lagrangian"][0] == pytest.approx(out["L"], rel=1e-12)
