"""Sparse model files (CSR arrays in the JSON or its .npz sibling) and sparse estimates (docs/sparse.md)."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from scipy import sparse

import rcmdp_lp as r


def _sparse_model(S=30, A=3, k=4, seed=0):
    rng = np.random.default_rng(seed)
    rows = np.repeat(np.arange(S * A), k)
    cols = np.concatenate([rng.choice(S, size=k, replace=False) for _ in range(S * A)])
    M = sparse.csr_array((rng.random(S * A * k) + 0.1, (rows, cols)), shape=(S * A, S))
    M = sparse.csr_array(sparse.diags_array(1.0 / (M @ np.ones(S))) @ M)
    return r.RCMDP(transitions=M, costs=rng.random((S, A)), constraint_costs=rng.random(S), budget=1.0, gamma=0.9,
                   initial=np.full(S, 1.0 / S), ambiguity=r.L1Ball(rng.random((S, A)) * 0.3))


@pytest.mark.parametrize("npz", [None, True, False])
def test_sparse_model_round_trips_through_files(tmp_path, npz):
    m = _sparse_model()
    p = r.save_model(m, tmp_path / "m.json", npz=npz)
    doc = json.loads(p.read_text())
    assert set(doc["transitions"]) == {"csr"} and doc["transitions"]["csr"]["shape"] == [m.S * m.A, m.S]
    assert ("npz" in doc["transitions"]["csr"]["data"]) == bool(npz), doc["transitions"]["csr"]["data"]
    back = r.load_model(p)
    assert back.is_sparse and back.digest() == m.digest(), (back, m)
    np.testing.assert_array_equal(back.transitions.toarray(), m.transitions.toarray())
    # the dense model of the same numbers still loads as dense, with its own digest
    q = r.save_model(m.to_dense(), tmp_path / "d.json", npz=npz)
    assert not r.load_model(q).is_sparse and r.load_model(q).digest() == m.to_dense().digest()


def _edit(path, fn):
    doc = json.loads(path.read_text())
    fn(doc["transitions"]["csr"])
    path.write_text(json.dumps(doc))


@pytest.mark.parametrize("edit, match", [
    (lambda c: c.update(shape=[1, 2]), r"`transitions.csr.shape` must be \[6, 2\]"),
    (lambda c: c.update(indptr=c["indptr"][:-1]), r"`indptr` has 6 entries, expected S\*A \+ 1 = 7"),
    (lambda c: c.update(indices=[9] + c["indices"][1:]), r"`indices` must lie in \[0, 2\)"),
    (lambda c: c.update(indptr=[0, 3, 2, 4, 5, 6, c["indptr"][-1]]), r"`indptr` must start at 0, never decrease"),
    (lambda c: c.update(data=c["data"][:-1]), r"`data` has \d+ entries and `indices` \d+"),
    (lambda c: c.update(indices=[0.5] + c["indices"][1:]), r"`transitions.csr.indices` must be a 1-D array of integers"),
    (lambda c: c.update(extra=1), r"must have exactly the keys data, indices, indptr, shape"),
    (lambda c: c["data"].__setitem__(0, -0.5), r"`transitions\[0, 0, \d\]` is -0.5"),
])
def test_sparse_model_files_are_checked_strictly(tmp_path, edit, match):
    P = sparse.csr_array(np.array([[0.5, 0.5], [1.0, 0.0], [0.0, 1.0], [0.25, 0.75], [0.5, 0.5], [0.1, 0.9]]))
    m = r.RCMDP(transitions=P, costs=np.ones((2, 3)), constraint_costs=np.zeros(2), budget=0.0, gamma=0.5,
                initial=[1.0, 0.0])
    p = r.save_model(m, tmp_path / "m.json", npz=False)
    _edit(p, edit)
    doc = json.loads(p.read_text())
    doc.pop("digest")
    p.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=match):
        r.load_model(p)


def test_sparse_npz_member_sizes_are_bounded_by_the_header(tmp_path):
    m = _sparse_model(S=4, A=1, k=2)
    p = r.save_model(m, tmp_path / "m.json", npz=True)
    doc = json.loads(p.read_text())
    name = doc["transitions"]["csr"]["indptr"]["npz"]
    big = {"transitions.indptr": np.zeros(100, dtype=np.int64)}  # more than S*A + 1 = 5 entries
    with np.load(tmp_path / name) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(big)
    np.savez(tmp_path / name, **arrays)
    doc.pop("digest")
    p.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"declares shape \(100,\) \(100 entries\), more than the 5"):
        r.load_model(p)


def test_estimate_chooses_the_representation_by_the_documented_rule():
    rng = np.random.default_rng(1)
    kw = lambda S, A: dict(costs=np.ones((S, A)), constraint_costs=np.zeros(S), budget=1.0, gamma=0.9,
                           initial=np.full(S, 1.0 / S))
    S, A, n = 250, 2, 4000
    tr = np.stack([rng.integers(0, S, n), rng.integers(0, A, n), rng.integers(0, S, n)], axis=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", r.UnvisitedPairWarning)
        auto = r.estimate(tr, S=S, A=A, **kw(S, A))
        dense = r.estimate(tr, S=S, A=A, sparse=False, **kw(S, A))
        counts = np.zeros((S, A, S))
        np.add.at(counts, tuple(tr.T), 1.0)
        from_counts = r.estimate(counts, **kw(S, A))
        small = r.estimate(counts[:50, :, :50], **kw(50, A))
        forced = r.estimate(counts[:50, :, :50], sparse=True, **kw(50, A))
    assert auto.is_sparse and from_counts.is_sparse and not dense.is_sparse and not small.is_sparse and forced.is_sparse
    assert auto.nnz <= 0.1 * S * A * S
    np.testing.assert_array_equal(auto.dense_transitions(), dense.transitions)
    np.testing.assert_array_equal(from_counts.dense_transitions(), dense.transitions)
    np.testing.assert_array_equal(auto.radius, dense.radius)
    np.testing.assert_array_equal(forced.dense_transitions(), small.transitions)
    with pytest.raises(ValueError, match=r"`sparse` must be True, False or None, got 'yes'"):
        r.estimate(counts, sparse="yes", **kw(S, A))
