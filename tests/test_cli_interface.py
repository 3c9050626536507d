"""One interface for the ``rcmdp`` command line (issue 9, section 8, and the ``--config`` items of section 5).

The subprocess cases run ``python -m rcmdp_lp ...`` (so every one of them also
checks that the package runs as a module) and are started together by one
module-scoped fixture, as in tests/test_cli.py; each test asserts the exit
code, stdout, and stderr (one line ``rcmdp: error: <file>: <problem>`` for
bad input, never a traceback). Numbers printed by the CLI are compared with
an independent in-process route (value iteration, a linear solve, the saved
files). In-process tests walk the parser (help on every option, ``--json``
on every command), fuzz ``--config`` files, and time the progress lines.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
import types
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import rcmdp_lp
from rcmdp_lp import cli, evaluate, load_model, load_policy, robust_evaluate
from rcmdp_lp._io import example_paths

EX_MODEL, EX_POLICY = example_paths()
TINY = ["--quick", "--iterations", "20", "--episodes", "20", "--models", "5", "--reference-time", "0"]


# ---------------------------------------------------------------------------
# the subprocess batch
# ---------------------------------------------------------------------------
def _files(d: Path) -> dict[str, Path]:
    f: dict[str, Path] = {}

    def w(name: str, data: str | bytes) -> None:
        f[name] = d / name
        if isinstance(data, bytes):
            f[name].write_bytes(data)
        else:
            f[name].write_text(data)

    w("cfg_null.json", "null")
    w("cfg_list.json", "[1, 2]")
    w("cfg_string.json", '"inventory"')
    w("cfg_kwargs.json", json.dumps({"domain_kwargs": {"S": 6, "colour": "red"}}))
    w("cfg_field.json", json.dumps({"n": 0}))
    w("cfg_latin1.json", '{"domain": "caf\xe9"}'.encode("latin-1"))
    from rcmdp_lp import certify

    m = load_model(EX_MODEL)
    w("cert.json", certify(m, load_policy(EX_POLICY, m)).to_json())
    return f


def _cases(d: Path, f: dict[str, Path]) -> dict[str, tuple[list[str], Path]]:
    """name -> (arguments after ``python -m rcmdp_lp``, working directory)."""
    s = {k: str(v) for k, v in f.items()}
    cases: dict[str, tuple[list[str], Path]] = {
        "version": (["--version"], d),
        "json_certify": (["certify", "--example", "--json"], d),
    }
    for name in ("null", "latin1"):  # the other bad files run in process (the same error funnel, no import cost)
        cases[f"cfg_{name}"] = (["study", "--config", s[f"cfg_{name}.json"], "--quick", "--out", str(d / "never")], d)
    if shutil.which("git"):
        repo = d / "repo"
        repo.mkdir()
        subprocess.run(["git", "init", "-q", str(repo)], check=True)
        cases["demo_in_checkout"] = (["demo", *TINY], repo)
    return cases


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli_interface")
    files = _files(d)
    procs = {}
    for name, (argv, cwd) in _cases(d, files).items():
        procs[name] = (subprocess.Popen([sys.executable, "-m", "rcmdp_lp", *argv], stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True, cwd=cwd), cwd)
    out = {}
    for name, (p, cwd) in procs.items():
        so, se = p.communicate(timeout=600)
        out[name] = types.SimpleNamespace(rc=p.returncode, out=so, err=se, files=files, dir=d, cwd=cwd)
    return out


def _inproc(capsys, argv: list[str], d: Path | None = None):
    """``cli.main(argv)`` in this process, in the shape of a subprocess result."""
    code = cli.main(argv)
    cap = capsys.readouterr()
    return types.SimpleNamespace(rc=code, out=cap.out, err=cap.err, dir=d)


def _no_traceback(r) -> None:
    assert "Traceback" not in r.err and "Traceback" not in r.out, r.err


def _one_error_line(r, path: Path, *fragments: str) -> str:
    assert r.rc == 2, (r.rc, r.out, r.err)
    assert r.out == "", r.out
    _no_traceback(r)
    lines = r.err.splitlines()
    assert len(lines) == 1, f"expected one stderr line, got {lines!r}"
    assert lines[0].startswith(f"rcmdp: error: {path}: "), lines[0]
    for frag in fragments:
        assert frag in lines[0], (frag, lines[0])
    return lines[0]


def _json_object(r, code: int = 0) -> dict:
    assert r.rc == code, (r.rc, r.err[-2000:])
    _no_traceback(r)
    doc = json.loads(r.out)
    assert isinstance(doc, dict), type(doc)
    return doc


# ---------------------------------------------------------------------------
# python -m rcmdp_lp
# ---------------------------------------------------------------------------
def test_python_dash_m_rcmdp_lp_runs_the_cli(runs):
    r = runs["version"]
    assert r.rc == 0 and r.out.strip() == f"rcmdp {rcmdp_lp.__version__}" and r.err == "", (r.rc, r.out, r.err)
    doc = _json_object(runs["json_certify"])
    m = load_model(EX_MODEL)
    u = robust_evaluate(m, load_policy(EX_POLICY, m), which="constraint", method="vi", tol=1e-13).value
    # the exact bracket from the module run contains the value-iteration value (tolerance 1e-9)
    assert Fraction(doc["lower"]) - Fraction(1, 10**9) <= Fraction(u) <= Fraction(doc["upper"]) + Fraction(1, 10**9)
    assert doc["command"] == "certify" and doc["verdict"] == "meets" and doc["exit_code"] == 0, doc


# ---------------------------------------------------------------------------
# --json on every command, help on every option
# ---------------------------------------------------------------------------
def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def test_every_option_of_every_command_has_help():
    cmds = _commands()
    assert {"evaluate", "certify", "verify", "solve", "train", "demo", "study", "sweep"} <= set(cmds), sorted(cmds)
    missing = []
    for name, p in cmds.items():
        for act in p._actions:
            if isinstance(act, argparse._HelpAction):
                continue
            text = act.help
            if not isinstance(text, str) or not text.strip() or text == argparse.SUPPRESS:
                missing.append(f"{name} {'/'.join(act.option_strings) or act.dest}")
    assert missing == [], f"options without help: {missing}"


def test_every_command_has_json():
    without = [name for name, p in _commands().items()
               if not any("--json" in a.option_strings for a in p._actions)]
    assert without == [], f"commands without --json: {without}"


def test_json_evaluate_and_solve(capsys):
    m = load_model(EX_MODEL)
    pi = load_policy(EX_POLICY, m)
    doc = _json_object(_inproc(capsys, ["evaluate", "--example", "--json"]))
    vi = robust_evaluate(m, pi, which="constraint", method="vi", tol=1e-12).value
    assert doc["command"] == "evaluate" and doc["exit_code"] == 0
    assert abs(doc["worst_case"]["constraint"] - vi) <= 1e-9 * max(1.0, abs(vi)), (doc["worst_case"], vi)
    doc = _json_object(_inproc(capsys, ["solve", str(EX_MODEL), "--method", "mdp", "--json"]))
    assert doc["command"] == "solve" and doc["status"] and doc["exit_code"] == 0, doc
    # the reported optimum is the value of the reported policy (own linear solve, relative 1e-9)
    own = evaluate(m, np.asarray(doc["policy"])).value
    assert abs(doc["value"] - own) <= 1e-9 * max(1.0, abs(own)), (doc["value"], own)


def test_json_verify_is_an_object(runs, capsys):
    doc = _json_object(_inproc(capsys, ["verify", "--example", str(runs["version"].files["cert.json"]), "--json"]))
    assert doc["valid"] is True, doc


def test_json_train_matches_the_saved_result(tmp_path, capsys):
    from rcmdp_pg import PGResult

    doc = _json_object(_inproc(capsys, ["train", str(EX_MODEL), "--variant", "robust-unconstrained",
                                        "--iterations", "20", "--out", str(tmp_path / "train.json"), "--json"]))
    res = PGResult.load(tmp_path / "train.json")
    assert doc["command"] == "train" and doc["status"] == res.status == "completed"
    assert doc["iterations"] == res.iterations == 20 and doc["lam"] == float(res.lam)
    assert doc["model_digest"] == load_model(EX_MODEL).digest() == res.model_digest
    assert doc["last"]["uhat"] == float(res.history["uhat"][-1]), (doc["last"], res.history["uhat"][-1])


def test_json_sweep_uses_the_canonical_domain_name(tmp_path, capsys):
    doc = _json_object(_inproc(capsys, ["sweep", "--domains", "river-swim", "--seeds", "0", "--variants",
                                        "robust-constrained", "--quick", "--iterations", "20", "--jobs", "1",
                                        "--out", str(tmp_path / "sweep"), "--json", "--no-progress"]))
    key = "river_swim__seed0__robust-constrained"
    assert doc["command"] == "sweep" and doc["computed"] == [key] and doc["skipped"] == [], doc
    assert [r["domain"] for r in doc["summary"]] == ["river_swim"], doc["summary"]
    rec = json.loads((Path(doc["out_dir"]) / "runs" / f"{key}.json").read_text())
    assert doc["summary"][0]["worst_case_constraint_mean"] == rec["robust_constraint"], (doc["summary"], rec)


@pytest.mark.slow  # about 9-10 s (default suite budget)
def test_json_study_uses_the_canonical_domain_name(tmp_path, capsys):
    out = tmp_path / "study"
    doc = _json_object(_inproc(capsys, ["study", "--domain", "river-swim", *TINY, "--out", str(out), "--json",
                                        "--no-progress"]))
    assert doc["format"] == "rcmdp-study-v1" and doc["config"]["domain"] == "river_swim"
    assert json.loads((out / "river_swim_study.json").read_text()) == doc
    assert sorted(p.name for p in out.glob("river*.png")) == ["river_swim_constraints.png", "river_swim_returns.png"]
    assert not list(out.glob("river-swim*")), sorted(p.name for p in out.iterdir())


# ---------------------------------------------------------------------------
# domain names: hyphens in, underscores out
# ---------------------------------------------------------------------------
def test_domain_names_one_spelling(capsys):
    from rcmdp_pg._sweep import make_specs
    from rcmdp_pg.study import DOMAIN_NAMES, default_config

    for name in DOMAIN_NAMES:
        hyph = name.replace("_", "-")
        assert default_config(hyph).domain == default_config(name).domain == name
        assert [s.key for s in make_specs([hyph], [0], ["robust-constrained"])] == [
            f"{name}__seed0__robust-constrained"]
    assert cli.main(["study", "--domain", "machine-replacement", "--show-config"]) == 0
    hy = capsys.readouterr().out
    assert cli.main(["study", "--domain", "machine_replacement", "--show-config"]) == 0
    assert capsys.readouterr().out == hy and json.loads(hy)["domain"] == "machine_replacement"
    helps = {n: " ".join(a.help for a in p._actions if {"--domain", "--domains"} & set(a.option_strings))
             for n, p in _commands().items() if n in ("study", "sweep")}
    for n, text in helps.items():
        assert all(d in text for d in DOMAIN_NAMES), (n, text)
    assert cli.main(["study", "--domain", "chess", "--show-config"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "river_swim" in err and "chess" in err, err


# ---------------------------------------------------------------------------
# rcmdp demo writes nothing git would see; short table on stdout, full table in the folder
# ---------------------------------------------------------------------------
def test_demo_in_a_checkout_leaves_git_clean(runs):
    if "demo_in_checkout" not in runs:
        pytest.skip("git is not installed")
    r = runs["demo_in_checkout"]
    assert r.rc == 0, r.err[-3000:]
    _no_traceback(r)
    status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=all"], cwd=r.cwd,
                            capture_output=True, text=True, check=True).stdout
    assert status == "", status
    out = r.cwd / "rcmdp_results" / "demo"
    assert (out / "inventory_table.md").is_file() and (out / "inventory_study.json").is_file()
    assert not (r.cwd / "rcmdp_demo").exists()
    # stdout: a short table (9 columns); the results folder: the full one (25 columns)
    head = next(ln for ln in r.out.splitlines() if ln.startswith("| variant"))
    full = next(ln for ln in (out / "inventory_table.md").read_text().splitlines() if ln.startswith("| variant"))
    assert head.count("|") - 1 == 9 and full.count("|") - 1 == 25, (head, full)
    assert "full table: rcmdp_results/demo/inventory_table.md" in r.out, r.out
    from rcmdp_pg.study import LABELS, _fmt

    doc = json.loads((out / "inventory_study.json").read_text())
    for v in doc["variants"]:  # each short-table row holds the study's worst-case constraint value and verdict
        if "@" in v["name"]:  # the comparison rows of other algorithms (issue 11)
            continue
        row = next(ln for ln in r.out.splitlines() if ln.startswith(f"| {LABELS[v['variant']]} |"))
        assert f"| {_fmt(v['robust_constraint'])} | {v['verdict']} |" in row, (row, v["robust_constraint"])
    # stderr is a pipe: plain progress lines ending with the last stage, no bar
    steps = [ln for ln in r.err.splitlines() if re.match(r"\[\d+/\d+\] ", ln)]
    assert "\r" not in r.err and steps and re.match(r"\[(\d+)/\1\]", steps[-1]) and "figures" in steps[-1], r.err


def test_study_verbose_prints_the_full_table(tmp_path, monkeypatch, capsys):
    from rcmdp_pg import _cli_study
    from rcmdp_pg.study import QUICK_CONFIG, run_study

    res = run_study(QUICK_CONFIG.replace(iterations=20, episodes=20, posterior_models=5, reference_time_limit=0,
                                         variants=("robust-constrained",), shifts=False),
                    out_dir=tmp_path, progress=False)
    monkeypatch.setattr("rcmdp_pg.study.run_study", lambda *a, **k: res)
    assert _cli_study.main(["demo", "--verbose", "--no-progress", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert res.table_markdown() in out and res.claims_markdown() in out
    assert _cli_study.main(["demo", "--no-progress", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert res.short_table_markdown() in out and res.table_markdown() not in out
    assert res.claims[0].evidence not in out and res.claims[0].statement in out


# ---------------------------------------------------------------------------
# certify: decimals by default, the exact p/q with --verbose and --json
# ---------------------------------------------------------------------------
_PQ = re.compile(r"\d+/\d+")


def _numeric_lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.split(" ", 1)[0] in ("bracket", "exact", "budget", "threshold",
                                                                       "verdict")]


def test_certify_text_shows_decimals_and_verbose_the_exact_fractions(capsys):
    from rcmdp_lp import certify

    m = load_model(EX_MODEL)
    pi = load_policy(EX_POLICY, m)
    for extra in ([], ["--which", "cost", "--threshold", "1/3"]):
        code = cli.main(["certify", "--example", *extra])
        plain = capsys.readouterr().out
        assert code in (0, 1)
        lines = _numeric_lines(plain)
        assert len(lines) >= 3 and not any(_PQ.search(ln) for ln in lines), lines
        assert "as p/q" not in plain
        assert cli.main(["certify", "--example", "--verbose", *extra]) == code
        verbose = capsys.readouterr().out
        which = "cost" if extra else "constraint"
        cert = certify(m, pi, which=which, **({"threshold": Fraction(1, 3)} if extra else {}))
        lo, hi = Fraction(cert.lower), Fraction(cert.upper)
        exact = {f"{lo.numerator}/{lo.denominator}", f"{hi.numerator}/{hi.denominator}"}
        assert exact <= set(_PQ.findall(verbose)), (exact, verbose)
        # the printed decimals bracket the exact bounds (outward rounding)
        b = next(ln for ln in lines if ln.startswith("bracket")).split()
        assert Fraction(b[1]) <= lo <= hi <= Fraction(b[5]), (b, lo, hi)
        assert cli.main(["certify", "--example", "--json", *extra]) == code
        doc = json.loads(capsys.readouterr().out)
        assert Fraction(doc["lower"]) == lo and Fraction(doc["upper"]) == hi
    assert "(= 1/3)" in verbose and "0.333333333333333..." in plain and "(= 1/3)" not in plain


# ---------------------------------------------------------------------------
# --config: one line naming the file, exit 2
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("name, fragment", [
    ("null", "expected a JSON object of StudyConfig fields, got null"),
    ("list", "expected a JSON object of StudyConfig fields, got a list"),
    ("string", "expected a JSON object of StudyConfig fields, got a string"),
    ("kwargs", "`domain_kwargs` has unknown argument(s) ['colour'] for domain inventory"),
    ("field", "`n` must be a positive integer"),
    ("latin1", "not UTF-8 text (byte 0xe9 at offset 15)"),  # len(b'{"domain": "caf') == 15
])
def test_bad_config_file_is_one_line_naming_the_file(runs, capsys, name, fragment):
    files, d = runs["version"].files, runs["version"].dir
    path = files[f"cfg_{name}.json"]
    for r in [runs[f"cfg_{name}"]] if f"cfg_{name}" in runs else []:  # a real process: no traceback
        _one_error_line(r, path, fragment)
    r = _inproc(capsys, ["study", "--config", str(path), "--quick", "--out", str(d / "never")])
    _one_error_line(r, path, fragment)
    assert not (d / "never").exists()  # refused before any work


def test_config_flag_errors_name_the_flag(capsys):
    assert cli.main(["demo", "--seed", "-3", "--show-config"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rcmdp: error: --seed: `seed` must be a non-negative integer") and err.count("\n") == 1


_FIELD_VALUES = {
    "domain": st.sampled_from(["inventory", "river-swim", "garnet", "chess", 3, None]),
    "domain_kwargs": st.one_of(st.none(), st.just([]),
                               st.dictionaries(st.sampled_from(["S", "gamma", "colour", "A", "branching"]),
                                               st.sampled_from([2, 4, 0.5, "x", -1, True, None]), max_size=3)),
    "n": st.sampled_from([1, 100, 0, -5, 2.5, "100", True, 10**80]),
    "delta": st.sampled_from([0.9, 1e-3, 0.0, 1.5, "0.9", None, 10**400]),
    "seed": st.sampled_from([0, 7, -1, 2**64, 1.0, False]),
    "variants": st.sampled_from([["robust-constrained"], "robust-constrained", [], ["robust"], 5, [[1]]]),
    "gradient": st.sampled_from(["exact", "monte-carlo", "sgd", 1]),
    "iterations": st.sampled_from([10, 0, 3.0, None]),
    "pg": st.sampled_from([{}, {"a": 2.0}, {"a": -1.0}, {"foo": 1}, [], None]),
    "budget_position": st.sampled_from([0.5, 1.0, 0.0, 2.0, float("nan")]),
    "budget_margin": st.sampled_from([0.01, -0.1, "x"]),
    "episodes": st.sampled_from([5, 0, 1e3]),
    "horizon": st.sampled_from([None, 10, 0, 1.5]),
    "posterior_models": st.sampled_from([3, 0, "3"]),
    "prior": st.sampled_from([None, 0.5, 0.0, -1.0, float("inf")]),
    "shifts": st.sampled_from([True, False, 0, "yes"]),
    "reference_time_limit": st.sampled_from([0, 5.0, -1.0, None]),
    "reference_tol": st.sampled_from([1e-4, 0.0, "tiny"]),
    "domian": st.just("inventory"),
}


@st.composite
def config_files(draw):
    """Bytes of a --config file: mostly JSON objects of StudyConfig fields (valid or not), sometimes not."""
    kind = draw(st.sampled_from(["object"] * 6 + ["scalar", "list", "truncated", "latin1", "bom", "deep"]))
    keys = draw(st.lists(st.sampled_from(sorted(_FIELD_VALUES)), max_size=4, unique=True))
    doc = {k: draw(_FIELD_VALUES[k]) for k in keys}
    text = json.dumps(doc)
    if kind == "scalar":
        text = json.dumps(draw(st.one_of(st.none(), st.booleans(), st.integers(), st.text(max_size=5))))
    elif kind == "list":
        text = json.dumps([doc])
    elif kind == "truncated":
        text = text[: max(1, len(text) // 2)]
    elif kind == "deep":
        text = "[" * 100_000 + "]" * 100_000
    data = text.encode("utf-8")
    if kind == "latin1":
        data = json.dumps({"domain": "caf\xe9"}, ensure_ascii=False).encode("latin-1")
    elif kind == "bom":  # a leading BOM is read like model and policy files: the same document
        data = b"\xef\xbb\xbf" + data
    return doc if kind in ("object", "bom") else None, data


def _expected_config(doc: dict):
    """What the file should give, by the library route: a StudyConfig, or None for a ValueError-family error."""
    from rcmdp_lp import domains
    from rcmdp_pg.study import StudyConfig, default_config

    if set(doc) - set(StudyConfig.__dataclass_fields__):
        return None
    over = dict(doc)
    try:
        cfg = default_config(over.pop("domain", "inventory"), **over)
        domains.make(cfg.domain, **cfg.domain_kwargs)
    except (TypeError, ValueError):
        return None
    return cfg


@given(case=config_files())
def test_config_fuzz_loads_the_same_config_or_one_line_naming_the_file(case):
    from rcmdp_pg.study import StudyConfig

    doc, data = case
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "cfg.json"
        path.write_bytes(data)
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = cli.main(["study", "--config", str(path), "--show-config"])
    expected = None if doc is None else _expected_config(doc)
    if expected is None:
        assert code == 2 and out.getvalue() == "", (code, out.getvalue(), err.getvalue())
        lines = err.getvalue().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"rcmdp: error: {path}: "), lines
    else:
        assert code == 0 and err.getvalue() == "", (code, err.getvalue())
        assert StudyConfig.from_dict(json.loads(out.getvalue())) == expected


# ---------------------------------------------------------------------------
# progress: a line every few seconds when stderr is not a terminal
# ---------------------------------------------------------------------------
def test_heartbeat_fills_silences_and_is_reset_by_lines():
    from rcmdp_lp._cli_progress import Heartbeat

    s = io.StringIO()
    hb = Heartbeat(s, every=0.1, label="x")
    hb.set("the long stage")
    time.sleep(0.55)
    hb.write("a real line")
    n_before = s.getvalue().count("still working")
    hb.stop()
    lines = s.getvalue().splitlines()
    assert n_before >= 2 and all(ln.endswith("still working: the long stage") for ln in lines[:-1]), lines
    assert lines[-1] == "a real line"
    with pytest.raises(ValueError, match="`every` must be a positive number of seconds, got 0"):
        Heartbeat(s, every=0)


def _stamps(lines: list[str]) -> list[float]:
    return [float(re.match(r"\[\d+/\d+\]\s+([0-9.]+)s ", ln).group(1)) for ln in lines]


def test_study_reference_search_reports_progress_on_a_pipe(monkeypatch, capsys):
    """The reference stage of the study (silent before issue 9) writes a line at least every `every` seconds."""
    from rcmdp_lp import _cli_progress
    from rcmdp_pg.study import QUICK_CONFIG, run_study

    every = 0.4
    monkeypatch.setattr(_cli_progress, "PROGRESS_EVERY", every)
    # a tolerance the search cannot reach, so that it runs its whole time limit (with the McCormick switch the
    # quick inventory's bracket closes at the default tolerance in about 0.6 s)
    cfg = QUICK_CONFIG.replace(iterations=20, episodes=20, posterior_models=5, reference_time_limit=2.5,
                               reference_tol=1e-12, variants=("robust-constrained",), shifts=False)
    run_study(cfg, progress=None)
    lines = capsys.readouterr().err.splitlines()
    i = next(k for k, ln in enumerate(lines) if "posterior:" in ln)
    j = next(k for k, ln in enumerate(lines) if "reference bracket [" in ln)
    during = lines[i + 1:j]
    assert len(during) >= 3 and all("reference" in ln for ln in during), lines
    gaps = np.diff(_stamps(lines))
    # tolerance: the interval plus 1.5 s of scheduling delay on a loaded 2-core machine
    assert gaps.max() <= every + 1.5, (gaps.max(), lines)


def test_train_progress_lines_are_time_based_on_a_pipe():
    from rcmdp_pg._cli import _Progress

    s = io.StringIO()
    p = _Progress(100, 1.0, s, quiet=False, every=0.1)
    rec = {"lagrangian": 1.0, "uhat": 0.5, "lam": 0.0}
    for k in range(4):  # iterations 1..4: not multiples of 100 // 20 = 5, but each 0.25 s after the last line
        p(k, rec)
        time.sleep(0.25)
    time.sleep(0.3)  # one slow iteration: the heartbeat speaks
    p.close()
    text = s.getvalue()
    assert all(f"iter {k}/100" in text for k in (1, 2, 3, 4)), text
    assert "rcmdp train" in text and "still working: iteration 5/100" in text, text


def test_solve_progress_fills_the_lagrangian_phase_on_a_pipe():
    from rcmdp_lp._cli_solve import _ProgressLine

    s = io.StringIO()
    p = _ProgressLine(s, every=0.1)
    time.sleep(0.45)  # no branch-and-bound report yet (the Lagrangian phase reports nothing)
    p.close()
    lines = s.getvalue().splitlines()
    assert len(lines) >= 2 and all(ln.startswith("rcmdp solve:") and "still working: Lagrangian" in ln
                                   for ln in lines), lines


def test_train_refuses_bad_seed_and_missing_folder_before_training(tmp_path, capsys):
    out = tmp_path / "no_such_folder" / "r.json"
    r = _inproc(capsys, ["train", str(EX_MODEL), "--variant", "robust-unconstrained", "--out", str(out)])
    _one_error_line(r, out, "--out: the folder", "does not exist")
    assert not out.parent.exists()
    r = _inproc(capsys, ["train", str(EX_MODEL), "--variant", "robust-unconstrained", "--seed", "-1",
                         "--out", str(tmp_path / "r.json")])
    assert r.rc == 2 and r.err == "rcmdp: error: --seed must be a non-negative integer, got -1\n", r.err
    assert not (tmp_path / "r.json").exists()


def test_train_paper_needs_monte_carlo_in_the_clis_words(tmp_path, capsys):
    """Regression (new-user review): `--algorithm paper` with the default exact gradient was refused with the
    Python names (``gradient='exact'``) and only after the model was read; now the CLI's options, before."""
    out = tmp_path / "r.json"
    r = _inproc(capsys, ["train", str(tmp_path / "no_model.json"), "--variant", "robust-constrained",
                         "--algorithm", "paper", "--out", str(out)])
    assert r.rc == 2 and r.err == ("rcmdp: error: --algorithm paper (Algorithm 1 as printed) is Monte Carlo: it "
                                   "needs --gradient monte-carlo, got --gradient exact\n"), r.err
    assert not out.exists()


def test_solve_cmdp_names_the_solver_that_answered(capsys, monkeypatch):
    """Regression: `rcmdp solve --method cmdp` printed "Clarabel" even when the HiGHS fallback answered."""
    import dataclasses

    from rcmdp_lp import _reference
    from rcmdp_lp._cli_solve import _solver_name

    assert _solver_name("occupancy-lp/highs") == "occupancy LP, HiGHS"
    assert _solver_name("occupancy-lp/clarabel") == "occupancy LP, Clarabel"
    assert _solver_name("lagrangian-pi") == "Lagrangian dual, policy iteration"
    assert "(Lagrangian dual, policy iteration)" in _inproc(capsys, ["solve", str(EX_MODEL), "--method", "cmdp"]).out
    real = _reference.solve_cmdp
    monkeypatch.setattr(_reference, "solve_cmdp",
                        lambda *a, **k: dataclasses.replace(real(*a, **k), method="occupancy-lp/highs"))
    r = _inproc(capsys, ["solve", str(EX_MODEL), "--method", "cmdp"])
    assert "(occupancy LP, HiGHS)" in r.out and "Clarabel" not in r.out, r.out


def test_threshold_exponent_is_bounded_before_arithmetic():
    """Regression: ``--threshold 1e100000000`` (and ``certify(..., threshold="1e100000000")``) built
    10**100000000 before any check and ran for minutes; now one line, exit 2, at once."""
    import time

    from rcmdp_lp._validation import as_fraction

    t = time.perf_counter()
    for text in ("1e100000000", "1e-100000000", "2E+0000000000000000001"):
        with pytest.raises(ValueError, match=r"exponent beyond \+-10000"):
            as_fraction(text, "threshold")
    assert as_fraction("2.5e3", "threshold") == 2500 and as_fraction("1e-3", "t") == Fraction(1, 1000)
    assert cli.main(["certify", "--example", "--threshold", "1e100000000"]) == 2
    assert time.perf_counter() - t < 10.0


def test_progress_without_threads_goes_on_silently(monkeypatch):
    """Regression (exact-worker robustness review): under a process limit that forbids threads, ``rcmdp solve``
    without ``--quiet`` exited 3 ("internal error ... can't start new thread") from the progress line's thread;
    the heartbeat now runs without its "still working" lines, and its lines written directly still appear."""
    import io
    import threading

    from rcmdp_lp._cli_progress import Heartbeat

    def refuse(self):
        raise RuntimeError("can't start new thread")

    monkeypatch.setattr(threading.Thread, "start", refuse)
    out = io.StringIO()
    hb = Heartbeat(out, every=0.01)
    hb.write("a line")
    hb.stop()
    assert out.getvalue() == "a line\n"


def test_solve_exits_3_when_the_solution_fails_its_own_check(capsys, tmp_path):
    """``rcmdp solve --method mdp|cmdp|robust`` printed the solver's numbers with exit 0 whatever ``ok()`` said;
    beside an unused action of cost 1e11 the CMDP's 8.39 (optimum 8.13) came out as the answer. Now a solution
    that fails ``ok()`` is marked NOT VERIFIED, with one line on stderr and exit 3; one that passes exits 0."""
    from rcmdp_lp import L1Ball, RCMDP, save_model

    P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.1, 0.9]]])
    for F, want in ((10.0, 0), (1e11, 3)):
        m = RCMDP(transitions=np.concatenate([P, P[:, :1]], axis=1), costs=[[1.0, 2.0, F], [3.0, 0.5, F]],
                  constraint_costs=[[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]], budget=3.0, gamma=0.9, initial=[1.0, 0.0],
                  ambiguity=L1Ball(0.2))
        path = tmp_path / f"m{want}.json"
        save_model(m, path)
        r = _inproc(capsys, ["solve", str(path), "--method", "cmdp"])
        assert r.rc == want, (F, r.rc, r.out, r.err)
        if want:
            assert "NOT VERIFIED" in r.out and r.err.count("\n") == 1, (r.out, r.err)
            assert r.err.startswith("rcmdp: error: the cmdp solution failed its own check"), r.err
        else:
            assert "NOT VERIFIED" not in r.out and r.err == "", r.err
        j = json.loads(_inproc(capsys, ["solve", str(path), "--method", "cmdp", "--json"]).out)
        assert j["ok"] is (want == 0) and j["exit_code"] == want, j
        for method in ("mdp", "robust"):  # these solve such a model exactly now
            assert _inproc(capsys, ["solve", str(path), "--method", method]).rc == 0
