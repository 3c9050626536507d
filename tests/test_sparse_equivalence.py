"""Dense and sparse representations of one model give the same answers (docs/sparse.md).

Every property draws a random small model (L1, L-infinity, weighted L1 with
``support_only``; ``support_only`` on or off where supported) and compares
the sparse route (CSR rows, sparse kernels, sparse LU) with the dense one
(the independent dense kernels and dense LU) to 1e-12 relative to the
values' scale.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import sparse

import rcmdp_lp as r
from rcmdp_lp._mdp import robust_values

from strategies import policies, prob_rows, sparse_capable_models, value_vectors, ambiguity_sets

RTOL = 1e-12


def _close(a, b, what):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    scale = max(1.0, float(np.max(np.abs(b))) if b.size else 0.0)
    err = float(np.max(np.abs(a - b))) / scale if a.size else 0.0
    assert err <= RTOL, f"{what}: relative difference {err:.3g} > {RTOL:g}\nsparse={a!r}\ndense={b!r}"


def _dense_kernel(K, S, A):
    return K.toarray().reshape(S, A, S) if sparse.issparse(K) else np.asarray(K)


@settings(max_examples=40)
@given(data=st.data())
def test_worst_case_on_sparse_rows_matches_dense(data):
    S = data.draw(st.integers(1, 7), label="S")
    R = data.draw(st.integers(1, 6), label="R")
    P = data.draw(prob_rows((R, S)), label="P")
    v = data.draw(value_vectors(S), label="v")
    amb = data.draw(ambiguity_sets(R, 1, radius=data.draw(st.sampled_from([0.0, 0.05, 0.3, 1.0, 2.5]))), label="amb")
    if amb.kind == "weighted_l1":
        amb = r.WeightedL1Ball(amb.radius, amb.weights.reshape(-1, amb.weights.shape[-1])[:R, :1].repeat(S, 1)
                               if amb.weights.shape[-1] == 1 else np.ones((R, S)) * 1.5, support_only=True)
    pd, vd = r.worst_case(P, v, amb)
    ps, vs = r.worst_case(sparse.csr_array(P), v, amb)
    assert isinstance(ps, sparse.csr_array) and ps.has_canonical_format, type(ps)
    _close(vs, vd, f"worst_case values ({amb!r})")
    _close(ps @ v, vd, "sparse rows' values")
    assert amb.contains(ps.toarray(), P, tol=1e-12).all(), (amb, ps.toarray(), P)


@settings(max_examples=30)
@given(pair=sparse_capable_models(), data=st.data())
def test_evaluate_and_robust_evaluate_match_dense(pair, data):
    m, s = pair
    pi = data.draw(policies(m.S, m.A), label="pi")
    for which in ("cost", "constraint"):
        e_d, e_s = r.evaluate(m, pi, which=which), r.evaluate(s, pi, which=which)
        _close(e_s.values, e_d.values, f"evaluate {which} ({m!r})")
        assert e_s.method == "splu" and e_s.residual <= 1e-12 * max(1.0, np.max(np.abs(e_d.values))), e_s
    for method in ("pi", "vi"):
        d, sp_ = r.robust_evaluate(m, pi, method=method), r.robust_evaluate(s, pi, method=method)
        _close(sp_.values, d.values, f"robust_evaluate {method} ({m!r})")
        assert sparse.issparse(sp_.kernel) and sp_.kernel.shape == (m.S * m.A, m.S)
        assert sp_.ok(), (method, sp_.residual, sp_.kernel_violation, m)
        if method == "pi":  # the exact route's sparse kernel attains the values: v = c^pi + gamma P^pi_K v
            _close(r.evaluate(m, pi, transitions=_dense_kernel(sp_.kernel, m.S, m.A)).values, d.values,
                   "values under the sparse worst kernel")


@settings(max_examples=30)
@given(pair=sparse_capable_models(), data=st.data())
def test_robust_values_and_solvers_match_dense(pair, data):
    m, s = pair
    pi = data.draw(policies(m.S, m.A), label="pi")
    vd, _ = robust_values(m, m.costs, pi)
    vs, Ks = robust_values(s, s.costs, pi)
    _close(vs, vd, f"robust_values ({m!r})")
    a, b = r.solve_mdp(m), r.solve_mdp(s)
    _close(b.values, a.values, "solve_mdp")
    a, b = r.solve_robust_mdp(m, certified=False), r.solve_robust_mdp(s, certified=False)
    _close(b.values, a.values, f"solve_robust_mdp ({m!r})")
    assert b.ok() and sparse.issparse(b.kernel), b


def test_sparse_refusals_name_the_set_and_the_way_out():
    P = np.array([[[0.5, 0.5], [1.0, 0.0]], [[0.0, 1.0], [0.3, 0.7]]])
    base = dict(costs=np.ones((2, 2)), constraint_costs=np.zeros(2), budget=0.0, gamma=0.9, initial=[1.0, 0.0])
    pi = np.full((2, 2), 0.5)
    w = r.RCMDP(transitions=P, ambiguity=r.WeightedL1Ball(0.2, np.ones((2, 2, 2))), **base).to_sparse()
    with pytest.raises(ValueError, match=r"WeightedL1Ball on sparse transitions needs support_only=True"):
        r.robust_evaluate(w, pi)
    sr = r.RCMDP(transitions=P, ambiguity=r.SRectL1Ball(0.2), **base).to_sparse()
    with pytest.raises(ValueError, match=r"SRectL1Ball does not support sparse transitions yet; use model.to_dense"):
        r.robust_evaluate(sr, pi)
    with pytest.raises(ValueError, match=r"SRectL1Ball does not support sparse transitions yet"):
        r.solve_robust_mdp(sr, certified=False)
    l1 = r.RCMDP(transitions=P, ambiguity=r.L1Ball(0.2), **base).to_sparse()
    with pytest.raises(ValueError, match=r"method='lp'\) does not support sparse transitions yet"):
        r.robust_evaluate(l1, pi, method="lp")
    with pytest.raises(ValueError, match=r"`method` must be 'fast' for sparse `nominal` rows"):
        r.worst_case(l1.transitions, np.ones(2), r.L1Ball(0.1), method="lp")
    with pytest.raises(ValueError, match=r"`nominal\[1\]` sums to 0.5"):
        r.worst_case(sparse.csr_array(np.array([[1.0, 0.0], [0.5, 0.0]])), np.ones(2), r.L1Ball(0.1))


def _random_sparse(S, A, k, seed):
    rng = np.random.default_rng(seed)
    cols = np.stack([rng.choice(S, size=k, replace=False) for _ in range(S * A)])
    cols.sort(axis=1)
    w = rng.dirichlet(np.ones(k), size=S * A)
    P = sparse.csr_array((w.reshape(-1), cols.reshape(-1), np.arange(0, S * A * k + 1, k)), shape=(S * A, S))
    return r.RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random(S), budget=1.0, gamma=0.95,
                   initial=np.full(S, 1.0 / S), ambiguity=r.L1Ball(0.3)), rng.dirichlet(np.ones(A), size=S)


def test_gmres_and_sparse_lu_agree_to_the_float_floor():
    from rcmdp_lp._adversary import sparse_policy_values

    m, pi = _random_sparse(400, 3, 4, seed=5)
    lu = sparse_policy_values(m.transitions, m.costs, pi, m.gamma, method="splu")
    kr = sparse_policy_values(m.transitions, m.costs, pi, m.gamma, method="gmres")
    dense = r.evaluate(m.to_dense(), pi)
    assert lu.method == "splu" and kr.method == "gmres" and kr.iterations > 0
    scale = float(np.max(np.abs(dense.values)))
    for sol in (lu, kr):
        assert sol.residual <= 64 * np.finfo(float).eps * 2 * scale, (sol.method, sol.residual)
        assert np.max(np.abs(sol.values - dense.values)) <= 1e-12 * scale, sol.method


@pytest.mark.slow
def test_large_sparse_robust_evaluation_pi_and_vi_agree():
    """S = 20,000 (GMRES solves): adversary policy iteration and value iteration agree within their bounds."""
    m, pi = _random_sparse(20_000, 4, 5, seed=7)
    a = r.robust_evaluate(m, pi, method="pi")
    b = r.robust_evaluate(m, pi, method="vi", tol=1e-12)
    assert a.ok() and b.ok(), (a.residual, b.residual)
    gap = float(np.max(np.abs(a.values - b.values)))
    assert gap <= a.error_bound + b.error_bound + 1e-12 * float(np.max(np.abs(a.values))), (gap, a.error_bound, b.error_bound)
    assert a.kernel.nnz <= m.nnz + m.S * m.A


@pytest.mark.parametrize("support_only", [False, True])
def test_values_only_sparse_kernel_matches_the_dense_kernel_on_every_branch(support_only):
    """``l1_values_csr`` (one pass when the first donor gives all of eps) against the dense compiled kernel.

    Rows of 1-6 entries over 40 states, radii from 0 to beyond the simplex, values with ties: the
    cases cover the one-pass exit (the smallest donor holds eps), several donors, the point mass, eps 0
    and a row whose only entry is i*. Tolerance 1e-14 of the values' scale (rounding of the sums).
    """
    from rcmdp_lp.sets import _kernels
    from rcmdp_lp.sets._sparse_kernels import l1_values_csr

    rng = np.random.default_rng(7)
    R, S = 600, 40
    P = np.zeros((R, S))
    for row in range(R):
        k = int(rng.integers(1, 7))
        cols = rng.choice(S, size=k, replace=False)
        P[row, cols] = rng.dirichlet(np.ones(k) * (0.3 if row % 3 == 0 else 3.0))
    P[0] = 0.0
    P[0, 5] = 1.0  # one entry
    v = np.round(rng.normal(size=S), 1)  # ties
    P[1] = 0.0
    P[1, int(S - 1 - np.argmax(v[::-1]))] = 1.0  # the only entry is i*
    psi = rng.choice([0.0, 0.01, 0.05, 0.2, 0.6, 1.5, 2.5], size=R)
    _, want = _kernels.l1_rows(np.ascontiguousarray(P), v, psi, support_only)
    C = sparse.csr_array(P)
    C.sort_indices()
    got = l1_values_csr(C.indptr, C.indices, C.data, v, psi, support_only)
    err = np.abs(got - want).max()
    assert err <= 1e-14 * max(1.0, np.abs(v).max()), (err, support_only)


def test_worst_case_fast_check_of_canonical_rows_and_the_full_validation_of_the_rest():
    """``worst_case`` uses canonical valid CSR rows as they are (csr_rows_ok) and sends every other input to
    the model's validation: each defect is detected, and the answer equals that of the canonical rows."""
    from rcmdp_lp.sets._sparse_kernels import csr_rows_ok
    from rcmdp_lp._validation import tol_sum

    rng = np.random.default_rng(3)
    R, S = 9, 6
    P = rng.dirichlet(np.ones(S), size=R) * (rng.random((R, S)) < 0.6)
    P[:, 0] += 1e-3
    P /= P.sum(axis=1, keepdims=True)
    v = rng.normal(size=S)
    C = sparse.csr_array(P)
    assert csr_rows_ok(C, S, tol_sum(S)) and csr_rows_ok(sparse.csr_matrix(P), S, tol_sum(S))
    ref = r.worst_case(C, v, r.L1Ball(0.3))
    # defects, each caught by the fast check
    unsorted = sparse.csr_array((np.concatenate([C.data[C.indptr[i]:C.indptr[i + 1]][::-1] for i in range(R)]),
                                 np.concatenate([C.indices[C.indptr[i]:C.indptr[i + 1]][::-1] for i in range(R)]),
                                 C.indptr.copy()), shape=C.shape)
    j0 = int(np.flatnonzero(P[0] == 0)[0])
    Q = P.copy()
    Q[0, j0] = 1.0
    zeros = sparse.csr_array(Q)
    zeros.data[j0 - int(np.count_nonzero(P[0, :j0] == 0))] = 0.0  # row 0 is P[0] with an explicit zero stored
    assert np.array_equal(zeros.toarray(), P) and zeros.nnz == C.nnz + 1
    off = sparse.csr_array(C * (1 + 1e-11))  # off by more than rounding: normalised
    for name, X in (("unsorted", unsorted), ("explicit zero", zeros), ("coo", C.tocoo()), ("off", off)):
        assert not csr_rows_ok(X, S, tol_sum(S)), name
        got = r.worst_case(X, v, r.L1Ball(0.3))
        assert np.max(np.abs(got[1] - ref[1])) <= 1e-15 and abs(got[0] - ref[0]).max() <= 1e-15, name
    bad = C.copy()
    bad.data[2] = np.nan
    assert not csr_rows_ok(bad, S, tol_sum(S))
    with pytest.raises(ValueError, match=r"`nominal\[0, \d\]` is nan, expected a finite number"):
        r.worst_case(bad, v, r.L1Ball(0.3))
    bad = C.copy()
    bad.data[0] = -bad.data[0]
    with pytest.raises(ValueError, match=r"expected a probability >= 0"):
        r.worst_case(bad, v, r.L1Ball(0.3))
    bad = C.copy()
    bad.data[C.indptr[1]] += 0.25
    with pytest.raises(ValueError, match=r"`nominal\[1\]` sums to"):
        r.worst_case(bad, v, r.L1Ball(0.3))


@pytest.mark.parametrize("support_only", [False, True])
def test_whole_simplex_fast_path_equals_the_numpy_greedy(support_only):
    """Radius >= 2 (the ball holds the simplex): the compiled CSR kernel's shortcut (no scan of the row)
    gives the numpy greedy's rows exactly, ties included (the last maximiser of v takes the mass); the other
    rows (radius 1.5, 1.99) take the general greedy, equal up to rounding."""
    from rcmdp_lp.sets.l1 import l1_worst

    rng = np.random.default_rng(11)
    R, S = 40, 8
    P = rng.dirichlet(np.ones(S), size=R) * (rng.random((R, S)) < 0.5)
    P[np.arange(R), rng.integers(0, S, R)] += 0.1
    P /= P.sum(axis=1, keepdims=True)
    for v in (rng.normal(size=S), np.round(rng.normal(size=S)), np.zeros(S)):  # the last two with ties
        psi = rng.choice([1.5, 1.99, 2.0, 2.5, 40.0], size=R)
        amb = r.L1Ball(psi, support_only=support_only)
        Ks, vs = r.worst_case(sparse.csr_array(P), v, amb)
        Kd = l1_worst(P, v, psi, support_only)
        whole = psi >= 2.0
        assert np.array_equal(Ks.toarray()[whole], Kd[whole]), (v, psi, Ks.toarray(), Kd)
        assert np.max(np.abs(Ks.toarray() - Kd)) <= 1e-15, (v, psi)  # the rows of the general greedy
        assert np.max(np.abs(vs - Kd @ v)) <= 1e-15 * max(1.0, np.abs(v).max())


def test_gmres_warm_start_and_the_transposed_solve_agree_with_dense_lu():
    """sparse_policy_values from a nearby start equals the cold solve, and sparse_occupancy (GMRES on the
    transposed CSC view) equals the dense LU of ``(I - gamma P^T) d = p0``, both to the float floor."""
    from rcmdp_lp._adversary import policy_matrix_csr, sparse_occupancy, sparse_policy_values

    m, pi = _random_sparse(400, 3, 4, seed=8)
    cold = sparse_policy_values(m.transitions, m.costs, pi, m.gamma, method="gmres")
    x0 = cold.values * (1 + 1e-3 * np.random.default_rng(0).normal(size=m.S))
    warm = sparse_policy_values(m.transitions, m.costs, pi, m.gamma, method="gmres", x0=x0)
    scale = float(np.max(np.abs(cold.values)))
    assert 0 < warm.iterations < cold.iterations, (warm.iterations, cold.iterations)
    assert np.max(np.abs(warm.values - cold.values)) <= 1e-13 * scale
    Ppi = policy_matrix_csr(m.transitions, pi)
    d = sparse_occupancy(Ppi, m.initial, m.gamma, method="gmres")
    lu = sparse_occupancy(Ppi, m.initial, m.gamma, method="splu")
    ref = np.linalg.solve(np.eye(m.S) - m.gamma * Ppi.toarray().T, m.initial)
    dscale = float(np.max(np.abs(ref)))
    for sol in (d, lu):
        assert np.max(np.abs(sol.values - ref)) <= 1e-12 * dscale, sol.method
        assert sol.residual <= 64 * np.finfo(float).eps * 2 * dscale, (sol.method, sol.residual)
    assert d.method == "gmres" and d.iterations > 0


def test_replace_rows_csr_full_and_compact_equal_the_dense_selection():
    """The compiled row replacement of sparse adversary policy iteration: ``Knew`` with all rows or only the
    replacing ones (``compact``) gives ``np.where(mask, Knew, K)`` exactly, in canonical order."""
    from rcmdp_lp.sets._sparse_kernels import replace_rows_csr

    rng = np.random.default_rng(5)
    for R, S in ((1, 1), (9, 4), (60, 30)):
        K = sparse.random_array((R, S), density=0.3, format="csr", rng=rng)
        N = sparse.random_array((R, S), density=0.4, format="csr", rng=rng)
        mask = rng.random(R) < 0.4
        ref = np.where(mask[:, None], N.toarray(), K.toarray())
        for out in (replace_rows_csr(K, N, mask),
                    replace_rows_csr(K, sparse.csr_array(N[np.flatnonzero(mask)]), mask, compact=True)):
            assert np.array_equal(out.toarray(), ref), (R, S, mask)
            assert out.has_canonical_format and all(
                (np.diff(out.indices[out.indptr[i]:out.indptr[i + 1]]) > 0).all() for i in range(R))


def test_occupancy_lu_of_a_worst_case_kernel_does_not_fill_in(monkeypatch):
    """A worst-case kernel sends mass from every row to the state of largest value: a dense column of
    ``P^pi``, a dense row of its transpose. The occupancy solves factored the transpose, and SuperLU's column
    ordering and pivoting filled in (634 thousand entries for 12 thousand nonzeros here; 29 million and 3.6 s per
    factorisation at S = 10^4, where one exact-gradient PG iteration took 1.6 s against the 1 s goal). Now
    they factor ``I - gamma P^pi`` and solve with its transpose: the factors stay within a few times nnz,
    and the solution equals the dense solve."""
    from scipy.sparse import linalg as splinalg

    from rcmdp_lp import _adversary, _mdp
    from rcmdp_lp._adversary import policy_matrix_csr, sparse_occupancy

    S, A, k = 2000, 4, 5
    rng = np.random.default_rng(0)
    cols = (np.repeat(np.arange(S), A)[:, None] + np.arange(-2, 3)[None, :]) % S  # a cyclic band, as a grid
    P = sparse.csr_array((rng.dirichlet(np.ones(k), size=S * A).reshape(-1),
                          (np.repeat(np.arange(S * A), k), cols.reshape(-1))), shape=(S * A, S))
    m = r.RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random((S, A)), budget=9.0,
                gamma=0.95, initial=np.full(S, 1.0 / S), ambiguity=r.L1Ball(0.2))
    pi = np.random.default_rng(1).dirichlet(np.ones(A), size=S)
    K = sparse.csr_array(r.robust_evaluate(m, pi, which="cost", method="pi").kernel)
    Ppi = policy_matrix_csr(K, pi)
    assert np.bincount(Ppi.indices, minlength=S).max() == S  # the worst case's dense column
    fills = []
    real = splinalg.splu

    def counting(M, *args, **kw):
        lu = real(M, *args, **kw)
        fills.append((lu.L.nnz + lu.U.nnz, M.nnz))
        return lu

    monkeypatch.setattr(splinalg, "splu", counting)
    ref = np.linalg.solve(np.eye(S) - m.gamma * Ppi.toarray().T, m.initial)
    for d in (sparse_occupancy(Ppi, m.initial, m.gamma, method="splu").values, _mdp.occupancy(m, K, pi)):
        assert np.max(np.abs(d - ref)) <= 1e-12 * np.max(np.abs(ref))
    assert len(fills) == 2 and all(f <= 5 * n for f, n in fills), fills
    assert _adversary.sparse_solver_for(Ppi) == "splu"
