"""Exact certificates: certify (builder) against verify (independent checker) and float evaluation.

docs/certificates.md. Tolerances: float comparisons of the exact bracket with
``robust_evaluate`` use 1e-9 absolute; everything else is exact.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
from fractions import Fraction

import numpy as np
from rcmdp_lp._validation import exact_simplex_rows
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rcmdp_lp import RCMDP, L1Ball, LInfBall, WeightedL1Ball, robust_evaluate
from rcmdp_lp._certify import Certificate, certify, seal_of
from rcmdp_lp._errors import RcmdpError
from rcmdp_lp._exact import solve
from rcmdp_lp._verify import VerifyReport, verify, verify_report

TOL = 1e-9


# ---------------------------------------------------------------------------
# strategies
# ---------------------------------------------------------------------------
@st.composite
def instances(draw, max_S: int = 5, max_A: int = 3, kinds=("l1", "linf", "weighted_l1")):
    """A valid RCMDP of a drawn set type, plus a policy and a which."""
    S = draw(st.integers(1, max_S))
    A = draw(st.integers(1, max_A))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.ones(S), size=(S, A))
    if draw(st.booleans()) and S > 1:  # sparse rows, to exercise support_only
        mask = rng.random((S, A, S)) < 0.4
        mask[..., 0] = False
        P = np.where(mask, 0.0, P)
        P /= P.sum(axis=2, keepdims=True)
    kind = draw(st.sampled_from(kinds))
    support = draw(st.booleans())
    radius = draw(st.sampled_from([0.0, 0.05, 0.3, 1.0, 2.5]) | st.floats(0.0, 2.0))
    if kind == "l1":
        amb = L1Ball(radius, support_only=support)
    elif kind == "linf":
        amb = LInfBall(radius / 4, support_only=support)
    else:
        amb = WeightedL1Ball(radius, rng.uniform(0.5, 2.0, size=(S, A, S)), support_only=support)
    gamma = draw(st.sampled_from([0.0, 0.5, 0.9]) | st.floats(0.0, 0.95))
    c = rng.uniform(-2, 3, size=(S, A))
    d = rng.uniform(0, 2, size=(S, A))
    p0 = rng.dirichlet(np.ones(S))
    budget = draw(st.floats(-5.0, 40.0))
    m = RCMDP(transitions=P, costs=c, constraint_costs=d, budget=budget, gamma=gamma, initial=p0, ambiguity=amb)
    pi = rng.dirichlet(np.ones(A), size=S)
    which = draw(st.sampled_from(["constraint", "cost"]))
    return m, pi, which


def _cert(m, pi, which, threshold=None):
    return certify(m, pi, which=which, threshold=threshold)


# ---------------------------------------------------------------------------
# random certificates verify, and agree with the float evaluation
# ---------------------------------------------------------------------------
@settings(max_examples=40)
@given(instances())
def test_random_certificates_verify_and_agree_with_float(inst):
    m, pi, which = inst
    ref = robust_evaluate(m, pi, which=which, method="vi", tol=1e-12).value
    thr = m.budget if which == "constraint" else ref + 0.5  # "cost": a threshold that must be met
    try:
        c = _cert(m, pi, which, None if which == "constraint" else thr)
    except RcmdpError:
        # only the weighted L1 ball may refuse (degenerate exact pattern), only at a near tie
        assert isinstance(m.ambiguity, WeightedL1Ball) and abs(ref - thr) < 1e-6, (m, pi, which, ref, thr)
        return
    rep = verify_report(m, c)
    assert rep.ok, (rep.failures, m.to_dict(), pi.tolist(), which)
    assert c.lower <= c.upper
    assert float(c.lower) - TOL <= ref <= float(c.upper) + TOL, (float(c.lower), ref, float(c.upper))
    if abs(ref - thr) > TOL:
        assert c.verdict == ("meets" if ref <= thr else "violates"), (c.verdict, ref, thr, m.to_dict())
    assert c.model_digest == m.digest()


@settings(max_examples=25)
@given(instances(max_S=4, max_A=2))
def test_threshold_inside_bracket_is_decided_exactly(inst):
    """Forcing the exact route: the exact value lies in the float bracket, and the verdict follows it."""
    m, pi, which = inst
    c0 = _cert(m, pi, which, Fraction(0))
    mid = (c0.lower + c0.upper) / 2
    try:
        c = _cert(m, pi, which, mid)
    except RcmdpError as exc:  # documented: degenerate weighted-L1 patterns only
        assert isinstance(m.ambiguity, WeightedL1Ball) and "WeightedL1Ball" in str(exc), exc
        return
    if c.lower < mid < c.upper:  # pragma: no cover - the exact route closes the bracket
        raise AssertionError("exact route did not close the bracket")
    assert verify(m, c), verify_report(m, c).failures
    if c.exact is not None:
        assert c.method.startswith("exact-pi/")
        assert c0.lower <= c.exact <= c0.upper
        assert c.lower == c.exact == c.upper
        assert c.verdict == ("meets" if c.exact <= mid else "violates")


# ---------------------------------------------------------------------------
# exact ties: d0 equal to the exact value (brute-force exact value, independent route)
# ---------------------------------------------------------------------------
def _exact_values(K, pi, c, gamma):
    """Exact v = (I - gamma P^pi_K)^{-1} c^pi by Gaussian elimination on Fractions."""
    S, A = len(K), len(K[0])
    M = [[(Fraction(int(s == t)) - gamma * sum(pi[s][a] * K[s][a][t] for a in range(A))) for t in range(S)]
         + [sum(pi[s][a] * c[s][a] for a in range(A))] for s in range(S)]
    for col in range(S):
        piv = next(r for r in range(col, S) if M[r][col] != 0)
        M[col], M[piv] = M[piv], M[col]
        M[col] = [x / M[col][col] for x in M[col]]
        for r in range(S):
            if r != col and M[r][col] != 0:
                f = M[r][col]
                M[r] = [x - f * y for x, y in zip(M[r], M[col])]
    return [M[s][S] for s in range(S)]


def _l1_row_for_order(pbar, psi, order):
    """Exact L1 greedy row (Fractions) for one value order, written for the test."""
    p = list(pbar)
    top = order[-1]
    eps = min(psi / 2, 1 - p[top])
    p[top] += eps
    for i in order[:-1]:
        take = min(p[i], eps)
        p[i] -= take
        eps -= take
    return p


def _brute_force_value(P, psi, pi, c, gamma, p0):
    """max over all combinations of vertex rows (one per value order) of p0 . v_K, exactly."""
    S, A, _ = P.shape
    cand = {}
    for s, a in itertools.product(range(S), range(A)):
        rows = {tuple(_l1_row_for_order([Fraction(x) for x in P[s, a]], Fraction(psi), list(o)))
                for o in itertools.permutations(range(S))}
        cand[s, a] = sorted(rows)
    keys = list(cand)
    best = None
    for combo in itertools.product(*[cand[k] for k in keys]):
        K = [[None] * A for _ in range(S)]
        for (s, a), row in zip(keys, combo):
            K[s][a] = list(row)
        v = _exact_values(K, pi, c, gamma)
        val = sum(Fraction(x) * y for x, y in zip(p0, v))
        best = val if best is None or val > best else best
    return best


@pytest.mark.parametrize("seed", range(6))
def test_budget_equal_to_exact_value_is_decided_correctly(seed):
    """Dyadic data, gamma = 1/2; costs rescaled so that the exact value is an integer (a float)."""
    rng = np.random.default_rng(seed)
    S, A = (3, 1) if seed % 2 else (2, 2)
    P = rng.integers(0, 4, size=(S, A, S)).astype(float) + 0.0
    P[..., 0] += 1.0
    P /= P.sum(axis=2, keepdims=True)
    P = np.round(P * 8) / 8  # dyadic rows; fix the sum on the first entry
    P[..., 0] += 1.0 - P.sum(axis=2)
    assert (P >= 0).all()
    psi = [0.0, 0.25, 0.5][seed % 3]
    d = rng.integers(0, 4, size=(S, A)).astype(float)
    pi = np.full((S, A), 1.0 / A)
    p0 = np.zeros(S)
    p0[0] = 1.0
    fr = lambda x: [[Fraction(y) for y in row] for row in x]  # noqa: E731
    V = _brute_force_value(P, psi, fr(pi), fr(d), Fraction(1, 2), p0)
    d2 = d * V.denominator  # the value scales with the costs; the worst kernel does not change
    V2 = V * V.denominator
    assert V2.denominator == 1 and abs(V2.numerator) < 2**53
    base = dict(transitions=P, costs=np.zeros((S, A)), constraint_costs=d2, gamma=0.5, initial=p0,
                ambiguity=L1Ball(psi))
    b = float(V2)
    m = RCMDP(budget=b, **base)
    c = certify(m, pi)
    assert c.verdict == "meets", (seed, V2, c.method, float(c.lower), float(c.upper))
    assert c.upper <= Fraction(b)
    if c.exact is not None:
        assert c.exact == V2
    assert verify(m, c), verify_report(m, c).failures
    # just below the exact value: violates (decided exactly, the gap is one ulp)
    m_lo = RCMDP(budget=float(np.nextafter(b, -np.inf)), **base)
    c_lo = certify(m_lo, pi)
    assert c_lo.verdict == "violates" and verify(m_lo, c_lo), (seed, c_lo.method)
    assert c_lo.lower > Fraction(m_lo.budget)
    # forcing the exact route at equality records the exact value p/q
    c_ex = certify(m, pi, threshold=V2)
    assert c_ex.verdict == "meets" and verify(m, c_ex)
    if c_ex.exact is not None:
        assert c_ex.exact == V2 and c_ex.method.startswith("exact-pi/")


def test_exact_route_records_exact_value_on_a_hand_example():
    """One absorbing costly state, gamma = 1/2: uhat = 2/5 exactly (see the comment)."""
    # state 0 stays with prob 1 nominally, the L1 ball of radius 1/2 moves 1/4 to the
    # absorbing state 1 (value 2): v0 = (1/2) (3/4 v0 + 1/4 * 2), so v0 = 2/5.
    P = np.array([[[1.0, 0.0]], [[0.0, 1.0]]])
    m = RCMDP(transitions=P, costs=[[0.0], [0.0]], constraint_costs=[0.0, 1.0], budget=0.4, gamma=0.5,
              initial=[1.0, 0.0], ambiguity=L1Ball(0.5))
    c = certify(m, [[1.0], [1.0]], threshold=Fraction(2, 5))
    assert c.exact == Fraction(2, 5) and c.verdict == "meets" and c.method.startswith("exact-pi/")
    assert c.kernel[0, 0].tolist() == [Fraction(3, 4), Fraction(1, 4)]
    assert verify(m, c)
    c2 = certify(m, [[1.0], [1.0]], threshold=Fraction(2, 5) - Fraction(1, 10**30))
    assert c2.verdict == "violates" and c2.exact == Fraction(2, 5) and verify(m, c2)
    # the float budget 0.4 is slightly above 2/5 (0.4 is not dyadic): meets
    c3 = certify(m, [[1.0], [1.0]])
    assert Fraction(0.4) > Fraction(2, 5) and c3.verdict == "meets" and verify(m, c3)


# ---------------------------------------------------------------------------
# tampering: any changed number fails
# ---------------------------------------------------------------------------
def _tamper(d: dict, target: str, rng: np.random.Generator) -> dict:
    d = json.loads(json.dumps(d))
    ev = d["evidence"]
    S, A = d["S"], d["A"]
    bump = lambda s, delta: str(Fraction(s) + delta)  # noqa: E731
    if target == "kernel":
        s, a, t = (int(rng.integers(S)), int(rng.integers(A)), int(rng.integers(S)))
        ev["kernel"][s][a][t] = bump(ev["kernel"][s][a][t], Fraction(1, 2**70))
    elif target == "u":
        s = int(rng.integers(S))
        ev["u"][s] = bump(ev["u"][s], Fraction(-1, 2**70))
    elif target == "w":
        s = int(rng.integers(S))
        ev["w"][s] = bump(ev["w"][s], Fraction(1, 2**70))
    elif target == "threshold":
        d["threshold"] = bump(d["threshold"], Fraction(1, 2**80))
    elif target == "digest":
        d["model_digest"] = ("0" if d["model_digest"][0] != "0" else "1") + d["model_digest"][1:]
    elif target == "lower":
        d["lower"] = bump(d["lower"], Fraction(-1, 2**80))
    elif target == "upper":
        d["upper"] = bump(d["upper"], Fraction(1, 2**80))
    elif target == "policy":
        s, a = int(rng.integers(S)), int(rng.integers(A))
        d["policy"][s][a] = float.hex(float(np.nextafter(float.fromhex(d["policy"][s][a]), 2.0)))
    return d


TARGETS = ["kernel", "u", "w", "threshold", "digest", "lower", "upper", "policy"]


@settings(max_examples=40)
@given(instances(max_S=4, max_A=2), st.sampled_from(TARGETS), st.integers(0, 2**32 - 1))
def test_changing_any_number_fails(inst, target, seed):
    m, pi, which = inst
    try:
        c = _cert(m, pi, which)
    except RcmdpError:
        return
    d = json.loads(c.to_json())
    bad = _tamper(d, target, np.random.default_rng(seed))
    rep = verify_report(m, json.dumps(bad))
    assert not rep.ok, (target, m.to_dict())
    assert any("seal mismatch" in f for f in rep.failures), rep.failures
    # the same change through the dataclass fails too (the seal is stored, not recomputed)
    alt = Certificate.from_json(json.dumps(bad))
    assert not verify(m, alt)


@settings(max_examples=30)
@given(instances(max_S=4, max_A=2), st.sampled_from(["kernel", "u", "w", "digest", "threshold_budget"]))
def test_resealed_changes_fail_on_the_mathematics(inst, target):
    """With the seal recomputed, a change that breaks a claim fails for the right reason."""
    m, pi, _ = inst
    try:
        c = _cert(m, pi, "constraint")
    except RcmdpError:
        return
    d = json.loads(c.to_json())
    ev = d["evidence"]
    g = m.gamma
    big = Fraction(1000) / Fraction(1 - g)  # larger than any slack: values are below 5/(1-gamma)
    if target == "kernel":
        ev["kernel"][0][0][0] = str(Fraction(ev["kernel"][0][0][0]) + Fraction(1, 2**70))
        want = "sum to exactly 1"
    elif target == "u":
        ev["u"][0] = str(Fraction(ev["u"][0]) - big)
        want = "upper side"
    elif target == "w":
        ev["w"][0] = str(Fraction(ev["w"][0]) + big)
        want = "lower side"
    elif target == "digest":
        d["model_digest"] = "f" * 64
        want = "model digest mismatch"
    else:
        d["threshold"] = str(Fraction(d["threshold"]) + Fraction(1, 2**80))
        want = "budget d0"
    d.pop("seal")
    d["seal"] = seal_of(d)
    rep = verify_report(m, json.dumps(d))
    assert not rep.ok and not any("seal" in f for f in rep.failures), rep.failures
    assert any(want in f for f in rep.failures), (target, rep.failures)


def test_certificate_for_another_model_fails_with_clear_message():
    m, pi, _ = _small()
    c = certify(m, pi)
    other = m.replace(budget=m.budget + 1.0)
    rep = verify_report(other, c)
    assert not rep.ok and rep.failures[0].startswith("model digest mismatch")
    assert not verify(m.replace(gamma=0.25), c)


def test_weighted_lambda_is_checked():
    rng = np.random.default_rng(3)
    S, A = 3, 2
    P = rng.dirichlet(np.ones(S), size=(S, A))
    m = RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random((S, A)), budget=100.0,
              gamma=0.8, initial=np.ones(S) / S, ambiguity=WeightedL1Ball(0.4, rng.uniform(0.5, 2, (S, A, S))))
    pi = np.full((S, A), 0.5)
    c = certify(m, pi)
    assert c.lam is not None and c.lam.shape == (S, A) and verify(m, c)
    d = json.loads(c.to_json())
    d["evidence"]["lam"][0][0] = "-1/2"
    d.pop("seal")
    d["seal"] = seal_of(d)
    rep = verify_report(m, json.dumps(d))
    assert any("lam" in f for f in rep.failures), rep.failures
    # lam = 0 everywhere still gives a valid (weaker) bound g(0) = max_i v_i only if u is large enough:
    # with the certificate's u it must fail in general; the check is exact either way
    d["evidence"]["lam"] = [["0"] * A for _ in range(S)]
    d.pop("seal")
    d["seal"] = seal_of(d)
    rep0 = verify_report(m, json.dumps(d))
    assert any("upper side" in f for f in rep0.failures), rep0.failures


# ---------------------------------------------------------------------------
# serialisation
# ---------------------------------------------------------------------------
def _small():
    rng = np.random.default_rng(7)
    S, A = 3, 2
    P = rng.dirichlet(np.ones(S), size=(S, A))
    m = RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random((S, A)), budget=3.0,
              gamma=0.9, initial=np.ones(S) / S, ambiguity=L1Ball(0.3))
    return m, rng.dirichlet(np.ones(A), size=S), "constraint"


@settings(max_examples=20)
@given(instances(max_S=4, max_A=2))
def test_json_round_trip(inst):
    m, pi, which = inst
    try:
        c = _cert(m, pi, which)
    except RcmdpError:
        return
    text = c.to_json()
    c2 = Certificate.from_json(text)
    assert c2.to_json() == text
    for f in ("model_digest", "which", "threshold", "threshold_source", "verdict", "lower", "upper", "exact",
              "method", "iterations", "seal"):
        assert getattr(c2, f) == getattr(c, f), f
    assert np.array_equal(c2.policy, c.policy)
    assert (c2.kernel == c.kernel).all() and (c2.u == c.u).all() and (c2.w == c.w).all()
    assert verify(m, c2) and verify(m, text)


def test_json_format_fields():
    m, pi, _ = _small()
    d = json.loads(certify(m, pi).to_json())
    assert d["schema"] == "rcmdp-certificate" and d["version"] == 1
    assert d["model_digest"] == m.digest()
    assert all("/" in x for x in d["evidence"]["u"])
    # the certificate stores the canonical (exact-simplex) rows of the policy, within A * 2**-53 of the input
    canon = exact_simplex_rows(np.asarray(pi, dtype=float))
    assert float.fromhex(d["policy"][0][0]) == canon[0, 0] and abs(canon[0, 0] - pi[0, 0]) <= pi.shape[1] * 2.0**-53


def test_big_rationals_round_trip():
    from rcmdp_lp._certify import _dec, _int

    for n in (0, -5, 10**5000 + 7, -(3**30000), 2**60000 - 1):
        s = _dec(n)
        assert _int(s) == n and s.lstrip("-").isdigit()


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda d: d.update(version=2), "`version` must be 1"),
        (lambda d: d.pop("verdict"), "`verdict` is missing"),
        (lambda d: d.update(verdict="maybe"), "`verdict` must be one of"),
        (lambda d: d.update(model_digest="xyz"), "`model_digest` must be a 64-character"),
        (lambda d: d.update(threshold="1/0"), "`threshold` must have a positive denominator"),
        (lambda d: d.update(lower="abc"), "`lower` must be a rational string"),
        (lambda d: d["evidence"].update(u=["1/2"]), r"`evidence.u` must be a list of length 3"),
        (lambda d: d["evidence"]["kernel"][0][0].__setitem__(1, 0.5), r"`evidence.kernel\[0\]\[0\]\[1\]` must be a rational"),
        (lambda d: d.update(S=0), "`S` must be a positive integer"),
        (lambda d: d.update(which="both"), "`which` must be one of"),
        (lambda d: d.update(policy=[["zz"] * 2] * 3), "`policy` entries must be float.hex"),
    ],
)
def test_from_json_rejects_malformed_input(edit, match):
    m, pi, _ = _small()
    d = json.loads(certify(m, pi).to_json())
    edit(d)
    with pytest.raises(ValueError, match=match):
        Certificate.from_json(json.dumps(d))


def test_from_json_rejects_non_json():
    with pytest.raises(ValueError, match="not valid JSON"):
        Certificate.from_json("{not json")
    with pytest.raises(ValueError, match="must be an object"):
        Certificate.from_json("[1, 2]")


def test_verify_reports_malformed_text_without_raising():
    m, pi, _ = _small()
    rep = verify_report(m, "{broken")
    assert isinstance(rep, VerifyReport) and not rep.ok and "malformed certificate" in rep.failures[0]
    d = json.loads(certify(m, pi).to_json())
    d["policy"][0][0] = "nan"
    rep = verify_report(m, json.dumps(d))
    assert not rep.ok and "must be finite" in rep.failures[-1], rep.failures
    d = json.loads(certify(m, pi).to_json())
    d["evidence"]["kernel"][0][0] = ["1/2"]
    rep = verify_report(m, json.dumps(d))
    assert not rep.ok and "evidence.kernel" in rep.failures[-1], rep.failures
    rep = verify_report(RCMDP(transitions=np.ones((1, 1, 1)), costs=[[0.0]], constraint_costs=[0.0], budget=0.0,
                              gamma=0.5, initial=[1.0]), json.dumps(d))
    assert not rep.ok and "the model has S=1" in rep.failures[-1], rep.failures


# ---------------------------------------------------------------------------
# inputs and the cost objective
# ---------------------------------------------------------------------------
def test_certify_validates_inputs():
    m, pi, _ = _small()
    with pytest.raises(ValueError, match="`which`"):
        certify(m, pi, which="both")
    with pytest.raises(ValueError, match="`policy`"):
        certify(m, pi[:2])
    with pytest.raises(ValueError, match="`threshold` must be finite"):
        certify(m, pi, threshold=float("inf"))
    with pytest.raises(ValueError, match="`model` must be an RCMDP"):
        certify("model", pi)
    with pytest.raises(ValueError, match="`model` must be an RCMDP"):
        verify_report("model", certify(m, pi))
    with pytest.raises(ValueError, match="`certificate` must be a Certificate"):
        verify_report(m, 42)


def test_cost_objective_brackets_vhat():
    m, pi, _ = _small()
    ref = robust_evaluate(m, pi, which="cost", method="lp").value
    c = certify(m, pi, which="cost")
    assert c.threshold_source == "upper" and c.verdict == "meets" and c.threshold == c.upper
    assert float(c.lower) - TOL <= ref <= float(c.upper) + TOL
    lo = certify(m, pi, which="cost", threshold=ref - 0.1)
    assert lo.verdict == "violates" and lo.threshold_source == "given" and verify(m, lo)


def test_exact_solvers_agree():
    rng = np.random.default_rng(0)
    n = 6
    M = np.array([[int(x) for x in row] for row in rng.integers(-50, 50, size=(n, n))], dtype=object)
    M[np.arange(n), np.arange(n)] += 500
    b = np.array([int(x) for x in rng.integers(-9, 9, size=n)], dtype=object)
    xf, used = solve(M, b, backend="fraction")
    assert used == "fraction"
    for i in range(n):
        assert sum(M[i, j] * xf[j] for j in range(n)) == b[i]
    try:
        xq, used2 = solve(M, b, backend="flint")
    except RuntimeError:  # pragma: no cover - flint missing
        return
    assert used2 == "flint" and xq == xf


def test_certificate_is_frozen_and_replace_is_detected():
    m, pi, _ = _small()
    c = certify(m, pi)
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.verdict = "violates"  # type: ignore[misc]
    flipped = dataclasses.replace(c, verdict="violates" if c.verdict == "meets" else "meets")
    rep = verify_report(m, flipped)
    assert not rep.ok and any("verdict" in f for f in rep.failures) and any("seal" in f for f in rep.failures)


def _reseal(d: dict) -> str:
    d = dict(d)
    d.pop("seal", None)
    d["seal"] = seal_of(d)
    return json.dumps(d)


@pytest.mark.parametrize("kind", ["l1", "linf", "weighted_l1"])
def test_kernel_row_moved_outside_its_ball_fails(kind):
    """Mass moved inside a row (sum and signs kept) beyond the radius is caught exactly."""
    rng = np.random.default_rng(11)
    S, A = 4, 2
    P = rng.dirichlet(np.ones(S) * 3, size=(S, A))
    amb = {"l1": L1Ball(0.2), "linf": LInfBall(0.05),
           "weighted_l1": WeightedL1Ball(0.2, rng.uniform(0.5, 2, (S, A, S)))}[kind]
    m = RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random((S, A)), budget=100.0,
              gamma=0.9, initial=np.ones(S) / S, ambiguity=amb)
    pi = np.full((S, A), 0.5)
    d = json.loads(certify(m, pi).to_json())
    row = [Fraction(x) for x in d["evidence"]["kernel"][1][0]]
    i, j = int(np.argmax(row)), int(np.argmin(row))
    move = min(row[i], Fraction(1, 2)) / 2  # far beyond the radius
    row[i] -= move
    row[j] += move
    d["evidence"]["kernel"][1][0] = [str(x) for x in row]
    rep = verify_report(m, _reseal(d))
    assert any("outside their" in f for f in rep.failures), rep.failures


def test_kernel_mass_off_the_support_fails():
    P = np.array([[[0.5, 0.5, 0.0]], [[0.0, 1.0, 0.0]], [[0.0, 0.0, 1.0]]])
    m = RCMDP(transitions=P, costs=np.zeros((3, 1)), constraint_costs=[0.0, 0.0, 1.0], budget=100.0, gamma=0.5,
              initial=[1.0, 0.0, 0.0], ambiguity=L1Ball(0.2, support_only=True))
    c = certify(m, [[1.0]] * 3)
    assert c.kernel[0, 0, 2] == 0 and verify(m, c)
    d = json.loads(c.to_json())
    d["evidence"]["kernel"][0][0] = ["1/2", "9/20", "1/20"]  # within the L1 radius, but off the support
    rep = verify_report(m, _reseal(d))
    assert any("off the nominal support" in f for f in rep.failures), rep.failures
    # without support_only the same row is inside the ball: the check is exact, not a blanket refusal
    m2 = m.replace(ambiguity=L1Ball(0.2))
    d2 = json.loads(certify(m2, [[1.0]] * 3).to_json())
    d2["evidence"]["kernel"][0][0] = ["1/2", "9/20", "1/20"]
    rep2 = verify_report(m2, _reseal(d2))
    assert not any("kernel" in f for f in rep2.failures), rep2.failures


def test_nominal_rows_are_normalised_exactly():
    """A float row summing to 1 only within 1e-9 is divided by its exact sum (the exactness convention)."""
    p = np.array([0.1, 0.2, 0.7])  # 0.1 + 0.2 + 0.7 != 1 in exact arithmetic
    assert sum(Fraction(x) for x in p) != 1
    P = np.array([[p], [[0.0, 1.0, 0.0]], [[0.0, 0.0, 1.0]]])
    m = RCMDP(transitions=P, costs=np.zeros((3, 1)), constraint_costs=[0.0, 1.0, 2.0], budget=1.0, gamma=0.5,
              initial=[1.0, 0.0, 0.0], ambiguity=L1Ball(0.0))
    c = certify(m, [[1.0]] * 3, threshold=Fraction(1))
    assert verify(m, c)
    total = sum(Fraction(x) for x in p)
    assert list(c.kernel[0, 0]) == [Fraction(x) / total for x in p]


@settings(max_examples=20)
@given(instances(max_S=4, max_A=2))
def test_exact_evidence_is_tight_in_every_state(inst):
    """Exact route: T u = u and T_K w = w exactly, so shifting u down (w up) by 2^-60 breaks every state.

    A verifier that under-estimates the inner maximum or the Bellman update would let these pass.
    """
    m, pi, which = inst
    c0 = _cert(m, pi, which, Fraction(0))
    try:
        c = _cert(m, pi, which, (c0.lower + c0.upper) / 2)
    except RcmdpError:
        return
    if c.exact is None:  # the float bracket was already exact (lower == upper)
        return
    d = json.loads(c.to_json())
    S = m.S
    eps = Fraction(1, 2**60)
    du = json.loads(json.dumps(d))
    du["evidence"]["u"] = [str(Fraction(x) - eps) for x in d["evidence"]["u"]]
    rep = verify_report(m, _reseal(du))
    assert any(f.startswith(f"upper side: T^pi u <= u fails in {S} state(s)") for f in rep.failures), rep.failures
    dw = json.loads(json.dumps(d))
    dw["evidence"]["w"] = [str(Fraction(x) + eps) for x in d["evidence"]["w"]]
    rep = verify_report(m, _reseal(dw))
    assert any(f.startswith(f"lower side: w <= T^pi_K w fails in {S} state(s)") for f in rep.failures), rep.failures


def test_exact_route_without_flint(monkeypatch):
    """The pure-Fraction fallback gives the same exact certificate as python-flint."""
    import rcmdp_lp._exact as ex

    rng = np.random.default_rng(2)
    S, A = 4, 2
    P = rng.dirichlet(np.ones(S), size=(S, A))
    m = RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random((S, A)), budget=1.0,
              gamma=0.9, initial=np.ones(S) / S, ambiguity=L1Ball(0.3))
    pi = rng.dirichlet(np.ones(A), size=S)
    c0 = certify(m, pi)
    mid = (c0.lower + c0.upper) / 2
    with_flint = certify(m, pi, threshold=mid)
    monkeypatch.setattr(ex, "_flint", None)
    without = certify(m, pi, threshold=mid)
    assert without.method == "exact-pi/fraction" and verify(m, without)
    assert without.exact == with_flint.exact and with_flint.exact is not None


def test_big_rationals_flint_and_pure_paths_agree(monkeypatch):
    """S = 20 exact route: the robust values have > 4096-bit denominators, so the python-flint
    fast paths run; the pure-Python paths must give the same verdicts and the same JSON."""
    import rcmdp_lp._certify as cm
    import rcmdp_lp._exact as ex
    import rcmdp_lp._verify as vm

    rng = np.random.default_rng(4)
    S, A = 20, 2
    P = rng.dirichlet(np.ones(S), size=(S, A))
    m = RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random((S, A)), budget=1.0,
              gamma=0.9, initial=np.ones(S) / S, ambiguity=L1Ball(0.2))
    pi = rng.dirichlet(np.ones(A), size=S)
    c0 = certify(m, pi)
    mid = (c0.lower + c0.upper) / 2
    c = certify(m, pi, threshold=mid)
    assert c.exact is not None and max(x.denominator.bit_length() for x in c.u) > 4096
    text = c.to_json()
    assert verify(m, text)
    monkeypatch.setattr(vm, "_fl", None)
    assert verify(m, text)
    tampered = json.loads(text)
    tampered["evidence"]["u"] = [str(Fraction(x) - Fraction(1, 2**60)) for x in tampered["evidence"]["u"]]
    assert any("upper side" in f for f in verify_report(m, _reseal(tampered)).failures)
    monkeypatch.setattr(ex, "_flint", None)
    monkeypatch.setattr(cm, "_flint", None)
    c_pure = certify(m, pi, threshold=mid)
    assert c_pure.to_json().replace("exact-pi/fraction", "exact-pi/flint").split('"seal"')[0] == \
        text.split('"seal"')[0]


def test_verify_fails_closed_on_unreadable_resealed_input():
    # review finding: overflowing or over-long numbers raised instead of failing the verification.
    from rcmdp_lp._verify import _seal
    from rcmdp_lp import L1Ball, RCMDP

    P = np.array([[[0.5, 0.5]], [[0.2, 0.8]]])
    m = RCMDP(transitions=P, costs=[[0.0], [0.0]], constraint_costs=[0.0, 1.0], budget=0.5, gamma=0.5,
              initial=[1.0, 0.0], ambiguity=L1Ball(0.25))
    base = json.loads(certify(m, [[1.0], [1.0]]).to_json())
    assert verify_report(m, json.dumps(base)).ok
    for path, val in ((("evidence", "u", 0), "1" * 400 + "/3"), (("policy", 0, 0), "0x1p+1024"),
                      (("threshold",), "1" * 5000 + "/3")):
        d = json.loads(json.dumps(base))
        node = d
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = val
        d["seal"] = _seal(d)
        rep = verify_report(m, json.dumps(d))
        assert not rep.ok and rep.failures, path


def test_weighted_exact_decision_from_the_dual_kink(monkeypatch):
    # review finding: the pattern-based exact route failed here ("pattern is infeasible"); the exact kink of the
    # 1-D dual decides it, and the budget set to the float value is decided exactly either way. (The review's
    # instance reached the exact route through policy rows summing to 1 - 2**-53; rows are now normalised, so the
    # float values are perturbed by 1e-9 instead: the float bracket straddles the budget and the exact route runs.)
    import dataclasses
    import rcmdp_lp._certify as cm
    from rcmdp_lp import RCMDP, WeightedL1Ball, robust_evaluate

    P = np.array([[[2 / 11, 2 / 11, 4 / 11, 3 / 11]]] * 4)
    W = np.broadcast_to([2.0, 3.0, 1.0, 1.0], (4, 1, 4))
    pi = np.full((4, 1), 1.0)
    m = RCMDP(transitions=P, costs=np.zeros((4, 1)), constraint_costs=[-1.3, 0.04, 0.6, 0.9], budget=0.0,
              gamma=0.0, initial=[0.25] * 4, ambiguity=WeightedL1Ball(2.0, W))
    m = m.replace(budget=robust_evaluate(m, pi, which="constraint").value)

    def perturbed(*a, **k):
        r = robust_evaluate(*a, **k)
        return dataclasses.replace(r, values=r.values + 1e-9)

    monkeypatch.setattr(cm, "robust_evaluate", perturbed)
    c = certify(m, pi)
    assert c.method.startswith("exact") and c.exact is not None
    assert verify(m, c)
    assert (c.verdict == "meets") == (c.exact <= Fraction(m.budget))


def test_verify_with_the_intended_policy():
    # review finding: without a policy argument a valid certificate for another policy passes
    from rcmdp_lp import L1Ball, RCMDP

    P = np.array([[[0.5, 0.5], [0.9, 0.1]], [[0.2, 0.8], [0.5, 0.5]]])
    m = RCMDP(transitions=P, costs=np.zeros((2, 2)), constraint_costs=[0.0, 1.0], budget=5.0, gamma=0.5,
              initial=[1.0, 0.0], ambiguity=L1Ball(0.25))
    pi = np.array([[0.5, 0.5], [1.0, 0.0]])
    other = np.array([[0.25, 0.75], [1.0, 0.0]])
    c = certify(m, pi)
    assert verify(m, c, policy=pi) and verify(m, c)
    rep = verify_report(m, c, policy=other)
    assert not rep.ok and rep.failures[0].startswith("policy mismatch: the certificate is for another policy (first difference at [0, 0]")
    with pytest.raises(ValueError, match=r"`policy` must have shape \(2, 2\), got shape \(1, 2\)"):
        verify(m, c, policy=[[1.0, 0.0]])


# ---------------------------------------------------------------------------
# the initial distribution is divided by its exact sum (regression: a false "meets")
# ---------------------------------------------------------------------------
def _absorbing_budget_between():
    """Two absorbing states with one constraint cost c, so ``uhat = V = c / (1 - gamma)`` from every state,
    p0 = [0.3, 0.7] (exact sum 1 - 2**-54: the model keeps it, being within rounding of 1), and a float
    budget d0 with ``(0.3 + 0.7) V <= d0 < V``: the literal p0 says "meets", the distribution violates."""
    g = 0.9
    for k in range(1, 2000):
        c = k / 98.0
        V = Fraction(c) / (1 - Fraction(g))
        d0 = float(V)
        while Fraction(d0) >= V:
            d0 = float(np.nextafter(d0, -np.inf))
        if Fraction(d0) >= V * (Fraction(0.3) + Fraction(0.7)):
            m = RCMDP(transitions=np.eye(2)[:, None, :], costs=np.zeros((2, 1)), constraint_costs=[c, c],
                      budget=d0, gamma=g, initial=[0.3, 0.7], ambiguity=L1Ball(0.0))
            return m, V
    raise AssertionError("no such budget found")  # pragma: no cover


def test_initial_distribution_is_normalised_exactly():
    m, V = _absorbing_budget_between()
    assert sum(Fraction(x) for x in m.initial) != 1 and Fraction(m.budget) < V  # the trap is set
    pi = np.ones((2, 1))
    c = certify(m, pi)
    assert c.verdict == "violates" and c.lower <= V <= c.upper, (c, float(V))
    assert verify(m, c, policy=pi) and not verify_report(m, c, policy=pi).proves_budget
    # a resealed certificate claiming the literal p0 . u (what certify produced before) does not verify
    lit = Fraction(0.3) * V + Fraction(0.7) * V
    d = json.loads(c.to_json())
    assert Fraction(d["upper"]) == V, d["upper"]  # u = V in both states: upper is p0 . u with p0 normalised
    d.update(verdict="meets", upper=f"{lit.numerator}/{lit.denominator}", lower=f"{lit.numerator}/{lit.denominator}",
             exact=f"{lit.numerator}/{lit.denominator}")
    rep = verify_report(m, _reseal(d), policy=pi)
    assert not rep.ok and any("is not p0 . u" in f for f in rep.failures), rep.failures


@pytest.mark.parametrize("scale", [2.0 ** 60, 1e16])
def test_costs_and_radii_of_2_pow_53_and_above_certify(scale):
    """Regression: every nonzero cost (or radius) >= 2**53 made the exact conversion shift by a negative
    count ("negative shift count"). Scaling costs by a power of two scales the exact value exactly."""
    rng = np.random.default_rng(2)
    S, A = 3, 2
    P = rng.dirichlet(np.ones(S), (S, A))
    d = np.round(rng.uniform(1, 4, (S, A)))
    m = RCMDP(transitions=P, costs=np.zeros((S, A)), constraint_costs=d, budget=100.0, gamma=0.5,
              initial=np.ones(S) / S, ambiguity=L1Ball(0.3))
    pi = np.full((S, A), 0.5)
    base = certify(m, pi, threshold=Fraction(0))
    big = m.replace(constraint_costs=d * scale, budget=100.0 * scale)
    cb = certify(big, pi, threshold=Fraction(0))
    assert verify(big, cb, policy=pi) and cb.verdict == "violates"
    f = Fraction(scale)
    if f.denominator == 1 and (f.numerator & (f.numerator - 1)) == 0:  # a power of two: exact scaling
        assert cb.lower <= f * base.upper and f * base.lower <= cb.upper, (cb, base)
    whole = m.replace(ambiguity=L1Ball(scale))  # a radius beyond 2 is the whole simplex
    cw, c2 = certify(whole, pi), certify(m.replace(ambiguity=L1Ball(2.0)), pi)
    assert verify(whole, cw, policy=pi) and cw.lower <= c2.upper and c2.lower <= cw.upper, (cw, c2)


@pytest.mark.parametrize("support_only", [False, True])
def test_weighted_radius_zero_rows_give_tight_certificates(support_only):
    """Review (differential cross-check): a WeightedL1Ball row of radius 0 took the compiled kernel's multiplier
    0, whose dual bound is the whole simplex's max v, so one such row made the certificate loose (upper end
    12.33 for a value of 5.55) and reference_optimum could not close ([7.579, 30.79], "incomplete"). Radius-0
    rows now get the multiplier that makes the nominal dual-optimal. Independent routes: the same model with
    L1Ball(0) (the same set: the nominal kernel) and robust_evaluate."""
    from rcmdp_lp import certify, reference_optimum

    P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.0, 1.0]]])
    m = RCMDP(transitions=P, costs=[[1.0, 2.0], [0.0, 0.5]], constraint_costs=[0.0, 1.0], budget=5.0, gamma=0.9,
              initial=[1.0, 0.0], ambiguity=WeightedL1Ball(0.0, np.ones((2, 2, 2)), support_only=support_only))
    pi = np.full((2, 2), 0.5)
    for which in ("cost", "constraint"):
        c = certify(m.replace(budget=100.0), pi, which=which)
        v = robust_evaluate(m.replace(ambiguity=L1Ball(0.0)), pi, which=which).value
        assert float(c.lower) <= v + 1e-12 and float(c.upper) - float(c.lower) <= 1e-12 * abs(v), (which, c, v)
    ref = reference_optimum(m, time_limit=20, tol=1e-6)
    ref0 = reference_optimum(m.replace(ambiguity=L1Ball(0.0)), time_limit=20, tol=1e-6)
    assert ref.status == ref0.status == "optimal" and abs(ref.upper - ref0.upper) <= 1e-6, (ref, ref0)
    # one row of radius 0 among rows of radius 0.2: still tight (against the L1 ball of the same radii)
    rad = np.full((2, 2), 0.2)
    rad[1, 0] = 0.0
    mw = m.replace(ambiguity=WeightedL1Ball(rad, np.ones((2, 2, 2)), support_only=support_only), budget=100.0)
    c = certify(mw, pi, which="cost")
    v = robust_evaluate(mw.replace(ambiguity=L1Ball(rad, support_only=support_only)), pi).value
    assert abs(float(c.upper) - v) <= 1e-9 * abs(v) and float(c.lower) <= v + 1e-12, (c, v)
