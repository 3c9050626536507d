"""RCMDP validation, immutability, digest; Hoeffding radius; estimation from data."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, strategies as st

import rcmdp_lp as r


def base(**kw):
    P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.0, 1.0]]])
    args = dict(transitions=P, costs=[[1.0, 2.0], [0.0, 0.5]], constraint_costs=[0.0, 1.0], budget=5.0,
                gamma=0.9, initial=[1.0, 0.0], ambiguity=r.L1Ball(0.2))
    args.update(kw)
    return r.RCMDP(**args)


def test_model_stores_readonly_copies_and_broadcasts_state_costs():
    P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.0, 1.0]]])
    m = base(transitions=P)
    P[0, 0, 0] = 0.0  # the model keeps its own copy
    assert m.transitions[0, 0, 0] == 0.9
    with pytest.raises(ValueError, match="read-only"):
        m.transitions[0, 0, 0] = 1.0
    with pytest.raises(AttributeError):
        m.gamma = 0.5
    np.testing.assert_array_equal(m.constraint_costs, [[0.0, 0.0], [1.0, 1.0]])
    assert (m.S, m.A) == (2, 2)
    assert m.radius.shape == (2, 2)


def test_digest_changes_with_every_field():
    m = base()
    d0 = m.digest()
    assert base().digest() == d0 and base() == m
    changed = [
        base(budget=5.0000001), base(gamma=0.91), base(initial=[0.5, 0.5]), base(costs=[[1.0, 2.0], [0.0, 0.6]]),
        base(constraint_costs=[[0.0, 0.0], [1.0, 1.1]]), base(ambiguity=r.L1Ball(0.2000001)),
        base(ambiguity=r.LInfBall(0.2)), base(ambiguity=r.L1Ball(0.2, support_only=True)),
        base(transitions=[[[0.9, 0.1], [0.3, 0.7]], [[0.5, 0.5], [0.0, 1.0]]]),
        base(ambiguity=r.WeightedL1Ball(0.2, np.ones((2, 2, 2)))),
    ]
    digests = {c.digest() for c in changed}
    assert d0 not in digests and len(digests) == len(changed)
    assert m.replace(budget=1.0).budget == 1.0 and m.budget == 5.0


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(transitions=np.full((2, 2, 3), 1 / 3)), r"`transitions` must have shape \(S, A, S\) with S, A >= 1, got shape \(2, 2, 3\)"),
        (dict(transitions=[[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.2, 1.0]]]), r"`transitions\[1, 1\]` sums to 1\.2, expected 1 within 1e-09"),
        (dict(transitions=[[[0.9, 0.1], [0.2, 0.8]], [[1.5, -0.5], [0.0, 1.0]]]), r"`transitions\[1, 0, 1\]` is -0\.5, expected a probability >= 0"),
        (dict(transitions=[[[0.9, np.nan], [0.2, 0.8]], [[0.5, 0.5], [0.0, 1.0]]]), r"`transitions\[0, 0, 1\]` is nan, expected a finite number"),
        (dict(costs=[[1.0, 2.0]]), r"`costs` must have shape \(2, 2\), got shape \(1, 2\)"),
        (dict(costs=[[1.0, np.inf], [0.0, 0.0]]), r"`costs\[0, 1\]` is inf, expected a finite number"),
        (dict(constraint_costs=[1.0, 2.0, 3.0]), r"`constraint_costs` must have shape \(2,\) or \(2, 2\), got shape \(3,\)"),
        (dict(gamma=1.0), r"`gamma` must be in \[0, 1\), got 1\.0"),
        (dict(gamma=-0.1), r"`gamma` must be in \[0, 1\), got -0\.1"),
        (dict(gamma="x"), r"`gamma` must be a number in \[0, 1\), got 'x'"),
        (dict(initial=[0.5, 0.6]), r"`initial` sums to 1\.1, expected 1 within 1e-09"),
        (dict(initial=[1.0]), r"`initial` must have shape \(2,\), got shape \(1,\)"),
        (dict(budget=np.nan), r"`budget` is nan, expected a finite number"),
        (dict(budget=[1.0, 2.0]), r"`budget` must have shape \(\), got shape \(2,\)"),
        (dict(ambiguity=0.3), r"`ambiguity` must be an L1Ball, LInfBall, (\w+, )*WeightedL1Ball(, \w+)* or \w+, got float"),
        (dict(ambiguity=r.L1Ball(np.ones(3))), r"`radius` has shape \(3,\), expected a scalar or a shape that broadcasts to \(2, 2\)"),
        (dict(ambiguity=r.WeightedL1Ball(0.1, np.ones((2, 3)))), r"`weights` must have shape \(2, 2, 2\) \(per row\) or \(2,\) \(shared by all rows\), got shape \(2, 3\)"),
        (dict(ambiguity=r.WeightedL1Ball(0.1, [[1.0]])), r"`weights` must have shape \(2, 2, 2\).*got shape \(1, 1\)"),
        (dict(costs=[[1e308, 0.0], [0.0, 0.0]]), r"`costs` are too large for float64 values"),
        (dict(constraint_costs=[1e305, 0.0]), r"`constraint_costs` are too large"),
        (dict(costs=np.array([[1j, 0.0], [0.0, 0.0]])), r"`costs` must be real, got a complex array"),
        (dict(costs=[["0.5", 0.0], [0.0, 0.0]]), r"`costs` must be a numeric array, got dtype"),
        (dict(gamma=10**400), r"`gamma` must be a number in \[0, 1\)"),
        (dict(costs="abc"), r"`costs` must be a numeric array"),
    ],
)
def test_model_errors(kw, match):
    with pytest.raises(ValueError, match=match):
        base(**kw)


def test_hoeffding_radius_formula_and_limits():
    # exactly the paper's sqrt(2/n * log(S*A*2^S/delta))
    for n, S, A, delta in ((100, 2, 1, 0.9), (7, 5, 3, 0.05), (1, 1, 1, 1.0)):
        want = math.sqrt(2.0 / n * math.log(S * A * 2**S / delta))
        assert r.hoeffding_radius(n, S, A, delta) == pytest.approx(want, rel=1e-14)
    n = np.array([[0, 1], [100, 10**6]])
    psi = r.hoeffding_radius(n, 20, 20, 0.9)
    assert psi.shape == (2, 2) and psi[0, 0] == 2.0
    np.testing.assert_allclose(psi[1], np.sqrt(2.0 / n[1] * (np.log(400) + 20 * np.log(2) - np.log(0.9))))
    big = r.hoeffding_radius(10**9, 2000, 10, 0.9)  # 2^2000 overflows a float; logs do not
    assert np.isfinite(big) and big == pytest.approx(math.sqrt(2e-9 * (math.log(20000) + 2000 * math.log(2) - math.log(0.9))))
    with pytest.raises(ValueError, match=r"`delta` must be in \(0, 1\], got 0\.0"):
        r.hoeffding_radius(10, 2, 2, 0.0)
    with pytest.raises(ValueError, match=r"`n` is -1\.0, expected >= 0"):
        r.hoeffding_radius(-1, 2, 2, 0.5)
    with pytest.raises(ValueError, match=r"`S` must be a positive integer, got 0"):
        r.hoeffding_radius(10, 0, 2, 0.5)


@given(st.integers(1, 6), st.integers(1, 3), st.integers(0, 2**32 - 1))
def test_estimate_counts_and_triples_agree(S, A, seed):
    rng = np.random.default_rng(seed)
    triples = np.column_stack([rng.integers(0, S, 200), rng.integers(0, A, 200), rng.integers(0, S, 200)])
    counts = np.zeros((S, A, S))
    for s, a, t in triples:
        counts[s, a, t] += 1
    kw = dict(costs=np.zeros((S, A)), constraint_costs=np.zeros(S), budget=1.0, gamma=0.9, initial=np.ones(S) / S)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", r.UnvisitedPairWarning)
        m1 = r.estimate(counts, **kw)
        m2 = r.estimate(triples, S=S, A=A, **kw)
    assert m1 == m2, f"S={S} A={A} seed={seed}"
    n = counts.sum(axis=2)
    seen = n > 0
    np.testing.assert_allclose(m1.transitions[seen], counts[seen] / n[seen][:, None], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(m1.radius, r.hoeffding_radius(n, S, A, 0.9))


def test_estimate_unvisited_pairs_warn_and_get_whole_simplex():
    counts = np.zeros((3, 2, 3))
    counts[0, 0] = [5, 5, 0]
    kw = dict(costs=np.zeros((3, 2)), constraint_costs=np.zeros(3), budget=1.0, gamma=0.9, initial=[1.0, 0, 0])
    with pytest.warns(r.UnvisitedPairWarning, match=r"5 of 6 \(s, a\) pairs have no samples \(first: \(0, 1\)\)"):
        m = r.estimate(counts, **kw)
    np.testing.assert_allclose(m.transitions[0, 1], [1 / 3] * 3)
    assert m.radius[0, 1] == 2.0 and m.radius[0, 0] < 2.0
    with pytest.raises(ValueError, match=r"`S` and `A` are required"):
        r.estimate([(0, 0, 1)], **kw)
    with pytest.raises(ValueError, match=r"`data\[1\]` has s' = 3, expected < 3"):
        r.estimate([(0, 0, 1), (0, 0, 3)], S=3, A=2, **kw)
    with pytest.raises(ValueError, match=r"`data\[0, 0, 0\]` is 5\.5, expected a whole-number count"):
        r.estimate(counts + 0.5, **kw)
    with pytest.raises(ValueError, match=r"`data\[1, 0\]` is -1\.0, expected a non-negative integer index"):
        r.estimate([(0, 0, 1), (-1, 0, 1)], S=3, A=2, **kw)
    with pytest.raises(ValueError, match=r"`S` must be a positive integer, got 2\.0"):
        r.estimate([(0, 0, 1)], S=2.0, A=2, **kw)
    with pytest.raises(ValueError, match=r"`data` must be an \(S, A, S\) count array or a sequence"):
        r.estimate([(0, 0, 1), (0, 1)], S=3, A=2, **kw)
    with pytest.raises(ValueError, match=r"`S` must be a positive integer, got True"):
        r.hoeffding_radius(10, True, 1, 0.9)


def test_rows_off_by_more_than_rounding_are_normalised():
    # review finding: a row summing to 1 + 5e-10 (accepted within 1e-9) made a value bounded by
    # max|d| / (1 - gamma) = 1000 exceed that bound; rows are now divided by their sum once.
    P = np.array([[[0.5, 0.5 + 5e-10]], [[0.3, 0.7]]])
    m = r.RCMDP(transitions=P, costs=np.zeros((2, 1)), constraint_costs=[1.0, 1.0], budget=0.0, gamma=0.999,
                initial=[1.0, 0.0], ambiguity=r.L1Ball(0.1))
    assert abs(m.transitions[0, 0].sum() - 1.0) <= 2e-16
    u = r.robust_evaluate(m, [[1.0], [1.0]], which="constraint").value
    assert u <= 1000.0 + 1e-9
    # idempotent: a normalised model rebuilt from its own arrays is the same model
    assert r.RCMDP(**{**m.to_dict(), "ambiguity": m.ambiguity}) == m
    # the certificate (exact) and the float route now describe the same model
    cert = r.certify(m.replace(budget=u - 1e-7), [[1.0], [1.0]])
    assert cert.verdict == "violates" and cert.lower <= 1000


def test_ambiguity_from_dict_errors():
    from rcmdp_lp._sets import ambiguity_from_dict

    with pytest.raises(ValueError, match=r"`ambiguity.radius` is missing"):
        ambiguity_from_dict({"kind": "l1"})
    with pytest.raises(ValueError, match=r"`ambiguity.weights` is missing"):
        ambiguity_from_dict({"kind": "weighted_l1", "radius": 0.1})
    with pytest.raises(ValueError, match=r"`ambiguity.kind` must be one of 'l1', 'linf', 'weighted_l1'(, '\w+')*, got 'box'"):
        ambiguity_from_dict({"kind": "box", "radius": 0.1})


# ---------------------------------------------------------------------------
# what the Hoeffding radius guarantees (helper-70's review; docs/sets.md, "What the radius guarantees")
# ---------------------------------------------------------------------------
def test_hoeffding_ball_holds_every_true_row_at_once_with_probability_one_minus_delta():
    """Monte Carlo coverage against the claim P(some true row outside its ball) <= delta, at the cell where
    the radius is least conservative (S = 5: the 1 - delta quantile of max ||p_hat - p||_1 is about 0.75 of
    the radius there). A radius half as large (a lost factor 2, e.g. sqrt(1/(2n)) for sqrt(2/n)) fails this
    cell in most trials, so the test can fail; the bound is loose, so it does not fail by chance (measured
    failure rate about 0.002 against 0.1)."""
    rng = np.random.default_rng(7)
    S, A, n, delta, T = 5, 2, 100, 0.1, 2000
    rows = rng.dirichlet(np.ones(S), size=S * A)
    dist = np.abs(rng.multinomial(n, rows, size=(T, S * A)) / n - rows[None]).sum(-1)
    psi = float(r.hoeffding_radius(n, S, A, delta))
    fail = float((dist > psi).any(axis=1).mean())
    assert fail <= delta, (fail, psi)
    assert float((dist > psi / 2).any(axis=1).mean()) > 0.5  # the half radius would not hold: the test has teeth


def _rare_state_counts(n_stay: int = 100) -> np.ndarray:
    """State 0 stayed n_stay times and never reached the costly absorbing state 2 (true probability 0.02)."""
    cnt = np.zeros((3, 1, 3))
    cnt[0, 0, 0], cnt[1, 0, 1], cnt[2, 0, 2] = n_stay, 100, 100
    return cnt


def test_support_only_from_data_warns_and_its_meets_is_not_about_the_truth():
    """Regression (helper-70): estimate(support_only=True) excluded every next state the data never showed,
    so a certificate said "meets" about a truth that violates the budget (true row (0.98, 0, 0.02), L1
    distance 0.04 from the data's, inside the radius 0.33), with no warning. It now warns; the default set
    refutes."""
    kw = dict(costs=np.zeros((3, 1)), constraint_costs=[[0.0], [0.0], [1.0]], budget=0.76, gamma=0.9,
              initial=[1.0, 0.0, 0.0], delta=0.1)
    P = np.zeros((3, 1, 3))
    P[0, 0], P[1, 0, 1], P[2, 0, 2] = [0.98, 0.0, 0.02], 1.0, 1.0
    true = r.RCMDP(transitions=P, **{k: v for k, v in kw.items() if k != "delta"})
    u_true = r.evaluate(true, np.ones((3, 1)), which="constraint").value
    assert u_true > 0.76  # the truth violates the budget
    with pytest.warns(r.SupportOnlyWarning, match=r"estimate\(support_only=True\) keeps each row on the next "
                                                  r"states seen in the data.*\(1 - q\)\^n"):
        so = r.estimate(_rare_state_counts(), support_only=True, **kw)
    assert not np.asarray(so.ambiguity.contains(P, so.transitions))[0, 0]  # the truth is outside the set
    assert r.certify(so, np.ones((3, 1))).verdict == "meets"  # a proof about the set, not the truth
    with warnings.catch_warnings():
        warnings.simplefilter("error", r.SupportOnlyWarning)  # the default set does not warn
        plain = r.estimate(_rare_state_counts(), **kw)
    assert np.asarray(plain.ambiguity.contains(P, plain.transitions)).all()
    assert r.certify(plain, np.ones((3, 1))).verdict == "violates"


def test_domain_sample_with_support_only_warns():
    d = r.domains.machine_replacement()
    with pytest.warns(r.SupportOnlyWarning, match=r"estimate\(support_only=True\)"):
        d.sample(20, rng=0, support_only=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error", r.SupportOnlyWarning)
        d.sample(20, rng=0)
