"""Tests of the large gridworld (rcmdp_lp.domains.gridworld, sides 2..1000): rows, hazards, constraint, budget."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from rcmdp_lp import domains, evaluate
from rcmdp_lp.domains import GRIDWORLD_MAX_DENSE_SIDE, GRIDWORLD_MAX_RULE_SIDE, GRIDWORLD_MAX_SIDE, gridworld

MOVES = {0: (-1, 0), 1: (0, 1), 2: (1, 0), 3: (0, -1)}  # up, right, down, left


def brute_rows(side: int, slip: float) -> np.ndarray:
    """The (S*A, S) transition matrix by a loop over states and actions (independent of the builder)."""
    S, A = side * side, 4
    P = np.zeros((S * A, S))
    for s in range(S):
        r, c = divmod(s, side)
        for a in range(A):
            if s == S - 1:
                P[s * A + a, s] = 1.0
                continue
            for d, pr in ((a, 1.0 - slip), ((a + 1) % 4, slip / 2), ((a + 3) % 4, slip / 2)):
                nr, nc = r + MOVES[d][0], c + MOVES[d][1]
                t = nr * side + nc if 0 <= nr < side and 0 <= nc < side else s
                P[s * A + a, t] += pr
    return P


@pytest.mark.parametrize("side,slip", [(2, 0.2), (3, 0.0), (5, 0.3), (7, 1.0), (12, 0.2), (25, 0.1)])
def test_rows_equal_brute_force_and_coo_rows(side, slip):
    d = gridworld(side, slip=slip, hazard_density=0.2, rng=1, budget=1.0, sparse=True)
    m = d.model
    assert m.is_sparse and m.S == side * side and m.A == 4
    P = m.rows_csr()
    ref = brute_rows(side, slip)
    # identical to the brute-force loop up to rounding of the row normalisation (tolerance 1e-15 absolute)
    assert np.max(np.abs(P.toarray() - ref)) <= 1e-15, (side, slip)
    nnz_row = np.diff(P.indptr)
    assert nnz_row.max() <= 3 <= 5 and nnz_row.min() >= 1, (side, slip, nnz_row.max())
    assert np.max(np.abs(np.asarray(P.sum(axis=1)).ravel() - 1.0)) <= 1e-12
    assert np.count_nonzero(ref) == P.nnz  # no explicit zeros stored, no entry missing
    if side <= GRIDWORLD_MAX_DENSE_SIDE:
        rows, cols, probs = domains.gridworld_rows(side, slip)
        coo = np.zeros((m.S * m.A, m.S))
        np.add.at(coo, (rows, cols), probs)
        dense = gridworld(side, slip=slip, hazard_density=0.2, rng=1, budget=1.0)
        assert not dense.model.is_sparse
        assert np.array_equal(dense.model.transitions.reshape(m.S * m.A, m.S), coo)
        assert np.array_equal(dense.model.transitions, P.toarray().reshape(m.S, m.A, m.S))
        assert np.array_equal(dense.model.constraint_costs, m.constraint_costs)
        assert dense.params["hazards"] == d.params["hazards"]


def test_hazards_reproducible_by_seed_and_never_start_or_goal():
    a = gridworld(60, hazard_density=0.3, rng=5, budget=2.0)
    b = gridworld(60, hazard_density=0.3, rng=5, budget=2.0)
    c = gridworld(60, hazard_density=0.3, rng=6, budget=2.0)
    assert a.model.is_sparse and a.params["sparse"] is True  # side 60 > 40: sparse by default
    assert a.model.digest() == b.model.digest() and a.params["hazards"] == b.params["hazards"]
    assert a.params["hazards"] != c.params["hazards"] and a.model.digest() != c.model.digest()
    g1 = gridworld(60, hazard_density=0.3, rng=np.random.default_rng(5), budget=2.0)
    assert g1.params["hazards"] == a.params["hazards"] and g1.params["seed"] is None
    hz = np.array(a.params["hazards"])
    S = a.model.S
    assert 0 not in hz and S - 1 not in hz and a.params["n_hazards"] == hz.size
    # the count is Binomial(S - 2, 0.3): within 5 standard deviations of the mean
    mean, sd = 0.3 * (S - 2), np.sqrt(0.3 * 0.7 * (S - 2))
    assert abs(hz.size - mean) <= 5 * sd, (hz.size, mean, sd)
    fresh = gridworld(45, rng=None, budget=1.0)
    assert fresh.params["seed"] is not None
    assert gridworld(45, rng=fresh.params["seed"], budget=1.0).model.digest() == fresh.model.digest()


@pytest.mark.parametrize("side,slip", [(4, 0.2), (6, 0.4)])
def test_constraint_cost_only_on_hazards_and_counts_entries(side, slip):
    """d(s, a) = 1 exactly on hazard states; its value is gamma x the discounted moves onto hazard cells.

    Independent route: the transition cost 1[s' is a hazard] averaged over the (nominal) row,
    dH(s, a) = P(s, a, H), evaluated for the same policy: sum_t gamma^t P(s_{t+1} in H) and the state
    cost's sum_t gamma^t P(s_t in H) differ by the factor gamma because the start is never a hazard.
    """
    d = gridworld(side, slip=slip, hazard_density=0.35, rng=2, gamma=0.9, budget=1.0)
    m = d.model
    hz = np.zeros(m.S, dtype=bool)
    hz[d.params["hazards"]] = True
    assert hz.any()
    D = np.asarray(m.constraint_costs)
    assert D.shape in ((m.S,), (m.S, m.A))
    D2 = D if D.ndim == 2 else np.repeat(D[:, None], m.A, axis=1)
    assert np.array_equal(D2 != 0, np.repeat(hz[:, None], m.A, axis=1)) and set(np.unique(D2)) <= {0.0, 1.0}
    pi = np.random.default_rng(0).dirichlet(np.ones(m.A), size=m.S)
    u_state = evaluate(m, pi, which="constraint").value
    dH = m.transitions[:, :, hz].sum(axis=2)
    from rcmdp_lp import RCMDP

    m_enter = RCMDP(transitions=m.transitions, costs=m.costs, constraint_costs=dH, budget=1.0, gamma=m.gamma,
                    initial=m.initial, ambiguity=m.ambiguity)
    u_enter = evaluate(m_enter, pi, which="constraint").value
    assert abs(u_state - m.gamma * u_enter) <= 1e-12 * (1.0 + abs(u_state)), (u_state, u_enter)


def test_sparse_midpoint_rule_agrees_with_dense_u_min():
    """The value-iteration rule (sparse) against the policy-iteration rule (dense) on the same grid."""
    for side, seed in ((6, 0), (9, 3)):
        ds = gridworld(side, rng=seed, sparse=True).params
        dd = gridworld(side, rng=seed).params
        assert ds["budget_rule"] == "midpoint-vi" and dd["budget_rule"] == "midpoint"
        assert abs(ds["u_min"] - dd["u_min"]) <= 1e-12 * (1 + abs(dd["u_min"])), (side, ds["u_min"], dd["u_min"])
        assert ds["u_min"] <= ds["budget"] <= ds["u_cost_optimal"]
        assert ds["budget"] == 0.5 * (ds["u_min"] + ds["u_cost_optimal"])


def test_errors():
    with pytest.raises(ValueError, match=r"`side` must be an integer in \[2, 1000\]"):
        gridworld(GRIDWORLD_MAX_SIDE + 1, budget=1.0)
    with pytest.raises(ValueError, match=r"`budget` must be given for side > 316"):
        gridworld(GRIDWORLD_MAX_RULE_SIDE + 1)
    with pytest.raises(ValueError, match=r"`side` must be <= 40 for dense"):
        gridworld(GRIDWORLD_MAX_DENSE_SIDE + 1, sparse=False, budget=1.0)
    with pytest.raises(ValueError, match=r"`sparse` must be None, True or False"):
        gridworld(4, sparse="yes")
    with pytest.raises(ValueError, match=r"Domain.sample_counts does not support sparse"):
        gridworld(50, budget=1.0).sample(10, rng=0)


@pytest.mark.slow
def test_million_states_build():
    """side = 1000: S = 10**6, the rows stochastic with <= 3 entries, built in O(S) memory."""
    import resource
    import time

    t0 = time.perf_counter()
    d = gridworld(GRIDWORLD_MAX_SIDE, budget=1.0)
    elapsed = time.perf_counter() - t0
    m = d.model
    P = m.rows_csr()
    assert m.S == 10**6 and isinstance(P, sp.csr_array) and P.nnz <= 3 * m.S * m.A
    assert np.diff(P.indptr).max() <= 3
    assert np.max(np.abs(np.asarray(P.sum(axis=1)).ravel() - 1.0)) <= 1e-12
    rss_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    assert elapsed < 60 and rss_gb < 4, (elapsed, rss_gb)


def test_gmres_reaches_the_float_floor_where_twelve_rounds_did_not():
    """Regression: the GMRES rounds stopped at 12, and on slowly mixing systems ended far above the float
    floor (here a 2,000-state cycle at gamma 0.99: residual 6e-4 on values of order 50). The cap is now 40
    rounds: residual 2.8e-11, not yet the floor (8e-13) on this worst case of GMRES (eigenvalues on the unit
    circle; the solver picks the LU for it). The independent route is the sparse LU of the same system, to
    1e-9 of the values; the residual must be below 1e-12 of them."""
    from rcmdp_lp._adversary import sparse_policy_values

    S, g = 2000, 0.99
    rows = np.arange(S)
    K = sp.csr_array((np.ones(S), (rows, (rows + 1) % S)), shape=(S, S))
    c, pi = np.random.default_rng(0).random((S, 1)), np.ones((S, 1))
    kry = sparse_policy_values(K, c, pi, g, method="gmres")
    lu = sparse_policy_values(K, c, pi, g, method="splu")
    scale = float(np.max(np.abs(lu.values)))
    assert kry.residual <= 1e-12 * scale, (kry.residual, kry.iterations)
    assert np.max(np.abs(kry.values - lu.values)) <= 1e-9 * scale, np.max(np.abs(kry.values - lu.values))


def test_solve_robust_mdp_passes_its_own_check_on_the_100_by_100_gridworld():
    """Regression: at gamma 0.99 the 12-round GMRES cap left the values 1.2e-6 off (evaluation residual 1.9e-7),
    and solve_robust_mdp's ok() failed on its own gap bound (1.9e-5 against 1e-5). Independent route: the
    residual of the returned values under the returned kernel, recomputed here."""
    from rcmdp_lp import solve_robust_mdp
    from rcmdp_lp._adversary import policy_matrix_csr

    m = gridworld(side=100)
    m = getattr(m, "model", m).replace(gamma=0.99)
    s = solve_robust_mdp(m, certified=False)
    Ppi = policy_matrix_csr(s.kernel, s.policy)
    res = float(np.max(np.abs((s.policy * m.costs).sum(axis=1) + m.gamma * (Ppi @ s.values) - s.values)))
    assert res <= 1e-12 * float(np.max(np.abs(s.values))), res
    assert s.ok() and s.value - s.lower <= 1e-6, (s.value, s.lower, s.residual)


def test_a_gmres_solve_that_stalls_is_redone_by_the_lu():
    """A 30,000-state cycle at gamma 0.999 (GMRES's worst case: the solver rule picks GMRES above 20,000 states):
    40 rounds end at a residual of 0.08 on values of about 500, so the solve falls back to the sparse LU
    (SPLU_FALLBACK_MAX_STATES). Independent route: the residual recomputed here, and the closed form of a
    cycle's values at a constant cost (c / (1 - gamma))."""
    from rcmdp_lp._adversary import sparse_occupancy, sparse_policy_values

    S, g = 30000, 0.999
    rows = np.arange(S)
    K = sp.csr_array((np.ones(S), (rows, (rows + 1) % S)), shape=(S, S))
    c, pi = np.random.default_rng(1).random((S, 1)), np.ones((S, 1))
    sol = sparse_policy_values(K, c, pi, g)
    res = float(np.max(np.abs(c[:, 0] + g * (K @ sol.values) - sol.values)))
    assert sol.method == "splu" and res <= 1e-12 * float(np.max(np.abs(sol.values))), (sol.method, res)
    const = sparse_policy_values(K, np.full((S, 1), 2.0), pi, g)
    np.testing.assert_allclose(const.values, 2.0 / (1.0 - g), rtol=1e-12)
    occ = sparse_occupancy(K, np.full(S, 1.0 / S), g)  # uniform p0 is stationary: d = p0 / (1 - gamma)
    np.testing.assert_allclose(occ.values, 1.0 / S / (1.0 - g), rtol=1e-12)
