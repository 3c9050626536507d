"""The values-only worst cases: ``worst_case_values`` and ``bellman_operator`` (issue 13, the Bellman row).

Each is checked against an independent route: the kernel-forming
``worst_case`` (compiled greedy) and its numpy implementation, on dense and
sparse rows of every set that supports them, with ties, zeros, support-only
balls and radii from 0 to the whole simplex.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy import sparse

import rcmdp_lp as r
from rcmdp_lp.sets import _kernels
from strategies import policies, prob_rows, sparse_capable_models, srect_instances, value_vectors

#: The worst-case values agree with the kernel-forming routes to rounding: relative to max |v|.
TOL = 1e-12


@st.composite
def rows_values_set(draw):
    """Rows ``(R, S)``, a value vector with or without ties, and a set with one radius per row or a scalar."""
    S = draw(st.integers(1, 9))
    R = draw(st.integers(1, 12))
    P = draw(prob_rows((R, S)))
    v = draw(value_vectors(S))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    kind = draw(st.sampled_from(["l1", "linf", "weighted_l1"]))
    radius = draw(st.sampled_from([0.0, 0.05, 0.5, 1.7, 2.0, 3.5, "rows"]))
    if radius == "rows":
        radius = rng.choice([0.0, 0.1, 0.7, 2.5], size=R)
    support_only = draw(st.booleans())
    if kind == "l1":
        return P, v, r.L1Ball(radius, support_only=support_only)
    if kind == "linf":
        return P, v, r.LInfBall(np.asarray(radius) / 4, support_only=support_only)
    return P, v, r.WeightedL1Ball(radius, rng.uniform(0.3, 3.0, size=(R, S)), support_only=support_only)


@settings(max_examples=30)
@given(rows_values_set())
def test_worst_case_values_match_the_kernel_routes(inst):
    P, v, amb = inst
    scale = 1.0 + float(np.max(np.abs(v)))
    ref = r.worst_case(P, v, amb, method="numpy")[1]
    got = r.worst_case_values(P, v, amb)
    assert got.shape == ref.shape
    assert np.max(np.abs(got - ref)) <= TOL * scale, (P, v, amb.describe(), got, ref)
    if amb.kind != "weighted_l1" or amb.support_only:
        got_s = r.worst_case_values(sparse.csr_array(P), v, amb)
        assert np.max(np.abs(got_s - ref)) <= TOL * scale, (P, v, amb.describe(), got_s, ref)


@settings(max_examples=30)
@given(sparse_capable_models(max_S=7, max_A=3), st.data())
def test_bellman_operator_matches_worst_case_dense_and_sparse(ms, data):
    dense, sp = ms
    S, A, g = dense.S, dense.A, dense.gamma
    v = data.draw(value_vectors(S))
    pi = data.draw(policies(S, A))
    scale = 1.0 + float(np.max(np.abs(v))) + float(np.max(np.abs(dense.costs)))
    for which, c in (("cost", dense.costs), ("constraint", dense.constraint_costs)):
        Kv = r.worst_case(np.asarray(dense.transitions), v, dense.ambiguity, method="numpy")[1]
        q = c + g * Kv
        for m in (dense, sp):
            T = r.bellman_operator(m, v, which=which)
            Tpi = r.bellman_operator(m, v, policy=pi, which=which)
            assert np.max(np.abs(T - q.min(axis=1))) <= TOL * scale, (m.is_sparse, which, v, T, q)
            assert np.max(np.abs(Tpi - (pi * q).sum(axis=1))) <= TOL * scale, (m.is_sparse, which, v, pi)


@given(srect_instances(max_S=4, max_A=3), st.data())
def test_bellman_operator_s_rectangular_is_the_joint_worst_case(inst, data):
    m = inst[0] if isinstance(inst, tuple) else inst
    v = data.draw(value_vectors(m.S))
    pi = data.draw(policies(m.S, m.A))
    _, Kv = r.worst_case(np.asarray(m.transitions), v, m.ambiguity, policy=pi)
    want = (pi * (m.costs + m.gamma * Kv)).sum(axis=1)
    got = r.bellman_operator(m, v, policy=pi)
    assert np.max(np.abs(got - want)) <= TOL * (1.0 + np.max(np.abs(v)) + np.max(np.abs(m.costs)))
    with pytest.raises(ValueError, match="`policy` .* is required"):
        r.bellman_operator(m, v)


def test_whole_simplex_rows_are_not_read_and_give_max_v():
    # psi >= 2: every row's ball is the simplex; the value is max v whatever the row holds (NaN rows are
    # never built by a model, so a NaN here shows the row was not read beyond p[i*])
    rng = np.random.default_rng(0)
    S = 50
    P = rng.dirichlet(np.ones(S), size=30)
    v = rng.normal(size=S)
    P[:, np.argmin(v)] = np.nan
    got = _kernels.l1_values(np.ascontiguousarray(P), v, np.full(30, 2.5), False)
    assert np.array_equal(got, np.full(30, v.max()))
    # below the simplex radius the row is read: the same call returns NaN values
    assert np.isnan(_kernels.l1_values(np.ascontiguousarray(P), v, np.full(30, 0.3), False)).all()


def test_values_only_kernel_walks_down_like_the_kernel():
    # eps > half of the other mass: both kernels walk down from the highest values; the sums agree to rounding
    rng = np.random.default_rng(3)
    P = rng.dirichlet(np.ones(40), size=200)
    v = rng.normal(size=40)
    for psi in (0.05, 0.9, 1.5, 1.99):
        a = _kernels.l1_rows(np.ascontiguousarray(P), v, np.full(200, psi))[1]
        b = _kernels.l1_values(np.ascontiguousarray(P), v, np.full(200, psi))
        c = _kernels.l1_values_checked(np.ascontiguousarray(P), v, np.full(200, psi))[0]
        assert np.max(np.abs(a - b)) <= 1e-14 and np.max(np.abs(a - c)) <= 1e-14, psi


def test_worst_case_values_validates_like_worst_case():
    P = np.array([[0.5, 0.6], [0.5, 0.5]])
    with pytest.raises(ValueError, match="nominal"):
        r.worst_case_values(P, [0.0, 1.0], r.L1Ball(0.1))
    with pytest.raises(ValueError, match="values"):
        r.worst_case_values(np.full((2, 2), 0.5), [0.0, 1.0, 2.0], r.L1Ball(0.1))
    bad = sparse.csr_array(np.array([[0.5, 0.6], [0.5, 0.5]]))
    with pytest.raises(ValueError, match="nominal"):
        r.worst_case_values(bad, [0.0, 1.0], r.L1Ball(0.1))
    # a non-canonical but valid sparse matrix (unsorted indices, explicit zero) is validated, then used
    coo = sparse.coo_array((np.array([0.5, 0.0, 0.5]), (np.array([0, 0, 0]), np.array([1, 0, 0]))), shape=(1, 2))
    ref = r.worst_case_values(np.array([[0.5, 0.5]]), [0.0, 1.0], r.L1Ball(0.2))
    assert np.allclose(r.worst_case_values(coo.tocsr(), [0.0, 1.0], r.L1Ball(0.2)), ref, rtol=0, atol=1e-15)


def test_bellman_operator_validates_its_inputs():
    m = r.RCMDP(transitions=np.full((2, 2, 2), 0.5), costs=np.zeros((2, 2)), constraint_costs=np.zeros(2),
                budget=0.0, gamma=0.9, initial=[1.0, 0.0], ambiguity=r.L1Ball(0.1))
    with pytest.raises(ValueError, match="`values` must have shape"):
        r.bellman_operator(m, [1.0])
    with pytest.raises(ValueError, match="values"):
        r.bellman_operator(m, [1.0, np.nan])
    with pytest.raises(ValueError, match="policy"):
        r.bellman_operator(m, [1.0, 0.0], policy=[[0.5, 0.6], [1.0, 0.0]])
    with pytest.raises(ValueError, match="which"):
        r.bellman_operator(m, [1.0, 0.0], which="reward")
    with pytest.raises(ValueError, match="must be an RCMDP"):
        r.bellman_operator(np.zeros(3), [1.0, 0.0])
    scen = m.replace(ambiguity=r.ScenarioSet(np.stack([np.full((2, 2, 2), 0.5)] * 2)))
    with pytest.raises(ValueError, match="not rectangular"):
        r.bellman_operator(scen, [1.0, 0.0])
