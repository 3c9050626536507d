"""The s-rectangular L1 set (SRectL1Ball): worst cases, evaluation, certificates, optimal policies, files, CLI.

Every fast route is compared with an independent one: the compiled knapsack
with the numpy sort of all segments, both with the joint per-state LP
(cvxpy) and with the weak-duality bound at their own multiplier; adversary
policy iteration with value iteration and the joint dual LP; the robust
optimum with brute force over policies and a 1-D convex search per state.
"""

from __future__ import annotations

import itertools
import json
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import rcmdp_lp as r
from rcmdp_lp import cli
from rcmdp_lp.sets._srect_kernels import srect_worst
from rcmdp_lp.sets.srect_l1 import srect_worst_lp, srect_worst_numpy

from strategies import prob_rows, srect_instances, value_vectors


def _joint(K, pi, v):
    """``sum_a pi(a|s) K[s, a] . v`` per state."""
    return (pi * (K @ v)).sum(axis=1)


def _dual(P, v, pi, rad, lam, support_only):
    """Weak-duality bound ``lam r + sum_a sum_i pbar_ai max(pi_a v_i, pi_a v*_a - 2 lam)`` per state (floats)."""
    vstar = np.where(P > 0, v, -np.inf).max(axis=2) if support_only else np.full(P.shape[:2], v.max())
    t = np.maximum(pi[:, :, None] * v[None, None, :], (pi * vstar)[:, :, None] - 2 * lam[:, None, None])
    return lam * rad + (P * t).sum(axis=(1, 2))


def _model(P, rad, *, support_only=False, gamma=0.9, seed=0, budget=1.0):
    rng = np.random.default_rng(seed)
    S, A, _ = P.shape
    return r.RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random((S, A)), budget=budget,
                   gamma=gamma, initial=np.ones(S) / S, ambiguity=r.SRectL1Ball(rad, support_only=support_only))


# ---------------------------------------------------------------------------
# worst case for a fixed policy
# ---------------------------------------------------------------------------
@given(st.data())
def test_worst_case_fast_numpy_dual(data):
    m, pi = data.draw(srect_instances(max_S=6, max_A=4))
    v = data.draw(value_vectors(m.S))
    P, amb = m.transitions, m.ambiguity
    rad = amb.state_radius(m.S)
    K1, Kv1, l1 = srect_worst(P, v, pi, rad, amb.support_only)
    K2, Kv2, l2 = srect_worst_numpy(P, v, pi, rad, amb.support_only)
    scale = 1.0 + np.max(np.abs(v))
    msg = f"S={m.S} A={m.A} rad={rad} so={amb.support_only} pi={pi.tolist()} v={v.tolist()}"
    assert np.allclose(_joint(K1, pi, v), _joint(K2, pi, v), rtol=0, atol=1e-12 * scale), msg
    assert np.allclose(Kv1, K1 @ v, rtol=0, atol=1e-12 * scale), msg
    assert amb.contains(K1, P, tol=1e-12).all() and amb.contains(K2, P, tol=1e-12).all(), msg
    # each multiplier closes the duality gap: the primal is optimal (weak duality bounds every feasible choice)
    for K, lam in ((K1, l1), (K2, l2)):
        assert (lam >= 0).all(), msg
        assert np.allclose(_dual(P, v, pi, rad, lam, amb.support_only), _joint(K, pi, v), rtol=0,
                           atol=1e-11 * scale), msg


@settings(max_examples=10)
@given(st.data())
def test_worst_case_against_joint_lp(data):
    m, pi = data.draw(srect_instances(max_S=4, max_A=3))
    v = data.draw(value_vectors(m.S))
    amb = m.ambiguity
    K, Kv = amb.policy_worst_kernel(m, pi, v, "fast")
    KL = srect_worst_lp(m.transitions, v, pi, amb.state_radius(m.S), amb.support_only)
    scale = 1.0 + np.max(np.abs(v))
    msg = f"rad={amb.radius} pi={pi.tolist()} v={v.tolist()}"
    assert np.allclose(_joint(K, pi, v), _joint(KL, pi, v), rtol=0, atol=1e-7 * scale), msg
    # the public entry point with the policy gives the same joint worst case, inside the set
    Kp, vals = r.worst_case(m.transitions, v, amb, policy=pi)
    assert np.allclose(_joint(Kp, pi, v), _joint(KL, pi, v), rtol=0, atol=1e-7 * scale), msg
    assert np.allclose(vals, Kp @ v, rtol=0, atol=1e-12 * scale), msg
    assert amb.contains(Kp, m.transitions, tol=1e-12).all(), msg


def test_worst_case_entry_point_needs_policy():
    P = np.full((2, 2, 2), 0.5)
    with pytest.raises(ValueError, match=r"`policy` \(S, A\) is required: the worst case of an s-rectangular"):
        r.worst_case(P, [0.0, 1.0], r.SRectL1Ball(0.1))
    with pytest.raises(ValueError, match=r"`policy` must have shape \(2, 2\)"):
        r.worst_case(P, [0.0, 1.0], r.SRectL1Ball(0.1), policy=[0.5, 0.5])
    with pytest.raises(ValueError, match=r"`policy\[0\]` sums to 1.1, expected 1"):
        r.worst_case(P, [0.0, 1.0], r.SRectL1Ball(0.1), policy=[[0.5, 0.6], [1.0, 0.0]])
    with pytest.raises(ValueError, match=r"`nominal` must have shape \(S, A, S\) for an s-rectangular set"):
        r.worst_case(np.full((2, 2), 0.5), [0.0, 1.0], r.SRectL1Ball(0.1), policy=[[1.0, 0.0], [1.0, 0.0]])
    # one state, budget 0.2 shared by two actions: the whole budget goes to the action the policy weights
    K, vals = r.worst_case(P, [0.0, 1.0], r.SRectL1Ball(0.2), policy=[[1.0, 0.0], [1.0, 0.0]])
    assert np.allclose(K[:, 0], [[0.4, 0.6], [0.4, 0.6]]) and np.allclose(K[:, 1], 0.5), K
    assert np.allclose(vals[:, 0], 0.6), vals
    # an s,a-rectangular set ignores the policy (its shape is still checked)
    p1, _ = r.worst_case(P, [0.0, 1.0], r.L1Ball(0.2))
    p2, _ = r.worst_case(P, [0.0, 1.0], r.L1Ball(0.2), policy=[[1.0, 0.0], [0.0, 1.0]])
    assert np.array_equal(p1, p2)
    with pytest.raises(ValueError, match=r"`policy` must have the shape of the nominal's rows \(2, 2\)"):
        r.worst_case(P, [0.0, 1.0], r.L1Ball(0.2), policy=[1.0, 0.0])
    m = _model(P, 0.1)
    with pytest.raises(ValueError, match="depends on the policy: `pi`"):
        m.ambiguity.policy_worst_kernel(m, None, np.zeros(2))
    with pytest.raises(ValueError, match=r"scalar or have shape \(S,\)"):
        r.SRectL1Ball(np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"expected a scalar or shape \(2,\)"):
        _model(P, [0.1, 0.2, 0.3])


# ---------------------------------------------------------------------------
# robust evaluation
# ---------------------------------------------------------------------------
@settings(max_examples=12)
@given(st.data())
def test_robust_evaluate_pi_vi_lp(data):
    m, pi = data.draw(srect_instances(max_S=4, max_A=3, gamma=0.9))
    e_pi = r.robust_evaluate(m, pi)
    e_vi = r.robust_evaluate(m, pi, method="vi")
    e_lp = r.robust_evaluate(m, pi, method="lp")
    scale = 1.0 + np.max(np.abs(e_pi.values))
    msg = f"rad={m.ambiguity.radius} so={m.ambiguity.support_only} pi={pi.tolist()}"
    assert e_pi.ok() and e_pi.kernel_violation <= 1e-12, msg
    assert np.allclose(e_pi.values, e_vi.values, rtol=0, atol=1e-8 * scale), msg
    assert np.allclose(e_pi.values, e_lp.values, rtol=0, atol=1e-6 * scale), msg
    # the evaluation is the value of its own kernel, and no joint choice against it improves
    assert np.allclose(r.evaluate(m, pi, transitions=e_pi.kernel).values, e_pi.values, rtol=0, atol=1e-9 * scale)


def test_kernel_violation_is_per_state_budget():
    P = np.array([[[0.5, 0.5], [0.5, 0.5]], [[1.0, 0.0], [0.0, 1.0]]])
    m = _model(P, [0.4, 0.0])
    K = P.copy()
    K[0, 0] = [0.3, 0.7]  # 0.4 of state 0's budget on action 0
    K[0, 1] = [0.4, 0.6]  # and 0.2 more on action 1: 0.6 > 0.4
    from rcmdp_lp._evaluate import _kernel_violation

    assert _kernel_violation(m, K) == pytest.approx(0.2, abs=1e-15)
    K[0, 1] = P[0, 1]
    assert _kernel_violation(m, K) <= 1e-15
    assert m.ambiguity.contains(K, P).tolist() == [True, True]


# ---------------------------------------------------------------------------
# degenerate cases
# ---------------------------------------------------------------------------
@settings(max_examples=25)
@given(st.data())
def test_degenerate_radius_zero_everything_and_one_action(data):
    S = data.draw(st.integers(1, 5))
    A = data.draw(st.integers(1, 3))
    P = data.draw(prob_rows((S, A, S)))
    seed = data.draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    pi = rng.dirichlet(np.ones(A), size=S)
    so = data.draw(st.booleans())
    m0 = _model(P, 0.0, support_only=so, seed=seed % 1000)
    scale = 1.0 + np.max(np.abs(m0.costs)) / (1 - m0.gamma)
    # radius 0: the nominal model
    assert np.allclose(r.robust_evaluate(m0, pi).values, r.evaluate(m0, pi).values, rtol=0, atol=1e-12 * scale)
    # radius >= 2A: every choice of rows, the same as an L1 ball of radius 2 around every row
    big = m0.replace(ambiguity=r.SRectL1Ball(2.0 * A + 0.5, support_only=so))
    whole = m0.replace(ambiguity=r.L1Ball(2.0, support_only=so))
    assert np.allclose(r.robust_evaluate(big, pi).values, r.robust_evaluate(whole, pi).values, rtol=0,
                       atol=1e-12 * scale)
    # A = 1: exactly the L1 ball (the budget of a state is the budget of its one row)
    rad = rng.choice([0.0, 0.1, 0.5, 1.5], size=S)
    m1 = _model(P[:, :1], rad, support_only=so, seed=seed % 1000)
    l1 = m1.replace(ambiguity=r.L1Ball(rad[:, None], support_only=so))
    one = np.ones((S, 1))
    assert np.allclose(r.robust_evaluate(m1, one).values, r.robust_evaluate(l1, one).values, rtol=0,
                       atol=1e-12 * scale)


def test_one_action_certificate_equals_l1ball_exactly():
    rng = np.random.default_rng(3)
    P = rng.dirichlet(np.ones(4), size=(4, 1))
    rad = np.array([0.1, 0.3, 0.0, 1.2])
    m1 = _model(P, rad)
    l1 = m1.replace(ambiguity=r.L1Ball(rad[:, None]))
    pi = np.ones((4, 1))
    v = r.robust_evaluate(m1, pi, which="constraint").value
    a = r.certify(m1, pi, threshold=v)
    b = r.certify(l1, pi, threshold=v)
    for c in (a, b):
        assert c.exact is not None or c.lower < c.upper
    if a.exact is None:  # a threshold inside the float bracket forces the exact route
        a = r.certify(m1, pi, threshold=(a.lower + a.upper) / 2)
    if b.exact is None:
        b = r.certify(l1, pi, threshold=(b.lower + b.upper) / 2)
    assert a.exact is not None and b.exact is not None and a.exact == b.exact
    assert r.verify(m1, a) and r.verify(l1, b)


def test_single_state():
    P = np.ones((1, 3, 1))
    m = _model(P, 0.7)
    pi = np.array([[0.2, 0.3, 0.5]])
    e = r.robust_evaluate(m, pi)
    assert e.values[0] == pytest.approx(float(pi[0] @ m.costs[0]) / (1 - m.gamma), rel=1e-13)
    c = r.certify(m, pi)
    assert r.verify(m, c)


# ---------------------------------------------------------------------------
# certificates
# ---------------------------------------------------------------------------
def _exact_case(seed=5, S=4, A=3, support_only=False):
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.ones(S) * 0.7, size=(S, A))
    m = _model(P, rng.choice([0.0, 0.2, 0.9], size=S), support_only=support_only, seed=seed)
    pi = rng.dirichlet(np.ones(A), size=S)
    first = r.certify(m, pi, which="constraint", threshold=r.robust_evaluate(m, pi, which="constraint").value)
    if first.exact is None:  # a threshold strictly inside the float bracket forces the exact route
        assert first.lower < first.upper
        first = r.certify(m, pi, threshold=(first.lower + first.upper) / 2)
    assert first.exact is not None and first.method.startswith("exact-pi")
    return m, pi, first


@pytest.mark.parametrize("support_only", [False, True])
def test_certificate_exact_boundary(support_only):
    m, pi, first = _exact_case(support_only=support_only)
    x = first.exact
    assert x is not None and r.verify(m, first)
    at = r.certify(m, pi, threshold=x)
    assert at.verdict == "meets" and at.exact == x and r.verify(m, at)
    below = r.certify(m, pi, threshold=x - Fraction(1, 2**80))
    assert below.verdict == "violates" and r.verify(m, below)
    ulp = float(np.nextafter(float(x), -np.inf))
    assert r.certify(m, pi, threshold=ulp).verdict == "violates"
    # the stored multipliers are one per state (the same in every column) and non-negative
    assert all(len(set(row)) == 1 and row[0] >= 0 for row in first.lam.tolist())


@settings(max_examples=20)
@given(st.data())
def test_certify_verify_random(data):
    m, pi = data.draw(srect_instances(max_S=4, max_A=3, gamma=0.9))
    e = r.robust_evaluate(m, pi, which="constraint")
    c = r.certify(m, pi)
    rep = r.verify_report(m, c)
    assert rep.ok, (rep.failures, m.ambiguity.radius, pi.tolist())
    assert float(c.lower) - 1e-9 * (1 + abs(e.value)) <= e.value <= float(c.upper) + 1e-9 * (1 + abs(e.value))
    # exact route at the float value
    c2 = r.certify(m, pi, threshold=e.value)
    assert r.verify(m, c2), r.verify_report(m, c2).failures


def _reseal(cert_json: str, edit) -> str:
    from rcmdp_lp._certify import seal_of

    d = json.loads(cert_json)
    edit(d)
    d.pop("seal")
    d["seal"] = seal_of(d)
    return json.dumps(d)


def test_tampered_certificates_fail():
    m, pi, c = _exact_case(seed=7)
    text = c.to_json()
    assert r.verify(m, text)
    lam = np.array([[float(Fraction(x)) for x in row] for row in json.loads(text)["evidence"]["lam"]])
    s = int(np.argmax(lam[:, 0]))
    assert lam[s, 0] > 0

    def zero_lam(d):  # a multiplier changed in every column of a state: the dual bound no longer holds
        d["evidence"]["lam"][s] = ["0/1"] * m.A

    rep = r.verify_report(m, _reseal(text, zero_lam))
    assert not rep.ok and any("upper side" in f for f in rep.failures), rep.failures

    def one_column(d):
        d["evidence"]["lam"][s][0] = "0/1"

    rep = r.verify_report(m, _reseal(text, one_column))
    assert not rep.ok and any("one multiplier per state" in f for f in rep.failures), rep.failures

    def unsealed(d):
        d["evidence"]["lam"][s] = ["1/1"] * m.A

    d = json.loads(text)
    d["evidence"]["lam"][s] = ["1/1"] * m.A
    rep = r.verify_report(m, json.dumps(d))
    assert not rep.ok and any("seal" in f for f in rep.failures)

    # a kernel entry moved: the state's total budget is exceeded (rows still sum to 1)
    K = c.kernel
    ss = next(i for i in range(m.S) if m.ambiguity.state_radius(m.S)[i] < 2 * m.A)

    def move(d):
        row = [Fraction(x) for x in d["evidence"]["kernel"][ss][0]]
        j = max(range(m.S), key=lambda i: row[i])
        k = (j + 1) % m.S
        if m.S == 1:
            return
        row[k] += row[j]
        row[j] = Fraction(0)
        d["evidence"]["kernel"][ss][0] = [f"{x.numerator}/{x.denominator}" for x in row]

    rep = r.verify_report(m, _reseal(text, move))
    assert not rep.ok and any("kernel" in f or "lower side" in f for f in rep.failures), rep.failures


# ---------------------------------------------------------------------------
# robust optimal policies
# ---------------------------------------------------------------------------
def _minmax_1d(m, v, s):
    """``min_{pi_s} max_joint`` at state ``s`` for ``A = 2`` by golden section on the convex 1-D function."""
    g = m.gamma
    rad = m.ambiguity.state_radius(m.S)

    def f(t):
        pi = np.tile([t, 1 - t], (m.S, 1))
        K, Kv, _ = srect_worst(m.transitions, v, pi, rad, m.ambiguity.support_only)
        return float(pi[s] @ (m.costs[s] + g * Kv[s]))

    a, b = 0.0, 1.0
    gr = (np.sqrt(5) - 1) / 2
    for _ in range(80):
        x1, x2 = b - gr * (b - a), a + gr * (b - a)
        if f(x1) <= f(x2):
            b = x2
        else:
            a = x1
    return min(f(0.0), f(1.0), f(0.5 * (a + b)))


def test_solve_robust_mdp_randomises_and_is_optimal():
    rng = np.random.default_rng(1)
    S, A = 4, 3
    P = rng.dirichlet(np.ones(S), size=(S, A))
    m = r.RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random((S, A)), budget=3.0,
                gamma=0.9, initial=np.ones(S) / S, ambiguity=r.SRectL1Ball(rng.choice([0.1, 0.5, 1.5], size=S)))
    sol = r.solve_robust_mdp(m)
    assert sol.ok() and r.verify(m, sol.certificate)
    det = min(r.robust_evaluate(m, np.eye(A)[list(d)]).value for d in itertools.product(range(A), repeat=S))
    assert sol.value < det - 1e-3, (sol.value, det)  # randomisation is needed here (measured 4.891 vs 5.990)
    assert ((sol.policy > 1e-9).sum(axis=1) > 1).any()
    for _ in range(50):
        q = rng.dirichlet(np.ones(A), size=S)
        assert sol.value <= r.robust_evaluate(m, q).value + 1e-9


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_solve_robust_mdp_bellman_by_1d_search(seed):
    rng = np.random.default_rng(seed)
    S, A = 3, 2
    P = rng.dirichlet(np.ones(S), size=(S, A))
    m = r.RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random((S, A)), budget=3.0,
                gamma=0.8, initial=np.ones(S) / S, ambiguity=r.SRectL1Ball(rng.choice([0.2, 0.8], size=S),
                                                                         support_only=bool(seed % 2)))
    sol = r.solve_robust_mdp(m, certified=False)
    Tv = np.array([_minmax_1d(m, sol.values, s) for s in range(S)])
    assert np.max(np.abs(Tv - sol.values)) <= 1e-8 * (1 + np.max(np.abs(sol.values))), (Tv, sol.values)


# ---------------------------------------------------------------------------
# policy gradient: Danskin's gradient of the robust value
# ---------------------------------------------------------------------------
def test_pg_danskin_gradient_matches_finite_differences():
    from rcmdp_pg._policy import _softmax
    from rcmdp_pg._train import lagrangian_gradient

    rng = np.random.default_rng(2)
    S, A = 4, 3
    P = rng.dirichlet(np.ones(S), size=(S, A))
    m = r.RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random((S, A)), budget=4.0,
                gamma=0.9, initial=np.ones(S) / S, ambiguity=r.SRectL1Ball(rng.choice([0.1, 0.5, 1.5], size=S)))
    th = rng.normal(size=(S, A))
    lam = 0.7
    out = lagrangian_gradient(m, th, lam, "robust-constrained")

    def L(t):
        pi = _softmax(t)
        return r.robust_evaluate(m, pi).value + lam * (r.robust_evaluate(m, pi, which="constraint").value - m.budget)

    h = 1e-6
    fd = np.zeros_like(th)
    for i, j in itertools.product(range(S), range(A)):
        e = np.zeros_like(th)
        e[i, j] = h
        fd[i, j] = (L(th + e) - L(th - e)) / (2 * h)
    assert np.max(np.abs(fd - out["grad"])) <= 1e-6 * np.max(np.abs(fd)), (fd, out["grad"])


# ---------------------------------------------------------------------------
# files, description, command line
# ---------------------------------------------------------------------------
def test_json_round_trip_and_strict_keys(tmp_path):
    rng = np.random.default_rng(4)
    P = rng.dirichlet(np.ones(3), size=(3, 2))
    m = _model(P, [0.1, 0.0, 0.7], support_only=True)
    d = m.ambiguity.to_dict()
    assert d == {"kind": "srect_l1", "radius": [0.1, 0.0, 0.7], "support_only": True}
    assert r.sets.ambiguity_from_dict(json.loads(json.dumps(d))) == m.ambiguity
    with pytest.raises(ValueError, match="unknown field"):
        r.sets.ambiguity_from_dict({**d, "weights": [1.0]})
    with pytest.raises(ValueError, match=r"scalar or have shape \(S,\)"):
        r.sets.ambiguity_from_dict({**d, "radius": [[0.1, 0.1]] * 3})
    path = tmp_path / "m.json"
    r.save_model(m, path)
    m2 = r.load_model(path)
    assert m2 == m and m2.digest() == m.digest()
    pi = rng.dirichlet(np.ones(2), size=3)
    c = r.certify(m, pi)
    c2 = r.Certificate.from_json(c.to_json())
    assert c2.to_json() == c.to_json() and r.verify(m2, c2)
    assert m.ambiguity.describe() == "srect_l1 (s-rectangular L1) set, budget per state in [0.0, 0.7], support only"
    assert r.SRectL1Ball(0.25).describe() == "srect_l1 (s-rectangular L1) set, budget 0.25 per state"


def test_cli_evaluate_certify_verify(tmp_path, capsys):
    rng = np.random.default_rng(6)
    P = rng.dirichlet(np.ones(3), size=(3, 2))
    m = _model(P, [0.2, 0.5, 0.0], budget=100.0)
    r.save_model(m, tmp_path / "m.json")
    r.save_policy(np.full((3, 2), 0.5), tmp_path / "pi.json")
    mp, pp, cp = (str(tmp_path / x) for x in ("m.json", "pi.json", "c.json"))
    assert cli.main(["evaluate", mp, pp, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    e = r.robust_evaluate(m, np.full((3, 2), 0.5), which="constraint").value
    assert json.dumps(out).count("srect_l1") >= 1
    assert cli.main(["certify", mp, pp, "--out", cp]) == 0
    text = capsys.readouterr().out
    assert "srect_l1" in text and "MEETS" in text
    assert cli.main(["verify", mp, cp]) == 0
    capsys.readouterr()
    c = r.Certificate.from_json(open(cp).read())
    assert float(c.lower) - 1e-9 <= e <= float(c.upper) + 1e-9
    # a budget below the worst case: certify exits 1, verify refuses to pass the gate
    r.save_model(m.replace(budget=0.5 * e), tmp_path / "m2.json")
    assert cli.main(["certify", str(tmp_path / "m2.json"), pp, "--out", cp]) == 1
    assert cli.main(["verify", str(tmp_path / "m2.json"), cp]) == 1
    capsys.readouterr()


def test_lagrangian_bound_is_below_every_policy():
    """LB(lam) = min_pi max_K v^pi_K(c + lam d)(p0) - lam d0 <= the same for any policy (brute force)."""
    rng = np.random.default_rng(8)
    S, A = 3, 2
    P = rng.dirichlet(np.ones(S), size=(S, A))
    m = r.RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random((S, A)), budget=2.0,
                gamma=0.9, initial=np.ones(S) / S, ambiguity=r.SRectL1Ball([0.3, 0.8, 0.1]))
    for lam in (0.0, 1.5):
        lb = r.lagrangian_bound(m, lam).value
        ml = m.replace(costs=m.costs + lam * m.constraint_costs)
        vals = [r.robust_evaluate(ml, q).value - lam * m.budget
                for q in [rng.dirichlet(np.ones(A), size=S) for _ in range(40)]
                + [np.eye(A)[list(d)] for d in itertools.product(range(A), repeat=S)]]
        assert lb <= min(vals) + 1e-9, (lam, lb, min(vals))
        assert lb >= min(vals) - 0.5  # and not vacuous on this instance


@pytest.mark.slow
def test_epigraph_solver_on_srect_is_certified_and_near_the_best_policy():
    import rcmdp_pg as pg

    rng = np.random.default_rng(9)
    S, A = 3, 2
    P = rng.dirichlet(np.ones(S), size=(S, A))
    m = r.RCMDP(transitions=P, costs=rng.uniform(1, 2, (S, A)), constraint_costs=rng.random((S, A)), budget=0.0,
                gamma=0.9, initial=np.ones(S) / S, ambiguity=r.SRectL1Ball(0.4))
    grid = [np.array([[a, 1 - a], [b, 1 - b], [c, 1 - c]]) for a in np.linspace(0, 1, 6)
            for b in np.linspace(0, 1, 6) for c in np.linspace(0, 1, 6)]
    us = [r.robust_evaluate(m, q, which="constraint").value for q in grid]
    m = m.replace(budget=float(np.quantile(us, 0.4)))
    feas = [r.robust_evaluate(m, q).value for q, u in zip(grid, us) if u <= m.budget]
    res = pg.train(m, variant="robust-constrained", algorithm="epigraph", iterations=300, rng=0)
    assert res.certificate is not None and r.verify(m, res.certificate)
    assert res.certificate.verdict == "meets"
    vhat = r.robust_evaluate(m, res.policy).value
    assert vhat <= min(feas) + 1e-3 * abs(min(feas)), (vhat, min(feas))


def test_a_duplicated_action_weakens_the_s_rectangular_adversary():
    """docs/sets.md: the state's budget is shared by the listed actions, so listing one twice lets a policy that
    splits between the copies face a weaker worst case (2.5 -> 1.842 on this instance); an (s, a)-rectangular
    ball does not change. Independent route: robust_evaluate of the split policy on the duplicated model."""
    from rcmdp_lp import RCMDP, L1Ball, SRectL1Ball, robust_evaluate, solve_robust_mdp

    P = np.array([[[0.8, 0.2], [0.3, 0.7]], [[0.5, 0.5], [0.1, 0.9]]])
    c = np.array([[0.0, 0.3], [1.0, 0.8]])
    m = RCMDP(transitions=P, costs=c, constraint_costs=np.zeros((2, 2)), budget=1.0, gamma=0.8,
              initial=[1.0, 0.0], ambiguity=SRectL1Ball(0.6))
    md = m.replace(transitions=np.concatenate([P, P[:, [0]]], 1), costs=np.concatenate([c, c[:, [0]]], 1),
                   constraint_costs=np.zeros((2, 3)))
    v, vd = solve_robust_mdp(m, certified=False).value, solve_robust_mdp(md, certified=False).value
    assert abs(v - 2.5) <= 1e-9 and abs(vd - 1.8421052631578947) <= 1e-9, (v, vd)
    split = robust_evaluate(md, np.array([[0.5, 0.0, 0.5]] * 2)).value
    assert abs(split - vd) <= 1e-9 and robust_evaluate(md, np.array([[1.0, 0.0, 0.0]] * 2)).value > v - 1e-9
    for mm in (m, md):  # the (s, a)-rectangular ball of the same per-row radius: no change
        mm_l1 = mm.replace(ambiguity=L1Ball(0.6))
        assert abs(solve_robust_mdp(mm_l1, certified=False).value
                   - solve_robust_mdp(m.replace(ambiguity=L1Ball(0.6)), certified=False).value) <= 1e-9
