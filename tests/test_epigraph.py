"""The epigraph solver (issue 10): rcmdp_lp._epigraph.epigraph_solve and train(algorithm="epigraph").

Independent routes: the reference bracket of ``rcmdp_lp.reference_optimum``
(branch and bound, run WITHOUT the epigraph incumbents), exact robust
evaluation / certificates, and exact gradients against Monte Carlo.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rcmdp_lp import RCMDP, L1Ball, certify, reference_optimum, robust_evaluate
from rcmdp_lp._epigraph import EpigraphSolution, _Evaluator, _piece, epigraph_gradient, epigraph_solve, project_simplex
from rcmdp_pg import PGConfig, PGResult, train
from rcmdp_pg._epigraph import mc_direct_gradient


def _instance(seed: int, S: int = 3, A: int = 2, radius: float = 0.25, gamma: float = 0.9) -> RCMDP:
    """Random instance with the binding budget halfway between ``min uhat`` and the cost optimum's ``uhat``."""
    from rcmdp_pg.study import choose_budget

    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.ones(S), (S, A))
    m = RCMDP(transitions=P, costs=rng.uniform(0, 1, (S, A)), constraint_costs=rng.uniform(0, 1, (S, A)),
              budget=0.0, gamma=gamma, initial=np.ones(S) / S, ambiguity=L1Ball(radius))
    return m.replace(budget=choose_budget(m, 0.5).d0)


def _reference(m: RCMDP, time_limit: float = 20.0):
    """The reference bracket by branch and bound alone (no epigraph incumbent: an independent route)."""
    return reference_optimum(m, time_limit=time_limit, epigraph=False)


@pytest.fixture(scope="module")
def stall_model():
    # seed 0: the Lagrangian PG (1500 iterations, defaults) stops 3.3% above the optimum
    return _instance(0)


@pytest.fixture(scope="module")
def stall_ref(stall_model):
    ref = _reference(stall_model)
    assert ref.status == "optimal"
    return ref


# ---------------------------------------------------------------------------
def test_epigraph_reaches_reference_where_lagrangian_stalls(stall_model, stall_ref):
    m, ref = stall_model, stall_ref
    lag = train(m, variant="robust-constrained", iterations=1500, algorithm="lagrangian")
    v_lag = robust_evaluate(m, lag.policy).value
    # the Lagrangian's last iterate is more than 1% above the certified optimum ...
    assert v_lag > ref.lower + 0.01 * abs(ref.lower), (v_lag, ref.lower)
    sol = epigraph_solve(m, rng=0)
    # ... while the epigraph policy is certified feasible and within 1% (measured: 1e-5)
    assert sol.feasible and sol.certified and certify(m, sol.policy).verdict == "meets"
    assert sol.vhat <= ref.lower + 0.01 * abs(ref.lower), (sol.vhat, ref.lower)
    assert sol.vhat >= ref.lower - 1e-9 * (1 + abs(ref.lower))  # a feasible policy cannot beat a proven lower bound
    assert abs(sol.vhat - robust_evaluate(m, sol.policy).value) <= 1e-9 * (1 + abs(sol.vhat))
    assert sol.check(m)


def test_train_epigraph_result_is_certified(stall_model, stall_ref):
    r = train(stall_model, variant="robust-constrained", rng=0)  # the default algorithm for constrained variants
    assert r.algorithm == "epigraph" and r.config.algorithm == "epigraph"
    assert r.certificate is not None and r.certificate.verdict == "meets"
    assert r.certificate.model_digest == stall_model.digest()
    assert np.array_equal(r.certificate.policy, r.policy)
    v = robust_evaluate(stall_model, r.policy).value
    assert v <= stall_ref.lower + 0.01 * abs(stall_ref.lower)
    np.testing.assert_allclose(np.exp(r.theta) / np.exp(r.theta).sum(axis=1, keepdims=True), r.policy, atol=1e-12)


def test_bisection_invariants_against_reference(stall_model, stall_ref):
    """b_lo <= OPT <= b_hi, and every decision is consistent with the independent bracket."""
    m, ref = stall_model, stall_ref
    tol = 1e-7 * (1 + abs(ref.upper))
    steps = []
    sol = epigraph_solve(m, rng=0, progress=steps.append)
    assert sol.lower_source == "lagrangian" and sol.lower_bound <= ref.upper + tol
    assert sol.lower_bound <= sol.b_lo <= ref.upper + tol  # OPT >= b_lo (here b_lo rests on local evidence)
    assert sol.b_hi >= ref.lower - tol and sol.b_hi == sol.vhat  # OPT <= b_hi: the certified feasible value
    assert steps == list(sol.trace) and steps
    for s in sol.trace:
        if s.decision == "feasible":
            assert s.b >= ref.lower - tol and s.b_hi <= s.b + tol  # F_b <= 0 means OPT <= b
        elif s.decision.startswith("infeasible"):
            assert s.b <= ref.upper + tol, s
        assert s.b_lo <= s.b_hi + tol
    his = [s.b_hi for s in sol.trace]
    los = [s.b_lo for s in sol.trace]
    assert all(x >= y for x, y in zip(his, his[1:])) and all(x <= y for x, y in zip(los, los[1:]))


@pytest.mark.slow
@settings(max_examples=6)
@given(seed=st.integers(1, 10_000), S=st.sampled_from([2, 3]), radius=st.sampled_from([0.1, 0.3]))
def test_bracket_contains_reference_optimum(seed, S, radius):
    """On random tiny instances: certified feasible, b_hi >= OPT's proven lower end, lower_bound <= OPT."""
    m = _instance(seed, S=S, radius=radius)
    ref = _reference(m, time_limit=10.0)
    sol = epigraph_solve(m, rng=seed, time_limit=30.0)
    if not math.isfinite(ref.upper):
        # budget equal to min uhat up to rounding (the cost and constraint optima coincide): the search found no
        # certifiable policy; the epigraph may still certify the constraint minimiser (exact route), or report none
        if sol.feasible:
            assert certify(m, sol.policy).verdict == "meets" and sol.vhat >= ref.lower - 1e-7 * (1 + abs(ref.lower))
        else:
            assert sol.status in ("infeasible", "no-certified-feasible")
        return
    tol = 1e-7 * (1 + abs(ref.upper))
    assert sol.feasible and certify(m, sol.policy).verdict == "meets"
    assert sol.vhat >= ref.lower - tol
    assert sol.lower_bound <= ref.upper + tol
    if ref.status == "optimal":
        # within 1% of the closed bracket (stated tolerance of the goal, here 2x stricter than needed)
        assert sol.vhat <= ref.upper + 0.01 * max(abs(ref.upper), 1e-12), (sol.vhat, ref.lower, ref.upper)


def test_undecided_steps_do_not_raise_the_lower_end(stall_model):
    """An inner solve cut short (1 iteration, no restarts) must not declare a threshold infeasible."""
    steps = []
    sol = epigraph_solve(stall_model, rng=0, inner_iters=1, restarts=0, max_bisections=8, progress=steps.append)
    before = sol.lower_bound
    for s in steps:
        if s.decision == "undecided":
            assert s.b_lo == before, s
        before = s.b_lo
    assert any(s.decision == "undecided" for s in steps)
    assert sol.undecided == sum(s.decision == "undecided" for s in steps)
    assert sol.status in ("undecided", "max-bisections")
    assert sol.feasible  # the returned policy is still certified feasible


@pytest.mark.slow
def test_machine_replacement_duality_gap():
    """Study data of machine replacement: no saddle point (gap >= 0.94); the epigraph reaches 34.728."""
    from rcmdp_lp import best_lagrangian_bound
    from rcmdp_pg.study import default_config, study_data

    _, _, m, _, _ = study_data(default_config("machine_replacement"))
    ref = _reference(m, time_limit=60.0)
    lb = best_lagrangian_bound(m)
    assert ref.lower - lb.value >= 0.9  # the Lagrangian bound is far below the optimum
    sol = epigraph_solve(m, rng=0, time_limit=110.0)
    assert sol.feasible and certify(m, sol.policy).verdict == "meets"
    assert sol.vhat <= ref.lower + 0.005 * abs(ref.lower), (sol.vhat, ref.lower, ref.upper)


# ---------------------------------------------------------------------------
def test_exact_and_monte_carlo_gradients_agree(stall_model):
    """The direct-parametrisation gradient d_K(s) Q_K(s, a) of both epigraph terms, under each worst kernel.

    Tolerance: 5 standard errors of the Monte Carlo mean (per entry, from the
    per-episode samples) plus the truncation bias bound gamma^T max|c| / (1-gamma)^2.
    """
    m = stall_model
    rng = np.random.default_rng(7)
    pi = rng.dirichlet(np.ones(m.A) * 2.0, size=m.S)
    ev = _Evaluator(m, True)
    vh, uh, Kc, Kd = ev.values(pi)
    T, B = 150, 5_000
    bias = m.gamma**T / (1 - m.gamma) ** 2
    for K, c, val in ((Kc, m.costs, vh), (Kd, m.constraint_costs, uh)):
        v, d, g = _piece(m, pi, K, c)
        assert abs(v - val) <= 1e-10 * (1 + abs(val))
        Q = g / d[:, None] + (np.linalg.solve(np.eye(m.S) - m.gamma * np.einsum("sa,sat->st", pi, K),
                                              (pi * c).sum(axis=1)))[:, None]
        exact = d[:, None] * Q  # d_K(s) Q_K(s, a)
        est = mc_direct_gradient(m, pi, K, c, B, T, np.random.default_rng(11))
        err = np.abs(est["grad"] - exact)
        assert np.all(err <= 5 * est["grad_se"] + bias * float(np.max(np.abs(c))) + 1e-12), (err, est["grad_se"])
        assert abs(est["value"] - val) <= 0.05 * (1 + abs(val))
        occ_se = 1.0 / ((1 - m.gamma) * math.sqrt(B))  # occupancy per episode lies in [0, 1/(1-gamma)]
        assert np.all(np.abs(est["occ"] - d) <= 5 * occ_se)
    # the active term's gradient is the one epigraph_gradient returns
    out = epigraph_gradient(m, pi, b=vh - 1.0)
    assert out["active"] == (0 if vh - (vh - 1.0) >= uh - m.budget else 1)
    np.testing.assert_allclose(out["grad"], out["grads"][out["active"]])


def test_monte_carlo_epigraph_is_seeded_and_certified(stall_model):
    kw = dict(variant="robust-constrained", gradient="monte-carlo", iterations=60,
              config=PGConfig(batch_size=16, epigraph_inner=20), algorithm="epigraph")
    a, b = train(stall_model, rng=5, **kw), train(stall_model, rng=5, **kw)
    c = train(stall_model, rng=6, **kw)
    assert a.same_as(b) and not a.same_as(c)
    assert a.iterations == 60 and set(a.history) == {"F", "b", "vhat", "uhat", "grad_norm", "time"}
    assert a.certificate is not None and a.certificate.verdict == "meets"
    assert certify(stall_model, a.policy).verdict == "meets"
    assert len(a.epigraph["trace"]) == 3


def test_exact_epigraph_is_deterministic_and_round_trips(stall_model, tmp_path):
    a = train(stall_model, variant="robust-constrained", rng=1, algorithm="epigraph")
    b = train(stall_model, variant="robust-constrained", rng=1, algorithm="epigraph")
    assert a.same_as(b)
    for name in ("r.json", "r.npz"):
        a.save(tmp_path / name)
        back = PGResult.load(tmp_path / name)
        assert back.same_as(a) and back.algorithm == "epigraph"
        assert back.certificate.verdict == "meets" and back.epigraph["status"] == a.epigraph["status"]


def test_old_result_files_still_load(stall_model, tmp_path):
    r = train(stall_model, variant="robust-constrained", iterations=5, algorithm="lagrangian")
    r.save(tmp_path / "r.json")
    d = json.loads((tmp_path / "r.json").read_text())
    for k in ("algorithm", "epigraph", "certificate"):
        d.pop(k)
    d["config"] = {k: v for k, v in d["config"].items() if not (k == "algorithm" or k.startswith("epigraph_"))}
    (tmp_path / "old.json").write_text(json.dumps(d))
    back = PGResult.load(tmp_path / "old.json")
    assert back.algorithm == "lagrangian" and back.certificate is None
    assert np.array_equal(back.policy, r.policy) and np.array_equal(back.history["lam"], r.history["lam"])


def test_nominal_constrained_epigraph_matches_the_cmdp_lp():
    from rcmdp_lp import evaluate, solve_cmdp

    m = _instance(4)
    lp = solve_cmdp(m)
    r = train(m, variant="nonrobust-constrained", rng=0, algorithm="epigraph")
    v = evaluate(m, r.policy).value
    u = evaluate(m, r.policy, which="constraint").value
    assert u <= m.budget
    assert lp.value - 1e-7 <= v <= lp.value + 1e-3 * abs(lp.value), (v, lp.value)


def test_lagrangian_is_unchanged_when_asked_for(stall_model):
    a = train(stall_model, variant="robust-constrained", iterations=50, algorithm="lagrangian", rng=0)
    b = train(stall_model, variant="robust-constrained", iterations=50, config=PGConfig(algorithm="lagrangian"), rng=0)
    assert a.algorithm == "lagrangian" and a.same_as(b) and "lam" in a.history


def test_infeasible_budget_is_reported():
    m = _instance(3)
    from rcmdp_lp._mdp import box_pi, full_box

    lo, hi = full_box(m.S, m.A)
    umin = box_pi(m, m.constraint_costs, lo, hi).value(m)
    sol = epigraph_solve(m.replace(budget=umin - 0.1 * (1 + abs(umin))), rng=0)
    assert sol.status == "infeasible" and not sol.feasible and math.isinf(sol.b_hi)


def test_project_simplex_against_brute_force():
    rng = np.random.default_rng(0)
    Y = rng.normal(size=(50, 4)) * 3
    P = project_simplex(Y)
    assert np.allclose(P.sum(axis=1), 1) and np.all(P >= 0)
    # optimality: a random simplex point is never closer to Y
    for _ in range(200):
        Z = rng.dirichlet(np.ones(4), size=50)
        assert np.all(((Z - Y) ** 2).sum(axis=1) >= ((P - Y) ** 2).sum(axis=1) - 1e-12)


# ---------------------------------------------------------------------------
def test_validation_errors(stall_model):
    m = stall_model
    with pytest.raises(ValueError, match="algorithm"):
        PGConfig(algorithm="bisect")
    with pytest.raises(ValueError, match="epigraph_bisections"):
        PGConfig(epigraph_bisections=0)
    with pytest.raises(ValueError, match="epigraph_explore"):
        PGConfig(epigraph_explore=1.0)
    with pytest.raises(ValueError, match="epigraph_time_limit"):
        PGConfig(epigraph_time_limit=-1.0)
    with pytest.raises(ValueError, match="epigraph_rtol"):
        PGConfig(epigraph_rtol=0.0)
    with pytest.raises(ValueError, match="needs a constrained variant"):
        train(m, variant="robust-unconstrained", algorithm="epigraph")
    with pytest.raises(ValueError, match="`algorithm` must be one of"):
        train(m, variant="robust-constrained", algorithm="x")
    with pytest.raises(ValueError, match="`model` must be an RCMDP"):
        epigraph_solve("m")
    with pytest.raises(ValueError, match="`max_bisections` must be a positive integer"):
        epigraph_solve(m, max_bisections=0)
    with pytest.raises(ValueError, match="`b_hi` must be >= `b_lo`"):
        epigraph_solve(m, b_lo=2.0, b_hi=1.0)
    with pytest.raises(ValueError, match="`time_limit`"):
        epigraph_solve(m, time_limit=0.0)
    with pytest.raises(ValueError, match="warm"):
        epigraph_solve(m, warm=np.ones((m.S, m.A)))
    with pytest.raises(ValueError, match="`progress` must be callable"):
        epigraph_solve(m, progress=3)
    assert isinstance(epigraph_solve(m, max_bisections=1, rng=0), EpigraphSolution)


def test_cli_train_algorithm_option(stall_model, tmp_path, capsys):
    from rcmdp_lp import save_model
    from rcmdp_lp.cli import main

    path = tmp_path / "m.json"
    save_model(stall_model, path)
    for alg in ("epigraph", "lagrangian"):
        out = tmp_path / f"{alg}.json"
        code = main(["train", str(path), "--variant", "robust-constrained", "--algorithm", alg, "--iterations", "200",
                     "--quiet", "--out", str(out)])
        assert code == 0
        r = PGResult.load(out)
        assert r.algorithm == alg and r.iterations <= 200
        if alg == "epigraph":
            assert r.certificate.verdict == "meets" and certify(stall_model, r.policy).verdict == "meets"
    capsys.readouterr()
    code = main(["train", str(path), "--variant", "robust-constrained", "--algorithm", "bisect", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("rcmdp: error:") and "--algorithm" in err


def test_budget_margin_is_honoured_and_certified_against_d0(stall_model, stall_ref):
    margin = 0.01 * abs(stall_model.budget)
    r = train(stall_model, variant="robust-constrained", rng=0, config=PGConfig(budget_margin=margin))
    u = robust_evaluate(stall_model, r.policy, which="constraint").value
    assert u <= stall_model.budget - margin + 1e-9 * (1 + abs(stall_model.budget))  # trained against d0 - margin
    assert r.certificate.verdict == "meets" and r.certificate.model_digest == stall_model.digest()
    assert robust_evaluate(stall_model, r.policy).value >= stall_ref.lower - 1e-9  # a tighter budget costs more


def test_a_margin_that_makes_the_training_budget_infeasible_still_certifies_against_d0(tmp_path, capsys):
    """Regression (the PG review): with d0 = 0.5 feasible (min uhat = 0) and budget_margin 0.6, the solver
    found d0 - margin infeasible and returned no certificate, and `rcmdp train` said "no policy meets
    d0 = 0.5" while its saved policy is certified to meet it. The returned policy is certified against the
    model's own d0 in every case, and the summary names the training budget."""
    from rcmdp_lp import save_model
    from rcmdp_lp.cli import main

    P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.1, 0.9]]])
    m = RCMDP(transitions=P, costs=[[1.0, 2.0], [3.0, 0.5]], constraint_costs=[[0.0, 1.0], [1.0, 0.0]], budget=0.5,
              gamma=0.9, initial=[1.0, 0.0], ambiguity=L1Ball(0.2))
    r = train(m, variant="robust-constrained", algorithm="epigraph", rng=0, config=PGConfig(budget_margin=0.6))
    assert r.epigraph["status"] == "infeasible" and r.epigraph["training_budget"] == 0.5 - 0.6
    assert r.certificate is not None and r.certificate.model_digest == m.digest(), r.certificate
    assert float(r.certificate.threshold) == m.budget and r.certificate.verdict == certify(m, r.policy).verdict
    path = save_model(m, tmp_path / "m.json")
    assert main(["train", str(path), "--variant", "robust-constrained", "--budget-margin", "0.6", "--quiet",
                 "--out", str(tmp_path / "r.json")]) == 0
    err = capsys.readouterr().err
    assert ("no policy meets the training budget d0 - margin = -0.1" in err
            and f"certified: {r.certificate.verdict}" in err), err


def test_the_monte_carlo_epigraph_trains_against_d0_minus_the_margin():
    """Regression (the PG review, from the code): the Monte Carlo epigraph ignored `budget_margin` (its
    F_b used d0). Every recorded F is max(vhat - b, kappa (uhat - (d0 - margin))) of its own estimates."""
    P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.1, 0.9]]])
    m = RCMDP(transitions=P, costs=[[1.0, 2.0], [3.0, 0.5]], constraint_costs=[[0.0, 1.0], [1.0, 0.0]], budget=3.0,
              gamma=0.9, initial=[1.0, 0.0], ambiguity=L1Ball(0.2))
    margin = 0.7
    r = train(m, variant="robust-constrained", algorithm="epigraph", gradient="monte-carlo", iterations=40, rng=0,
              config=PGConfig(budget_margin=margin, batch_size=8))
    h = r.history
    kappa = float(np.max(np.abs(m.costs))) / float(np.max(np.abs(m.constraint_costs)))
    want = np.maximum(h["vhat"] - h["b"], kappa * (h["uhat"] - (m.budget - margin)))
    assert np.array_equal(h["F"], want), np.max(np.abs(h["F"] - want))
    assert r.epigraph["training_budget"] == m.budget - margin
    assert r.certificate is not None and float(r.certificate.threshold) == m.budget


def test_time_limit_is_not_spent_on_the_kernels_compilation(stall_model, monkeypatch):
    """A cold numba cache once made a 12 s budget end at the first threshold (inventory: vhat 91.6, not -256.34).

    ``warm_up`` (compilation) runs before the clock starts: a warm-up that takes longer than the whole
    ``time_limit`` must still leave the search its full budget, so it decides thresholds and returns a
    certified feasible policy within 2% of the reference (the same tolerance as the unlimited run's).
    """
    import time as _time

    import rcmdp_lp._epigraph as E

    calls = []

    def slow_warm_up():
        calls.append(1)
        _time.sleep(1.5)

    monkeypatch.setattr(E, "warm_up", slow_warm_up)
    sol = epigraph_solve(stall_model, time_limit=1.0, rng=0)
    assert calls == [1]
    assert len(sol.trace) >= 1, f"no bisection step in the 1 s budget: {sol.status}"
    assert sol.feasible and sol.certified, sol.status
    free = epigraph_solve(stall_model, rng=0)
    assert sol.vhat <= free.vhat + 0.02 * abs(free.vhat), (sol.vhat, free.vhat, sol.status)


@pytest.mark.parametrize("sparse_rows", [False, True])
def test_budget_on_min_uhat_is_bisected_not_returned(sparse_rows):
    """Regression: with ``d0 = min uhat`` within the float margin the solver returned the constraint
    minimiser as "converged" (bracket [3.83, 4.82] here), though with a zero constraint cost and d0 = 0
    every policy is feasible and the optimum is the robust cost optimum (robust policy iteration)."""
    from scipy import sparse

    from rcmdp_lp import solve_robust_mdp

    rng = np.random.default_rng(11)
    S, A = 3, 2
    m = RCMDP(transitions=rng.dirichlet(np.ones(S), size=(S, A)), costs=rng.uniform(0, 1, (S, A)),
              constraint_costs=np.zeros((S, A)), budget=0.0, gamma=0.9, initial=np.ones(S) / S,
              ambiguity=L1Ball(0.3))
    if sparse_rows:
        m = m.replace(transitions=sparse.csr_array(np.asarray(m.transitions).reshape(S * A, S)))
    opt = solve_robust_mdp(m, certified=False).value
    sol = epigraph_solve(m, rng=0, time_limit=30)
    assert sol.feasible and sol.certified and certify(m, sol.policy).verdict == "meets", sol
    assert abs(sol.vhat - opt) <= 1e-6 * (1 + abs(opt)) and sol.b_hi - sol.b_lo <= 1e-5 * (1 + abs(opt)), (sol, opt)
    assert sol.check(m), sol


def _corridor(L: int = 40, d0: float = 3.0, gamma: float = 0.99) -> RCMDP:
    """A corridor to an absorbing goal: walk right (p 0.5), dash right (p 0.95, constraint cost 1), or two
    ways back (p 0.9). The uniform policy drifts back: its vhat is on the plateau near 1 / (1 - gamma)."""
    S, A = L, 4
    P = np.zeros((S, A, S))
    c, d = np.ones((S, A)), np.zeros((S, A))
    for s in range(S):
        if s == S - 1:
            P[s, :, s], c[s] = 1.0, 0.0
            continue
        r, back = s + 1, max(s - 1, 0)
        P[s, 0, r] += 0.5
        P[s, 0, s] += 0.5
        P[s, 1, r] += 0.95
        P[s, 1, s] += 0.05
        d[s, 1] = 1.0
        for a in (2, 3):
            P[s, a, back] += 0.9
            P[s, a, s] += 0.1
    p0 = np.zeros(S)
    p0[0] = 1.0
    return RCMDP(transitions=P, costs=c, constraint_costs=d, budget=d0, gamma=gamma, initial=p0,
                 ambiguity=L1Ball(0.1, support_only=True))


def test_a_warm_start_on_a_plateau_is_not_taken_as_local_evidence():
    """Defect (50 x 50 gridworld, a random warm start): every inner solve stalled on the plateau where the
    warm start sat, each threshold was refuted "infeasible-local", and the solver returned vhat = 100 as
    "converged". A stall now refutes a threshold only if no known point (the Lagrangian minimiser, the
    incumbent, pi_d) has a smaller F_b; otherwise the solve is retried from that point. On this corridor
    the old code ended 0.09% above the default run from every random start (55.49375 against 55.44253)."""
    m = _corridor()
    ref = epigraph_solve(m, rng=0, time_limit=60, certify=False)
    assert ref.status == "converged"
    for seed in range(3):
        warm = np.random.default_rng(seed).dirichlet(np.ones(m.A), size=m.S)
        assert robust_evaluate(m, warm, which="cost").value > 0.99 / (1 - m.gamma)  # the start is on the plateau
        s = epigraph_solve(m, rng=0, time_limit=60, certify=False, warm=warm)
        assert s.feasible and s.vhat <= ref.vhat * (1 + 2e-4), (seed, s.vhat, ref.vhat, [t.decision for t in s.trace])
        assert any(t.restarts > 0 for t in s.trace), seed  # the retry is what found it


def test_the_polish_takes_a_first_order_step_the_bisection_missed():
    """Regression (the study's Garnet model, S = 20, A = 4, tests/data): the bisection alone converges at vhat
    5.649028 (5.648920 with an earlier version), where the inner solves stall near a kink of the constraint and refute feasible thresholds on
    local evidence; check_optimality certifies a better policy there. The polish (the stationarity LP at the
    incumbent, a line search, the bisection resumed) ends at 5.645463, a point the same check passes."""
    from pathlib import Path

    from rcmdp_lp import load_model
    from rcmdp_pg import check_optimality

    m = load_model(Path(__file__).parent / "data" / "garnet_near_kink.json")
    raw = epigraph_solve(m, rng=0, polish=0)
    sol = epigraph_solve(m, rng=0)
    assert raw.certified and sol.certified and sol.feasible, (raw, sol)
    assert sol.vhat < raw.vhat - 1e-3, (sol.vhat, raw.vhat)  # 5.645462 against 5.649028
    bad, good = check_optimality(m, raw.policy), check_optimality(m, sol.policy)
    assert not bad.ok and bad.improvement is not None, str(bad)
    assert good.ok and good.stationary and good.improvement is None, str(good)
    assert sol.b_lo <= sol.vhat and sol.lower_bound <= sol.vhat
    with pytest.raises(ValueError, match=r"`polish` must be a non-negative integer, got -1"):
        epigraph_solve(m, polish=-1)
