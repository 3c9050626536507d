"""PGResult.load reads untrusted files as the toolkit reads every file: bounded, strict, validated field by
field (docs/file_formats.md). Each hostile file here is the test's own; every refusal is a ValueError that
names the file."""

from __future__ import annotations

import io
import json
import os
import zipfile

import numpy as np
import pytest

from rcmdp_lp import L1Ball, RCMDP
from rcmdp_pg import PGResult, train


@pytest.fixture(scope="module")
def model() -> RCMDP:
    P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.1, 0.9]]])
    return RCMDP(transitions=P, costs=[[1.0, 2.0], [3.0, 0.5]], constraint_costs=[[0.0, 1.0], [1.0, 0.0]],
                 budget=6.0, gamma=0.9, initial=[1.0, 0.0], ambiguity=L1Ball(0.1))


@pytest.fixture(scope="module")
def results(model):
    lag = train(model, variant="robust-constrained", algorithm="lagrangian", iterations=5, rng=0)
    epi = train(model, variant="robust-constrained", algorithm="epigraph", rng=0)
    assert epi.certificate is not None  # the epigraph result carries its certificate
    return {"lagrangian": lag, "epigraph": epi}


def _doc(r: PGResult) -> dict:
    return json.loads(json.dumps(r.to_dict()))


@pytest.mark.parametrize("algo", ["lagrangian", "epigraph"])
@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_round_trip(tmp_path, results, algo, suffix):
    r = results[algo]
    r.save(tmp_path / f"r{suffix}")
    back = PGResult.load(tmp_path / f"r{suffix}")
    assert back.same_as(r) and back.algorithm == algo, back
    if r.certificate is not None:
        assert back.certificate.to_json() == r.certificate.to_json()


@pytest.mark.parametrize("edit, match", [
    (lambda d: d["policy"][0].__setitem__(0, float("nan")), r"`policy` must be a finite 2-d array"),
    (lambda d: d["policy"][0].__setitem__(0, -0.5), r"`policy` must hold non-negative rows summing to 1"),
    (lambda d: d["policy"][0].__setitem__(0, 0.75), r"`policy` must hold non-negative rows summing to 1"),
    (lambda d: d.__setitem__("theta", [[0.0]]), r"`theta` has shape \(1, 1\), `policy` \(2, 2\)"),
    (lambda d: d["history"]["vhat"].append(1.0), r"`history.vhat` must have shape"),
    (lambda d: d["history"].pop("vhat"), r"`history` must have the fields"),
    (lambda d: d.__setitem__("status", "certified"), r"`status` must be one of"),
    (lambda d: d.__setitem__("variant", "magic"), r"`variant` must be one of"),
    (lambda d: d.__setitem__("iterations", -1), r"`iterations` must be a non-negative integer"),
    (lambda d: d.__setitem__("iterations", True), r"`iterations` must be a non-negative integer"),
    (lambda d: d.__setitem__("lam", -1.0), r"`lam` must be a finite non-negative number"),
    (lambda d: d.__setitem__("seed", "7"), r"`seed` must be an integer in \[0, 2\*\*128\) or null"),
    (lambda d: d.__setitem__("model_digest", "x"), r"`model_digest` must be a 64-character"),
    (lambda d: d.__setitem__("surprise", 1), r"unknown field\(s\) \['surprise'\]"),
    (lambda d: d.pop("seconds"), r"field\(s\) \['seconds'\] missing"),
    (lambda d: d["config"].__setitem__("magic", 1), r"`config` has unknown field"),
    # the PG review: a huge integer escaped as a bare OverflowError; text and bools were read as numbers;
    # an out-of-range seed passed
    (lambda d: d["theta"][0].__setitem__(0, 10**400), r"`theta` must be a finite 2-d array of numbers"),
    (lambda d: d["history"]["vhat"].__setitem__(0, 10**400), r"`history.vhat` must be an array of numbers"),
    (lambda d: d["policy"][0].__setitem__(0, "0.5"), r"`policy` must hold numbers, got str"),
    (lambda d: d["policy"][1].__setitem__(0, False), r"`policy` must hold numbers, got bool"),
    (lambda d: d["history"]["vhat"].__setitem__(0, "1.5"), r"`history.vhat` must hold numbers, got str"),
    (lambda d: d.__setitem__("lam", 10**400), r"`lam` must be a finite non-negative number"),
    (lambda d: d.__setitem__("seed", -5), r"`seed` must be an integer in \[0, 2\*\*128\) or null"),
    (lambda d: d.__setitem__("seed", 10**400), r"`seed` must be an integer in \[0, 2\*\*128\) or null"),
    (lambda d: d["policy"][0].__setitem__(0, d["policy"][0][0] - 1.5e-9), r"`policy` must hold non-negative rows"),
])
def test_hostile_json_fields_are_refused(tmp_path, results, edit, match):
    d = _doc(results["lagrangian"])
    edit(d)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    with pytest.raises(ValueError, match=r"`path` '.*bad.json' is not a PGResult file: .*" + match):
        PGResult.load(p)


def test_certificate_is_checked(tmp_path, results):
    d = _doc(results["epigraph"])
    cert = json.loads(d["certificate"])
    other = dict(cert, model_digest="0" * 64)
    d2 = dict(d, model_digest="1" * 64)
    (tmp_path / "other.json").write_text(json.dumps(d2))
    with pytest.raises(ValueError, match="`certificate` is about another model"):
        PGResult.load(tmp_path / "other.json")
    d3 = dict(d, certificate="[" + "[]," * 100_000 + "[]]")  # refused from its counts, before parsing
    (tmp_path / "bomb.json").write_text(json.dumps(d3))
    with pytest.raises(ValueError, match="`certificate` holds 100,002 JSON arrays and objects"):
        PGResult.load(tmp_path / "bomb.json")
    d4 = dict(d, certificate=json.dumps(other))  # the seal no longer matches
    (tmp_path / "seal.json").write_text(json.dumps(d4))
    with pytest.raises(ValueError, match="not a PGResult file"):
        PGResult.load(tmp_path / "seal.json")


def test_duplicate_keys_size_and_file_kind(tmp_path, results):
    text = json.dumps(_doc(results["lagrangian"]))
    (tmp_path / "dup.json").write_text(text[:-1] + ', "status": "completed"}')
    with pytest.raises(ValueError, match="duplicate key 'status'"):
        PGResult.load(tmp_path / "dup.json")
    (tmp_path / "ok.json").write_text(text)
    with pytest.raises(ValueError, match="more than"):
        PGResult.load(tmp_path / "ok.json", max_bytes=100)
    assert PGResult.load(tmp_path / "ok.json", max_bytes=len(text) + 10).same_as(results["lagrangian"])
    if hasattr(os, "mkfifo"):
        os.mkfifo(tmp_path / "fifo.json")
        with pytest.raises(ValueError, match="not a regular file"):  # never blocks on it
            PGResult.load(tmp_path / "fifo.json")
    with pytest.raises(ValueError, match="does not exist"):
        PGResult.load(tmp_path / "missing.json")


def _rewrite_npz(src, dst, **members):
    with zipfile.ZipFile(src) as z:
        items = {n: z.read(n) for n in z.namelist()}
    for k, v in members.items():
        if v is None:
            items.pop(k, None)
        else:
            items[k] = v
    with zipfile.ZipFile(dst, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for n, b in items.items():
            z.writestr(n, b)
    return dst


def _npy(a) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=True)
    return buf.getvalue()


def test_hostile_npz_members_are_refused(tmp_path, results):
    src = tmp_path / "r.npz"
    results["lagrangian"].save(src)
    cases = [
        ({"extra.npy": _npy(np.zeros(3))}, "member 'extra.npy' is not one PGResult.save writes"),
        ({"meta.npy": None}, "member `meta` is missing"),
        ({"policy.npy": _npy(np.array([{"x": 1}], dtype=object))}, "pickles are refused"),
        ({"meta.npy": _npy(np.zeros(3))}, "member `meta` must be one string"),
        # 4 MB of zeros deflate to a few kB: refused from the declared size, before inflating
        ({"history_vhat.npy": _npy(np.zeros(500_000))}, "inflates to 4,000,128 bytes, more than the"),
    ]
    for members, match in cases:
        dst = _rewrite_npz(src, tmp_path / "bad.npz", **members)
        mb = 200_000 if "inflates" in match else None
        with pytest.raises(ValueError, match=match):
            PGResult.load(dst, max_bytes=mb)
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04 not a zip")
    with pytest.raises(ValueError, match="not a readable .npz archive"):
        PGResult.load(tmp_path / "junk.npz")


def test_a_certificate_must_be_about_the_results_own_policy(tmp_path, results):
    """Regression (the PG review): a saved epigraph result whose policy was swapped for a violating one
    loaded with its "meets" certificate (about the original policy), and `save_policy` then wrote the
    violating policy; an edited verdict or threshold also loaded. The certificate must be about the
    result's policy (the canonical form certify stores) and its seal must match its content."""
    r = results["epigraph"]
    assert r.certificate is not None
    d = _doc(r)
    S, A = len(d["policy"]), len(d["policy"][0])
    other = np.eye(A)[np.arange(S) % A][::-1]
    d["policy"] = other.tolist()
    d["theta"] = np.where(other > 0, 0.0, -708.0).tolist()
    p = tmp_path / "swapped.json"
    p.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="`certificate` is about another policy than the result's `policy`"):
        PGResult.load(p)
    d = _doc(r)
    d["certificate"] = d["certificate"].replace('"verdict":"meets"', '"verdict":"violates"')
    p.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="`certificate`: its seal does not match its content"):
        PGResult.load(p)


def test_npz_meta_is_counted_before_it_is_parsed(tmp_path, results):
    """Regression (the PG review): a 73 KB .npz whose `meta` held 3 million empty lists took 366 MB and 4.6 s to
    load; the meta text is now counted before parsing, as every JSON the toolkit reads."""
    r = results["lagrangian"]
    r.save(tmp_path / "r.npz")
    import zipfile

    with zipfile.ZipFile(tmp_path / "r.npz") as z:
        members = {i.filename: z.read(i) for i in z.infolist()}
    meta = json.loads(str(np.load(tmp_path / "r.npz")["meta"]))
    meta["epigraph"] = {"trace": "@@"}
    text = json.dumps(meta).replace('"@@"', "[" + ",".join(["[]"] * 1_500_000) + "]")
    buf = io.BytesIO()
    np.save(buf, np.array(text))
    members["meta.npy"] = buf.getvalue()
    with zipfile.ZipFile(tmp_path / "bad.npz", "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members.items():
            z.writestr(name, data)
    with pytest.raises(ValueError, match="member `meta` holds about 1,500,0.. JSON arrays and objects, more than"):
        PGResult.load(tmp_path / "bad.npz")


def test_the_meta_count_is_linear_and_counts_only_what_json_parses():
    """Regression (the final read-through): the escape-aware string pattern of the first version rescanned to
    the end from every quote of an unterminated string: 80,000 escaped quotes took 112 s. Escapes are now
    removed first; the count equals the containers json.loads builds, strings with brackets and escapes
    included."""
    import time

    from rcmdp_lp._limits import containers_outside_strings

    t = time.perf_counter()
    containers_outside_strings('"' + '\\"' * 400_000)
    assert time.perf_counter() - t < 2.0  # about 0.04 s; the old pattern: hours

    def count(x):
        return (1 + sum(count(v) for v in (x.values() if isinstance(x, dict) else x))) if isinstance(x, (dict, list)) else 0

    rng = np.random.default_rng(3)
    pieces = ["[", "{", "]", "}", '"', "\\", "x", "\\\\", '\\"']
    for _ in range(200):
        def value(depth):
            k = rng.integers(4) if depth < 4 else 3
            if k == 0:
                return [value(depth + 1) for _ in range(rng.integers(3))]
            if k == 1:
                return {f"k{i}": value(depth + 1) for i in range(rng.integers(3))}
            if k == 2:
                return "".join(rng.choice(pieces, size=rng.integers(6)))
            return float(rng.integers(9))
        doc = value(0)
        text = json.dumps(doc)
        assert containers_outside_strings(text) == count(doc), text
