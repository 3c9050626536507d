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
    if isinstance(amb, r.WeightedL1Ball):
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
