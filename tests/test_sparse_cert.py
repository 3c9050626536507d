"""Certificates of sparse models (docs/certificates.md, "Sparse models"): builder, verifier, tampering."""

from __future__ import annotations

import json
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from scipy import sparse

from rcmdp_lp import RCMDP, Certificate, L1Ball, LInfBall, certify, verify, verify_report
from rcmdp_lp import _sparse_cert, _sparse_verify
from rcmdp_lp._exact import QA
from rcmdp_lp._verify import _floats, _seal
from rcmdp_lp.sets.l1 import _l1_value, l1_rows

from strategies import model_and_policy


def _model(S=12, A=3, seed=0, support_only=False, radius=0.3, budget=5.0):
    rng = np.random.default_rng(seed)
    P = rng.random((S, A, S)) * (rng.random((S, A, S)) < 0.25)
    P[np.arange(S)[:, None], np.arange(A)[None, :], rng.integers(0, S, (S, A))] += 0.5
    P /= P.sum(-1, keepdims=True)
    m = RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random((S, A)), budget=budget,
              gamma=0.9, initial=np.full(S, 1.0 / S), ambiguity=L1Ball(radius, support_only=support_only))
    pi = rng.random((S, A)) + 0.1
    return m, pi / pi.sum(axis=1, keepdims=True)


def _reseal(d: dict) -> str:
    """A tampered certificate with a valid seal: only the tampered check can fail."""
    d["seal"] = _seal(d)
    return json.dumps(d)


# --------------------------------------------------------------------------- exact rows on CSR
@pytest.mark.parametrize("support_only", [False, True])
def test_exact_csr_rows_equal_the_dense_exact_greedy(support_only):
    rng = np.random.default_rng(3)
    for trial in range(60):
        S, R = int(rng.integers(1, 7)), int(rng.integers(1, 6))
        P = rng.random((R, S)) * (rng.random((R, S)) < 0.5)
        P[np.arange(R), rng.integers(0, S, R)] += 0.3
        P /= P.sum(1, keepdims=True)
        v = rng.integers(0, 4, S).astype(float)  # many ties
        psi = rng.random(R) * rng.choice([0.5, 3.0])
        C = sparse.csr_array(P)
        K, val = _sparse_cert.l1_exact_rows_csr(C.indptr, C.indices, C.data, S, v, psi, support_only)
        Kd = l1_rows(QA.from_float(P).N, QA.from_float(psi), np.argsort(v, kind="stable"), support_only)
        vq = QA.from_float(v)
        for r in range(R):
            dense = {j: Fraction(int(Kd.N[r, j]), int(Kd.D[r])) for j in range(S) if Kd.N[r, j] != 0}
            assert K.row(r) == dense, (trial, r, P[r], v, psi[r])
            assert Fraction(int(val[r]), int(K.denom[r]) * vq.D) == sum(q * Fraction(v[j]) for j, q in dense.items())
        # the verifier's own sparse greedy gives the same exact values as its dense one
        NP, _ = _floats(C.data)
        Npsi, Dpsi = _floats(psi)
        Nu, Du = _floats(v)
        num, one = _sparse_verify.l1_values(C.indptr.astype(np.int64), C.indices.astype(np.int64), NP, Npsi, Dpsi,
                                            Nu, support_only)
        NPd, _ = _floats(P)
        numd, oned, _ = _l1_value(NPd, Npsi, Dpsi, Nu, Du, support_only)
        for r in range(R):
            assert Fraction(int(num[r]), int(one[r])) == Fraction(int(numd[r]), int(oned[r])), (trial, r)


# --------------------------------------------------------------------------- end to end
@pytest.mark.parametrize("support_only", [False, True])
def test_sparse_certificate_verifies_and_round_trips(support_only):
    m, pi = _model(support_only=support_only)
    ms = m.to_sparse()
    c = certify(ms, pi)
    assert c.kernel is None and c.kernel_csr is not None and c.method == "float-pi+inflate"
    assert c.kernel_csr.nnz <= ms.nnz + ms.S * ms.A  # one entry outside the support at most per row
    rep = verify_report(ms, c)
    assert rep.ok, rep.failures
    back = Certificate.from_json(c.to_json())
    assert back.to_json() == c.to_json() and verify(ms, back)
    node = json.loads(c.to_json())["evidence"]["kernel_csr"]
    assert node["encoding"] == "joined" and len(node["numer"].split(" ")) == c.kernel_csr.nnz
    assert all(back.kernel_csr.row(r) == c.kernel_csr.row(r) for r in range(ms.S * ms.A))  # exact rationals back
    handed = c.kernel_csr.to_json()
    handed["indices"][0] = -1  # the node handed out is a copy: the cached one is unchanged
    assert c.kernel_csr.to_json()["indices"][0] == node["indices"][0] != -1
    # a sparse certificate does not verify against the dense model (other digest), and vice versa
    assert "model digest mismatch" in verify_report(m, c).failures[0]
    cd = certify(m, pi)
    assert "kernel_csr" not in json.loads(cd.to_json())["evidence"]  # dense format unchanged
    assert not verify(ms, cd)


def test_sparse_exact_tie_break_matches_dense():
    m, pi = _model(S=8)
    ms = m.to_sparse()
    c0 = certify(ms, pi, which="cost")
    thr = (c0.lower + c0.upper) / 2
    c = certify(ms, pi, which="cost", threshold=thr)
    cd = certify(m, pi, which="cost", threshold=thr)
    assert c.method.startswith("exact-pi") and cd.method.startswith("exact-pi")
    assert c.exact == cd.exact and c.verdict == cd.verdict
    assert verify(ms, c)


def test_sparse_exact_tie_break_refused_above_its_size(monkeypatch):
    m, pi = _model(S=8)
    ms = m.to_sparse()
    c0 = certify(ms, pi, which="cost")
    monkeypatch.setattr(_sparse_cert, "EXACT_PI_MAX_STATES", 7)
    with pytest.raises(Exception, match="limited to S <= 7 states"):
        certify(ms, pi, which="cost", threshold=(c0.lower + c0.upper) / 2)


def test_sparse_other_sets_refused():
    m, pi = _model(S=6)
    ms = m.replace(ambiguity=LInfBall(0.1)).to_sparse()
    with pytest.raises(ValueError, match="supports L1Ball only"):
        certify(ms, pi)


def test_sets_declare_their_exact_csr_rows_and_the_verifier_knows_them():
    """Which sets certify sparse models is the set's own declaration (``exact_csr`` with the builder's
    ``exact_rows_csr`` and the verifier's ``verify_row_values_csr`` / ``verify_outside_csr``), and every such
    kind is one the independent verifier checks; the others refuse with a ValueError."""
    from rcmdp_lp._sparse_verify import checks_sparse, sparse_kinds
    from rcmdp_lp.sets import AmbiguitySet, registered

    declared = [c for c in registered().values() if c.exact_csr]
    assert [c.kind for c in declared] == ["l1"] and sparse_kinds() == ("l1",), declared
    for c in declared:
        assert checks_sparse(c) and c.exact_rows_csr is not AmbiguitySet.exact_rows_csr, c
        assert c.verify_row_values_csr is not AmbiguitySet.verify_row_values_csr, c
        assert c.verify_outside_csr is not AmbiguitySet.verify_outside_csr, c
    m, pi = _model(S=6)
    P = m.to_sparse().transitions
    v = np.linspace(0.0, 1.0, m.S)
    psi = np.full(P.shape[0], 0.2)
    K, num = L1Ball(0.2).exact_rows_csr(P.indptr, P.indices, P.data, m.S, v, psi)
    K2, num2 = _sparse_cert.l1_exact_rows_csr(P.indptr, P.indices, P.data, m.S, v, psi, False)
    assert all(K.row(r) == K2.row(r) for r in range(P.shape[0])) and list(num) == list(num2)
    with pytest.raises(ValueError, match="no exact worst-case rows on sparse"):
        LInfBall(0.1).exact_rows_csr(P.indptr, P.indices, P.data, m.S, v, psi)


@settings(max_examples=30)
@given(model_and_policy(kind="l1", max_S=5, max_A=3))
def test_dense_and_sparse_certify_agree(mp):
    m, pi = mp
    ms = m.to_sparse()
    cd, cs = certify(m, pi), certify(ms, pi)
    scale = (float(np.max(np.abs(m.constraint_costs))) + 1.0) / (1.0 - m.gamma)
    msg = f"dense {cd!r} sparse {cs!r} model {m.transitions.tolist()} radius {m.ambiguity.radius.tolist()}"
    assert cd.verdict == cs.verdict, msg
    assert abs(float(cd.lower - cs.lower)) <= 1e-9 * scale and abs(float(cd.upper - cs.upper)) <= 1e-9 * scale, msg
    if cd.exact is not None and cs.exact is not None:
        assert cd.exact == cs.exact, msg
    assert verify(ms, cs), verify_report(ms, cs).failures


@pytest.mark.parametrize("support_only", [False, True])
def test_csr_float_route_on_a_small_model(monkeypatch, support_only):
    """The CSR float policy iteration and Krylov solves, forced on a small model, against the dense route."""
    from rcmdp_lp import _sparse_float

    m, pi = _model(S=15, seed=2, support_only=support_only)
    ms = m.to_sparse()
    cd = certify(m, pi)
    monkeypatch.setattr(_sparse_cert, "_DENSE_VIEW_MAX", 0)
    monkeypatch.setattr(_sparse_float, "_DENSE_SOLVE", 0)
    v, K, _ = _sparse_float.l1_adversary_pi(ms, pi, ms.constraint_costs)
    from rcmdp_lp import robust_evaluate

    ref = robust_evaluate(m, pi, which="constraint", method="pi").values
    assert np.max(np.abs(v - ref)) <= 1e-11 * np.max(np.abs(ref)), np.max(np.abs(v - ref))
    c = certify(ms, pi)
    assert c.verdict == cd.verdict and abs(float(c.lower - cd.lower)) <= 1e-10 and abs(float(c.upper - cd.upper)) <= 1e-10
    assert verify(ms, c)


@pytest.mark.slow
def test_sparse_route_above_the_dense_shortcut_brackets_the_dense_value():
    """S = 300, A = 4: the CSR float policy iteration (Krylov solves) and the exact repair on CSR rows."""
    from rcmdp_lp import robust_evaluate
    from rcmdp_lp._sparse_float import l1_adversary_pi

    S, A = 300, 4
    rng = np.random.default_rng(11)
    cols = rng.integers(0, S, size=(S * A, 5))
    P = sparse.csr_array((rng.dirichlet(np.ones(5), size=S * A).reshape(-1), (np.repeat(np.arange(S * A), 5),
                          cols.reshape(-1))), shape=(S * A, S))
    P.sum_duplicates()
    ms = RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random((S, A)), budget=100.0,
               gamma=0.95, initial=np.full(S, 1.0 / S), ambiguity=L1Ball(0.2))
    assert S * A * S > 2**18  # not the small-model shortcut
    pi = rng.dirichlet(np.ones(A), size=S)
    ref = robust_evaluate(ms.to_dense(), pi, which="constraint", method="pi")
    v, K, _ = l1_adversary_pi(ms, pi, ms.constraint_costs)
    assert np.max(np.abs(v - ref.values)) <= 1e-10 * np.max(np.abs(ref.values))
    c = certify(ms, pi)
    assert c.method == "float-pi+inflate" and c.verdict == "meets"
    scale = 1.0 / (1.0 - ms.gamma)
    assert float(c.lower) - 1e-9 * scale <= ref.value <= float(c.upper) + 1e-9 * scale
    assert float(c.upper - c.lower) <= 1e-9 * scale
    assert verify(ms, c)


# --------------------------------------------------------------------------- tampering
# Every tamper test runs on both encodings of evidence.kernel_csr: "joined" (what certify writes) and the
# first form (lists of decimal strings, no "encoding" key), which the verifier still reads.
def _to_lists(K: dict) -> dict:
    """A kernel_csr node in the first form (numer and denom as lists of strings, no encoding)."""
    out = {k: v for k, v in K.items() if k != "encoding"}
    if K.get("encoding") == "joined":
        out["numer"] = K["numer"].split(" ") if K["numer"] else []
        out["denom"] = K["denom"].split(" ") if K["denom"] else []
    return out


def _encode(d: dict, enc: str) -> dict:
    """``d`` (kernel in list form) with its kernel in encoding ``enc``."""
    d = json.loads(json.dumps(d))
    if enc == "joined":
        K = d["evidence"]["kernel_csr"]
        d["evidence"]["kernel_csr"] = {"encoding": "joined", **{k: v for k, v in K.items()},
                                       "numer": " ".join(K["numer"]), "denom": " ".join(K["denom"])}
    return d


@pytest.fixture(scope="module")
def signed_lists():
    """A genuine certificate with its kernel in list form (the tests tamper lists, then encode)."""
    m, pi = _model(S=10, seed=5)
    ms = m.to_sparse()
    c = certify(ms, pi)
    assert verify(ms, c)
    d = json.loads(c.to_json())
    assert d["evidence"]["kernel_csr"]["encoding"] == "joined" and isinstance(d["evidence"]["kernel_csr"]["numer"], str)
    d["evidence"]["kernel_csr"] = _to_lists(d["evidence"]["kernel_csr"])
    return ms, d


@pytest.fixture(scope="module", params=["joined", "lists"])
def signed(request, signed_lists):
    ms, d = signed_lists
    assert verify(ms, _reseal(_encode(d, request.param)))  # the untampered certificate, in this encoding
    return ms, d, request.param


def _fails(ms, d, enc):
    rep = verify_report(ms, _reseal(_encode(d, enc)))
    assert not rep.ok
    return " | ".join(rep.failures)


def test_tamper_one_rational(signed):
    ms, d0, enc = signed
    d = json.loads(json.dumps(d0))
    K = d["evidence"]["kernel_csr"]
    K["numer"][0] = str(int(K["numer"][0]) + 1)
    assert "do not sum to exactly 1" in _fails(ms, d, enc)


def test_tamper_one_index(signed):
    ms, d0, enc = signed
    d = json.loads(json.dumps(d0))
    K = d["evidence"]["kernel_csr"]
    # move the first entry of row 0 to a column the row does not use (keeps indices sorted)
    used = set(K["indices"][K["indptr"][0]:K["indptr"][1]])
    first = K["indices"][0]
    free = [j for j in range(first) if j not in used]
    if not free:
        pytest.skip("no free column before the first entry")  # pragma: no cover - seed 5 has one
    K["indices"][0] = free[0]
    f = _fails(ms, d, enc)
    assert "outside their l1 ball" in f or "T^pi_K w fails" in f, f


def test_tamper_witness_outside_the_ball(signed):
    ms, d0, enc = signed
    d = json.loads(json.dumps(d0))
    K = d["evidence"]["kernel_csr"]
    a, b = K["indptr"][0], K["indptr"][1]
    # row 0 becomes the point mass on its first column: still a distribution, far outside the ball
    for k in range(a, b):
        K["numer"][k] = K["denom"][0] if k == a else "0"
    assert "outside their l1 ball" in _fails(ms, d, enc)


def test_tamper_one_denominator(signed):
    ms, d0, enc = signed
    d = json.loads(json.dumps(d0))
    K = d["evidence"]["kernel_csr"]
    K["denom"][-1] = str(2 * int(K["denom"][-1]))  # the last row now sums to 1/2
    assert "do not sum to exactly 1" in _fails(ms, d, enc)
    K["denom"][-1] = "-" + K["denom"][-1]
    assert "positive" in _fails(ms, d, enc)


def test_tamper_digest_and_seal(signed):
    ms, d0, enc = signed
    d = json.loads(json.dumps(d0))
    d["model_digest"] = "0" * 64
    assert "model digest mismatch" in _fails(ms, d, enc)
    d = _encode(d0, enc)
    d["evidence"]["u"][0] = "0/1"
    rep = verify_report(ms, json.dumps(d))  # not resealed
    assert not rep.ok and any("seal mismatch" in f for f in rep.failures)
    assert any("T^pi u <= u fails" in f for f in rep.failures), rep.failures
    d = _encode(d0, enc)
    K = d["evidence"]["kernel_csr"]
    K["numer"] = K["numer"][:-1] + ["1"] if enc == "lists" else K["numer"] + "1"  # one digit more, not resealed
    rep = verify_report(ms, json.dumps(d))
    assert not rep.ok and any("seal mismatch" in f for f in rep.failures), rep.failures


def test_sparse_witness_sizes_checked_before_arithmetic(signed):
    ms, d0, enc = signed
    d = json.loads(json.dumps(d0))
    K = d["evidence"]["kernel_csr"]
    extra = ms.nnz + ms.S * ms.A + 1
    K["numer"] = ["1"] * extra
    K["indices"] = [0] * extra
    rep = verify_report(ms, _reseal(_encode(d, enc)))
    assert not rep.ok and "at most" in rep.failures[-1] and "refused before any arithmetic" in rep.failures[-1]
    d = json.loads(json.dumps(d0))
    d["evidence"]["kernel_csr"]["indptr"][1] = 10**6
    rep = verify_report(ms, _reseal(_encode(d, enc)))
    assert not rep.ok and "indptr" in rep.failures[-1]
    with pytest.raises(ValueError, match="kernel_csr.indptr"):
        Certificate.from_json(_reseal(_encode(d, enc)))
    d = json.loads(json.dumps(d0))
    d["evidence"]["kernel_csr"]["denom"][0] = "9" * 10**6
    rep = verify_report(ms, _reseal(_encode(d, enc)))
    assert not rep.ok and "digits" in " ".join(rep.failures)
    with pytest.raises(ValueError, match="digits"):
        Certificate.from_json(_reseal(_encode(d, enc)))


@pytest.mark.parametrize("numer, what", [
    (lambda t: t[t.index(" "):], "single spaces"),  # the first number emptied: same count, an empty piece
    (lambda t: t.replace(" ", "  ", 1), "numerators"),  # a double space: one piece too many
    (lambda t: t + " ", "numerators"),  # a trailing separator
    (lambda t: t.rsplit(" ", 1)[0], "numerators"),  # one number fewer than indices
    (lambda t: "1,2" + t[t.index(" "):], "single spaces"),  # another separator
    (lambda t: "+" + t, "single spaces"),  # int() would accept a sign '+'
    (lambda t: "1_0" + t[t.index(" "):], "single spaces"),  # and underscores
    (lambda t: "\u0663" + t[t.index(" "):], "single spaces"),  # and non-ASCII digits
    (lambda t: "1-2" + t[t.index(" "):], "single spaces"),
    (lambda t: "1\t2" + t[t.index(" "):], "single spaces"),
    (lambda t: ["1"] * (t.count(" ") + 1), "must be lists"),  # a list under encoding "joined"
])
def test_tamper_joined_text(signed_lists, numer, what):
    ms, d0 = signed_lists
    d = _encode(d0, "joined")
    K = d["evidence"]["kernel_csr"]
    K["numer"] = numer(K["numer"])
    text = _reseal(d)
    rep = verify_report(ms, text)
    if "\\" in text:  # a tab or a non-ASCII digit is escaped in JSON: refused before parsing, by the counts' gate
        what = "backslash escapes"
    assert not rep.ok and what in rep.failures[-1] and "malformed certificate" in rep.failures[-1], rep.failures
    with pytest.raises(ValueError, match="kernel_csr"):  # the parser's own check, without the gate
        Certificate.from_json(_reseal(d))


def test_tamper_joined_count_refused_before_splitting(signed_lists):
    ms, d0 = signed_lists
    d = _encode(d0, "joined")
    extra = ms.nnz + ms.S * ms.A + 1
    d["evidence"]["kernel_csr"]["numer"] = " ".join(["1"] * extra)
    rep = verify_report(ms, _reseal(d))
    assert not rep.ok and "refused before any arithmetic" in rep.failures[-1], rep.failures
    for bad in ("joined-v2", None, 2):
        d = _encode(d0, "joined")
        d["evidence"]["kernel_csr"]["encoding"] = bad
        rep = verify_report(ms, _reseal(d))
        assert not rep.ok and "encoding" in rep.failures[-1], (bad, rep.failures)
        with pytest.raises(ValueError, match="encoding"):
            Certificate.from_json(_reseal(d))


def test_old_format_certificate_still_verifies():
    """A certificate in the first sparse layout (kernel numerators as lists; tests/data) verifies, and a
    certificate now written for the same model is the same proof with the kernel re-encoded. (The data file
    was re-made in that layout when p0 came to be divided by its exact sum: this model's uniform p0 over 10
    states sums to 1 - 2**-53, docs/certificates.md.)

    The exact parts (kernel rows, verdict, threshold, multiplier, model and policy digests) must be equal.
    The float evidence (the values ``u``, ``w`` of a float solve) and the bounds derived from it depend on
    the linear-algebra library's rounding (a fresh environment's scipy gave bounds 1.8e-15 apart), so they
    must agree to 1e-12 relative, and the new certificate must verify on its own."""
    from pathlib import Path

    text = (Path(__file__).parent / "data" / "sparse_certificate_lists_v1.json").read_text()
    m, pi = _model(S=10, seed=5)
    ms = m.to_sparse()
    old = json.loads(text)
    assert "encoding" not in old["evidence"]["kernel_csr"] and isinstance(old["evidence"]["kernel_csr"]["numer"], list)
    rep = verify_report(ms, text, policy=pi)
    assert rep.ok and rep.proves_budget, rep.failures
    c_old = Certificate.from_json(text)
    new = json.loads(certify(ms, pi).to_json())
    assert _to_lists(new["evidence"]["kernel_csr"]) == old["evidence"]["kernel_csr"]
    for k in ("threshold", "verdict", "model_digest", "policy", "which"):
        assert new[k] == old[k], k
    assert new["evidence"]["lam"] == old["evidence"]["lam"]
    for k in ("lower", "upper"):
        a, b = Fraction(new[k]), Fraction(old[k])
        assert abs(a - b) <= Fraction(1, 10**12) * max(abs(a), abs(b)), (k, float(a), float(b))
    for k in ("u", "w"):
        a = np.array([float(Fraction(x)) for x in new["evidence"][k]])
        b = np.array([float(Fraction(x)) for x in old["evidence"][k]])
        assert np.allclose(a, b, rtol=1e-12, atol=0.0), (k, np.max(np.abs(a - b)))
    rep_new = verify_report(ms, json.dumps(new), policy=pi)
    assert rep_new.ok and rep_new.proves_budget == rep.proves_budget, rep_new.failures
    assert all(c_old.kernel_csr.row(r) == Certificate.from_json(json.dumps(new)).kernel_csr.row(r)
               for r in range(ms.S * ms.A))


# --------------------------------------------------------------------------- solve_cmdp on CSR rows
@pytest.mark.parametrize("seed,budget", [(0, 2.0), (1, 5.0), (3, 0.1)])
def test_solve_cmdp_sparse_matches_dense(seed, budget):
    from rcmdp_lp import solve_cmdp

    m, _ = _model(S=12, seed=seed, budget=budget)
    a, b = solve_cmdp(m, method="lp"), solve_cmdp(m.to_sparse(), method="lp")
    assert a.status == b.status, (a.status, b.status)
    assert b.method == "occupancy-lp/highs-sparse"
    c = solve_cmdp(m.to_sparse())  # the default route (the Lagrangian dual by policy iteration) on CSR rows
    assert c.status == a.status and c.method == "lagrangian-pi", (c.status, c.method)
    if a.status == "optimal":
        assert c.ok() and abs(c.value - a.value) <= 1e-8 * a.cost_scale, (c.value, a.value)
    if a.status == "optimal":
        scale = a.cost_scale
        assert abs(a.value - b.value) <= 1e-8 * scale and abs(a.policy_value - b.policy_value) <= 1e-8 * scale
        assert b.ok() and b.lower <= b.policy_value + 1e-9 * scale
    else:
        assert abs(a.min_constraint - b.min_constraint) <= 1e-8 * a.constraint_scale


def test_flow_matrix_csr_equals_the_dense_flow_matrix():
    from rcmdp_lp._reference import _flow_matrix
    from rcmdp_lp._sparse_cmdp import flow_matrix_csr

    m, _ = _model(S=9, A=2, seed=4)
    M = flow_matrix_csr(m.rows_csr(), m.S, m.A, m.gamma)
    assert sparse.issparse(M) and M.nnz <= m.nnz + m.S * m.A
    assert np.array_equal(M.toarray(), _flow_matrix(m).toarray())


# --------------------------------------------------------------------------- the verifier's lcm guard
def test_lcm_guard_bounds_the_lcm_not_the_sum_of_sizes():
    """Denominators that share one big factor (as an exact solve's values do) pass although their sizes sum
    past the limit; pairwise unrelated ones of the same sizes are refused, before an lcm past the limit."""
    from rcmdp_lp import _verify as V

    rng = np.random.default_rng(3)
    D0 = int.from_bytes(rng.bytes(45), "little") | 1  # a ~360-bit "determinant"
    shared = [D0 * k for k in range(1, 201)]  # 200 distinct small multiples of one number
    unrelated = [int.from_bytes(rng.bytes(45), "little") | 1 for _ in range(200)]
    old = V._DIGITS[0]
    try:
        V._DIGITS[0] = 14_090  # a limit of about 47,000 bits (S = 200 at a tenth of the scale)
        limit = int(V._DIGITS[0] * 3.33) + 64
        assert sum(q.bit_length() for q in shared) > limit  # the former guard refused this
        V._lcm_guard(shared, "`evidence.u`")  # sizes sum to 72,000 bits, the lcm has about 650: accepted
        with pytest.raises(V._TooLarge, match="common multiple needs more than"):
            V._lcm_guard(unrelated, "`evidence.u`")
        V._lcm_guard(unrelated[:100], "`evidence.u`")  # 36,000 bits: within the limit
    finally:
        V._DIGITS[0] = old


@pytest.mark.slow
def test_exact_route_certificate_at_200_states_verifies():
    """A genuine exact-route certificate at S = 200 (denominators summing past the lcm guard's old estimate)
    verifies; the same certificate with its values' denominators made pairwise unrelated is refused."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))
    from bench_sparse_cert import random_policy, random_sparse_model

    m = random_sparse_model(200, budget=0.0)
    pi = random_policy(200, m.A)
    c0 = certify(m, pi, which="cost")
    c = certify(m, pi, which="cost", threshold=(c0.lower + c0.upper) / 2)
    assert c.method.startswith("exact-pi")
    rep = verify_report(m, c)
    assert rep.ok, rep.failures
    d = json.loads(c.to_json())
    rng = np.random.default_rng(0)
    d["evidence"]["u"] = [f"1/{int.from_bytes(rng.bytes(1500), 'little') | 1}" for _ in range(200)]  # 3,600 digits each
    rep = verify_report(m, _reseal(d))
    assert not rep.ok and "common multiple" in " ".join(rep.failures), rep.failures


# --------------------------------------------------------------------------- the attacker's review (sparse verify)
def _genuine(S=12, seed=0):
    m, pi = _model(S=S, seed=seed)
    ms = m.to_sparse()
    c = certify(ms, pi)
    assert verify(ms, c)
    return ms, json.loads(c.to_json())


def test_a_huge_denominator_above_the_exact_routes_size_is_refused_before_arithmetic(monkeypatch):
    """Regression: one value of ``u`` with a denominator just inside the digit limit, which grows with S for
    the exact route, put all of ``u`` over it: 31 s at S = 300, gigabytes at S = 1000. A sparse model above
    EXACT_PI_MAX_STATES has float-route certificates only, whose numbers do not grow with S: the limit is
    then the float route's (about 6,000 digits), and the genuine certificate still verifies."""
    from rcmdp_lp._limits import model_bits, rational_digit_limit
    from rcmdp_lp._verify import _digit_limit

    ms, d = _genuine()
    full = rational_digit_limit(ms.S, ms.A, model_bits(ms))
    monkeypatch.setattr(_sparse_cert, "EXACT_PI_MAX_STATES", ms.S - 1)  # this model is now "above" it
    small = _digit_limit(ms)
    assert small == rational_digit_limit(0, ms.A, model_bits(ms)) and 2000 < small < full / 2, (small, full)
    assert verify_report(ms, _reseal(d)).ok
    d["evidence"]["u"][0] = "1/" + "7" * (small + 10)  # inside the S-proportional limit, outside this one
    rep = verify_report(ms, _reseal(d))
    assert not rep.ok and f"needs at most {small:,} (refused before any arithmetic)" in rep.failures[0], rep.failures


def test_a_huge_denominator_within_the_limit_costs_no_big_by_big_products():
    """Regression: the upper side's comparison multiplied two numbers of the size of ``u``'s common
    denominator per state (7.2 s here, on this model at S = 150 with a denominator of 100,000 digits); the
    denominator that both sides share is now cancelled, so every product is a big number times a small one
    and the same tampering is refused by the mathematics in 1.4 s (linear in the denominator's size, as for a
    genuine exact-route certificate of that size)."""
    import time

    from rcmdp_lp._limits import model_bits, rational_digit_limit

    ms, d = _genuine(S=150, seed=1)
    d["evidence"]["u"][0] = "1/" + "7" * (rational_digit_limit(ms.S, ms.A, model_bits(ms)) - 5)  # just inside
    t = time.perf_counter()
    rep = verify_report(ms, _reseal(d))
    took = time.perf_counter() - t
    assert not rep.ok and "T^pi u <= u fails" in rep.failures[0], rep.failures
    assert took < 5.0, took  # 1.4 s now, 7.2 s before (quiet machine)


@pytest.mark.parametrize("field, value", [("kernel", [[["1/1"]]]), ("lam", [["-1/1"]]), ("witness", -7),
                                          ("per_kernel_u", [["x"]]), ("kernel_sha256", "0" * 64)])
def test_evidence_that_nothing_reads_is_refused(field, value):
    """Regression: a sparse certificate carrying a dense ``kernel`` outside the simplex, a negative ``lam`` or
    a scenario set's ``witness`` passed (nothing read them), and 25 MB of junk strings there cost 840 MB in
    the CLI. Fields the model's set does not read must be null or absent."""
    ms, d = _genuine()
    d["evidence"][field] = value
    rep = verify_report(ms, _reseal(d))
    assert not rep.ok and f"`evidence` field(s) ['{field}'] must be null or absent" in rep.failures[0], rep.failures
    m, pi = _model(S=6)  # dense L1: lam is unread there too
    dd = json.loads(certify(m, pi).to_json())
    dd["evidence"]["lam"] = [["0/1"] * m.A] * m.S
    assert "['lam'] must be null or absent" in verify_report(m, _reseal(dd)).failures[0]


@pytest.mark.parametrize("value", ["many", -5, True, 1.0])
def test_iterations_must_be_a_non_negative_integer(value):
    """Regression: ``iterations = "many"`` verified (``from_json`` refused it, ``verify`` did not read it)."""
    ms, d = _genuine()
    d["iterations"] = value
    rep = verify_report(ms, _reseal(d))
    assert not rep.ok and "`iterations` must be a non-negative integer" in rep.failures[0], rep.failures


@pytest.mark.parametrize("text", ["+1/2", " 1/2", "1/2 ", "1_0/2", "1/+2", "0x1/2", "1/2/3", "-/2"])
def test_rationals_follow_the_documented_grammar(text):
    """Regression: ``int()`` also parsed ``+N/D``, padded and underscored numbers; docs/file_formats.md
    says ``p/q`` of decimal integers (an optional leading ``-``)."""
    ms, d = _genuine()
    d["evidence"]["w"][0] = text
    rep = verify_report(ms, _reseal(d))
    assert not rep.ok and "`evidence.w` has a malformed rational" in rep.failures[0], rep.failures


def test_out_of_range_fields_are_named_and_exact_mismatches_say_by_how_much():
    """Regression: ``indptr`` holding 2**70 and a policy entry ``0x1.0p+1024`` gave bare OverflowErrors; a
    ``u`` lowered by 1/q reported the same float twice."""
    ms, d = _genuine()
    bad = json.loads(json.dumps(d))
    bad["evidence"]["kernel_csr"]["indptr"][3] = 2 ** 70
    assert "`evidence.kernel_csr.indptr` must lie in" in verify_report(ms, _reseal(bad)).failures[0]
    bad = json.loads(json.dumps(d))
    bad["policy"][0][0] = "0x1.0p+1024"
    assert "`policy` entries must be finite float.hex strings" in verify_report(ms, _reseal(bad)).failures[0]
    bad = json.loads(json.dumps(d))
    up = Fraction(bad["upper"]) - Fraction(1, 10 ** 400)
    bad["upper"] = f"{up.numerator}/{up.denominator}"
    msg = next(f for f in verify_report(ms, _reseal(bad)).failures if "stored upper" in f)
    assert msg.endswith("(by -about 2^-1329)"), msg


def test_out_of_memory_is_no_verdict(monkeypatch, tmp_path, capsys):
    """Regression: a MemoryError inside the checks was reported as "certificate INVALID" (exit 1); it is no
    verdict: it propagates from verify_report, and the CLI exits 3 with one line."""
    from rcmdp_lp import _verify, cli, save_model

    ms, d = _genuine()

    def boom(*a, **k):
        raise MemoryError

    monkeypatch.setattr(_verify, "_sparse_sides", boom)
    with pytest.raises(MemoryError):
        verify_report(ms, _reseal(d))
    mf, cf = save_model(ms, tmp_path / "m.json"), tmp_path / "c.json"
    cf.write_text(_reseal(d))
    assert cli.main(["verify", str(mf), str(cf)]) == 3
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("rcmdp: error:"), err


def test_a_sparse_certificate_is_counted_against_its_own_kernel_size():
    """Regression: the pre-parse count allowed a dense kernel's ``2 S^2 A`` strings for a sparse model too, so
    4 million junk strings in an unread field (25 MB) were parsed (549 MB through the API, 840 MB through the
    CLI) before anything looked at them. A sparse model's witness has at most ``nnz(P) + S A`` entries."""
    from rcmdp_lp._limits import certificate_count_error, kernel_entries_of

    ms, d = _genuine(S=40)
    assert kernel_entries_of(ms) == ms.nnz + ms.S * ms.A and kernel_entries_of(ms.to_dense()) == ms.S ** 2 * ms.A
    n = 2 * ms.S * ms.S * ms.A  # within the dense bound, far above the sparse one
    d["evidence"]["kernel"] = ["ab"] * n
    text = _reseal(d)
    rows = ms.ambiguity.verify_value_rows()
    assert certificate_count_error(text, ms.S, ms.A, rows) is None  # the dense count lets it through
    why = certificate_count_error(text, ms.S, ms.A, rows, kernel_entries=kernel_entries_of(ms))
    assert why is not None and "JSON strings, more than the" in why, why
    rep = verify_report(ms, text)
    assert not rep.ok and rep.failures[0] == f"malformed certificate: {why}", rep.failures
    assert verify(ms, _reseal(_genuine(S=40)[1]))  # the genuine one passes the count


def test_a_new_set_with_exact_sparse_rows_is_one_file_and_one_registration():
    """Regression (extensibility review): the verifier checked sparse certificates for a fixed list of kinds
    with L1 code (``SPARSE_KINDS``), so a new set declaring exact sparse rows got certificates built that
    ``verify`` called malformed; and the builder's float values used the L1 adversary whatever the set. Now
    the set owns both sides: a registered set with ``exact_csr`` and its three hooks certifies and verifies
    sparse models, a tampered witness is refuted, and a set declaring ``exact_csr`` without its verifier hooks
    is refused at registration."""
    from dataclasses import dataclass
    from typing import ClassVar

    from rcmdp_lp.sets import AmbiguitySet, register, unregister
    from rcmdp_lp.sets import L1Ball as _L1

    @dataclass(frozen=True, eq=False)
    class MyL1(_L1):  # a new kind; everything inherited from the L1 ball (one file plus a register line)
        kind: ClassVar[str] = "test_my_l1"

    register(MyL1)
    try:
        m, pi = _model(S=6)
        ms = m.replace(ambiguity=MyL1(0.2)).to_sparse()
        cert = certify(ms, pi)
        ref = certify(m.replace(ambiguity=L1Ball(0.2)).to_sparse(), pi)
        assert cert.verdict == ref.verdict and cert.lower == ref.lower and cert.upper == ref.upper
        assert verify(ms, cert), cert
        # the set's verifier hooks decide: values u below T^pi u, a witness row outside the set (resealed)
        d = json.loads(cert.to_json())
        d["evidence"]["u"] = [str(Fraction(x) / 2) for x in d["evidence"]["u"]]
        rep = verify_report(ms, _reseal(d))
        assert not rep.ok and any("T^pi u <= u fails" in f for f in rep.failures), rep.failures
        d = json.loads(cert.to_json())
        K = d["evidence"]["kernel_csr"]
        lists = {k: K[k].split() if isinstance(K[k], str) else list(K[k]) for k in ("indptr", "numer", "denom")}
        k0, k1 = int(lists["indptr"][0]), int(lists["indptr"][1])
        assert k1 - k0 >= 2, lists["indptr"][:2]
        lists["numer"][k0:k1] = [lists["denom"][0]] + ["0"] * (k1 - k0 - 1)  # row 0: all its mass on one state
        K["numer"] = " ".join(lists["numer"]) if isinstance(K["numer"], str) else lists["numer"]
        rep = verify_report(ms, _reseal(d))
        assert not rep.ok and any("outside their test_my_l1 ball" in f for f in rep.failures), rep.failures
    finally:
        unregister("test_my_l1")

    @dataclass(frozen=True, eq=False)
    class Half(_L1):  # declares exact sparse rows, has the builder's side, not the verifier's
        kind: ClassVar[str] = "test_half"
        verify_row_values_csr = AmbiguitySet.verify_row_values_csr

    with pytest.raises(ValueError, match=r"exact_csr.* does not implement verify_row_values_csr"):
        register(Half)
