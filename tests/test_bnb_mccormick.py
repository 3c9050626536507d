"""The two-kernel McCormick box bound (rcmdp_lp._bnb_mccormick), a float study tool (docs/reference.md).

Independent route: brute force over a grid of policies inside the box, each
evaluated by exact adversary policy iteration (``robust_evaluate``); the
bound must not exceed the best grid policy that meets the budget, and it
must be exact at a point box.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rcmdp_lp import robust_evaluate
from rcmdp_lp._bnb_mccormick import mccormick_bound, occupancy_ranges
from rcmdp_lp._mdp import occupancy, robust_values

from strategies import binding_instance


def _grid_optimum(m, lo, hi, n=7):
    """min vhat over the feasible policies of a grid inside the box (A = 2: one coordinate per state)."""
    axes = [np.linspace(lo[s, 0], hi[s, 0], n) for s in range(m.S)]
    best = np.inf
    for xs in itertools.product(*axes):
        pi = np.array([[x, 1.0 - x] for x in xs])
        if np.any(pi[:, 1] < lo[:, 1] - 1e-12) or np.any(pi[:, 1] > hi[:, 1] + 1e-12):
            continue
        if float(m.initial @ robust_values(m, m.constraint_costs, pi)[0]) <= m.budget:
            best = min(best, float(m.initial @ robust_values(m, m.costs, pi)[0]))
    return best


@settings(max_examples=8)
@given(seed=st.integers(0, 10_000), w=st.sampled_from([0.05, 0.15, 0.4]), frac=st.sampled_from([0.3, 0.6]))
def test_bound_is_below_every_feasible_policy_of_the_box(seed, w, frac):
    m = binding_instance(seed, S=2, A=2, frac=frac)
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, 1, m.S)
    centre = np.column_stack([x, 1 - x])
    lo, hi = np.clip(centre - w, 0, 1), np.clip(centre + w, 0, 1)
    b = mccormick_bound(m, lo, hi, centre).bound
    opt = _grid_optimum(m, lo, hi)
    scale = float(np.abs(m.costs).max()) / (1 - m.gamma)
    assert b <= opt + 1e-9 * scale, f"seed {seed}, w {w}: McCormick {b} above the grid optimum {opt}"


@settings(max_examples=8)
@given(seed=st.integers(0, 10_000))
def test_exact_at_a_point_box(seed):
    m = binding_instance(seed, S=3, A=2, frac=0.9)
    rng = np.random.default_rng(seed)
    pi = rng.dirichlet(np.ones(2), size=3)
    v = robust_evaluate(m, pi).value
    u = robust_evaluate(m, pi, which="constraint").value
    b = mccormick_bound(m, pi.copy(), pi.copy(), pi).bound
    if u <= m.budget - 1e-9:
        assert abs(b - v) <= 1e-6 * (1 + abs(v)), f"seed {seed}: point-box bound {b} != vhat {v}"
    else:  # the only policy violates the budget under its own worst kernel: the LP is infeasible
        assert b == np.inf or b >= v - 1e-6 * (1 + abs(v)), f"seed {seed}: {b} vs vhat {v}, uhat {u} > d0"


def test_occupancy_ranges_contain_every_box_policy():
    m = binding_instance(3, S=3, A=2)
    rng = np.random.default_rng(0)
    centre = rng.dirichlet(np.ones(2), size=3)
    lo, hi = np.clip(centre - 0.2, 0, 1), np.clip(centre + 0.2, 0, 1)
    _, K = robust_values(m, m.costs, centre)
    Xlo, Xhi, _, _ = occupancy_ranges(m, K, lo, hi)
    for _ in range(200):
        t = rng.uniform(0, 1, 3)
        x = lo[:, 0] + t * (hi[:, 0] - lo[:, 0])
        pi = np.column_stack([x, 1 - x])
        if np.any(pi[:, 1] < lo[:, 1] - 1e-12) or np.any(pi[:, 1] > hi[:, 1] + 1e-12):
            continue
        X = occupancy(m, K, pi)
        assert np.all(X >= Xlo - 1e-9) and np.all(X <= Xhi + 1e-9), (X, Xlo, Xhi)


@pytest.mark.slow
def test_separate_kernels_beat_the_shared_bound_on_the_inventory():
    """The measurement of docs/reference.md: a box of half-width 0.03 around the inventory's epigraph policy."""
    from rcmdp_lp._epigraph import epigraph_solve
    from rcmdp_lp._mdp import full_box
    from rcmdp_lp._reference import _Lagrangian, default_lam_max
    from rcmdp_pg.study import StudyConfig, study_data

    _, _, m, _, _ = study_data(StudyConfig(domain="inventory"))
    pi = epigraph_solve(m, rng=0, time_limit=60, certify=False).policy
    lo, hi = np.clip(pi - 0.03, 0, 1), np.clip(pi + 0.03, 0, 1)
    lmax = default_lam_max(m, *full_box(m.S, m.A))[0]
    shared = _Lagrangian(m, lo, hi).grid_search(lmax, 15, 20, 1e-10 * (1 + lmax)).bound
    mc = mccormick_bound(m, lo, hi, pi).bound
    v = robust_evaluate(m, pi).value
    assert shared < v - 0.5, (shared, v)  # the shared adversary loses at least 0.5 here
    assert mc > shared + 0.5 and mc <= v + 1e-6, (mc, shared, v)
