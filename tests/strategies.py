"""Composite hypothesis strategies that build valid rcmdp instances directly."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

import rcmdp_lp as r

SET_KINDS = ("l1", "linf", "weighted_l1")


@st.composite
def prob_rows(draw, shape, *, zeros=True, dyadic=False):
    """Rows on the simplex, optionally with exact zeros (and dyadic entries)."""
    n = int(np.prod(shape[:-1])) if len(shape) > 1 else 1
    S = shape[-1]
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    conc = draw(st.sampled_from([0.2, 1.0, 5.0]))
    P = rng.dirichlet(np.full(S, conc), size=n)
    if zeros and draw(st.booleans()):
        mask = rng.random(P.shape) < 0.4
        mask[np.arange(n), rng.integers(0, S, size=n)] = False  # keep one entry
        P = np.where(mask, 0.0, P)
    if dyadic:
        P = np.round(P * 64) / 64
        P[:, -1] = 0.0
        P[:, -1] = 1.0 - P.sum(axis=1)
        bad = P[:, -1] < 0
        P[bad] = 0.0
        P[bad, 0] = 1.0
    P = P / P.sum(axis=1, keepdims=True)
    return P.reshape(shape)


@st.composite
def value_vectors(draw, S, *, ties=None):
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    v = rng.normal(size=S) * draw(st.sampled_from([1.0, 10.0]))
    if ties if ties is not None else draw(st.booleans()):
        v = np.round(v)  # many exact ties
    return v


@st.composite
def ambiguity_sets(draw, S, A, *, kind=None, radius=None):
    kind = kind or draw(st.sampled_from(SET_KINDS))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    if radius is None:
        style = draw(st.sampled_from(["zero", "small", "mid", "large", "huge", "array"]))
        radius = {
            "zero": 0.0,
            "small": 0.05,
            "mid": 0.5,
            "large": 2.0,
            "huge": 3.5,
            "array": rng.choice([0.0, 0.1, 0.7, 2.5], size=(S, A)),
        }[style]
    if kind == "linf" and np.ndim(radius) == 0 and radius > 0:
        radius = radius / 4
    support_only = draw(st.booleans())
    if kind == "l1":
        return r.L1Ball(radius, support_only=support_only)
    if kind == "linf":
        return r.LInfBall(radius, support_only=support_only)
    return r.WeightedL1Ball(radius, rng.uniform(0.3, 3.0, size=(S, A, S)), support_only=support_only)


@st.composite
def rcmdps(draw, *, max_S=5, max_A=3, kind=None, radius=None, gamma=None):
    S = draw(st.integers(1, max_S))
    A = draw(st.integers(1, max_A))
    P = draw(prob_rows((S, A, S)))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    c = rng.normal(size=(S, A))
    d = rng.random(S) if draw(st.booleans()) else rng.random((S, A))
    p0 = draw(prob_rows((S,)))
    g = gamma if gamma is not None else draw(st.sampled_from([0.0, 0.5, 0.9, 0.95]))
    amb = draw(ambiguity_sets(S, A, kind=kind, radius=radius))
    return r.RCMDP(transitions=P, costs=c, constraint_costs=d, budget=float(rng.random() * 5), gamma=g,
                   initial=p0, ambiguity=amb)


@st.composite
def policies(draw, S, A, *, deterministic=None):
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    det = deterministic if deterministic is not None else draw(st.booleans())
    if det:
        pi = np.zeros((S, A))
        pi[np.arange(S), rng.integers(0, A, size=S)] = 1.0
        return pi
    return rng.dirichlet(np.ones(A), size=S)


@st.composite
def model_and_policy(draw, **kw):
    m = draw(rcmdps(**kw))
    return m, draw(policies(m.S, m.A))


def binding_instance(seed: int, S: int = 3, A: int = 2, gamma: float = 0.9, radius: float = 0.2,
                     frac: float = 0.4) -> r.RCMDP:
    """Random L1 RCMDP, costs in [1, 2], constraint costs in [0, 1], the budget a fraction ``frac`` of the
    way from the smallest to the largest robust constraint value of the deterministic policies (binding)."""
    import itertools

    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.ones(S), (S, A))
    m = r.RCMDP(transitions=P, costs=rng.uniform(1, 2, (S, A)), constraint_costs=rng.uniform(0, 1, (S, A)),
                budget=0.0, gamma=gamma, initial=np.ones(S) / S, ambiguity=r.L1Ball(radius))
    us = [r.robust_evaluate(m, np.eye(A)[list(acts)], which="constraint").value
          for acts in itertools.product(range(A), repeat=S)]
    return m.replace(budget=float(min(us) + frac * (max(us) - min(us))))


@st.composite
def srect_instances(draw, *, max_S=5, max_A=3, gamma=None):
    """``(model, policy)``: an RCMDP with an :class:`rcmdp_lp.SRectL1Ball` (scalar or per-state budgets,
    support_only or not, budgets from 0 to beyond ``2 A``) and a randomised or deterministic policy."""
    S = draw(st.integers(1, max_S))
    A = draw(st.integers(1, max_A))
    P = draw(prob_rows((S, A, S)))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    style = draw(st.sampled_from(["zero", "small", "mid", "large", "huge", "array"]))
    radius = {"zero": 0.0, "small": 0.05, "mid": 0.6, "large": 2.0, "huge": 2.5 * A,
              "array": rng.choice([0.0, 0.1, 0.7, 3.0], size=S)}[style]
    amb = r.SRectL1Ball(radius, support_only=draw(st.booleans()))
    g = gamma if gamma is not None else draw(st.sampled_from([0.0, 0.5, 0.9]))
    c = rng.normal(size=(S, A)) * draw(st.sampled_from([1.0, 10.0]))
    if draw(st.booleans()):
        c = np.round(c)  # ties in the values
    m = r.RCMDP(transitions=P, costs=c, constraint_costs=rng.random((S, A)), budget=float(rng.random() * 5),
                gamma=g, initial=draw(prob_rows((S,))), ambiguity=amb)
    return m, draw(policies(S, A))


@st.composite
def scenario_models(draw, *, max_S=4, max_A=3, max_K=4, gamma=None):
    """``(model, policy)``: an RCMDP with a :class:`ScenarioSet` of ``K`` drawn kernels (the nominal is not one)."""
    S = draw(st.integers(1, max_S))
    A = draw(st.integers(1, max_A))
    K = draw(st.integers(1, max_K))
    kernels = np.stack([draw(prob_rows((S, A, S))) for _ in range(K)])
    P = draw(prob_rows((S, A, S)))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    g = gamma if gamma is not None else draw(st.sampled_from([0.0, 0.5, 0.9, 0.95]))
    m = r.RCMDP(transitions=P, costs=rng.normal(size=(S, A)), constraint_costs=rng.random((S, A)),
                budget=float(rng.random() * 5), gamma=g, initial=draw(prob_rows((S,))),
                ambiguity=r.ScenarioSet(kernels))
    return m, draw(policies(S, A))


@st.composite
def sparse_capable_models(draw, *, max_S=6, max_A=3, kind=None, gamma=None):
    """``(dense, sparse)``: one random model in both representations (docs/sparse.md).

    The sets that support sparse rows: L1 and L-infinity (support_only or
    not) and the weighted L1 ball with ``support_only`` (a weighted ball
    without it is drawn again with it).
    """
    m = draw(rcmdps(max_S=max_S, max_A=max_A, kind=kind, gamma=gamma))
    amb = m.ambiguity
    if isinstance(amb, r.WeightedL1Ball) and not amb.support_only:
        m = m.replace(ambiguity=r.WeightedL1Ball(amb.radius, amb.weights, support_only=True))
    return m, m.to_sparse()
