"""Verification you can deploy on (issue 9, sections 1-5).

Each test is a defect found by the review, rebuilt on our own instances:
certificates speak of the executed (normalised) policy; ``rcmdp verify``
exits 0 only when the budget d0 is proven; hostile files are refused
quickly and with one line; npz references stay inside the model's folder.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import zipfile
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

import rcmdp_lp as r
from rcmdp_lp import cli
from rcmdp_lp._certify import seal_of
from rcmdp_lp._io import example_paths
from rcmdp_lp._validation import exact_simplex_rows

EX_MODEL, EX_SAFE = example_paths()
EX_RISKY = EX_MODEL.with_name("machine_policy_risky.json")


def _run(capsys, argv):
    rc = cli.main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _one_line_error(rc, err, *needles):
    assert rc == 2, (rc, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rcmdp: error: ") and "Traceback" not in err, err
    for n in needles:
        assert n in lines[0], (n, lines[0])


@pytest.fixture(scope="module")
def machine():
    m = r.load_model(EX_MODEL)
    return m, r.load_policy(EX_SAFE), r.load_policy(EX_RISKY)


@pytest.fixture(scope="module")
def boundary(machine):
    """A mixture of the safe and risky policies just past the budget: uhat - d0 ~ +1e-10 (normalised)."""
    m, safe, risky = machine

    def excess(t):
        return r.robust_evaluate(m, (1 - t) * safe + t * risky, which="constraint").value - m.budget

    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if excess(mid) <= 0 else (lo, mid)
    slope = (excess(min(hi + 1e-3, 1.0)) - excess(hi)) / 1e-3
    t = hi + 1.6e-10 / slope
    return (1 - t) * safe + t * risky


# ---------------------------------------------------------------------------
# 1. certificates are about the policy that runs
# ---------------------------------------------------------------------------
def test_scaled_rows_get_the_verdict_of_the_normalised_policy(machine, boundary):
    m, _, _ = machine
    pi = boundary
    scaled = pi * (1 - 0.9e-9)  # load_policy/certify accept these rows (within 1e-9)
    c_norm, c_scaled = r.certify(m, pi), r.certify(m, scaled)
    assert c_norm.verdict == "violates", (float(c_norm.lower) - m.budget)
    assert float(c_norm.lower) - m.budget > 1e-11  # the defect needed a violation this small to show
    assert c_scaled.verdict == c_norm.verdict == "violates"
    # both certify the same executed policy, rows summing to exactly 1
    assert np.array_equal(c_norm.policy, c_scaled.policy)
    assert all(sum(Fraction(x) for x in row) == 1 for row in c_scaled.policy)
    assert r.verify(m, c_scaled) and r.verify(m, c_scaled, policy=scaled) and r.verify(m, c_norm, policy=pi)


def test_exact_simplex_rows_are_idempotent_and_close():
    rng = np.random.default_rng(3)
    pi = rng.dirichlet(np.ones(7), size=200) * (1 + rng.uniform(-9e-10, 9e-10, size=(200, 1)))
    canon = exact_simplex_rows(pi)
    assert all(sum(Fraction(x) for x in row) == 1 for row in canon)
    assert np.array_equal(exact_simplex_rows(canon), canon)
    assert np.abs(canon - pi / pi.sum(axis=1, keepdims=True)).max() <= 7 * 2.0**-53
    # the verifier's own re-check of the canonical form, (A + 2) 2^-53, holds on rows far from uniform too
    for alpha in (1e-3, 0.05, 1.0):
        for A in (2, 7, 40):
            rows = rng.dirichlet(np.full(A, alpha), size=300)
            rows[:7, 1:] = 0.0
            rows[:7, 0] = 1.0
            near = np.abs(exact_simplex_rows(rows) - rows / rows.sum(axis=1, keepdims=True))
            assert near.max() <= (A + 2) * 2.0**-53, (alpha, A, near.max())


def test_verify_rechecks_the_shared_canonical_form(machine, monkeypatch):
    """The canonical exact-simplex form is a definition the verifier shares with the builder; the verifier
    re-checks it on its own terms (every entry within (A + 2) 2^-53 of the given normalised row), so a
    canonicalisation that moved mass (here 1e-9 from the first to the second action) fails the gate even
    when builder and verifier agree on it (docs review)."""
    import rcmdp_lp._verify as V

    m, safe, _ = machine
    c = r.certify(m, safe)
    assert r.verify_report(m, c, policy=safe).ok  # the genuine canonical form passes the re-check
    real = V.exact_simplex_rows

    def moved(pi):
        out = real(pi).copy()
        out[:, 0] -= 1e-9
        out[:, 1] += 1e-9
        return out

    monkeypatch.setattr(V, "exact_simplex_rows", moved)
    rep = r.verify_report(m, c, policy=safe)
    assert not rep.ok and any(f.startswith("policy canonicalisation: the exact-simplex form of the given policy "
                                           "is not within (A + 2) 2^-53") for f in rep.failures), rep.failures


def test_resealed_certificate_with_scaled_rows_fails_verify(machine):
    m, safe, _ = machine
    c = r.certify(m, safe)
    d = json.loads(c.to_json())
    d["policy"] = [[(float.fromhex(x) * (1 - 0.9e-9)).hex() for x in row] for row in d["policy"]]
    d["seal"] = seal_of({k: v for k, v in d.items() if k != "seal"})
    rep = r.verify_report(m, json.dumps(d))
    assert not rep.ok and any("do not sum to exactly 1" in f for f in rep.failures), rep.failures
    assert not rep.proves_budget


def test_api_threshold_forms(machine):
    m, safe, _ = machine
    for t in ("1/3", "0.5", Fraction(1, 2), 0.5, 2):
        c = r.certify(m, safe, threshold=t)
        assert c.threshold == r._validation.as_fraction(t, "t") and c.threshold_source == "given"
    assert r.certify(m, safe, threshold="1/3").threshold == Fraction(1, 3)
    for bad, msg in ((True, "must be a number"), ("1/0", "decimal number or p/q"), ("x", "decimal number or p/q"),
                     (float("nan"), "must be finite"), ("1" * 20000, "at most 10000 characters")):
        with pytest.raises(ValueError, match=msg):
            r.certify(m, safe, threshold=bad)


# ---------------------------------------------------------------------------
# 2. verify is a deploy gate
# ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def certs(machine, tmp_path_factory):
    m, safe, risky = machine
    d = tmp_path_factory.mktemp("gate")
    out = {}
    for name, cert in {
        "meets": r.certify(m, safe),
        "violates": r.certify(m, risky),
        "given": r.certify(m, safe, threshold="0.9"),
        "given_d0": r.certify(m, safe, threshold=Fraction(m.budget)),
        "cost": r.certify(m, safe, which="cost"),
    }.items():
        p = d / f"{name}.json"
        p.write_text(cert.to_json())
        out[name] = (cert, p)
    bad = json.loads(out["meets"][0].to_json())
    bad["upper"] = "0/1"
    p = d / "tampered.json"
    p.write_text(json.dumps(bad))
    out["tampered"] = (None, p)
    return out


def test_report_separates_valid_from_proves_budget(machine, certs):
    m, safe, _ = machine
    expect = {"meets": (True, True), "violates": (True, False), "given": (True, False), "given_d0": (True, True),
              "cost": (True, False), "tampered": (False, False)}
    for name, (valid, proves) in expect.items():
        rep = r.verify_report(m, certs[name][1].read_text())
        assert (rep.valid, rep.ok, rep.proves_budget) == (valid, valid, proves), (name, rep.statement, rep.failures)
    rep = r.verify_report(m, certs["meets"][0])
    assert rep.d0 == "1/1" and rep.which == "constraint" and rep.threshold_source == "budget"
    assert rep.policy_sha256 == r.policy_sha256(certs["meets"][0].policy) == r.policy_sha256(exact_simplex_rows(safe))
    assert "the model's budget" in rep.statement
    assert "VIOLATED" in r.verify_report(m, certs["violates"][0]).statement
    assert "not the model's budget" in r.verify_report(m, certs["given"][0]).statement
    assert "says nothing about the budget" in r.verify_report(m, certs["cost"][0]).statement


def test_cli_exit_codes_mean_one_thing(capsys, certs):
    codes = {"meets": 0, "given_d0": 0, "violates": 1, "given": 1, "cost": 1, "tampered": 1}
    for name, code in codes.items():
        rc, out, err = _run(capsys, ["verify", EX_MODEL, certs[name][1]])
        assert rc == code and err == "", (name, rc, out, err)
        first = out.splitlines()[0]
        assert first.startswith("PASS" if code == 0 else "FAIL"), (name, first)
    rc, out, _ = _run(capsys, ["verify", EX_MODEL, certs["violates"][1]])
    assert "VIOLATED" in out and len(out.strip().splitlines()) == 1
    rc, out, _ = _run(capsys, ["verify", EX_MODEL, certs["meets"][1], "--policy", EX_RISKY])
    assert rc == 1 and "policy mismatch" in out


def test_cli_json_fields(capsys, certs):
    rc, out, _ = _run(capsys, ["verify", EX_MODEL, certs["given"][1], "--json"])
    got = json.loads(out)
    need = {"valid", "proves_budget", "verdict", "which", "threshold", "threshold_source", "d0", "model_digest",
            "policy_sha256"}
    assert need <= set(got), need - set(got)
    assert rc == 1 and got["valid"] is True and got["proves_budget"] is False and got["threshold"] == "9/10"
    assert got["model_digest"] == r.load_model(EX_MODEL).digest() and len(got["policy_sha256"]) == 64


def test_broken_pipe_keeps_the_exit_code(certs):
    rfd, wfd = os.pipe()
    os.close(rfd)  # the reader is gone before the first write: every write raises EPIPE
    try:
        p = subprocess.run([sys.executable, "-m", "rcmdp_lp", "verify", str(EX_MODEL), str(certs["meets"][1])],
                           stdout=wfd, stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(wfd)
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr


# ---------------------------------------------------------------------------
# 3. bounded time and memory on hostile files
# ---------------------------------------------------------------------------
def test_huge_threshold_refused_fast(machine, certs, tmp_path, capsys):
    m, _, _ = machine
    d = json.loads(certs["meets"][1].read_text())
    d["threshold"] = "1" * 5_000_000 + "/3"
    d["threshold_source"] = "given"
    d["seal"] = seal_of({k: v for k, v in d.items() if k != "seal"})
    p = tmp_path / "huge.json"
    p.write_text(json.dumps(d))
    assert p.stat().st_size > 5_000_000
    t0 = time.perf_counter()
    rc, out, err = _run(capsys, ["verify", EX_MODEL, p])
    assert time.perf_counter() - t0 < 10 and rc == 1 and "refused before any arithmetic" in out, (rc, out, err)
    rc, out, err = _run(capsys, ["verify", EX_MODEL, p, "--max-bytes", "1000000"])
    _one_line_error(rc, err, str(p), "limit of 1,000,000")


def test_from_json_bounds_numbers_before_parsing(certs):
    from rcmdp_lp import Certificate

    d = json.loads(certs["meets"][1].read_text())
    d["evidence"]["w"][0] = "7" * 2_000_000 + "/3"
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=r"`evidence.w` has a number with 2,000,000 digits"):
        Certificate.from_json(json.dumps(d))
    with pytest.raises(ValueError, match="more than the limit of 100"):
        Certificate.from_json(certs["meets"][1].read_text(), max_bytes=100)
    assert time.perf_counter() - t0 < 5
    assert Certificate.from_json(certs["meets"][1].read_text()).verdict == "meets"


def test_distinct_large_denominators_refused_fast(machine, certs):
    m, _, _ = machine
    d = json.loads(certs["meets"][1].read_text())
    rng = np.random.default_rng(0)
    big = [int.from_bytes(rng.bytes(1500), "big") | 1 for _ in range(m.S)]  # 3600 digits each, all distinct
    d["evidence"]["u"] = [f"{q}/{q}" for q in big]
    d["evidence"]["kernel"][0][0] = [f"1/{q}" for q in big[: m.S]]
    d["seal"] = seal_of({k: v for k, v in d.items() if k != "seal"})
    t0 = time.perf_counter()
    rep = r.verify_report(m, json.dumps(d))
    assert time.perf_counter() - t0 < 10 and not rep.ok


def _npz_model(tmp_path, members: dict[str, bytes] | None = None, name="m.npz", ref=None):
    m = r.load_model(EX_MODEL)
    p = r.save_model(m, tmp_path / "m.json", npz=True)
    doc = json.loads(p.read_text())
    if members is not None:
        with zipfile.ZipFile(tmp_path / name, "w", zipfile.ZIP_DEFLATED) as z:
            for k, data in members.items():
                z.writestr(k + ".npy", data)
        doc["transitions"] = {"npz": ref or name, "key": "transitions"}
        doc.pop("digest")
    elif ref is not None:
        doc["transitions"] = {"npz": ref, "key": "transitions"}
        doc.pop("digest")
    p.write_text(json.dumps(doc))
    return p


def _npy_header(shape, dtype="<f8") -> bytes:
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False, "shape": shape})
    return buf.getvalue()


def test_npz_header_checked_before_decompressing(tmp_path):
    # declares 10^12 entries: refused from the header, nothing is inflated
    p = _npz_model(tmp_path, {"transitions": _npy_header((10**4, 10**4, 10**4)) + b"\0" * 64})
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=r"header declares shape \(10000, 10000, 10000\)"):
        r.load_model(p)
    # a legal shape whose member inflates far beyond it (a zip bomb): refused from the zip directory
    p = _npz_model(tmp_path, {"transitions": _npy_header((5, 2, 5)) + b"\0" * (20 * 2**20)}, name="bomb.npz")
    with pytest.raises(ValueError, match="inflates to"):
        r.load_model(p)
    assert time.perf_counter() - t0 < 5
    # a plain .npy referenced as npz: a clear error, not a traceback
    np.save(tmp_path / "plain.npy", np.zeros(3))
    p = _npz_model(tmp_path, ref="plain.npy")
    with pytest.raises(ValueError, match="not a readable .npz archive"):
        r.load_model(p)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_fifo_refused_not_blocking(tmp_path):
    os.mkfifo(tmp_path / "f.npz")
    os.mkfifo(tmp_path / "f.json")
    p = _npz_model(tmp_path, ref="f.npz")
    code = ("import rcmdp_lp as r, sys\n"
            "for f in sys.argv[1:]:\n"
            "    try: r.load_model(f)\n"
            "    except ValueError as e: print(e)\n")
    out = subprocess.run([sys.executable, "-c", code, str(p), str(tmp_path / "f.json")], capture_output=True,
                         text=True, timeout=60)
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 2 and all("not a regular file (it is a FIFO)" in ln for ln in lines), out


# ---------------------------------------------------------------------------
# 4. a model file reads only its own folder
# ---------------------------------------------------------------------------
def test_npz_references_stay_in_the_folder(tmp_path):
    outside = tmp_path / "outside"
    inside = tmp_path / "inside"
    outside.mkdir()
    inside.mkdir()
    m = r.load_model(EX_MODEL)
    r.save_model(m, outside / "o.json", npz=True)
    real = next(outside.glob("*.npz"))
    (inside / "link.npz").symlink_to(real)
    msgs = []
    for ref in (str(real), f"../outside/{real.name}", "../outside/missing.npz", "/etc/passwd", "link.npz",
                "sub/../../outside/x.npz", ""):
        p = _npz_model(inside, ref=ref)
        with pytest.raises(ValueError, match="must be a relative path to a file inside the model file's folder") as e:
            r.load_model(p)
        msgs.append(str(e.value).replace(repr(ref[:80]), "REF"))
    assert len(set(msgs)) == 1, msgs  # the same words whether the outside file exists or not: no oracle
    assert msgs[0].endswith(f"inside the model file's folder ({inside.resolve()})"), msgs[0]  # named, not "."
    p = _npz_model(inside, ref="missing.npz")  # inside and missing: an ordinary missing file
    with pytest.raises(FileNotFoundError):
        r.load_model(p)


# ---------------------------------------------------------------------------
# 5. strict input, one line per error
# ---------------------------------------------------------------------------
def _model_file(tmp_path, mutate, name="bad.json"):
    doc = json.loads(EX_MODEL.read_text())
    doc.pop("digest", None)
    mutate(doc)
    p = tmp_path / name
    p.write_text(json.dumps(doc) if not isinstance(doc, str) else doc)
    return p


BIG = int("1" + "0" * 400)
BAD_MODELS = [
    (lambda d: d["ambiguity"].update(suport_only=True), "unknown field(s) 'suport_only'"),
    (lambda d: d["ambiguity"].update(weights=[1.0]), "unknown field(s) 'weights' for kind 'l1'"),
    (lambda d: d.update(ambiguity={"kind": "weighted_l1", "radius": 0.1, "weights": [[1.0]]}),
     "`ambiguity.weights` must have shape (5, 2, 5)"),
    (lambda d: d["transitions"][0][0].__setitem__(0, "0.5"), "`transitions[0][0][0]` must be a number"),
    (lambda d: d["costs"][1].__setitem__(0, True), "`costs[1][0]` must be a number, got true"),
    (lambda d: d.update(gamma=BIG), "`gamma` is an integer too large for a float64 (401 digits)"),
    (lambda d: d["ambiguity"].update(radius=BIG), "`ambiguity.radius` is an integer too large"),
    (lambda d: d.update(budget=BIG), "`budget` is an integer too large"),
    (lambda d: d.update(costs=[[1e308, 0.0]] * 5), "`costs` are too large for float64 values"),
    (lambda d: d["ambiguity"].update(support_only="yes"), "`ambiguity.support_only` must be true or false"),
]


@pytest.mark.parametrize("mutate, needle", BAD_MODELS)
def test_bad_model_files_give_one_line(tmp_path, capsys, mutate, needle):
    p = _model_file(tmp_path, mutate)
    with pytest.raises(ValueError, match=None) as e:
        r.load_model(p)
    assert str(e.value).startswith(str(p)) and needle in str(e.value), str(e.value)
    rc, out, err = _run(capsys, ["evaluate", p, EX_SAFE])
    _one_line_error(rc, err, str(p), needle)


def test_huge_integers_and_encodings(tmp_path, capsys, certs):
    p = tmp_path / "s.json"
    p.write_text(EX_MODEL.read_text().replace('"S": 5', '"S": ' + "9" * 5001))
    rc, _, err = _run(capsys, ["evaluate", p, EX_SAFE])
    _one_line_error(rc, err, str(p), "malformed JSON")
    for name, data in (("cert.json", b"\xff\xfe{}"), ):
        q = tmp_path / name
        q.write_bytes(data)
        rc, _, err = _run(capsys, ["verify", EX_MODEL, q])
        _one_line_error(rc, err, str(q), "not a UTF-8 text file")
    q = tmp_path / "pol.csv"
    q.write_bytes(b"0.5,0.5\n\xe9,1\n")
    rc, _, err = _run(capsys, ["certify", EX_MODEL, q])
    _one_line_error(rc, err, str(q), "not a UTF-8 text file")
    q = tmp_path / "pol2.csv"
    q.write_text("\n".join(["0.5,0.5"] * 4 + ["1_0,0"]) + "\n")
    rc, _, err = _run(capsys, ["certify", EX_MODEL, q])
    _one_line_error(rc, err, str(q), "not a number")


def test_complex_and_string_arrays_in_the_api(machine):
    m, safe, _ = machine
    with pytest.raises(ValueError, match="`policy` must be real, got a complex array"):
        r.evaluate(m, safe.astype(complex))
    with pytest.raises(ValueError, match="`costs` must be a numeric array, got dtype <U"):
        m.replace(costs=m.costs.astype(str))


def test_out_onto_a_directory_names_the_destination(tmp_path, capsys):
    d = tmp_path / "adir"
    d.mkdir()
    rc, _, err = _run(capsys, ["certify", "--example", "--out", d])
    _one_line_error(rc, err, str(d), "--out: a folder, give a file name")  # refused before the certificate is computed
    assert ".tmp" not in err and list(d.iterdir()) == []


def test_stale_temp_files_are_removed_by_the_next_write(tmp_path):
    from rcmdp_lp._io import atomic_write_text

    target = tmp_path / "x.json"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)
    stale = tmp_path / f".x.json.{pid}.0123456789ab.tmp"
    stale.write_text("half")
    alive = tmp_path / f".x.json.{os.getpid()}.0123456789ab.tmp"
    alive.write_text("mine")
    other = tmp_path / f".y.json.{pid}.0123456789ab.tmp"
    other.write_text("another file's")
    atomic_write_text(target, "{}")
    assert target.read_text() == "{}" and not stale.exists() and alive.exists() and other.exists()


# ---------------------------------------------------------------------------
# fuzz: mutated files either load the same object or fail with a ValueError naming the file
# ---------------------------------------------------------------------------
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_VALUES = st.one_of(st.none(), st.booleans(), st.integers(-10, 10), st.integers(10**300, 10**310),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=5),
                    st.lists(st.floats(0, 1), max_size=3), st.dictionaries(st.text(max_size=3), st.integers(), max_size=2))


def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list) and node:
        for i in {0, len(node) - 1}:
            yield from _paths(node[i], prefix + (i,))


@st.composite
def mutated_files(draw):
    kind = draw(st.sampled_from(["model", "policy", "cert"]))
    base = {"model": json.loads(EX_MODEL.read_text()), "policy": json.loads(EX_SAFE.read_text()),
            "cert": json.loads(_FUZZ_CERT)}[kind]
    doc = json.loads(json.dumps(base))
    op = draw(st.sampled_from(["set", "delete", "add", "encoding", "truncate"]))
    paths = [p for p in _paths(doc) if p]
    path = draw(st.sampled_from(paths))
    if op in ("set", "delete", "add"):
        node = doc
        for k in path[:-1]:
            node = node[k]
        if op == "set":
            node[path[-1]] = draw(_VALUES)
        elif op == "delete" and isinstance(node, dict):
            del node[path[-1]]
        elif op == "delete":
            node.pop(path[-1])
        elif isinstance(node, dict):
            node[draw(st.text(min_size=1, max_size=6))] = draw(_VALUES)
        else:
            node.append(draw(_VALUES))
        data = json.dumps(doc).encode()
    elif op == "encoding":
        data = json.dumps(doc).encode("utf-16")
    else:
        raw = json.dumps(doc).encode()
        data = raw[: draw(st.integers(0, len(raw) - 1))]
    return kind, data, op, path


_FUZZ_CERT = ""


@pytest.fixture(scope="module", autouse=False)
def fuzz_cert(machine):
    global _FUZZ_CERT
    m, safe, _ = machine
    _FUZZ_CERT = r.certify(m, safe).to_json()
    return _FUZZ_CERT


def test_fuzzed_files(fuzz_cert, tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz")
    m0 = r.load_model(EX_MODEL)
    pi0 = r.load_policy(EX_SAFE)

    @settings(max_examples=150)
    @given(mutated_files())
    def check(case):
        kind, data, op, path = case
        p = d / ("f.json")
        p.write_bytes(data)
        try:
            if kind == "model":
                got = r.load_model(p)
                same = got.digest() == m0.digest()
                # a mutation that loads must be a change that keeps a valid model (description, a same value)
                assert same or "digest" not in json.loads(data), (op, path)
            elif kind == "policy":
                got = r.load_policy(p, m0)
                assert got.shape == pi0.shape
            else:
                rep = r.verify_report(m0, data.decode("utf-8", "replace"))
                if rep.ok:  # only an unchanged content can still verify (the seal covers every field)
                    assert json.loads(data) == json.loads(fuzz_cert), (op, path)
                return
        except ValueError as exc:
            assert str(p) in str(exc), (op, path, str(exc))
        except FileNotFoundError as exc:
            assert kind == "model" and "npz" in str(exc), (op, path, str(exc))

    check()


def test_fuzzed_files_through_the_cli(fuzz_cert, tmp_path_factory, capsys):
    d = tmp_path_factory.mktemp("fuzzcli")

    @settings(max_examples=60)
    @given(mutated_files())
    def check(case):
        kind, data, op, path = case
        p = d / "f.json"
        p.write_bytes(data)
        argv = {"model": ["evaluate", p, EX_SAFE], "policy": ["evaluate", EX_MODEL, p],
                "cert": ["verify", EX_MODEL, p]}[kind]
        rc = cli.main([str(a) for a in argv])
        cap = capsys.readouterr()
        assert "Traceback" not in cap.err and rc in (0, 1, 2), (op, path, rc, cap.err)
        if rc == 2:
            assert len(cap.err.strip().splitlines()) == 1 and cap.err.startswith("rcmdp: error: "), cap.err
        if kind != "cert":
            assert rc in (0, 2), (op, path, rc, cap.out)  # evaluate: loads (exit 0) or bad input (exit 2)

    check()


def test_verify_statement_rounds_its_bracket_outwards():
    """CLI review: verify printed its bracket rounded to nearest, so a value just above 9/16 read
    "proves uhat(p0) > 0.5625 ... (0.5625 <= uhat(p0) <= 0.5625)". Now, as certify does, the lower end is
    rounded down and the upper end up (12 digits, integer arithmetic at any size), and a threshold the way that
    keeps the sentence true. Independent route: Fraction comparisons of the printed decimals."""
    import random
    from decimal import Decimal

    from rcmdp_lp._verify import _dec_outward, _Q, _statement

    rng = random.Random(7)
    for _ in range(3000):
        p = rng.randint(-10 ** rng.randint(1, 60), 10 ** rng.randint(1, 60))
        q = rng.randint(1, 10 ** rng.randint(1, 60))
        x = Fraction(p, q)
        lo, hi = Fraction(Decimal(_dec_outward(_Q(p, q), False))), Fraction(Decimal(_dec_outward(_Q(p, q), True)))
        assert lo <= x <= hi and hi - lo <= abs(x) * Fraction(2, 10 ** 11), (p, q, lo, hi)
    t = _Q(9, 16)
    lower, upper = _Q(9 * 10 ** 15 + 1, 16 * 10 ** 15), _Q(9 * 10 ** 15 + 17, 16 * 10 ** 15)
    text = _statement(True, False, {"which": "constraint", "lower": lower, "upper": upper, "thr": t,
                                    "verdict": "violates"}, _Q(1, 1), 0)
    assert text == "proves uhat(p0) > 0.5625 = t, which is not the model's budget (0.5625 <= uhat(p0) <= " \
                   "0.562500000001)", text


def test_verify_statement_of_a_cost_certificate_with_a_threshold(machine, tmp_path):
    """CLI review: a cost certificate against a given t said only "proves the cost bracket"; it now says what it
    decides about t (and still that it proves nothing about d0: exit 1 at the gate)."""
    m, safe, _ = machine
    ev = r.robust_evaluate(m, safe, which="cost").value
    above = r.verify_report(m, r.certify(m, safe, which="cost", threshold=Fraction(ev) + 1))
    below = r.verify_report(m, r.certify(m, safe, which="cost", threshold=Fraction(ev) - 1))
    plain = r.verify_report(m, r.certify(m, safe, which="cost"))
    assert above.ok and below.ok and plain.ok and not (above.proves_budget or below.proves_budget)
    assert above.statement.startswith("proves vhat(p0) <= ") and "= t (" in above.statement, above.statement
    assert below.statement.startswith("proves vhat(p0) > ") and "= t (" in below.statement, below.statement
    assert plain.statement.startswith("proves the cost bracket"), plain.statement
