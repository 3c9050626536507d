"""Exact-gradient policy gradient on sparse models (docs/policy_gradient.md, "Sparse models")."""

from __future__ import annotations

import numpy as np
import pytest

from rcmdp_lp import RCMDP, L1Ball
from rcmdp_pg import train
from rcmdp_pg._policy import kernel_gradient


def _model(S=15, A=3, seed=1, budget=3.0):
    rng = np.random.default_rng(seed)
    P = rng.random((S, A, S)) * (rng.random((S, A, S)) < 0.25)
    P[np.arange(S)[:, None], np.arange(A)[None, :], rng.integers(0, S, (S, A))] += 0.5
    P /= P.sum(-1, keepdims=True)
    return RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random((S, A)), budget=budget,
                 gamma=0.9, initial=np.full(S, 1.0 / S), ambiguity=L1Ball(0.3))


def test_kernel_gradient_csr_equals_dense(monkeypatch):
    from rcmdp_lp import _adversary

    monkeypatch.setattr(_adversary, "SPLU_MAX_STATES", 0)  # the Krylov route, not the small-model LU
    monkeypatch.setattr(_adversary, "SPLU_MAX_BANDED_STATES", 0)  # nor the LU of a small predicted fill-in
    m = _model()
    rng = np.random.default_rng(0)
    pi = rng.dirichlet(np.ones(m.A), size=m.S)
    a = kernel_gradient(m.transitions, m.costs, pi, m.gamma, m.initial)
    b = kernel_gradient(m.rows_csr(), m.costs, pi, m.gamma, m.initial)
    scale = 1.0 / (1.0 - m.gamma)
    assert abs(a.value - b.value) <= 1e-12 * scale
    for x, y in ((a.V, b.V), (a.occupancy, b.occupancy), (a.advantage, b.advantage), (a.grad, b.grad)):
        assert np.max(np.abs(np.asarray(x) - np.asarray(y))) <= 1e-11 * scale


@pytest.mark.parametrize("variant", ["nonrobust-unconstrained", "robust-unconstrained", "robust-constrained"])
def test_train_exact_sparse_follows_the_dense_path(variant):
    m = _model()
    kw = dict(variant=variant, gradient="exact", iterations=15, rng=0, algorithm="lagrangian")
    a, b = train(m, **kw), train(m.to_sparse(), **kw)
    assert np.max(np.abs(a.policy - b.policy)) <= 1e-9
    assert abs(a.lam - b.lam) <= 1e-9 * (1.0 + abs(a.lam))
    assert np.allclose(a.history["vhat"], b.history["vhat"], rtol=0, atol=1e-9)


@pytest.mark.parametrize("variant", ["nonrobust-constrained", "robust-constrained"])
def test_monte_carlo_on_csr_rows_draws_what_the_dense_sampler_draws(variant):
    m = _model(S=10)
    kw = dict(variant=variant, gradient="monte-carlo", iterations=3, rng=7, algorithm="lagrangian")
    a, b = train(m, **kw), train(m.to_sparse(), **kw)
    # same seed, same draws: the CSR sampler picks the state the dense cumulative row picks
    assert np.max(np.abs(a.theta - b.theta)) <= 1e-9, np.max(np.abs(a.theta - b.theta))
    assert np.allclose(a.history["vhat"], b.history["vhat"], rtol=0, atol=1e-9)


def test_csr_sampler_matches_the_dense_cumulative_rows():
    from rcmdp_pg._train import _CSRSampler, _sample_rows

    m = _model(S=8, A=2, seed=3)
    smp = _CSRSampler(m.rows_csr(), m.A)
    rng = np.random.default_rng(0)
    s, a, u = rng.integers(0, m.S, 5000), rng.integers(0, m.A, 5000), rng.random(5000)
    dense = _sample_rows(np.cumsum(m.transitions, axis=2)[s, a], u)
    assert np.array_equal(smp(s, a, u), dense)


def test_train_sparse_refuses_what_it_does_not_support():
    ms = _model().to_sparse()
    with pytest.raises(ValueError, match="does not support sparse transitions yet"):
        train(ms, variant="robust-constrained", gradient="monte-carlo", iterations=2, rng=0, algorithm="epigraph")


@pytest.mark.parametrize("variant,adversary", [("nonrobust-constrained", "separate"), ("robust-constrained", "separate"),
                                               ("robust-constrained", "cost")])
def test_warm_started_sparse_gradient_equals_the_cold_dense_one(monkeypatch, variant, adversary):
    """The sparse exact-gradient step (shared solves, Krylov and adversary warm-started from the previous
    iterate) gives the dense route's value, occupancies and gradient at the new iterate (1e-11 relative)."""
    from rcmdp_lp import _adversary
    from rcmdp_pg._train import lagrangian_gradient

    monkeypatch.setattr(_adversary, "SPLU_MAX_STATES", 0)  # GMRES with warm starts, not the small-model LU
    monkeypatch.setattr(_adversary, "SPLU_MAX_BANDED_STATES", 0)  # nor the LU of a small predicted fill-in
    m = _model(S=30, A=3, seed=4)
    s = m.to_sparse()
    rng = np.random.default_rng(2)
    theta = rng.normal(size=(m.S, m.A))
    warm: dict = {}
    lagrangian_gradient(s, theta, 0.7, variant, adversary, warm)  # fills the warm starts
    assert {"Vc", "Vd", "dc", "dd"} <= set(warm)
    theta2 = theta + 0.05 * rng.normal(size=theta.shape)
    a = lagrangian_gradient(m, theta2, 0.7, variant, adversary)
    b = lagrangian_gradient(s, theta2, 0.7, variant, adversary, warm)
    scale = 1.0 / (1.0 - m.gamma)
    for key in ("L", "Jc", "Jd", "vhat", "uhat"):
        assert abs(a[key] - b[key]) <= 1e-11 * scale, (key, a[key], b[key])
    for key in ("grad", "advantage"):
        assert np.max(np.abs(a[key] - b[key])) <= 1e-11 * scale, key
    for x, y in zip(a["parts"], b["parts"]):
        assert np.max(np.abs(x.occupancy - y.occupancy)) <= 1e-11 * scale
