"""Model and policy files and atomic writes (issue 3, item 4).

Independent routes: the round trip is checked by the SHA-256 digest *and* by
comparing the raw float64 bit patterns of every array (so -0.0, subnormals and
the last bit of every number count); error cases are checked by their message.
"""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import rcmdp_lp
from rcmdp_lp import RCMDP, L1Ball, LInfBall, WeightedL1Ball, load_model, load_policy, save_model, save_policy
from rcmdp_lp import _io
from rcmdp_lp._io import NPZ_THRESHOLD, atomic_write_bytes, atomic_write_text, example_paths

# ---------------------------------------------------------------------------
# strategies
# ---------------------------------------------------------------------------
# costs are bounded by the model (max|c| / (1 - gamma) <= 2**1000, gamma < 1 - 2**-53): stay below 1e284
finite = st.floats(min_value=-1e284, max_value=1e284, allow_nan=False, allow_infinity=False, width=64)
# exercise the float corners: subnormals, -0.0, huge and tiny magnitudes
odd_floats = st.sampled_from([0.0, -0.0, 5e-324, 2.2250738585072014e-308, 1e284, -1e-300, 0.1, 1 / 3, 2.0 ** -52])


def _rows(draw, shape, rng_seed, sparse):
    rng = np.random.default_rng(rng_seed)
    x = rng.random(shape) ** 3
    if sparse:
        x[rng.random(shape) < 0.4] = 0.0
        x[..., 0] += 1e-3  # keep every row non-zero
    return x / x.sum(axis=-1, keepdims=True)


@st.composite
def models(draw, max_S=5, max_A=3):
    S = draw(st.integers(1, max_S))
    A = draw(st.integers(1, max_A))
    seed = draw(st.integers(0, 2**32 - 1))
    P = _rows(draw, (S, A, S), seed, draw(st.booleans()))
    costs = np.array(draw(st.lists(st.one_of(finite, odd_floats), min_size=S * A, max_size=S * A))).reshape(S, A)
    state_d = draw(st.booleans())
    dshape = (S,) if state_d else (S, A)
    d = np.array(draw(st.lists(st.one_of(finite, odd_floats), min_size=int(np.prod(dshape)),
                               max_size=int(np.prod(dshape))))).reshape(dshape)
    p0 = _rows(draw, (S,), seed + 1, draw(st.booleans()))
    kind = draw(st.sampled_from(["l1", "linf", "weighted_l1"]))
    per_pair = draw(st.booleans())
    rng = np.random.default_rng(seed + 2)
    radius = rng.random((S, A)) * 2 if per_pair else float(rng.random() * 2)
    support_only = draw(st.booleans())
    if kind == "l1":
        amb = L1Ball(radius, support_only=support_only)
    elif kind == "linf":
        amb = LInfBall(radius, support_only=support_only)
    else:
        amb = WeightedL1Ball(radius, 0.5 + rng.random((S, A, S)), support_only=support_only)
    return RCMDP(transitions=P, costs=costs, constraint_costs=d, budget=draw(finite), gamma=draw(
        st.floats(0.0, 1.0, exclude_max=True)), initial=p0, ambiguity=amb)


def _bits(a) -> bytes:
    return np.ascontiguousarray(np.asarray(a, dtype="<f8")).view("<u8").tobytes()


def _same_bits(m1: RCMDP, m2: RCMDP) -> bool:
    arrays = ["transitions", "costs", "constraint_costs", "initial"]
    ok = all(_bits(getattr(m1, k)) == _bits(getattr(m2, k)) for k in arrays)
    ok &= _bits([m1.budget, m1.gamma]) == _bits([m2.budget, m2.gamma])
    ok &= type(m1.ambiguity) is type(m2.ambiguity) and m1.ambiguity.support_only == m2.ambiguity.support_only
    ok &= m1.ambiguity.radius.shape == m2.ambiguity.radius.shape and _bits(m1.ambiguity.radius) == _bits(m2.ambiguity.radius)
    if isinstance(m1.ambiguity, WeightedL1Ball):
        ok &= _bits(m1.ambiguity.weights) == _bits(m2.ambiguity.weights)
    return bool(ok)


def small_model(radius=0.25, budget=5.0) -> RCMDP:
    return RCMDP(transitions=[[[0.5, 0.5], [1.0, 0.0]], [[0.0, 1.0], [0.25, 0.75]]], costs=[[1.0, 2.0], [0.0, 3.0]],
                 constraint_costs=[0.0, 1.0], budget=budget, gamma=0.9, initial=[1.0, 0.0], ambiguity=L1Ball(radius))


def _write_doc(path: Path, doc) -> Path:
    path.write_text(json.dumps(doc))
    return path


def _doc(model=None) -> dict:
    m = small_model() if model is None else model
    d = {"format": "rcmdp-model", "version": 1, "S": m.S, "A": m.A, **m.to_dict()}
    return d


# ---------------------------------------------------------------------------
# model round trips
# ---------------------------------------------------------------------------
@given(m=models(), npz=st.sampled_from([None, True, False]))
def test_model_round_trip_is_bit_exact(tmp_path_factory, m, npz):
    d = tmp_path_factory.mktemp("rt")
    p = save_model(m, d / "m.json", npz=npz)
    m2 = load_model(p)
    assert m2.digest() == m.digest(), f"digest changed for {m!r} (npz={npz})"
    assert _same_bits(m, m2), f"float bits changed for {m!r} (npz={npz})"
    doc = json.loads(p.read_text())
    assert doc["format"] == "rcmdp-model" and doc["version"] == 1 and doc["digest"] == m.digest()
    if npz:
        assert doc["transitions"] == {"npz": f"m.{m.digest()[:12]}.npz", "key": "transitions"}
        assert (d / doc["transitions"]["npz"]).exists()
    else:
        assert isinstance(doc["transitions"], list) and not list(d.glob("*.npz"))


def test_round_trip_of_float_corner_cases(tmp_path):
    m = small_model()
    m = m.replace(costs=[[-0.0, 5e-324], [1e300, 1 / 3]], budget=0.1 + 0.2)
    m2 = load_model(save_model(m, tmp_path / "m.json"))
    assert _same_bits(m, m2) and m2.costs[0, 0] == 0.0 and np.signbit(m2.costs[0, 0])
    assert m2.budget == 0.30000000000000004


def test_npz_chosen_automatically_above_threshold(tmp_path):
    S, A = 50, 4  # S*A*S = 10000 = NPZ_THRESHOLD
    assert S * A * S >= NPZ_THRESHOLD > S * A
    rng = np.random.default_rng(0)
    P = rng.dirichlet(np.ones(S), size=(S, A))
    m = RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random(S), budget=3.0,
              gamma=0.95, initial=np.full(S, 1 / S), ambiguity=WeightedL1Ball(rng.random((S, A)), 1 + rng.random((S, A, S))))
    p = save_model(m, tmp_path / "big.json")
    doc = json.loads(p.read_text())
    assert doc["transitions"]["key"] == "transitions"
    assert doc["ambiguity"]["weights"] == {"npz": doc["transitions"]["npz"], "key": "ambiguity.weights"}
    assert isinstance(doc["costs"], list) and isinstance(doc["ambiguity"]["radius"], list)
    assert p.stat().st_size < 20_000, "big arrays should not be inline"
    assert load_model(p).digest() == m.digest()


def test_resave_replaces_archive_and_removes_superseded_one(tmp_path):
    m1, m2 = small_model(0.25), small_model(0.5)
    p = tmp_path / "m.json"
    save_model(m1, p, npz=True)
    a1 = tmp_path / f"m.{m1.digest()[:12]}.npz"
    assert a1.exists()
    save_model(m2, p, npz=True)
    a2 = tmp_path / f"m.{m2.digest()[:12]}.npz"
    assert a2.exists() and not a1.exists(), sorted(x.name for x in tmp_path.iterdir())
    assert load_model(p).digest() == m2.digest()
    save_model(m1, p, npz=False)
    assert not list(tmp_path.glob("*.npz")), "inline save should drop the old archive"
    assert load_model(p).digest() == m1.digest()


def test_interrupted_save_keeps_old_pair(tmp_path, monkeypatch):
    m1, m2 = small_model(0.25), small_model(0.5)
    p = tmp_path / "m.json"
    save_model(m1, p, npz=True)
    calls = []

    def boom(path, text, **kw):
        calls.append(path)
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(_io, "atomic_write_text", boom)  # the JSON write fails after the archive was written
    with pytest.raises(OSError, match="No space left"):
        save_model(m2, p, npz=True)
    assert calls == [p]
    monkeypatch.undo()
    assert load_model(p).digest() == m1.digest(), "the old JSON must still load with its own archive"


def test_description_is_stored_and_ignored(tmp_path):
    p = save_model(small_model(), tmp_path / "m.json", description="two states")
    assert json.loads(p.read_text())["description"] == "two states"
    assert load_model(p) == small_model()


def test_loaded_arrays_are_read_only(tmp_path):
    m = load_model(save_model(small_model(), tmp_path / "m.json"))
    with pytest.raises(ValueError, match="read-only"):
        m.transitions[0, 0, 0] = 0.3


def test_hand_written_file_without_digest_and_state_constraint(tmp_path):
    doc = _doc()
    doc["constraint_costs"] = [0.0, 1.0]  # state cost (S,)
    doc["budget"] = 5  # an int is a number
    p = _write_doc(tmp_path / "hand.json", doc)
    m = load_model(p)
    assert m.constraint_costs.tolist() == [[0.0, 0.0], [1.0, 1.0]] and m.budget == 5.0
    assert m.digest() == small_model().digest()


# ---------------------------------------------------------------------------
# model errors: every message starts with the file and names the problem
# ---------------------------------------------------------------------------
def _bad(tmp_path, mutate, match, name="bad.json"):
    doc = _doc()
    mutate(doc)
    p = _write_doc(tmp_path / name, doc)
    with pytest.raises(ValueError, match=match) as info:
        load_model(p)
    assert str(info.value).startswith(f"{p}: "), str(info.value)
    return str(info.value)


def test_model_error_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError) as info:
        load_model(tmp_path / "nope.json")
    assert info.value.filename == str(tmp_path / "nope.json")


def test_model_error_malformed_json(tmp_path):
    p = tmp_path / "m.json"
    p.write_text('{"format": "rcmdp-model",\n "S": 2,,}')
    with pytest.raises(ValueError, match=r"m\.json: malformed JSON: Expecting property name .* line 2 column 9"):
        load_model(p)
    p.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ValueError, match="not a UTF-8 text file"):
        load_model(p)


def test_model_error_not_an_object_and_tags(tmp_path):
    p = _write_doc(tmp_path / "list.json", [1, 2])
    with pytest.raises(ValueError, match=r"list\.json: expected a JSON object"):
        load_model(p)
    _bad(tmp_path, lambda d: d.update(format="rcmdp-policy"), r"`format` must be 'rcmdp-model', got 'rcmdp-policy'")
    _bad(tmp_path, lambda d: d.update(version=2), r"unsupported `version` 2")
    _bad(tmp_path, lambda d: d.pop("gamma"), r"missing field\(s\) 'gamma'")
    _bad(tmp_path, lambda d: d.update(gama=0.9), r"unknown field\(s\) 'gama'")
    _bad(tmp_path, lambda d: d.update(S=3), r"`transitions` has shape \(2, 2, 2\), expected \(3, 2, 3\)")
    _bad(tmp_path, lambda d: d.update(A=0), r"`A` must be an integer from 1 to 10,000,000, got 0")
    _bad(tmp_path, lambda d: d.update(gamma="0.9"), r"`gamma` must be a number, got '0.9'")
    _bad(tmp_path, lambda d: d.update(gamma=1.0), r"`gamma` must be in \[0, 1\), got 1.0")


def test_model_error_shapes_rows_nan(tmp_path):
    _bad(tmp_path, lambda d: d["transitions"][0].__setitem__(0, [0.5]), r"`transitions` must be a numeric array")
    _bad(tmp_path, lambda d: d.update(costs=[[1.0, 2.0]]), r"`costs` has shape \(1, 2\), expected \(2, 2\)")
    _bad(tmp_path, lambda d: d.update(constraint_costs=[1.0]), r"`constraint_costs` has shape \(1,\), expected \(2, 2\) or \(2,\)")
    _bad(tmp_path, lambda d: d["transitions"][1].__setitem__(1, [0.25, 0.5]), r"`transitions\[1, 1\]` sums to 0.75, expected 1")
    _bad(tmp_path, lambda d: d.update(initial=[0.5, 0.25]), r"`initial` sums to 0.75")
    _bad(tmp_path, lambda d: d["transitions"][0].__setitem__(0, [1.5, -0.5]), r"`transitions\[0, 0, 1\]` is (np\.float64\()?-0\.5\)?, expected a probability >= 0")
    _bad(tmp_path, lambda d: d["costs"][1].__setitem__(0, float("nan")), r"`costs\[1, 0\]` is nan, expected a finite number")
    _bad(tmp_path, lambda d: d.update(budget=float("inf")), r"`budget` is inf, expected a finite number")


def test_model_error_ambiguity(tmp_path):
    _bad(tmp_path, lambda d: d.update(ambiguity={"kind": "l2", "radius": 0.1}), r"`ambiguity.kind` must be one of")
    _bad(tmp_path, lambda d: d.update(ambiguity=0.1), r"`ambiguity` must be an object")
    _bad(tmp_path, lambda d: d["ambiguity"].update(radius=[0.1, 0.2, 0.3]),
         r"`ambiguity.radius` has shape \(3,\), expected a scalar or a shape that broadcasts to \(2, 2\)")
    _bad(tmp_path, lambda d: d["ambiguity"].update(radius=-0.1), r"`ambiguity.radius` is (np\.float64\()?-0\.1\)?, expected >= 0")


def test_model_error_digest_mismatch_then_accepted_without_digest(tmp_path):
    p = save_model(small_model(), tmp_path / "m.json")
    doc = json.loads(p.read_text())
    doc["costs"][0][0] = 1.5
    _write_doc(p, doc)
    with pytest.raises(ValueError, match=r"m\.json: `digest` does not match the content"):
        load_model(p)
    del doc["digest"]
    _write_doc(p, doc)
    assert load_model(p).costs[0, 0] == 1.5


def test_model_error_npz_references(tmp_path):
    p = save_model(small_model(), tmp_path / "m.json", npz=True)
    doc = json.loads(p.read_text())
    name = doc["transitions"]["npz"]
    doc2 = json.loads(json.dumps(doc))
    doc2["costs"]["key"] = "kosts"
    with pytest.raises(ValueError, match=rf"{name}: no array 'kosts' \(referenced by `costs` in .*m2\.json\)"):
        load_model(_write_doc(tmp_path / "m2.json", doc2))
    doc3 = json.loads(json.dumps(doc))
    doc3["transitions"] = {"npz": "gone.npz", "key": "transitions"}
    with pytest.raises(FileNotFoundError) as info:
        load_model(_write_doc(tmp_path / "m3.json", doc3))
    assert info.value.filename == str(tmp_path / "gone.npz") and "m3.json" in info.value.strerror
    doc4 = json.loads(json.dumps(doc))
    doc4["transitions"] = {"npz": name}
    with pytest.raises(ValueError, match=r"`transitions` must be an array or \{\"npz\""):
        load_model(_write_doc(tmp_path / "m4.json", doc4))
    (tmp_path / "junk.npz").write_bytes(b"not a zip file at all")
    doc5 = json.loads(json.dumps(doc))
    doc5["transitions"] = {"npz": "junk.npz", "key": "transitions"}
    with pytest.raises(ValueError, match=r"junk\.npz: not a readable \.npz archive"):
        load_model(_write_doc(tmp_path / "m5.json", doc5))


def test_save_model_argument_errors(tmp_path):
    with pytest.raises(ValueError, match=r"`model` must be an RCMDP, got dict"):
        save_model({}, tmp_path / "m.json")
    with pytest.raises(ValueError, match=r"`npz` must be True, False or None, got 'yes'"):
        save_model(small_model(), tmp_path / "m.json", npz="yes")


# ---------------------------------------------------------------------------
# policies
# ---------------------------------------------------------------------------
@st.composite
def policies(draw):
    S = draw(st.integers(1, 6))
    A = draw(st.integers(1, 4))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    x = rng.random((S, A)) ** 2
    if draw(st.booleans()):
        x[rng.random((S, A)) < 0.5] = 0.0
        x[:, 0] += 1e-3
    return x / x.sum(axis=1, keepdims=True)


@given(pi=policies(), ext=st.sampled_from([".json", ".npy", ".csv"]))
def test_policy_round_trip_is_bit_exact(tmp_path_factory, pi, ext):
    p = save_policy(pi, tmp_path_factory.mktemp("pol") / f"pi{ext}")
    got = load_policy(p)
    assert got.shape == pi.shape and _bits(got) == _bits(pi), f"{ext}: {pi!r} -> {got!r}"


def test_policy_hand_written_formats(tmp_path):
    want = [[0.25, 0.75], [1.0, 0.0]]
    (tmp_path / "a.json").write_text(json.dumps(want))
    (tmp_path / "b.json").write_text(json.dumps({"policy": want}))
    (tmp_path / "c.csv").write_text("# state rows, action columns\n0.25, 0.75\n\n1,0\n")
    np.save(tmp_path / "d.npy", np.array(want))
    np.save(tmp_path / "e.npy", np.array([[1, 0], [0, 1]], dtype=np.int64))
    for name in "a.json b.json c.csv d.npy".split():
        assert load_policy(tmp_path / name, small_model()).tolist() == want, name
    assert load_policy(tmp_path / "e.npy").tolist() == [[1.0, 0.0], [0.0, 1.0]]
    (tmp_path / "col.csv").write_text("1\n1\n1\n")
    assert load_policy(tmp_path / "col.csv").shape == (3, 1)


def _bad_policy(tmp_path, name, content, match, model=None):
    p = tmp_path / name
    if isinstance(content, np.ndarray):
        np.save(p, content, allow_pickle=True)
    else:
        p.write_text(content)
    with pytest.raises(ValueError, match=match) as info:
        load_policy(p, model)
    assert str(info.value).startswith(f"{p}: "), str(info.value)


def test_policy_errors(tmp_path):
    m = small_model()
    _bad_policy(tmp_path, "w.json", "[[1, 0], [0, 1], [1, 0]]",
                r"policy has shape \(3, 2\), expected \(S, A\) = \(2, 2\) for the model", m)
    _bad_policy(tmp_path, "w.csv", "1\n1\n", r"policy has shape \(2, 1\), expected \(S, A\) = \(2, 2\)", m)
    _bad_policy(tmp_path, "sum.json", "[[0.5, 0.4], [0, 1]]", r"`policy\[0\]` sums to 0.9, expected 1 within 1e-09")
    _bad_policy(tmp_path, "neg.csv", "1.5,-0.5\n0,1\n", r"`policy\[0, 1\]` is (np\.float64\()?-0\.5\)?, expected a probability >= 0")
    _bad_policy(tmp_path, "nan.csv", "nan,1\n0,1\n", r"`policy\[0, 0\]` is nan, expected a finite number")
    _bad_policy(tmp_path, "nan.json", "[[NaN, 1], [0, 1]]", r"`policy\[0, 0\]` is nan, expected a finite number")
    _bad_policy(tmp_path, "ragged.json", "[[1, 0], [1]]", r"must be a list of S lists of A numbers")
    _bad_policy(tmp_path, "ragged.csv", "1,0\n1\n", r"row 1 has 1 entries, row 0 has 2")
    _bad_policy(tmp_path, "word.csv", "1,zero\n", r"not a number: 'zero'")
    _bad_policy(tmp_path, "flat.json", "[1, 0]", r"must be a 2-D \(S, A\) array, got shape \(2,\)")
    _bad_policy(tmp_path, "obj.json", '{"pi": [[1]]}', r"an object with a \"policy\" field, got an object with fields \['pi'\]")
    _bad_policy(tmp_path, "mal.json", "[[1, 0],", r"malformed JSON: Expecting value at line 1 column 9")
    _bad_policy(tmp_path, "empty.csv", "# nothing\n", r"empty policy file")
    _bad_policy(tmp_path, "obj.npy", np.array([[None]], dtype=object), r"not a readable \.npy array")
    _bad_policy(tmp_path, "txt.npy", "hello", r"not a readable \.npy array")
    _bad_policy(tmp_path, "pol.txt", "1", r"unsupported policy file extension '.txt', expected .json, .npy or .csv")
    with pytest.raises(FileNotFoundError):
        load_policy(tmp_path / "missing.csv")


def test_save_policy_validates(tmp_path):
    with pytest.raises(ValueError, match=r"`policy\[1\]` sums to 0.5"):
        save_policy([[1.0], [0.5]], tmp_path / "p.json")
    with pytest.raises(ValueError, match=r"`path` must end in .json, .npy or .csv, got '.txt'"):
        save_policy([[1.0]], tmp_path / "p.txt")
    assert not list(tmp_path.iterdir()), "nothing may be written on a validation error"


# ---------------------------------------------------------------------------
# atomic writes
# ---------------------------------------------------------------------------
def _leftovers(d: Path) -> list[str]:
    return sorted(x.name for x in d.iterdir() if x.name.endswith(".tmp"))


def test_atomic_write_basic_and_mode_kept(tmp_path):
    p = tmp_path / "f.txt"
    atomic_write_text(p, "one\n")
    assert p.read_text() == "one\n"
    os.chmod(p, 0o640)
    atomic_write_bytes(p, b"two")
    assert p.read_bytes() == b"two" and stat.S_IMODE(p.stat().st_mode) == 0o640
    assert _leftovers(tmp_path) == []
    with pytest.raises(FileNotFoundError) as info:
        atomic_write_text(tmp_path / "no_dir" / "f.txt", "x")
    assert info.value.filename == str(tmp_path / "no_dir" / "f.txt")
    with pytest.raises(ValueError, match="`text` must be a str, got bytes"):
        atomic_write_text(p, b"x")
    with pytest.raises(ValueError, match="`data` must be bytes, got str"):
        atomic_write_bytes(p, "x")


@pytest.mark.parametrize("exc", [OSError(28, "No space left on device"), KeyboardInterrupt()])
def test_failure_mid_write_leaves_old_file(tmp_path, monkeypatch, exc):
    p = tmp_path / "f.json"
    p.write_text("old content")
    real_fdopen = os.fdopen

    class HalfWriter:
        def __init__(self, fh):
            self.fh = fh

        def __enter__(self):
            return self

        def __exit__(self, *a):
            self.fh.close()

        def write(self, data):
            self.fh.write(data[: len(data) // 2])
            self.fh.flush()
            raise exc

    monkeypatch.setattr(os, "fdopen", lambda fd, mode: HalfWriter(real_fdopen(fd, mode)))
    with pytest.raises(type(exc)):
        atomic_write_text(p, "new content that is long enough to be cut in half")
    assert p.read_text() == "old content"
    assert _leftovers(tmp_path) == [], "the temp file must be removed"


def test_failure_at_fsync_leaves_old_file(tmp_path, monkeypatch):
    p = tmp_path / "f.bin"
    p.write_bytes(b"old")

    def bad_fsync(fd):
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(os, "fsync", bad_fsync)
    with pytest.raises(OSError, match="Input/output error"):
        atomic_write_bytes(p, b"new" * 1000)
    assert p.read_bytes() == b"old" and _leftovers(tmp_path) == []


def test_crash_before_rename_leaves_old_file(tmp_path):
    """A process killed between writing and renaming: the target keeps its old content."""
    p = tmp_path / "f.txt"
    p.write_text("old")
    code = (
        "import os, sys\n"
        "from rcmdp_lp import _io\n"
        "os.replace = lambda a, b: os._exit(9)\n"  # die just before the rename
        f"_io.atomic_write_text({str(p)!r}, 'new' * 100000)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 9, r.stderr
    assert p.read_text() == "old"
    left = _leftovers(tmp_path)
    assert len(left) == 1 and left[0].startswith(".f.txt."), left  # a hidden complete temp file, never the target


# ---------------------------------------------------------------------------
def test_public_names_and_bundled_example():
    for name in ("load_model", "save_model", "load_policy", "save_policy"):
        assert name in rcmdp_lp.__all__ and getattr(rcmdp_lp, name) is getattr(_io, name)
    mp, pp = example_paths()
    m = load_model(mp)
    pi = load_policy(pp, m)
    assert (m.S, m.A, m.ambiguity.kind) == (5, 2, "l1") and pi.shape == (5, 2)
    # independent check of the example's claim: floats, adversary PI vs robust value iteration
    from rcmdp_lp import evaluate, robust_evaluate

    u_pi = robust_evaluate(m, pi, which="constraint", method="pi").value
    u_vi = robust_evaluate(m, pi, which="constraint", method="vi").value
    assert abs(u_pi - u_vi) < 1e-8, (u_pi, u_vi)
    assert u_pi < m.budget - 0.1, f"the bundled policy should meet d0={m.budget} with slack, uhat={u_pi}"
    risky = load_policy(mp.with_name("machine_policy_risky.json"), m)
    assert evaluate(m, risky, which="constraint").value <= m.budget < robust_evaluate(m, risky, which="constraint").value


# ---------------------------------------------------------------------------
# .npy policies: regular files only, bounded, header checked first (regressions from the attack review)
# ---------------------------------------------------------------------------
def test_npy_policy_fifo_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "pi.npy"
    os.mkfifo(fifo)
    with pytest.raises(ValueError, match=r"not a regular file \(it is a FIFO\)"):
        load_policy(fifo)  # before: open() blocked forever on a FIFO named .npy


def test_npy_policy_header_larger_than_the_file_is_refused_before_allocating(tmp_path):
    p = tmp_path / "huge.npy"
    hdr = np.lib.format.header_data_from_array_1_0(np.zeros((2, 2)))
    hdr["shape"] = (100000, 100000)
    buf = __import__("io").BytesIO()
    np.lib.format.write_array_header_1_0(buf, hdr)
    p.write_bytes(buf.getvalue() + np.zeros(4).tobytes())  # 80 GB declared, 32 bytes of data
    with pytest.raises(ValueError, match=r"truncated data: its header declares shape \(100000, 100000\)"):
        load_policy(p)


def test_npy_policy_obeys_max_bytes_like_json_and_csv(tmp_path):
    p = tmp_path / "pi.npy"
    np.save(p, np.full((50, 4), 0.25))
    assert load_policy(p).shape == (50, 4)
    with pytest.raises(ValueError, match=r"larger than|more than|exceeds"):
        load_policy(p, max_bytes=1000)  # the file has 1,728 bytes
    bad = tmp_path / "pickled.npy"
    np.save(bad, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError, match=r"pickles are refused"):
        load_policy(bad)
