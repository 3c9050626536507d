"""Building blocks of the study's budget sweep and robustness tests, each against an independent route.

- the budget grid and the nominal-scale budget rule (own linear solves over all deterministic policies);
- the t and Wilson intervals against scipy.stats on known data;
- edge-of-set models: inside the L1 ball exactly and on its boundary;
- the sweep's aggregation: shares and claims recounted by hand from the run records.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rcmdp_lp import domains
from rcmdp_pg.study import (budget_grid, budget_sweep, budget_sweep_specs, choose_budget, edge_transitions,
                            mean_ci, nominal_range, wilson_ci)


def test_budget_grid_spans_lo_to_hi():
    g = budget_grid(9)
    assert len(g) == 9 and g[0] == 0.02 and g[-1] == 1.0
    assert all(a < b for a, b in zip(g, g[1:]))
    assert np.allclose(g[1:], np.arange(1, 9) / 8)
    with pytest.raises(ValueError, match="`positions` must be an integer >= 2"):
        budget_grid(1)


def _all_deterministic_values(m, c):
    P = np.asarray(m.transitions)
    vals = []
    for acts in itertools.product(range(m.A), repeat=m.S):
        Ppi = P[np.arange(m.S), list(acts)]
        cpi = np.asarray(c)[np.arange(m.S), list(acts)]
        vals.append((float(m.initial @ np.linalg.solve(np.eye(m.S) - m.gamma * Ppi, cpi)), acts))
    return vals


def test_nominal_range_by_enumeration():
    m = domains.river_swim().sample(100, rng=3)  # S = 6, A = 2: 64 deterministic policies
    lo, hi = nominal_range(m)
    cons = _all_deterministic_values(m, m.constraint_costs)
    assert lo == pytest.approx(min(v for v, _ in cons), rel=1e-9)
    best = min(_all_deterministic_values(m, m.costs))[1]
    u_best = dict((a, v) for v, a in cons)[best]
    assert hi == pytest.approx(max(u_best, lo), rel=1e-9)
    b = choose_budget(m, 0.25)
    assert b.nominal_d0 == pytest.approx(lo + 0.25 * (hi - lo), rel=1e-12)


@settings(max_examples=25)
@given(st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=2, max_size=40),
       st.sampled_from([0.8, 0.9, 0.95, 0.99]))
def test_mean_ci_matches_scipy_t_interval(x, level):
    from scipy import stats

    a = np.array(x)
    m, lo, hi = mean_ci(a, level)
    if a.std(ddof=1) == 0:
        assert lo == hi == m
        return
    slo, shi = stats.t.interval(level, a.size - 1, loc=a.mean(), scale=stats.sem(a))
    assert lo == pytest.approx(slo, rel=1e-9, abs=1e-9) and hi == pytest.approx(shi, rel=1e-9, abs=1e-9), (x, level)


@settings(max_examples=25)
@given(st.integers(1, 200).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))),
       st.sampled_from([0.9, 0.95, 0.99]))
def test_wilson_matches_scipy_binomtest(kn, level):
    from scipy import stats

    k, n = kn
    p, lo, hi = wilson_ci(k, n, level)
    ci = stats.binomtest(k, n).proportion_ci(confidence_level=level, method="wilson")
    assert p == k / n
    assert lo == pytest.approx(ci.low, abs=1e-12) and hi == pytest.approx(ci.high, abs=1e-12), (k, n, level)


def test_interval_inputs_are_validated():
    with pytest.raises(ValueError, match="`x` must be a non-empty array"):
        mean_ci([])
    with pytest.raises(ValueError, match="`level` must be a number in"):
        mean_ci([1.0, 2.0], level=1.5)
    with pytest.raises(ValueError, match="0 <= k <= n"):
        wilson_ci(3, 2)


def test_edge_models_lie_in_the_ball_and_on_its_boundary():
    m = domains.garnet(S=6, A=3, branching=3, rng=1).sample(60, rng=0)
    pi = np.full((m.S, m.A), 1.0 / m.A)
    e = edge_transitions(m, [pi], random=20, rng=5)
    P = np.asarray(m.transitions)
    r = np.broadcast_to(np.asarray(m.radius, dtype=float), P.shape[:2])
    for K in np.concatenate([e["others"], e["random"]]):
        assert np.all(K >= 0) and np.allclose(K.sum(axis=2), 1.0, atol=1e-12)
        dist = np.abs(K - P).sum(axis=2)
        assert np.all(dist <= r + 1e-9), float((dist - r).max())  # in the set
        # on the boundary: at distance exactly the radius, or a simplex vertex (all mass on one state)
        vertex = np.isclose(K.max(axis=2), 1.0, atol=1e-12)
        assert np.all(np.isclose(dist, r, atol=1e-9) | vertex)
    # the worst case of pi for the constraint is the maximiser of pi's constraint value over the edge models
    from rcmdp_lp import robust_evaluate
    from rcmdp_pg.study import batch_policy_values

    u = batch_policy_values(np.concatenate([e["others"], e["random"]]), np.asarray(m.constraint_costs), pi,
                            m.gamma, np.asarray(m.initial))
    uhat = robust_evaluate(m, pi, which="constraint", method="vi").value
    assert u.max() == pytest.approx(uhat, rel=1e-7) and np.all(u <= uhat * (1 + 1e-9) + 1e-9)


@pytest.mark.slow
def test_budget_sweep_aggregates_by_hand(tmp_path):  # ~15 s unloaded, ~50 s on the shared machine
    kw = dict(algorithms=[], reference_seeds=[0], reference_time=0.5, iterations=20, epigraph_iterations=100,
              jobs=1, progress=False)
    r = budget_sweep(["river-swim"], [0, 1, 2], [0.25, 1.0], out_dir=tmp_path, **kw)
    assert len(r.records) == len(budget_sweep_specs(["river-swim"], [0, 1, 2], [0.25, 1.0], algorithms=[],
                                                    reference_seeds=[0]))
    recs = {(x["spec"]["seed"], x["spec"]["budget_position"], x["spec"]["variant"], x["spec"]["algorithm"]): x
            for x in r.records}
    rows = {(x["position"], x["row"]): x for x in r.rows()}
    for pos in (0.25, 1.0):
        rc = [recs[(s, pos, "robust-constrained", "auto")] for s in range(3)]
        k = sum(x["constraint_upper"] <= x["d0"] for x in rc)
        row = rows[(pos, "robust-constrained")]
        assert row["certified_meets"] == k / 3 and row["seeds"] == 3
        assert row["true_return_mean"] == pytest.approx(np.mean([-x["true_cost"] for x in rc]), rel=1e-12)
        # the unconstrained rows are trained once and judged against each position's d0
        nu = [recs[(s, 0.5, "nonrobust-unconstrained", "auto")] for s in range(3)]
        ru = [recs[(s, 0.5, "robust-unconstrained", "auto")] for s in range(3)]
        assert rows[(pos, "nonrobust-unconstrained")]["certified_meets"] == sum(
            a["constraint_upper"] <= b["d0"] for a, b in zip(nu, rc)) / 3
        cl = next(c for c in r.claims() if c["position"] == pos and c["row"] == "robust-constrained")
        # higher by more than rounding (a tie, e.g. at position 1 where the constraint stops binding, is not)
        c2 = sum(-a["true_cost"] + b["true_cost"] > 1e-9 * (abs(a["true_cost"]) + abs(b["true_cost"]))
                 for a, b in zip(rc, ru))
        assert cl["rc_beats_ru"] == c2 / 3
        assert (cl["rc_beats_ru_lo"], cl["rc_beats_ru_hi"]) == wilson_ci(c2, 3)[1:]
        # the nominal-scale baseline trains against its own budget
        nrc = recs[(0, pos, "nonrobust-constrained", "auto")]
        assert nrc["train_budget"] == pytest.approx(nrc["nominal_d0"]) and nrc["train_budget"] < nrc["d0"]
    assert len(r.references()) == 2 and all(x["lower"] <= x["upper"] for x in r.references())
    assert (tmp_path / "budget_sweep_river_swim.png").stat().st_size > 1000
    again = budget_sweep(["river-swim"], [0, 1, 2], [0.25, 1.0], out_dir=tmp_path, **kw)
    assert not again.computed and again.rows() == r.rows()  # resumed: nothing recomputed, same statistics
    assert math.isfinite(r.seconds)


def test_budget_sweep_claims_count_a_tie_as_not_higher():
    """Regression (scientific review): the budget sweep's claim shares used a strict ``>``, so two copies of
    one policy (at position 1 the constraint no longer binds and the robust-constrained row is the robust
    unconstrained optimum) "beat" each other by rounding noise; a tie counts as not higher."""
    from rcmdp_pg.study.budget_sweep import BudgetSweepResult

    def rec(seed, variant, ret, pos=1.0):
        return {"spec": {"domain": "garnet", "seed": seed, "budget_position": pos, "variant": variant,
                         "algorithm": "auto"},
                "d0": 10.0, "u_lo": 5.0, "u_hi": 14.0, "nominal_d0": 6.0, "true_cost": -ret, "robust_cost": -ret,
                "constraint_upper": 9.0, "true_constraint": 9.0, "nominal_constraint": 9.0, "train_budget": 10.0}

    r = 2.831044963822799
    records = []
    for seed, (nu, ru, rc) in enumerate([(r - 1.2e-14, r, r + 3e-15), (r + 1.0, r, r + 0.5)]):
        records += [rec(seed, "nonrobust-unconstrained", nu, 0.5), rec(seed, "robust-unconstrained", ru, 0.5),
                    rec(seed, "robust-constrained", rc)]
    res = BudgetSweepResult(records=tuple(records), computed=(), skipped=(), backend="serial", out_dir=".",
                            seconds=0.0, positions=(1.0,))
    (cl,) = [c for c in res.claims() if c["row"] == "robust-constrained"]
    # seed 0 ties everywhere (neither claim), seed 1 has clear differences (both claims)
    assert cl["seeds"] == 2 and cl["nonrobust_higher_return"] == 0.5 and cl["rc_beats_ru"] == 0.5, cl
