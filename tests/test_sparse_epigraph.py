"""The epigraph solver, the Lagrangian bounds and the root reference on sparse models (docs/epigraph.md, docs/reference.md)."""

from __future__ import annotations

import numpy as np
import pytest

from rcmdp_lp import RCMDP, L1Ball, SRectL1Ball, best_lagrangian_bound, lagrangian_bound, robust_evaluate
from rcmdp_lp._epigraph import _Evaluator, _piece, epigraph_solve
from rcmdp_lp._mdp import box_pi, full_box


def _model(S=8, A=2, seed=1, radius=0.3):
    """A random model whose budget binds: halfway between min uhat and uhat of the robust cost minimiser."""
    rng = np.random.default_rng(seed)
    P = rng.random((S, A, S)) * (rng.random((S, A, S)) < 0.3)
    P[np.arange(S)[:, None], np.arange(A)[None, :], rng.integers(0, S, (S, A))] += 0.5
    P /= P.sum(-1, keepdims=True)
    m = RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random((S, A)), budget=1.0,
              gamma=0.9, initial=np.full(S, 1.0 / S), ambiguity=L1Ball(radius))
    lo, hi = full_box(S, A)
    ud = box_pi(m, m.constraint_costs, lo, hi).value(m)
    uc = robust_evaluate(m, box_pi(m, m.costs, lo, hi).policy, which="constraint").value
    assert uc > ud + 1e-6, (ud, uc)  # the budget below binds
    return m.replace(budget=0.5 * (ud + uc))


@pytest.mark.parametrize("seed", [1, 2])
def test_sparse_epigraph_pieces_equal_dense(seed):
    """Values, worst kernels, occupancies and Danskin gradients of both terms: CSR == dense to rounding."""
    m = _model(S=12, A=3, seed=seed)
    ms = m.to_sparse()
    pi = np.random.default_rng(seed).dirichlet(np.ones(m.A), size=m.S)
    ed, es = _Evaluator(m, True), _Evaluator(ms, True)
    vd, ud, Kcd, Kdd = ed.values(pi)
    vs, us, Kcs, Kds = es.values(pi)
    scale = 1.0 / (1.0 - m.gamma)
    assert abs(vd - vs) <= 1e-12 * scale and abs(ud - us) <= 1e-12 * scale, (vd, vs, ud, us)
    for (K, Ks, c) in ((Kcd, Kcs, m.costs), (Kdd, Kds, m.constraint_costs)):
        assert np.max(np.abs(K.reshape(m.S * m.A, m.S) - Ks.toarray())) <= 1e-15, "worst kernels differ"
        a, b = _piece(m, pi, K, c), _piece(ms, pi, Ks, c)
        assert abs(a[0] - b[0]) <= 1e-12 * scale
        assert np.max(np.abs(a[1] - b[1])) <= 1e-12 * scale, "occupancies differ"
        assert np.max(np.abs(a[2] - b[2])) <= 1e-11 * scale, "gradients differ"
    td, ts = ed.terms(pi, Kcd, Kdd, vd, ud), es.terms(pi, Kcs, Kds, vs, us)
    for x, y in zip(td, ts):
        assert np.max(np.abs(x.grad - y.grad)) <= 1e-11 * scale


def test_sparse_lagrangian_bound_equals_dense():
    m = _model(S=12, A=3, seed=3)
    ms = m.to_sparse()
    for lam in (0.0, 0.7, 5.0):
        a, b = lagrangian_bound(m, lam), lagrangian_bound(ms, lam)
        assert abs(a.value - b.value) <= 1e-12 * abs(a.value), (lam, a.value, b.value)
        assert np.array_equal(a.policy, b.policy)
    a, b = best_lagrangian_bound(m), best_lagrangian_bound(ms)
    assert abs(a.value - b.value) <= 1e-12 * abs(a.value) and abs(a.lam - b.lam) <= 1e-9 * (1 + a.lam), (a, b)


def test_sparse_epigraph_short_run_is_certified_above_the_bound():
    m = _model(S=6, A=2, seed=1)
    ms = m.to_sparse()
    ss = epigraph_solve(ms, rng=0, max_bisections=3)
    assert ss.feasible and ss.certified and ss.certificate.verdict == "meets", ss
    assert ss.lower_bound <= ss.b_lo <= ss.vhat and ss.lower_source == "lagrangian", ss
    assert abs(ss.lower_bound - best_lagrangian_bound(m).value) <= 1e-12 * abs(ss.lower_bound)
    assert ss.check(ms)


@pytest.mark.slow
def test_sparse_epigraph_is_certified_above_the_bound_and_matches_dense():
    """End to end: certified feasible on CSR rows, above the sparse bound, and the dense solve's value.

    The two solves follow the same algorithm, but rounding-level differences (LU against dense solves)
    can flip an accept/reject test, so they are compared at the bisection tolerance, not at rounding.
    """
    m = _model(S=8, A=2, seed=1)
    ms = m.to_sparse()
    sd = epigraph_solve(m, rng=0, rtol=1e-7)
    ss = epigraph_solve(ms, rng=0, rtol=1e-7)
    assert ss.feasible and ss.certified and ss.certificate.verdict == "meets", ss
    assert ss.lower_bound <= ss.vhat and ss.lower_source == "lagrangian", ss
    assert abs(ss.lower_bound - sd.lower_bound) <= 1e-12 * abs(sd.lower_bound), (ss, sd)
    assert abs(ss.vhat - sd.vhat) <= 1e-6 * abs(sd.vhat), (ss, sd)
    # its values re-derived on the dense copy of the same model
    assert abs(robust_evaluate(m, ss.policy, which="cost").value - ss.vhat) <= 1e-9 * abs(ss.vhat)
    assert ss.check(ms)


def test_sparse_refusals_of_sets_without_csr_rows():
    P = np.array([[[0.5, 0.5], [1.0, 0.0]], [[0.0, 1.0], [0.3, 0.7]]])
    sr = RCMDP(transitions=P, costs=np.ones((2, 2)), constraint_costs=np.zeros(2), budget=1.0, gamma=0.9,
               initial=[1.0, 0.0], ambiguity=SRectL1Ball(0.2)).to_sparse()
    with pytest.raises(ValueError, match=r"epigraph_solve with SRectL1Ball does not support sparse transitions"):
        epigraph_solve(sr)
    with pytest.raises(ValueError, match=r"lagrangian_bound with SRectL1Ball does not support sparse transitions"):
        lagrangian_bound(sr, 1.0)
    with pytest.raises(ValueError, match=r"best_lagrangian_bound with SRectL1Ball does not support sparse"):
        best_lagrangian_bound(sr)


def test_check_optimality_on_csr_rows_equals_dense():
    from rcmdp_pg import check_optimality

    m = _model(S=10, A=3, seed=2)
    pi = np.full((m.S, m.A), 1.0 / m.A)
    a, b = check_optimality(m, pi, improve=False), check_optimality(m.to_sparse(), pi, improve=False)
    assert a.feasible == b.feasible and a.stationary == b.stationary, (a, b)
    assert abs(a.decrease - b.decrease) <= 1e-9 * max(a.decrease, 1e-12), (a.decrease, b.decrease)
    assert a.decrease > 1e-3  # the uniform policy is far from stationary here: the test can fail
    assert a.kernels == b.kernels


def test_sparse_reference_root_bracket_equals_dense_root():
    """branch=False on CSR rows: the exact root lower end and the certified upper end of the dense root."""
    from rcmdp_lp import reference_optimum

    m = _model(S=6, A=2, seed=2)
    ms = m.to_sparse()
    with pytest.raises(ValueError, match=r"`branch` must be False for a model with sparse transitions"):
        reference_optimum(ms, branch=True)
    # the default does not branch on CSR rows: the same root bracket as branch=False (a user review found the
    # default call failing)
    d = reference_optimum(ms, epigraph=False)
    assert d.boxes == 1 and d.check(ms), d
    a = reference_optimum(m, branch=False, epigraph=False)
    # the dense root also searches state by state (skipped on CSR rows): its policy joins as a candidate
    b = reference_optimum(ms, branch=False, epigraph=False, candidates=[a.policy])
    assert a.lower_check == b.lower_check == "exact-root", (a, b)
    assert abs(a.lower - b.lower) <= 1e-12 * abs(a.lower) and abs(a.upper - b.upper) <= 1e-9 * abs(a.upper), (a, b)
    assert b.lower <= b.upper and b.certificate.verdict == "meets" and b.status == "incomplete", b


def test_sparse_solver_rule_lu_on_a_grid_gmres_on_an_expander(monkeypatch):
    """The LU/GMRES rule (rcmdp_lp._adversary.sparse_solver_for): above SPLU_MAX_STATES the gridworld's
    predicted fill-in is small, so the LU; a random 5-next-state model's is not, so GMRES. The fill bound
    bounds the fill of SuperLU's factor in the states' order without pivoting; the LU route gives the GMRES
    route's values and occupancies within 1e-12 of the scale 1/(1 - gamma)."""
    from scipy import sparse
    from scipy.sparse import linalg as splinalg

    from rcmdp_lp import _adversary, domains
    from rcmdp_lp._adversary import (SPLU_MAX_FILL, SPLU_MAX_STATES, policy_matrix_csr, sparse_occupancy,
                                     sparse_policy_values, sparse_solver_for, splu_fill_bound)

    m = domains.gridworld(40, budget=1.0, sparse=True).model  # S = 1600 > SPLU_MAX_STATES
    assert m.S > SPLU_MAX_STATES
    rng = np.random.default_rng(0)
    pi = rng.dirichlet(np.ones(m.A), size=m.S)
    Ppi = policy_matrix_csr(m.transitions, pi)
    bound = splu_fill_bound(Ppi)
    M = sparse.csc_matrix(sparse.identity(m.S, format="csc") - m.gamma * sparse.csc_matrix(Ppi))
    lu = splinalg.splu(M, permc_spec="NATURAL", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    assert np.array_equal(lu.perm_r, np.arange(m.S)) and np.array_equal(lu.perm_c, np.arange(m.S))
    assert lu.L.nnz + lu.U.nnz <= bound <= SPLU_MAX_FILL, (lu.L.nnz + lu.U.nnz, bound)
    assert sparse_solver_for(Ppi) == "splu"
    scale = 1.0 / (1.0 - m.gamma)
    a = sparse_policy_values(m.transitions, m.costs, pi, m.gamma)
    b = sparse_policy_values(m.transitions, m.costs, pi, m.gamma, method="gmres")
    assert a.method == "splu" and b.method == "gmres" and np.max(np.abs(a.values - b.values)) <= 1e-12 * scale
    d = sparse_occupancy(Ppi, m.initial, m.gamma)
    e = sparse_occupancy(Ppi, m.initial, m.gamma, method="gmres")
    assert d.method == "splu" and np.max(np.abs(d.values - e.values)) <= 1e-12 * scale
    # a column receiving mass from every row (the worst case off the support) is set aside, not a fill-in
    Pd = sparse.csr_array(0.9 * Ppi + 0.1 * sparse.csr_array((np.ones(m.S), (np.arange(m.S), np.zeros(m.S, int))),
                                                              shape=(m.S, m.S)))
    assert sparse_solver_for(Pd) == "splu" and splu_fill_bound(Pd) <= bound + 4 * m.S
    # an expander: 5 random next states per row
    S = 1500
    cols = rng.integers(0, S, size=(S, 5))
    R = sparse.csr_array((rng.random(S * 5) + 0.1, (np.repeat(np.arange(S), 5), cols.ravel())), shape=(S, S))
    R = sparse.csr_array(R / R.sum(axis=1)[:, None])
    assert splu_fill_bound(R) > SPLU_MAX_FILL and sparse_solver_for(R) == "gmres"
    # above SPLU_MAX_BANDED_STATES no prediction: GMRES
    monkeypatch.setattr(_adversary, "SPLU_MAX_BANDED_STATES", m.S - 1)
    assert sparse_solver_for(Ppi) == "gmres"
    assert sparse_policy_values(m.transitions, m.costs, pi, m.gamma).method == "gmres"


@pytest.mark.parametrize("kind", ["linf", "weighted"])
def test_sets_without_sparse_certificates_run_uncertified(kind):
    """Regression: on CSR rows with a set that has worst cases but no certificates there (LInfBall,
    WeightedL1Ball support_only), epigraph_solve, train(algorithm="epigraph") and reference_optimum ran to
    the end and then raised certify's ValueError. They now finish uncertified (said so in the result), and
    check_optimality, whose feasibility verdict is a certificate, refuses up front."""
    from rcmdp_lp import LInfBall, WeightedL1Ball, reference_optimum
    from rcmdp_pg import check_optimality, train

    m = _model(S=6, A=2, seed=1)
    amb = LInfBall(0.05) if kind == "linf" else WeightedL1Ball(0.3, np.ones((m.S, m.A, m.S)), support_only=True)
    m = m.replace(ambiguity=amb)
    ms = m.to_sparse()
    sol = epigraph_solve(ms, rng=0, max_bisections=6)
    assert not sol.certified and sol.certificate is None, sol
    # the dense model (certified) runs the same algorithm: the same value up to the bisections' brackets
    # (rounding-level differences between LU and dense solves can flip an accept test)
    sd = epigraph_solve(m, rng=0, max_bisections=6)
    width = max(sol.b_hi - sol.b_lo, sd.b_hi - sd.b_lo)
    assert sd.certified and abs(sol.vhat - sd.vhat) <= width < 1e-2 * abs(sd.vhat), (sol, sd)
    assert sol.feasible == (robust_evaluate(m, sol.policy, which="constraint").value <= m.budget)
    res = train(ms, variant="robust-constrained", algorithm="epigraph", rng=0, iterations=200)
    assert res.certificate is None, res
    ref = reference_optimum(ms, branch=False, time_limit=10)
    assert ref.status.endswith("_uncertified") and ref.lower_check == "float" and ref.certificate is None, ref
    assert ref.lower <= robust_evaluate(m, sd.policy, which="cost").value + 1e-9 and not ref.check(ms), ref
    # regression (helper-71): "incomplete_uncertified" was saved but refused by load_reference (its list of
    # statuses lacked it), so `rcmdp check-reference` exited 2 ("bad input") instead of 1 ("not proven")
    import tempfile
    from pathlib import Path

    from rcmdp_lp import load_reference, save_reference

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "ref.npz"
        save_reference(ref, path)
        back = load_reference(path)
        assert back.status == ref.status and not back.check(ms), back.status
    with pytest.raises(ValueError, match=r"check_optimality .* supports L1Ball only .*got " + type(amb).__name__):
        check_optimality(ms, sol.policy)
