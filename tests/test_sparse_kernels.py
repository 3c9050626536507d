"""The L1 worst case on CSR rows against the dense compiled kernel (identical rows and values up to rounding)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, strategies as st

from rcmdp_lp.sets import _kernels
from rcmdp_lp.sets._sparse_kernels import l1_rows_csr, l1_values_csr
from strategies import prob_rows, value_vectors

# The kernels are not wired into the models yet (sparse models are issue 13's next step); their first
# compilation in a fresh venv takes about 30 s, so the file runs with the slow tests.
pytestmark = pytest.mark.slow


@st.composite
def sparse_cases(draw):
    R = draw(st.integers(1, 12))
    S = draw(st.integers(1, 9))
    P = draw(prob_rows((R, S), zeros=True, dyadic=draw(st.booleans())))
    v = draw(value_vectors(S, ties=draw(st.booleans())))
    psi = np.array(draw(st.lists(st.sampled_from([0.0, 0.05, 0.3, 1.0, 1.9, 2.0, 3.0]), min_size=R, max_size=R)))
    return P, v, psi, draw(st.booleans())


@given(sparse_cases())
def test_csr_rows_equal_the_dense_kernel(case):
    P, v, psi, support_only = case
    K, val = _kernels.l1_rows(np.ascontiguousarray(P), v, psi, support_only)
    C = sp.csr_matrix(P)
    C.sort_indices()
    ip, ix, data, sval = l1_rows_csr(C.indptr, C.indices, C.data, v, psi, support_only)
    Ks = sp.csr_matrix((data, ix, ip), shape=P.shape).toarray()
    assert np.abs(Ks - K).max() <= 1e-15, (P, v, psi, support_only, Ks, K)
    assert np.abs(sval - val).max() <= 1e-14 * max(1.0, np.abs(v).max()), (sval, val)
    # the result stays sparse: the row's support plus at most one entry, in index order
    assert (np.diff(ip) <= np.diff(C.indptr) + 1).all()
    assert all((np.diff(ix[ip[r]:ip[r + 1]]) > 0).all() for r in range(P.shape[0]))
    vals = l1_values_csr(C.indptr, C.indices, C.data, v, psi, support_only)
    assert np.abs(vals - val).max() <= 1e-14 * max(1.0, np.abs(v).max()), (vals, val)


def test_csr_rows_on_a_hand_computed_case():
    """The docs' example, one row: pbar = (0.4, 0.3, 0.1, 0.2), -z = -(1, 2, 5, 4), psi = 1: p = (0.9, 0.1, 0, 0)."""
    C = sp.csr_matrix(np.array([[0.4, 0.3, 0.1, 0.2]]))
    ip, ix, data, val = l1_rows_csr(C.indptr, C.indices, C.data, -np.array([1.0, 2.0, 5.0, 4.0]), np.array([1.0]),
                                    False)
    assert np.allclose(sp.csr_matrix((data, ix, ip), shape=(1, 4)).toarray(), [[0.9, 0.1, 0.0, 0.0]])
    assert abs(-val[0] - 1.1) < 1e-15
    # a row without the maximiser in its support gains one entry (the mass moves outside the support)
    C = sp.csr_matrix(np.array([[0.0, 0.5, 0.5]]))
    ip, ix, data, val = l1_rows_csr(C.indptr, C.indices, C.data, np.array([3.0, 1.0, 2.0]), np.array([0.4]), False)
    assert ix.tolist() == [0, 1, 2] and np.allclose(data, [0.2, 0.3, 0.5]) and abs(val[0] - 1.9) < 1e-15
    ip, ix, data, val = l1_rows_csr(C.indptr, C.indices, C.data, np.array([3.0, 1.0, 2.0]), np.array([0.4]), True)
    assert ix.tolist() == [1, 2] and np.allclose(data, [0.3, 0.7])
