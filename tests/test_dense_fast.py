"""Fast dense paths: whole-simplex L1 rows, the fused kernel check, the dense GMRES, load-aware threads.

Each fast path is checked against an independent route: the numpy greedy and the cvxpy LP for the worst
rows, the set's generic kernel check, the dense LU for policy values, robust value iteration for
robust_evaluate.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import rcmdp_lp as r
from rcmdp_lp import _adversary
from rcmdp_lp.sets import _kernels
from rcmdp_lp.sets.base import AmbiguitySet
from strategies import prob_rows, value_vectors


@st.composite
def whole_simplex_rows(draw):
    """Rows (with zeros, ties in v) and an L1 radius at or above the whole-simplex threshold of some rows."""
    S = draw(st.integers(2, 8))
    R = draw(st.integers(1, 6))
    P = draw(prob_rows((R, S)))
    v = draw(value_vectors(S))
    psi = draw(st.sampled_from([2.0, 2.5, 1e6, 1.999999, 1.9]))
    return P, v, psi, draw(st.booleans())


@given(whole_simplex_rows())
@settings(max_examples=40)
def test_whole_simplex_rows_match_numpy(problem):
    P, v, psi, support_only = problem
    amb = r.L1Ball(psi, support_only=support_only)
    info = f"P={P.tolist()} v={v.tolist()} psi={psi} support_only={support_only}"
    pf, vf = r.worst_case(P, v, amb)
    pn, vn = r.worst_case(P, v, amb, method="numpy")
    scale = 1.0 + np.abs(v).max()
    assert np.max(np.abs(vf - vn)) <= 1e-12 * scale, info
    assert amb.contains(pf, P, tol=1e-12).all(), info
    np.testing.assert_allclose(vf, (pf * v).sum(axis=1), rtol=0, atol=1e-12 * scale, err_msg=info)
    if psi >= 2.0:  # the whole simplex (or its support face): the unit vector at the top value, ties as numpy
        top = v.max() if not support_only else np.array([v[P[k] > 0].max() for k in range(P.shape[0])])
        np.testing.assert_array_equal(vf, np.broadcast_to(top, vf.shape), err_msg=info)
        np.testing.assert_array_equal(pf, pn, err_msg=info)
        assert ((pf == 0.0) | (pf == 1.0)).all(), info


@pytest.mark.parametrize("support_only", [False, True])
def test_whole_simplex_rows_match_lp(support_only):
    # one cvxpy problem for a batch of rows with zeros and ties: radii below, at and above the threshold
    rng = np.random.default_rng(8 + support_only)
    S, R = 7, 24
    P = rng.dirichlet(np.full(S, 0.5), size=R)
    P[P < 0.08] = 0.0
    P /= P.sum(axis=1, keepdims=True)
    v = np.round(rng.normal(size=S))
    psi = np.resize([1.9, 2.0, 2.5, 1e6, 0.05, 2 * (1 - P.max())], R)
    amb = r.L1Ball(psi, support_only=support_only)
    pf, vf = r.worst_case(P, v, amb)
    pl, vl = r.worst_case(P, v, amb, method="lp")
    assert np.max(np.abs(vf - vl)) <= 1e-7 * (1 + np.abs(v).max())
    assert amb.contains(pf, P, tol=1e-12).all()


def test_whole_simplex_rows_large_batch_match_numpy():
    # the batch the parallel kernel may take (>= PARALLEL_MIN_ENTRIES entries), zeros and ties
    rng = np.random.default_rng(3)
    S = 400
    P = rng.dirichlet(np.full(S, 0.3), size=500)
    P[P < 1e-3] = 0.0
    P /= P.sum(axis=1, keepdims=True)
    v = np.round(rng.normal(size=S) * 3)
    for amb in (r.L1Ball(2.0), r.L1Ball(rng.uniform(1.5, 3.0, size=500)), r.L1Ball(3.0, support_only=True),
                r.L1Ball(0.05), r.L1Ball(0.05, support_only=True)):
        pf, vf = r.worst_case(P, v, amb)
        pn, vn = r.worst_case(P, v, amb, method="numpy")
        assert np.max(np.abs(vf - vn)) <= 1e-12 * (1 + np.abs(v).max()), amb
        assert np.max(np.abs(pf - pn)) <= 1e-12, amb


def _generic_violation(amb, K, P, radius):
    return AmbiguitySet.kernel_violation(amb, K, P, radius)


@pytest.mark.parametrize("support_only", [False, True])
def test_fused_kernel_violation_matches_generic(support_only):
    rng = np.random.default_rng(5)
    S, A = 6, 3
    P = rng.dirichlet(np.full(S, 0.5), size=(S, A))
    P[P < 0.05] = 0.0
    P /= P.sum(axis=-1, keepdims=True)
    radius = rng.uniform(0.0, 0.6, size=(S, A))
    amb = r.L1Ball(radius, support_only=support_only)
    v = rng.normal(size=S)
    K = r.worst_case(P, v, amb)[0]
    assert amb.kernel_violation(K, P, radius) <= 1e-15
    for spoil in range(5):
        B = K.copy()
        s, a, j = rng.integers(S), rng.integers(A), rng.integers(S)
        if spoil == 0:
            B[s, a, j] -= 0.3  # negative entry or sum off
        elif spoil == 1:
            B[s, a] *= 1.01  # sum off
        elif spoil == 2:
            B[s, a] = np.roll(B[s, a], 1)  # radius (and support) excess
        elif spoil == 3:
            off = np.flatnonzero(P[s, a] == 0)
            if off.size:
                B[s, a, off[0]] += 0.01
                B[s, a, np.argmax(B[s, a])] -= 0.01
        else:
            B[s, a, j] = np.nan
        fast = amb.kernel_violation(B, P, radius)
        slow = _generic_violation(amb, B, P, radius)
        if spoil == 4:
            assert np.isnan(fast) and np.isnan(slow)
        else:
            assert fast == pytest.approx(slow, rel=1e-12, abs=1e-15), (spoil, fast, slow)
            if spoil != 3 or support_only:  # off-support mass violates only support_only
                assert fast > 1e-6, spoil


def _dense_model(S, A, seed, conc=1.0, gamma=0.95, psi=0.3):
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.full(S, conc), size=(S, A))
    return r.RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random((S, A)), budget=1.0,
                   gamma=gamma, initial=np.full(S, 1.0 / S), ambiguity=r.L1Ball(psi)), rng.dirichlet(np.ones(A), size=S)


def test_dense_krylov_matches_lu_and_falls_back():
    rng = np.random.default_rng(9)
    S = 150
    for kind in ("mixing", "sparse-ish", "cycle"):
        if kind == "mixing":
            P = rng.dirichlet(np.ones(S), size=S)
        elif kind == "sparse-ish":
            P = rng.dirichlet(np.full(S, 0.02), size=S)
        else:  # a deterministic cycle: eigenvalues on the unit circle, GMRES must give up (the LU serves)
            P = np.roll(np.eye(S), 1, axis=1)
        M = np.eye(S) - 0.95 * P
        b = rng.random(S)
        x = _adversary.dense_krylov(M, b, None, max(24, S // 16))
        lu = np.linalg.solve(M, b)
        if kind == "cycle":
            assert x is None
            continue
        if x is None:  # over budget: the caller's LU serves (allowed, except for the mixing rows)
            assert kind != "mixing"
            continue
        assert np.max(np.abs(b - M @ x)) <= 16 * np.finfo(float).eps * (np.abs(x).max() + np.abs(b).max()) * 2, kind
        assert np.max(np.abs(x - lu)) <= 1e-12 * np.abs(lu).max(), kind
    # warm start at the answer: no cycle at all
    P = rng.dirichlet(np.ones(S), size=S)
    M = np.eye(S) - 0.9 * P
    b = rng.random(S)
    lu = np.linalg.solve(M, b)
    assert np.max(np.abs(_adversary.dense_krylov(M, b, lu, 24) - lu)) <= 1e-13 * np.abs(lu).max()


def test_porteus_solve_matches_lu_and_gives_up_where_rows_do_not_mix():
    from rcmdp_lp._porteus import porteus_solve

    rng = np.random.default_rng(5)
    eps = np.finfo(float).eps
    for S, g in ((80, 0.95), (200, 0.99), (150, 0.5)):
        P = rng.dirichlet(np.ones(S), size=S)
        b = rng.normal(size=S) * 10.0
        lu = np.linalg.solve(np.eye(S) - g * P, b)
        x = porteus_solve(P, b, g, None, 60)
        assert x is not None, (S, g)
        # the acceptance rule: the true residual at the float floor, hence within 16 eps (...) / (1 - g) of v
        assert np.max(np.abs(b - (x - g * P @ x))) <= 16 * eps * (np.abs(x).max() + np.abs(b).max())
        assert np.max(np.abs(x - lu)) <= 16 * eps * (np.abs(x).max() + np.abs(b).max()) / (1 - g) * 1.01, (S, g)
        # a warm start at the answer is accepted at once
        assert np.max(np.abs(porteus_solve(P, b, g, lu, 60) - lu)) <= 1e-13 * np.abs(lu).max()
    # a slowly mixing ring and a deterministic cycle: the bound stalls, None (the caller's LU serves)
    S = 200
    i = np.arange(S)
    ring = np.zeros((S, S))
    ring[i, i], ring[i, (i + 1) % S], ring[i, (i - 1) % S] = 0.5, 0.3, 0.2
    assert porteus_solve(ring, rng.random(S), 0.95, None, 60) is None
    assert porteus_solve(np.roll(np.eye(S), 1, axis=1), rng.random(S), 0.95, None, 60) is None
    # the whole route: policy values on the ring equal the LU's
    K = np.repeat(ring[:, None, :], 2, axis=1)
    pi = rng.dirichlet(np.ones(2), size=S)
    c = rng.random((S, 2))
    v = _adversary.policy_values(K, c, pi, 0.95)
    lu = np.linalg.solve(np.eye(S) - 0.95 * ring, (pi * c).sum(axis=1))
    assert np.max(np.abs(v - lu)) <= 1e-13 * np.abs(lu).max()


def test_policy_values_porteus_route_matches_lu(monkeypatch):
    m, pi = _dense_model(_adversary.DENSE_PORTEUS_MIN_STATES + 36, 3, 4)
    v = _adversary.policy_values(m.transitions, m.costs, pi, m.gamma)
    monkeypatch.setattr(_adversary, "DENSE_PORTEUS_MIN_STATES", 10**9)
    v_lu = _adversary.policy_values(m.transitions, m.costs, pi, m.gamma)
    assert np.max(np.abs(v - v_lu)) <= 1e-12 * np.abs(v_lu).max()


def test_policy_values_krylov_route_matches_lu(monkeypatch):
    monkeypatch.setattr(_adversary, "DENSE_PORTEUS_MIN_STATES", 10**9)  # GMRES itself, not the sweeps before it
    m, pi = _dense_model(_adversary.DENSE_KRYLOV_MIN_STATES + 20, 3, 1)
    v = _adversary.policy_values(m.transitions, m.costs, pi, m.gamma)
    monkeypatch.setattr(_adversary, "DENSE_KRYLOV_MIN_STATES", 10**9)
    v_lu = _adversary.policy_values(m.transitions, m.costs, pi, m.gamma)
    assert np.max(np.abs(v - v_lu)) <= 1e-12 * np.abs(v_lu).max()


@pytest.mark.parametrize("psi, support_only", [(0.05, False), (3.0, False), (1.2, True)])
def test_robust_evaluate_krylov_route_matches_lu_and_vi(monkeypatch, psi, support_only):
    monkeypatch.setattr(_adversary, "DENSE_PORTEUS_MIN_STATES", 10**9)
    S = _adversary.DENSE_KRYLOV_MIN_STATES + 10
    m, pi = _dense_model(S, 3, 2, conc=0.5, gamma=0.9)
    if support_only:
        P = np.where(m.transitions < 1e-3, 0.0, m.transitions)
        m = m.replace(transitions=P / P.sum(axis=-1, keepdims=True))
    m = m.replace(ambiguity=r.L1Ball(psi, support_only=support_only))
    ev = r.robust_evaluate(m, pi, method="pi")
    vi = r.robust_evaluate(m, pi, method="vi")
    monkeypatch.setattr(_adversary, "DENSE_KRYLOV_MIN_STATES", 10**9)
    lu = r.robust_evaluate(m, pi, method="pi")
    scale = np.abs(lu.values).max()
    assert np.max(np.abs(ev.values - lu.values)) <= 1e-12 * scale
    assert np.max(np.abs(ev.values - vi.values)) <= 1e-10 * scale
    assert ev.residual <= 1e-13 * scale and ev.kernel_violation <= 1e-13
    assert ev.kernel_violation == pytest.approx(lu.kernel_violation, abs=1e-15)


def test_adversary_all_rows_replaced_keeps_model_kernel():
    # psi >= 2: every row is replaced in the first step; the model's nominal array must stay untouched
    m, pi = _dense_model(30, 2, 4, psi=2.5)
    before = m.transitions.copy()
    ev = r.robust_evaluate(m, pi, method="pi")
    assert np.array_equal(m.transitions, before)
    assert ev.iterations >= 1 and ev.kernel_violation <= 1e-15
    vi = r.robust_evaluate(m, pi, method="vi")
    assert np.max(np.abs(ev.values - vi.values)) <= 1e-10 * np.abs(vi.values).max()


def test_matvec_matches_blas():
    rng = np.random.default_rng(6)
    for R, S in ((3, 5), (700, 300)):
        X = rng.normal(size=(R, S))
        v = rng.normal(size=S)
        assert np.max(np.abs(_kernels.matvec(X, v) - X @ v)) <= 1e-12 * np.abs(X).sum(axis=1).max()


def test_parallel_ok_needs_size_and_an_idle_core(monkeypatch):
    assert not _kernels.parallel_ok(_kernels.PARALLEL_MIN_ENTRIES - 1)
    monkeypatch.setattr(_kernels, "_NCPU", 4)
    monkeypatch.setattr(_kernels.os, "getloadavg", lambda: (10.0, 10.0, 10.0))
    assert not _kernels.parallel_ok(_kernels.PARALLEL_ALWAYS_ENTRIES - 1)
    assert _kernels.parallel_ok(_kernels.PARALLEL_ALWAYS_ENTRIES)  # huge batches: threads whatever the load
    monkeypatch.setattr(_kernels.os, "getloadavg", lambda: (0.2, 0.2, 0.2))
    assert _kernels.parallel_ok(10**9)
    assert not _kernels.parallel_ok(10)
    monkeypatch.setattr(_kernels, "_NCPU", 1)
    assert not _kernels.parallel_ok(10**9)
    assert not _kernels.parallel_ok(10**9, 2 * 10**9)  # the caller's own threshold still applies


def test_sparse_validation_fast_path_matches_general_path(monkeypatch):
    # the one-pass check of canonical float64 CSR returns what the general path returns, and defers otherwise
    from scipy import sparse

    from rcmdp_lp import _validation

    rng = np.random.default_rng(12)
    R, S, k = 40, 9, 4
    nxt = np.sort(np.stack([rng.choice(S, size=k, replace=False) for _ in range(R)]), axis=1)
    w = rng.random((R, k))
    w /= w.sum(axis=1, keepdims=True)
    base = sparse.csr_array((w.ravel(), nxt.ravel(), np.arange(0, R * k + 1, k)), shape=(R, S))
    dup = sparse.csr_array((np.r_[0.25, 0.25, 0.5], [0, 0, 1], [0, 3]), shape=(1, S))  # duplicate index
    unsorted = sparse.csr_array((np.r_[0.5, 0.5], [3, 1], [0, 2]), shape=(1, S))
    zero = sparse.csr_array((np.r_[0.0, 1.0], [1, 2], [0, 2]), shape=(1, S))
    off = sparse.csr_array((np.r_[0.5, 0.5 + 1e-12], [1, 2], [0, 2]), shape=(1, S))  # normalised
    f32 = sparse.csr_array((np.r_[0.5, 0.25, 0.25].astype(np.float32), [1, 2, 5], [0, 3]), shape=(1, S))
    cases = [base, sparse.csr_matrix(base), dup, unsorted, zero, off, f32]
    general = {}
    for i, X in enumerate(cases):
        fast = _validation.sparse_transitions(X, "nominal", rows=True)
        with monkeypatch.context() as mp:
            mp.setattr(_validation, "_canonical_csr", lambda *a: None)
            general[i] = _validation.sparse_transitions(X, "nominal", rows=True)
        G = general[i]
        assert fast.shape == G.shape and fast.has_canonical_format, i
        assert np.array_equal(fast.indptr, G.indptr) and np.array_equal(fast.indices, G.indices), i
        assert np.array_equal(fast.data, G.data), i
        assert not fast.data.flags.writeable and not fast.indices.flags.writeable, i
    assert _validation._canonical_csr(base, base.shape, S) is not None
    for X in (dup, unsorted, zero, off):
        assert _validation._canonical_csr(X, X.shape, S) is None
    bad = sparse.csr_array((np.r_[0.5, np.nan], [1, 2], [0, 2]), shape=(1, S))
    with pytest.raises(ValueError, match=r"`nominal\[0, 2\]` is nan, expected a finite number"):
        _validation.sparse_transitions(bad, "nominal", rows=True)
    neg = sparse.csr_array((np.r_[1.5, -0.5], [1, 2], [0, 2]), shape=(1, S))
    with pytest.raises(ValueError, match=r"expected a probability >= 0"):
        _validation.sparse_transitions(neg, "nominal", rows=True)


def _generic_best_response(m, pi, c):
    """The generic adversary policy iteration (every row re-formed each step): the independent route."""
    K = np.asarray(m.transitions)
    v = _adversary.policy_values(K, c, pi, m.gamma)
    for it in range(1000):
        Knew, Kv = m.ambiguity.policy_worst_kernel(m, pi, v)
        improve = Kv - np.einsum("sat,t->sa", K, v) > 256 * np.finfo(float).eps * np.abs(v).max()
        if not improve.any():
            return v, K, it
        K = np.where(improve[..., None], Knew, K)
        v = _adversary.policy_values(K, c, pi, m.gamma)
    raise AssertionError("no convergence")


@pytest.mark.parametrize("S, A, psi, support_only", [(6, 3, 0.05, False), (30, 4, 0.3, False), (80, 3, 1.7, False),
                                                     (40, 5, 0.6, True), (70, 2, 2.5, False)])
def test_values_first_adversary_matches_generic_loop(monkeypatch, S, A, psi, support_only):
    # the values-first loop forms rows for all, many (one pass) or few (gathered) improving rows: same answer
    sizes = []
    real = r.L1Ball.worst_rows

    def spy(self, P, v, psi_, W, method="fast"):
        sizes.append(P.shape[0])
        return real(self, P, v, psi_, W, method)

    monkeypatch.setattr(r.L1Ball, "worst_rows", spy)
    for seed in range(4):
        m, pi = _dense_model(S, A, 10 + seed, conc=0.3, gamma=0.9, psi=psi)
        if support_only:
            P = np.where(np.asarray(m.transitions) < 1e-2, 0.0, m.transitions)
            m = m.replace(transitions=P / P.sum(axis=-1, keepdims=True), ambiguity=r.L1Ball(psi, support_only=True))
        c = m.costs
        v, K, it, Kv = _adversary.best_response_values(m, pi, c, None, rtol=256 * np.finfo(float).eps,
                                                       floor=np.finfo(float).tiny)
        v0, K0, it0 = _generic_best_response(m, pi, c)
        scale = np.abs(v0).max()
        assert np.max(np.abs(v - v0)) <= 1e-12 * scale, (S, A, psi, seed)
        assert np.max(np.abs(np.einsum("sat,t->sa", K, v) - Kv)) <= 1e-12 * scale
        assert m.ambiguity.kernel_violation(K, m.transitions, m.radius) <= 1e-12
    assert sizes, "the values-first loop formed no rows"


def test_l1_rows_into_writes_only_the_given_rows():
    rng = np.random.default_rng(21)
    P = np.ascontiguousarray(rng.dirichlet(np.full(30, 0.4), size=90))
    v = rng.normal(size=30)
    for psi, so in ((0.2, False), (1.3, True), (2.5, False)):
        full, _ = _kernels.l1_rows(P, v, np.full(90, psi), so)
        out = np.full_like(P, -7.0)
        rows = np.sort(rng.choice(90, size=37, replace=False))
        _kernels.l1_rows_into(P, v, np.full(90, psi), so, rows, out)
        assert np.array_equal(out[rows], full[rows]), psi
        rest = np.setdiff1d(np.arange(90), rows)
        assert np.all(out[rest] == -7.0), psi


@pytest.mark.parametrize("kind", ["linf", "weighted_l1"])
def test_values_first_adversary_default_hooks_match_generic_loop(kind):
    # sets without their own in-place kernel use the protocol's defaults (gathered rows, values from the rows)
    for seed in range(3):
        m, pi = _dense_model(25, 3, 30 + seed, conc=0.3, gamma=0.9)
        rng = np.random.default_rng(seed)
        amb = r.LInfBall(0.05) if kind == "linf" else r.WeightedL1Ball(0.4, rng.uniform(0.5, 2.0, size=(25, 3, 25)))
        m = m.replace(ambiguity=amb)
        v, K, it, Kv = _adversary.best_response_values(m, pi, m.costs, None, rtol=256 * np.finfo(float).eps,
                                                       floor=np.finfo(float).tiny)
        v0, K0, it0 = _generic_best_response(m, pi, m.costs)
        assert np.max(np.abs(v - v0)) <= 1e-11 * np.abs(v0).max(), (kind, seed)


@pytest.mark.parametrize("kind", ["l1", "linf"])
def test_box_pi_writes_only_kernels_it_made(monkeypatch, kind):
    # box_pi replaces rows in place in the kernels its own steps made and writes its final worst-case rows over
    # the last one; the caller's warm-start kernel and the model's rows are never written, and the answer is
    # the same (bits) as with fresh arrays: the final kernel is worst_kernel(model, values)
    from rcmdp_lp import _evaluate, _mdp

    fresh = []
    real_worst = _mdp.worst
    monkeypatch.setattr(_mdp, "worst", lambda model, v: fresh.append(1) or real_worst(model, v))
    for seed in range(3):
        m, pi = _dense_model(60, 4, 50 + seed, conc=0.3, gamma=0.9, psi=0.6)
        if kind == "linf":
            m = m.replace(ambiguity=r.LInfBall(0.02))
        lo, hi = _mdp.full_box(m.S, m.A)
        warm = _mdp.box_pi(m, m.costs[:, ::-1], lo, hi)  # another problem's solution: a warm start that must move
        K0 = warm.kernel
        K0_copy = K0.copy()
        nominal = np.array(m.transitions)
        n_fresh = len(fresh)
        sol = _mdp.box_pi(m, m.costs, lo, hi, policy=warm.policy, kernel=K0)
        assert len(fresh) == n_fresh, "the final rows were not written over the loop's own kernel"
        assert np.array_equal(K0, K0_copy), "the caller's kernel was written"
        assert np.array_equal(np.asarray(m.transitions), nominal), "the model's rows were written"
        assert sol.kernel is not K0
        assert np.array_equal(sol.kernel, _evaluate.worst_kernel(m, sol.values)), (kind, seed)
        cold = _mdp.box_pi(m, m.costs, lo, hi)
        assert np.max(np.abs(cold.values - sol.values)) <= 1e-12 * np.abs(sol.values).max(), (kind, seed)
        # k0_owned: the same answer (bits) as the copy
        pol = cold.policy
        a = _adversary.best_response_values(m, pol, m.costs, K0_copy.copy(), rtol=1e-11, floor=1.0)
        own = K0_copy.copy()
        b = _adversary.best_response_values(m, pol, m.costs, own, rtol=1e-11, floor=1.0, k0_owned=True)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]), (kind, seed)


def test_policy_values_work_array_gives_the_same_bits():
    rng = np.random.default_rng(3)
    for S in (20, 120, 350):  # the LU, Porteus and GMRES routes
        K = rng.dirichlet(np.full(S, 0.5), size=(S, 3))
        pi = rng.dirichlet(np.ones(3), size=S)
        c = rng.normal(size=(S, 3))
        work = np.full((S, S), np.nan)
        a = _adversary.policy_values(K, c, pi, 0.95)
        b = _adversary.policy_values(K, c, pi, 0.95, work=work)
        assert np.array_equal(a, b), S
