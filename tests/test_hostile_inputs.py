"""Hostile inputs found by an attack review: each is refused with a ValueError (API) or one line and exit 2
(CLI), before any long work, never a traceback. Each instance here is the test's own equivalent."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import sparse

from rcmdp_lp import RCMDP, Certificate, L1Ball, cli
from rcmdp_lp._io import example_paths


def _model() -> RCMDP:
    P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.1, 0.9]]])
    return RCMDP(transitions=P, costs=[[1.0, 2.0], [3.0, 0.5]], constraint_costs=[[0.0, 1.0], [1.0, 0.0]],
                 budget=4.0, gamma=0.9, initial=[1.0, 0.0], ambiguity=L1Ball(0.1))


@pytest.mark.parametrize("indptr, indices, match", [
    ([0, 2, 1, 3, 4], [0, 1, 0, 1], "indptr must be a non-decreasing"),   # scipy builds it; its first use crashed
    ([0, 1, 2, 3, 4], [0, 5, 0, 1], "indices must be < 2"),
])
def test_sparse_transitions_with_inconsistent_arrays(indptr, indices, match):
    X = sparse.csr_array((np.ones(4), indices, indptr), shape=(4, 2))
    with pytest.raises(ValueError, match=r"`transitions` is not a valid csr sparse matrix: " + match):
        RCMDP(transitions=X, costs=np.ones((2, 2)), constraint_costs=np.zeros(2), budget=1.0, gamma=0.9,
              initial=[1.0, 0.0])


def test_certificate_json_nested_too_deeply():
    with pytest.raises(ValueError, match="nested too deeply"):
        Certificate.from_json("[" * 100_000 + "]" * 100_000)  # before: RecursionError


@pytest.mark.parametrize("kind", [["l1"], {"k": 1}, 3])
def test_model_ambiguity_kind_of_another_type(tmp_path, kind):
    import json

    from rcmdp_lp import load_model, save_model

    p = tmp_path / "m.json"
    save_model(_model(), p)
    m = json.loads(p.read_text())
    m["ambiguity"] = {"kind": kind, "radius": 0.1}
    m.pop("digest", None)
    p.write_text(json.dumps(m))

    with pytest.raises(ValueError, match=r"`ambiguity.kind` must be one of 'l1'"):
        load_model(p)  # before: TypeError: unhashable type: 'list'


def test_check_optimality_towards_not_a_sequence():
    from rcmdp_pg import check_optimality

    with pytest.raises(ValueError, match=r"`towards` must be a sequence of \(S, A\) policies or None, got int"):
        check_optimality(_model(), np.full((2, 2), 0.5), towards=5)


def test_monte_carlo_batch_beyond_memory_is_refused_up_front():
    from rcmdp_pg import PGConfig, train

    cfg = PGConfig(batch_size=10**12)
    t = time.perf_counter()
    with pytest.raises(ValueError, match=r"`config.batch_size` x horizon must be at most"):
        train(_model(), variant="robust-unconstrained", gradient="monte-carlo", iterations=1, config=cfg)
    assert time.perf_counter() - t < 5.0  # before: a MemoryError after allocating


def test_sweep_seed_range_is_bounded():
    assert cli.main(["sweep", "--seeds", "0-99999999999", "--quick"]) == 2  # before: MemoryError


def test_output_paths_are_checked_before_the_work(tmp_path, capsys):
    model, _ = example_paths()
    t = time.perf_counter()
    assert cli.main(["solve", str(model), "--method", "rcmdp", "--out", str(tmp_path / "x.txt")]) == 2
    assert cli.main(["train", str(model), "--variant", "robust-constrained", "--out", str(tmp_path / "r.json"),
                     "--policy-out", str(tmp_path / "x.txt")]) == 2
    assert time.perf_counter() - t < 10.0 and not (tmp_path / "r.json").exists()  # before: trained, then failed
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0].startswith("rcmdp: error: --out must end in .json, .npy or .csv") and len(err) == 2, err
    assert err[1].startswith("rcmdp: error: --policy-out must end in .json, .npy or .csv"), err


def test_no_command_is_one_line(capsys):
    assert cli.main([]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rcmdp: error: a command is required: evaluate, certify"), err


def test_duplicate_json_keys_are_refused(tmp_path):
    """Python's JSON reader keeps the last of repeated keys: a file whose first "budget" (or "verdict",
    or "policy") a reader sees is not the one the program would use."""
    import json

    from rcmdp_lp import certify, load_model, load_policy, save_model, verify_report

    p = tmp_path / "m.json"
    save_model(_model(), p)
    text = p.read_text()
    p.write_text(text.replace('"budget": 4.0', '"budget": 4.0, "budget": 40.0', 1))
    with pytest.raises(ValueError, match="duplicate key 'budget'"):
        load_model(p)
    q = tmp_path / "p.json"
    q.write_text('{"policy": [[1, 0], [1, 0]], "policy": [[0, 1], [0, 1]]}')
    with pytest.raises(ValueError, match="duplicate key 'policy'"):
        load_policy(q)
    c = certify(_model(), np.full((2, 2), 0.5)).to_json()
    dup = c[:-1] + ', "verdict": "meets"}'
    with pytest.raises(ValueError, match="duplicate key 'verdict'"):
        Certificate.from_json(dup)
    rep = verify_report(_model(), dup)
    assert not rep.ok and "duplicate key" in rep.failures[0], rep.failures
    assert json.loads(c)["verdict"]  # the genuine one parses


def test_policy_and_model_files_are_strict(tmp_path):
    import json

    from rcmdp_lp import load_model, load_policy, save_model

    q = tmp_path / "p.json"
    q.write_text('{"policy": [[1, 0], [1, 0]], "polcy_note": 1}')
    with pytest.raises(ValueError, match=r"unknown field\(s\) \['polcy_note'\] in a policy file"):
        load_policy(q)
    q.write_text('{"format": "rcmdp-policy", "version": true, "policy": [[1, 0], [1, 0]]}')
    with pytest.raises(ValueError, match="unsupported `version` True"):
        load_policy(q)
    p = tmp_path / "m.json"
    save_model(_model(), p)
    d = json.loads(p.read_text())
    d["version"] = 1.0
    d.pop("digest", None)
    p.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="unsupported `version` 1.0"):
        load_model(p)


def test_config_file_with_a_bom_is_read_like_model_files(tmp_path):
    cfg = tmp_path / "cfg.json"
    cfg.write_bytes(b"\xef\xbb\xbf" + b'{"n": 50}')
    assert cli.main(["study", "--domain", "machine_replacement", "--config", str(cfg), "--show-config"]) == 0


def test_huge_transition_entries_and_contradictory_estimate_shapes():
    import warnings

    from rcmdp_lp import estimate

    P = np.full((2, 1, 2), 0.5)
    P[0, 0, 0] = 1e308
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # before: "overflow encountered in matmul" leaked first
        with pytest.raises(ValueError, match=r"`transitions\[0, 0\]` sums to 1e\+308"):
            RCMDP(transitions=P, costs=np.ones((2, 1)), constraint_costs=np.zeros(2), budget=1.0, gamma=0.9,
                  initial=[1.0, 0.0])
    with pytest.raises(ValueError, match=r"`S` is 3, but `data` as counts has shape \(2, 2, 2\)"):
        estimate(np.ones((2, 2, 2)), S=3, A=2, costs=np.ones((2, 2)), constraint_costs=np.zeros(2), budget=1.0,
                 gamma=0.9, initial=[1.0, 0.0])


def test_sparse_estimate_with_mostly_unvisited_pairs_is_refused_before_allocating():
    """Regression: 10**6 states with one sample asked for 10**12 uniform entries (a MemoryError, 7 TiB)."""
    from rcmdp_lp import estimate

    S = 10**6
    t = time.perf_counter()
    with pytest.raises(ValueError, match=r"their uniform rows would hold 999,999,000,000 entries"):
        estimate([(0, 0, 0)], S=S, A=1, sparse=True, costs=np.zeros((S, 1)), constraint_costs=np.zeros(S),
                 budget=1.0, gamma=0.9, initial=np.r_[1.0, np.zeros(S - 1)])
    assert time.perf_counter() - t < 10.0


def test_certificates_with_fields_nothing_checks_are_refused():
    """A resealed certificate with an extra field ("note": "verified by ...") or evidence entry was accepted,
    and so was "version": true (True == 1 in Python)."""
    import json

    from rcmdp_lp import certify, verify_report
    from rcmdp_lp._certify import seal_of

    m = _model()
    c = json.loads(certify(m, np.full((2, 2), 0.5)).to_json())

    def resealed(**edit):
        d = json.loads(json.dumps(c))
        for k, v in edit.items():
            if k == "evidence_extra":
                d["evidence"]["extra"] = v
            else:
                d[k] = v
        d.pop("seal")
        d["seal"] = seal_of(d)
        return json.dumps(d)

    assert verify_report(m, json.dumps(c)).ok
    for edit, match in ((dict(note="verified by a reviewer"), r"unknown certificate field\(s\) \['note'\]"),
                        (dict(evidence_extra=1), r"unknown `evidence` field\(s\) \['extra'\]"),
                        (dict(version=True), r"version")):
        text = resealed(**edit)
        rep = verify_report(m, text)
        assert not rep.ok and any(re_search(match, f) for f in rep.failures), (edit, rep.failures)
        with pytest.raises(ValueError, match=match):
            Certificate.from_json(text)


def re_search(pattern: str, text: str) -> bool:
    import re

    return re.search(pattern, text) is not None


def test_masked_arrays_and_iteration_counts_beyond_memory():
    from rcmdp_pg import train

    P = np.ma.masked_array(np.full((2, 1, 2), 0.5), mask=[[[0, 1]], [[0, 0]]])
    with pytest.raises(ValueError, match=r"`transitions` is a masked array with 1 masked entries"):
        RCMDP(transitions=P, costs=np.ones((2, 1)), constraint_costs=np.zeros(2), budget=1.0, gamma=0.9,
              initial=[1.0, 0.0])
    m = RCMDP(transitions=np.ma.masked_array(np.full((2, 1, 2), 0.5)), costs=np.ma.masked_array(np.ones((2, 1))),
              constraint_costs=np.zeros(2), budget=1.0, gamma=0.9, initial=[1.0, 0.0])
    assert type(m.costs) is np.ndarray and type(m.transitions) is np.ndarray  # plain arrays, not the subclasses
    with pytest.raises(ValueError, match=r"`iterations` must be at most 10,000,000"):
        train(_model(), variant="robust-unconstrained", iterations=10**12)


# -- certificate text bounded before it is parsed (review: 256 MiB of "[[],[],...]" cost about 7 GB) ----------------

def _bombs() -> dict[str, str]:
    head = '{"schema":"rcmdp-certificate","version":1,"evidence":['
    n = 200_000
    return {"arrays": head + "[]," * n + "[]]}", "numbers": head + "0.0," * n + "0.0]}",
            "strings": head + '"0",' * n + '"0"]}',
            # escaped quotes must not buy an allowance for numbers (no certificate needs a backslash at all)
            "escaped": head + '"' + '\\"' * n + '",' + "0," * (n // 2) + "0]}"}


@pytest.mark.parametrize("kind, match", [("arrays", "JSON arrays and objects"), ("numbers", "JSON numbers"),
                                         ("strings", "JSON strings"), ("escaped", "backslash escapes")])
def test_certificate_bombs_are_refused_before_parsing(tmp_path, monkeypatch, capsys, kind, match):
    import json

    from rcmdp_lp import save_model, verify_report

    text = _bombs()[kind]
    real = json.loads

    def loads(s, *a, **k):  # parsing the bomb is what must not happen; any other text parses as usual
        if len(s) > 100_000:
            raise AssertionError("the certificate text was parsed")
        return real(s, *a, **k)

    monkeypatch.setattr(json, "loads", loads)
    rep = verify_report(_model(), text)
    assert not rep.ok and any(match in f for f in rep.failures), rep.failures
    m = tmp_path / "m.json"
    save_model(_model(), m)
    (tmp_path / "c.json").write_text(text)
    assert cli.main(["verify", str(m), str(tmp_path / "c.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "not a valid certificate file" in err and match in err, err
    # the bytes form of the text is judged the same way
    from rcmdp_lp._limits import certificate_count_error

    assert match in certificate_count_error(text.encode(), 2, 2, 0)


@settings(max_examples=25)
@given(data=st.data())
def test_genuine_certificates_are_within_the_counts(data):
    """Every set's certificates (dense, sparse, scenario, s-rectangular), both sides, pass the pre-parse
    counts, with the set's own value rows and with them estimated from the length."""
    from rcmdp_lp import certify, verify_report
    from rcmdp_lp._limits import certificate_count_error
    from strategies import policies, rcmdps, scenario_models, srect_instances

    route = data.draw(st.sampled_from(["dense", "sparse", "scenario", "srect"]), label="route")
    if route in ("dense", "sparse"):
        m = data.draw(rcmdps(max_S=5, max_A=3, kind="l1" if route == "sparse" else None), label="model")
        if route == "sparse":  # sparse certificates: L1 balls (kernel_csr)
            m = m.to_sparse()
        pi = data.draw(policies(m.S, m.A), label="policy")
    elif route == "scenario":
        m, pi = data.draw(scenario_models(max_K=6), label="model")
    else:
        m, pi = data.draw(srect_instances(), label="model")
    for which in ("constraint", "cost"):
        text = certify(m, pi, which=which).to_json()
        for rows in (m.ambiguity.verify_value_rows(), None):
            assert certificate_count_error(text, m.S, m.A, rows) is None, (route, which, rows, m)
        assert verify_report(m, text).ok, (route, which, m)


# -- second attack review (training and solving): each defect on the review's own equivalent instance ----------------

def test_outputs_never_replace_an_input_or_each_other(tmp_path, capsys):
    from rcmdp_lp import save_model

    m = tmp_path / "m.json"
    save_model(_model(), m)
    before = m.read_bytes()
    pol = tmp_path / "pi.json"
    pol.write_text('{"format": "rcmdp-policy", "version": 1, "policy": [[0.5, 0.5], [0.5, 0.5]]}')
    cases = [
        (["train", str(m), "--variant", "robust-constrained", "--iterations", "2", "--out", str(m)],
         "--out is the MODEL file"),
        (["train", str(m), "--variant", "robust-constrained", "--iterations", "2", "--out", str(tmp_path / "r.json"),
          "--policy-out", str(m)], "--policy-out is the MODEL file"),
        (["train", str(m), "--variant", "robust-constrained", "--iterations", "2", "--out", str(tmp_path / "r.json"),
          "--policy-out", str(tmp_path / "r.json")], "--policy-out and --out name the same file"),
        (["certify", str(m), str(pol), "--out", str(pol)], "--out is the POLICY file"),
        (["certify", str(m), str(pol), "--out", str(tmp_path / "no" / "c.json")], "the folder .* does not exist"),
        (["solve", str(m), "--method", "rcmdp", "--out", str(tmp_path / "x.json"), "--save-reference", str(m)],
         "--save-reference is the MODEL file"),
    ]
    for argv, match in cases:
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and __import__("re").search(match, err), (argv, err)
    assert m.read_bytes() == before and not (tmp_path / "r.json").exists()
    # a model whose arrays live in its .npz sibling: the sibling is an input too (re-review: it was overwritten)
    from rcmdp_lp import load_model

    save_model(_model(), tmp_path / "big.json", npz=True)
    (sib,) = tmp_path.glob("big.*.npz")
    for argv in (["train", str(tmp_path / "big.json"), "--variant", "robust-constrained", "--iterations", "2",
                  "--out", str(sib)], ["certify", str(tmp_path / "big.json"), str(pol), "--out", str(sib)],
                 ["solve", str(tmp_path / "big.json"), "--method", "rcmdp", "--save-reference", str(sib)]):
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert "is the MODEL's .npz archive" in err and "\n" not in err, (argv, err)
    assert load_model(tmp_path / "big.json").digest() == _model().digest()


def test_an_infeasible_models_result_saves_and_loads(tmp_path):
    from rcmdp_pg import PGResult, train

    m = _model().replace(constraint_costs=np.ones((2, 2)), budget=1.0)  # uhat = 10 for every policy > 1
    r = train(m, variant="robust-constrained", iterations=5, rng=0)
    assert r.epigraph["status"] == "infeasible" and r.epigraph["b_lo"] == np.inf, r.epigraph
    for suffix in (".json", ".npz"):  # before: "Out of range float values are not JSON compliant" after the work
        r.save(tmp_path / f"r{suffix}")
        back = PGResult.load(tmp_path / f"r{suffix}")
        assert back.same_as(r) and back.epigraph["lower_bound"] == np.inf, back.epigraph


@pytest.mark.parametrize("algorithm", ["epigraph", "paper", "lagrangian"])
def test_monte_carlo_sizes_are_refused_up_front_on_every_algorithm(algorithm):
    from rcmdp_pg import PGConfig, train

    m = _model()
    if algorithm != "paper":  # the printed Algorithm 1 samples one episode per iteration, whatever batch_size says
        with pytest.raises(ValueError, match=r"`config.batch_size` x horizon must be at most"):
            train(m, variant="robust-constrained", gradient="monte-carlo", iterations=1, algorithm=algorithm,
                  config=PGConfig(horizon=10**5, batch_size=10**4))
    with pytest.raises(ValueError, match=r"the Monte Carlo horizon must be at most 1,000,000 steps, got 6,907,752"):
        train(m.replace(gamma=1 - 1e-6), variant="robust-constrained", gradient="monte-carlo", iterations=1,
              algorithm=algorithm)


def test_csr_sampler_memory_grows_with_nnz_and_draws_as_dense():
    from scipy import sparse as sp

    from rcmdp_pg._paper import _draw
    from rcmdp_pg._train import _CSRSampler, _sample_rows

    rng = np.random.default_rng(0)
    S, A = 3000, 2
    K = sp.lil_array((S * A, S))
    for r_ in range(S * A):
        K[r_, (r_ // A + 1) % S] = 1.0
    K[5, :] = 1.0 / S  # one dense row (an unvisited pair's uniform row): before, S*A x S entries were allocated
    K[7, :] = 0.0
    K[7, 3], K[7, 9] = 0.5, 0.5 - 2**-53  # a row whose float total is below 1: u can land above it
    K = K.tocsr()
    smp = _CSRSampler(K, A)
    assert smp.cum.size == K.nnz and smp.idx.size == K.nnz
    s, a, u = rng.integers(0, S, 4000), rng.integers(0, A, 4000), rng.random(4000)
    s[:1000], a[:1000] = 2, 1  # row 5
    s[1000:1100], a[1000:1100] = 3, 1  # row 7
    u[1000:1010] = 1 - 2**-54  # above row 7's total: the draw is its last positive entry, not column S - 1
    u[1010:1020] = 0.0  # the first positive entry, not a leading zero-probability column
    dense = K.toarray()
    cdf = np.cumsum(dense, axis=1)
    got = smp(s, a, u)
    want = _sample_rows(cdf[s * A + a], u)
    assert np.array_equal(got, want)
    assert np.array_equal(want, [_draw(cdf[r_], x) for r_, x in zip(s * A + a, u)])  # the paper's walker too
    assert np.all(dense[s * A + a, got] > 0), "a zero-probability next state was drawn"
    assert set(got[1000:1010]) == {9} and set(got[1010:1020]) == {3}


def test_a_margin_beyond_the_constraints_range_and_huge_references():
    from rcmdp_pg import PGConfig, check_optimality, regression_check, train

    m = _model()
    with pytest.raises(ValueError, match=r"`config.budget_margin` must be at most \|d0\| \+ max\|d\| / \(1 - gamma\)"):
        train(m, variant="robust-constrained", algorithm="lagrangian", iterations=2,
              config=PGConfig(budget_margin=1e308))  # before: FloatingPointError
    pi = np.full((2, 2), 0.5)
    for ref in (10**400, (0.0, 10**400)):
        with pytest.raises(ValueError, match=r"`reference`"):
            check_optimality(m, pi, reference=ref)  # before: OverflowError
    with pytest.raises(ValueError, match=r"`reference` must be finite"):
        regression_check(m, pi, 10**400)


def test_certificate_strings_cannot_cost_four_bytes_a_character_or_flood_the_output(tmp_path, capsys):
    """Re-review: one 50 MB string with a single non-ASCII character (or its \\u escape) passed the counts and
    cost about 1 GB; its whole repr went into the failure line; a 50 MB `method` verified as ok."""
    import json

    from rcmdp_lp import certify, save_model, verify_report
    from rcmdp_lp._limits import certificate_count_error
    from rcmdp_lp._verify import _seal

    m = _model()
    base = json.loads(certify(m, np.full((2, 2), 0.5)).to_json())
    assert certificate_count_error(json.dumps(base), 2, 2, 0) is None  # a genuine one: ASCII, no escapes
    n = 2_000_000
    raw = dict(base, which="a" * n + "\U0001F600")
    raw["seal"] = _seal(raw)
    for text, match in ((json.dumps(raw), "backslash escapes"), (json.dumps(raw, ensure_ascii=False), "outside ASCII")):
        assert match in certificate_count_error(text, 2, 2, 0)
        rep = verify_report(m, text)
        assert not rep.ok and any(match in f for f in rep.failures), rep.failures
    long_method = dict(base, method="a" * n)
    long_method["seal"] = _seal(long_method)
    rep = verify_report(m, json.dumps(long_method))
    assert not rep.ok and any("`method` must be a string of at most 200 characters" in f for f in rep.failures)
    assert max(len(f) for f in rep.failures) < 300, "the failure line repeats the hostile field"
    odd = dict(base, which="a" * n)
    odd["seal"] = _seal(odd)
    mp = tmp_path / "m.json"
    save_model(m, mp)
    (tmp_path / "c.json").write_text(json.dumps(odd))
    assert cli.main(["verify", str(mp), str(tmp_path / "c.json")]) == 1
    out = capsys.readouterr().out
    assert "`which` must be 'cost' or 'constraint'" in out and len(out) < 2000, len(out)
