"""Worst-case rows: fast (compiled) vs numpy vs cvxpy/Clarabel, membership, monotonicity, known answers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, strategies as st

import rcmdp_lp as r
from strategies import ambiguity_sets, prob_rows, value_vectors

LP_TOL = 1e-7  # issue 2: fast and lp agree within 1e-7 (Clarabel at 1e-10 gaps)
EXACT_TOL = 1e-12  # two exact float implementations of the same algorithm
MEMBER_TOL_FAST = 1e-12
MEMBER_TOL_LP = 1e-7


@st.composite
def row_problems(draw, max_S=7, max_A=3):
    S = draw(st.integers(1, max_S))
    A = draw(st.integers(1, max_A))
    S0 = draw(st.integers(1, 3))
    P = draw(prob_rows((S0, A, S)))
    v = draw(value_vectors(S))
    amb = draw(ambiguity_sets(S0, A, kind=None) if True else None)
    if isinstance(amb, r.WeightedL1Ball):  # weights must match (S0, A, S)
        amb = r.WeightedL1Ball(amb.radius, np.resize(amb.weights, (S0, A, S)), support_only=amb.support_only)
    elif amb.radius.ndim:
        amb = type(amb)(np.resize(amb.radius, (S0, A)), support_only=amb.support_only)
    return P, v, amb


@given(row_problems())
def test_fast_matches_lp_and_numpy(problem):
    P, v, amb = problem
    p_fast, val_fast = r.worst_case(P, v, amb)
    p_np, val_np = r.worst_case(P, v, amb, method="numpy")
    p_lp, val_lp = r.worst_case(P, v, amb, method="lp")
    scale = 1.0 + np.abs(v).max()
    info = f"P={P.tolist()} v={v.tolist()} amb={amb!r} radius={amb.radius.tolist()}"
    assert np.allclose(val_fast, p_fast @ v, atol=1e-12 * scale), info
    assert np.max(np.abs(val_fast - val_np)) <= 1e-9 * scale, f"fast vs numpy: {val_fast} {val_np} {info}"
    assert np.max(np.abs(val_fast - val_lp)) <= LP_TOL * scale, f"fast vs lp: {val_fast} {val_lp} {info}"
    assert amb.contains(p_fast, P, tol=MEMBER_TOL_FAST).all(), f"fast p outside: {p_fast.tolist()} {info}"
    assert amb.contains(p_np, P, tol=1e-9).all(), f"numpy p outside: {p_np.tolist()} {info}"
    assert amb.contains(p_lp, P, tol=MEMBER_TOL_LP).all(), f"lp p outside: {p_lp.tolist()} {info}"


@given(row_problems(), st.floats(0.0, 1.0), st.floats(0.0, 3.0))
def test_value_monotone_in_radius(problem, a, b):
    P, v, amb = problem
    lo, hi = sorted((a, b))
    kw = {"support_only": amb.support_only}
    mk = (lambda rad: r.WeightedL1Ball(rad, amb.weights, **kw)) if isinstance(amb, r.WeightedL1Ball) else (lambda rad: type(amb)(rad, **kw))
    v_lo = r.worst_case(P, v, mk(lo))[1]
    v_hi = r.worst_case(P, v, mk(hi))[1]
    nominal = P @ v
    tol = 1e-12 * (1 + np.abs(v).max())
    assert np.all(v_hi >= v_lo - tol), f"radius {lo}->{hi}: {v_lo} -> {v_hi}; P={P.tolist()} v={v.tolist()}"
    assert np.all(v_lo >= nominal - tol), f"below nominal: {v_lo} < {nominal}"
    assert np.all(v_hi <= v.max(initial=-np.inf) + tol)


@given(row_problems())
def test_radius_zero_is_nominal(problem):
    P, v, amb = problem
    zero = r.WeightedL1Ball(0.0, amb.weights) if isinstance(amb, r.WeightedL1Ball) else type(amb)(0.0)
    p, val = r.worst_case(P, v, zero)
    assert np.array_equal(p, P) or np.max(np.abs(p - P)) <= 1e-15, f"{p.tolist()} vs {P.tolist()}"
    assert np.allclose(val, P @ v, rtol=0, atol=1e-12 * (1 + np.abs(v).max()))


def test_notes_published_example():
    # docs/sets.md: min p.z is 2.3, 1.1, 1.0 for budgets 0, 1, 2 (here negated to a max)
    pbar = np.array([0.4, 0.3, 0.1, 0.2])
    z = np.array([1.0, 2.0, 5.0, 4.0])
    for rad, want in ((0.0, 2.3), (1.0, 1.1), (2.0, 1.0)):
        for method in ("fast", "numpy", "lp"):
            p, val = r.worst_case(pbar, -z, r.L1Ball(rad), method=method)
            assert -val == pytest.approx(want, abs=1e-8 if method == "lp" else 1e-14), (rad, method)
    p, _ = r.worst_case(pbar, -z, r.L1Ball(1.0))
    np.testing.assert_allclose(p, [0.9, 0.1, 0.0, 0.0], atol=1e-15)


def test_hand_computed_linf_and_weighted():
    pbar = np.array([0.5, 0.3, 0.2])
    v = np.array([0.0, 1.0, 2.0])
    # L-inf 0.1: lo = (0.4, 0.2, 0.1), rest 0.3 -> state 2 up to 0.3 (+0.2), state 1 up to 0.4 (+0.1)... wait:
    # rest = 1 - 0.7 = 0.3: state 2 gets min(0.3-0.1, 0.3) = 0.2, state 1 gets 0.1 -> p = (0.4, 0.3, 0.3)
    p, val = r.worst_case(pbar, v, r.LInfBall(0.1))
    np.testing.assert_allclose(p, [0.4, 0.3, 0.3], atol=1e-15)
    assert val == pytest.approx(0.9, abs=1e-15)
    # weighted: moving mass from state 0 to 2 costs w0 + w2 = 1 + 1 per unit, from 1 to 2 costs 3 + 1;
    # gain per unit of budget: (2-0)/2 = 1 beats (2-1)/4; budget 0.4 moves 0.2 from 0 to 2.
    w = np.array([1.0, 3.0, 1.0])
    p, val = r.worst_case(pbar, v, r.WeightedL1Ball(0.4, w))
    np.testing.assert_allclose(p, [0.3, 0.3, 0.4], atol=1e-12)
    assert val == pytest.approx(1.1, abs=1e-12)


def test_two_receivers_weighted():
    # The weighted optimum can need two receivers (a kink of the envelope): check against HiGHS and Clarabel.
    pbar = np.array([0.6, 0.2, 0.2])
    v = np.array([0.0, 1.0, 1.3])
    w = np.array([1.0, 0.5, 3.0])
    for rad in np.linspace(0.0, 3.0, 31):
        amb = r.WeightedL1Ball(rad, w)
        vf = r.worst_case(pbar, v, amb)[1]
        vn = r.worst_case(pbar, v, amb, method="numpy")[1]
        assert abs(vf - vn) <= 1e-10, (rad, vf, vn)


def test_ties_zeros_and_extremes():
    pbar = np.array([[0.0, 0.5, 0.5, 0.0], [0.25, 0.25, 0.25, 0.25]])
    v = np.array([1.0, 1.0, 0.0, 1.0])  # ties at the max
    for amb in (r.L1Ball(5.0), r.L1Ball(2.0), r.LInfBall(1.0)):
        p, val = r.worst_case(pbar, v, amb)
        np.testing.assert_allclose(val, [1.0, 1.0], atol=1e-15)
        assert amb.contains(p, pbar, tol=1e-15).all()
    # support only: mass cannot move to unseen states
    p, val = r.worst_case(pbar[0], np.array([5.0, 1.0, 0.0, 9.0]), r.L1Ball(2.0, support_only=True))
    np.testing.assert_allclose(p, [0.0, 1.0, 0.0, 0.0], atol=1e-15)
    # S = 1
    p, val = r.worst_case(np.ones((3, 1)), [2.0], r.L1Ball(0.3))
    np.testing.assert_array_equal(p, np.ones((3, 1)))
    np.testing.assert_array_equal(val, [2.0, 2.0, 2.0])


def test_radius_broadcasts_against_batch():
    P = np.full((2, 3, 4), 0.25)
    v = np.arange(4.0)
    rad = np.array([[0.0, 0.5, 2.0], [0.1, 0.2, 0.3]])
    p, val = r.worst_case(P, v, r.L1Ball(rad))
    assert p.shape == (2, 3, 4) and val.shape == (2, 3)
    for i in range(2):
        for j in range(3):
            _, vij = r.worst_case(P[i, j], v, r.L1Ball(rad[i, j]))
            assert val[i, j] == pytest.approx(float(vij), abs=1e-15)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(nominal=[[0.5, 0.6]], values=[0.0, 1.0]), r"`nominal\[0\]` sums to 1\.1, expected 1 within 1e-09"),
        (dict(nominal=[[1.5, -0.5]], values=[0.0, 1.0]), r"`nominal\[0, 1\]` is -0\.5, expected a probability >= 0"),
        (dict(nominal=[[np.nan, 1.0]], values=[0.0, 1.0]), r"`nominal\[0, 0\]` is nan, expected a finite number"),
        (dict(nominal=[[0.5, 0.5]], values=[0.0, 1.0, 2.0]), r"`values` must have shape \(2,\), got shape \(3,\)"),
        (dict(nominal=[[0.5, 0.5]], values=[0.0, np.inf]), r"`values\[1\]` is inf, expected a finite number"),
        (dict(nominal=[[0.5, 0.5]], values=[0.0, 1.0], method="exact"), r"`method` must be one of 'fast', 'numpy', 'lp', got 'exact'"),
    ],
)
def test_worst_case_errors(kwargs, match):
    method = kwargs.pop("method", "fast")
    with pytest.raises(ValueError, match=match):
        r.worst_case(kwargs["nominal"], kwargs["values"], r.L1Ball(0.1), method=method)


def test_set_errors():
    with pytest.raises(ValueError, match=r"`radius` is -0\.1, expected >= 0"):
        r.L1Ball(-0.1)
    with pytest.raises(ValueError, match=r"`radius\[1\]` is nan, expected a finite number"):
        r.LInfBall([0.1, np.nan])
    with pytest.raises(ValueError, match=r"`weights\[0, 1\]` is 0\.0, expected > 0"):
        r.WeightedL1Ball(0.1, [[1.0, 0.0]])
    with pytest.raises(ValueError, match=r"`weights` is required"):
        r.WeightedL1Ball(0.1)
    with pytest.raises(ValueError, match=r"`support_only` must be a bool, got 'yes'"):
        r.L1Ball(0.1, support_only="yes")
    with pytest.raises(ValueError, match=r"`radius` has shape \(3,\), expected a scalar or a shape that broadcasts to \(2,\)"):
        r.worst_case(np.full((2, 2), 0.5), [0.0, 1.0], r.L1Ball([0.1, 0.2, 0.3]))
    with pytest.raises(ValueError, match=r"`ambiguity` must be an L1Ball, LInfBall, (\w+, )*WeightedL1Ball(, \w+)* or \w+, got float"):
        r.worst_case([0.5, 0.5], [0.0, 1.0], 0.1)


def test_large_batch_matches_numpy_route():
    rng = np.random.default_rng(7)
    S = 300
    P = rng.dirichlet(np.ones(S) * 0.3, size=400)
    P[P < 1e-3] = 0.0
    P /= P.sum(axis=1, keepdims=True)
    v = rng.normal(size=S)
    for amb in (r.L1Ball(rng.uniform(0, 2.2, size=400)), r.L1Ball(0.4, support_only=True), r.LInfBall(0.003),
                r.LInfBall(0.01, support_only=True)):
        pf, vf = r.worst_case(P, v, amb)
        pn, vn = r.worst_case(P, v, amb, method="numpy")
        assert np.max(np.abs(vf - vn)) <= 1e-10, amb
        assert amb.contains(pf, P, tol=1e-12).all(), amb
    # weighted: the numpy route is one HiGHS LP, so a smaller batch
    Pw, W = P[:60, :80] / P[:60, :80].sum(axis=1, keepdims=True), rng.uniform(0.5, 2, size=(60, 80))
    Pw = np.where(np.isfinite(Pw), Pw, 1.0 / 80)
    amb = r.WeightedL1Ball(rng.uniform(0, 1.5, size=60), W)
    pf, vf = r.worst_case(Pw, v[:80], amb)
    pn, vn = r.worst_case(Pw, v[:80], amb, method="numpy")
    assert np.max(np.abs(vf - vn)) <= 1e-9
    assert amb.contains(pf, Pw, tol=1e-12).all()


def test_thread_safe_parallel_kernels():
    # numba's workqueue layer cannot run two parallel regions at once; calls from threads take turns.
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(11)
    P = rng.dirichlet(np.ones(400), size=1000)  # large enough for the parallel kernels
    v = rng.normal(size=400)
    ref = r.worst_case(P, v, r.L1Ball(0.3))[1]
    with ThreadPoolExecutor(4) as ex:
        outs = list(ex.map(lambda _: r.worst_case(P, v, r.L1Ball(0.3))[1], range(8)))
    assert all(np.array_equal(o, ref) for o in outs)


def test_weighted_kernel_extreme_values():
    # review finding: the bracket end overflowed to inf for values near 1e308.
    p, val = r.worst_case([0.2, 0.3, 0.5], [1e308, -1e308, 0.0], r.WeightedL1Ball(0.5, np.ones(3)))
    np.testing.assert_allclose(p, [0.45, 0.05, 0.5], atol=1e-15)
    assert float(val) == pytest.approx(4e307, rel=1e-12)


def test_fused_check_normalises_like_the_other_routes():
    # rows off 1 by more than rounding are divided by their sum on every route (fast L1 checks in-kernel)
    P = np.array([[0.5, 0.5 + 5e-10, 0.0], [0.2, 0.3, 0.5]])
    v = np.array([0.0, 1.0, 2.0])
    Pn = P / P.sum(axis=1, keepdims=True)
    for amb in (r.L1Ball(0.3), r.LInfBall(0.1), r.WeightedL1Ball(0.3, np.ones(3))):
        p, val = r.worst_case(P, v, amb)
        pn, valn = r.worst_case(Pn, v, amb, method="numpy")
        np.testing.assert_allclose(val, valn, rtol=0, atol=1e-15)
        assert amb.contains(p, Pn, tol=1e-15).all()


@pytest.mark.parametrize("scale", [1e-9, 1e-12, 1e9])
def test_weighted_routes_are_scale_free_in_the_weights(scale):
    """Regression (a differential review): with every weight 1e-9 (the set of L1Ball(psi / 1e-9)), the
    numpy route (HiGHS) returned a row 7% below the worst case, and the lp route (Clarabel) on a batch of
    rows the whole simplex, 22 times outside the ball: their tolerances are absolute. Rows are now solved
    with weights scaled by a power of two to order 1, so every route gives the L1 ball's answer."""
    rng = np.random.default_rng(11)
    P = rng.dirichlet(np.ones(5) * 0.4, size=6)
    v = rng.normal(size=5)
    psi = rng.uniform(0.02, 1.2, size=6)
    amb = r.WeightedL1Ball(psi * scale, weights=np.full((6, 5), scale))
    ref = r.worst_case(P, v, r.L1Ball(psi))[1]
    for method, tol in (("fast", 1e-12), ("numpy", 1e-9), ("lp", 1e-7)):
        p, val = r.worst_case(P, v, amb, method=method)
        assert np.allclose(val, ref, rtol=0, atol=tol * np.ptp(v)), (method, val, ref)
        assert np.all(np.abs(p - P).sum(axis=1) <= psi * (1 + 1e-6) + 1e-9), (method, np.abs(p - P).sum(axis=1), psi)
