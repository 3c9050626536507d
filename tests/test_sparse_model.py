"""The sparse-model contract (docs/sparse.md): representation, validation, conversions, digests, refusals."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import sparse

import rcmdp_lp as r
from rcmdp_lp._model import DENSE_LIMIT

from strategies import rcmdps


def _model(P, S, A, **kw):
    rng = np.random.default_rng(0)
    base = dict(costs=rng.random((S, A)), constraint_costs=rng.random(S), budget=1.0, gamma=0.9,
                initial=np.full(S, 1.0 / S), ambiguity=r.L1Ball(0.3))
    base.update(kw)
    return r.RCMDP(transitions=P, **base)


def _random_sparse(S, A, k, seed=0):
    rng = np.random.default_rng(seed)
    rows = np.repeat(np.arange(S * A), k)
    cols = np.concatenate([rng.choice(S, size=k, replace=False) for _ in range(S * A)])
    data = rng.random(S * A * k) + 0.1
    M = sparse.csr_array((data, (rows, cols)), shape=(S * A, S))
    sums = M @ np.ones(S)
    return sparse.csr_array(sparse.diags_array(1.0 / sums) @ M)


@given(m=rcmdps(max_S=6, max_A=3))
def test_dense_and_sparse_models_agree_on_every_derived_quantity(m):
    s = m.to_sparse()
    assert s.is_sparse and not m.is_sparse, m
    assert (s.S, s.A) == (m.S, m.A), m
    assert s.nnz == m.nnz == int(np.count_nonzero(m.transitions)), m
    # the rows are the same numbers (to_sparse keeps every stored float)
    np.testing.assert_array_equal(s.dense_transitions(), m.transitions, err_msg=repr(m))
    np.testing.assert_array_equal(s.rows_csr().toarray(), m.rows_csr().toarray(), err_msg=repr(m))
    np.testing.assert_array_equal(s.radius, m.radius)
    for name in ("costs", "constraint_costs", "initial"):
        np.testing.assert_array_equal(getattr(s, name), getattr(m, name))
    assert (s.budget, s.gamma) == (m.budget, m.gamma)
    # round trip: the dense digest is unchanged, the sparse one differs (another domain tag)
    back = s.to_dense()
    assert back.digest() == m.digest() and back == m, m
    assert s.digest() != m.digest() and s != m, m
    assert s.to_sparse() is s and m.to_dense() is m
    assert s.to_dense().to_sparse().digest() == s.digest(), m


def test_sparse_input_is_canonical_csr_and_read_only():
    S, A = 4, 2
    # COO with duplicates and an explicit zero, unsorted
    rows = [0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 7]
    cols = [3, 1, 3, 0, 2, 2, 1, 0, 3, 0, 1]
    data = [0.25, 0.5, 0.25, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0]
    coo = sparse.coo_matrix((data, (rows, cols)), shape=(S * A, S))
    m = _model(coo, S, A)
    P = m.transitions
    assert isinstance(P, sparse.csr_array) and P.dtype == np.float64
    assert P.has_canonical_format and P.nnz == 9  # duplicates summed, the explicit zero removed
    np.testing.assert_array_equal(P[[0]].toarray(), [[0.0, 0.5, 0.0, 0.5]])
    for arr in (P.data, P.indices, P.indptr):
        assert not arr.flags.writeable
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = arr[0]
    # the user's matrix is not aliased
    assert not np.shares_memory(P.data, coo.data)
    # int input is accepted as float
    Mi = sparse.csr_array(np.eye(2, dtype=np.int64))
    mi = _model(Mi, 2, 1, costs=[[0.0], [1.0]], initial=[1.0, 0.0])
    assert mi.transitions.dtype == np.float64 and mi.A == 1


def test_sparse_rows_off_by_more_than_rounding_are_normalised_like_dense():
    S, A = 3, 1
    D = np.array([[[0.5, 0.5 - 5e-10, 0.0]], [[0.0, 1.0, 0.0]], [[0.2, 0.3, 0.5]]])
    md = _model(D, S, A)
    ms = _model(sparse.csr_array(D.reshape(S * A, S)), S, A)
    np.testing.assert_array_equal(ms.dense_transitions(), md.transitions)
    assert abs(md.transitions[0, 0].sum() - 1.0) < 1e-15


@pytest.mark.parametrize("make, match", [
    (lambda: sparse.csr_array(np.full((3, 2), 0.5)), r"row count must be a multiple of its S = 2 columns.*\(3, 2\)"),
    (lambda: sparse.csr_array(np.array([[1.1, -0.1], [0.5, 0.5]])), r"`transitions\[0, 0, 1\]` is -0.1.*>= 0"),
    (lambda: sparse.csr_array(np.array([[0.5, 0.6], [0.5, 0.5]])), r"`transitions\[0, 0\]`.*sums to 1.1"),
    (lambda: sparse.csr_array(np.array([[1.0, 0.0], [0.0, 0.0]])), r"`transitions\[1, 0\]`.*sums to 0,"),
    (lambda: sparse.csr_array(np.array([[np.nan, 1.0], [0.5, 0.5]])), r"`transitions\[0, 0, 0\]` is nan"),
    (lambda: sparse.csr_array(np.array([[np.inf, 1.0], [0.5, 0.5]])), r"`transitions\[0, 0, 0\]` is inf"),
    (lambda: sparse.csr_array(np.array([[1.0 + 1j, 0.0], [1.0, 0.0]])), r"`transitions` must be real"),
    (lambda: sparse.csr_array((0, 0)), r"shape \(S\*A, S\) with S, A >= 1"),
])
def test_sparse_validation_errors(make, match):
    with pytest.raises(ValueError, match=match):
        _model(make(), 2, 1, costs=[[0.0], [1.0]], initial=[1.0, 0.0])


def test_sparse_costs_must_match_the_inferred_shape():
    M = sparse.csr_array(np.eye(2).repeat(2, axis=0))  # S = 2, A = 2
    with pytest.raises(ValueError, match=r"`costs` must have shape \(2, 2\), got shape \(2, 1\)"):
        _model(M, 2, 1, costs=[[0.0], [1.0]], initial=[1.0, 0.0])


def test_rows_csr_of_a_dense_model_is_cached_and_read_only():
    m = r.domains.river_swim(6).model
    R = m.rows_csr()
    assert R is m.rows_csr() and R.shape == (m.S * m.A, m.S)
    np.testing.assert_array_equal(R.toarray().reshape(m.S, m.A, m.S), m.transitions)
    assert not R.data.flags.writeable


def test_dense_transitions_refuses_huge_sparse_models():
    S = int(np.ceil(np.sqrt(DENSE_LIMIT))) + 8  # S * 1 * S > DENSE_LIMIT
    M = sparse.identity(S, format="csr")
    m = r.RCMDP(transitions=M, costs=np.zeros((S, 1)), constraint_costs=np.zeros(S), budget=0.0, gamma=0.5,
                initial=np.full(S, 1.0 / S))
    assert m.nnz == S and m.S == S and m.A == 1
    with pytest.raises(ValueError, match=r"`transitions` is sparse with S\*A\*S = \d+ entries"):
        m.dense_transitions()
    with pytest.raises(ValueError, match=r"`transitions` is sparse"):
        m.to_dense()


def test_sparse_digest_covers_the_csr_arrays():
    S, A = 5, 2
    P = _random_sparse(S, A, 3)
    m = _model(P, S, A)
    d = m.digest()
    assert _model(P.copy(), S, A).digest() == d
    Q = P.toarray()
    Q[0, [P.indices[0], P.indices[1]]] = Q[0, [P.indices[1], P.indices[0]]]  # swap two entries of row 0
    if not np.array_equal(Q, P.toarray()):
        assert _model(sparse.csr_array(Q), S, A).digest() != d
    assert _model(P, S, A, budget=2.0).digest() != d


def test_functions_without_sparse_support_refuse_clearly():
    S, A = 4, 2
    m = _model(_random_sparse(S, A, 2), S, A)
    pi = np.full((S, A), 1.0 / A)
    # certify/verify, solve_cmdp, the Lagrangian bounds and the epigraph solver support sparse models
    # (tests/test_sparse_cert.py, tests/test_sparse_epigraph.py); branch and bound still refuses:
    with pytest.raises(ValueError, match=r"`branch` must be False for a model with sparse transitions"):
        r.reference_optimum(m, branch=True)
