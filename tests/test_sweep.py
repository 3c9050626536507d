"""Sweeps (issue 6, item 5): resume, joblib and Dask give the serial results bit for bit."""

from __future__ import annotations

import json
import os
import sys

import numpy as np
import pytest

from rcmdp_lp import estimate, robust_evaluate
from rcmdp_lp import domains
from rcmdp_pg._sweep import comparable, make_specs, run_one, sweep

SMALL = dict(quick=True, iterations=120)
DOMS = ["inventory", "river-swim"]
SEEDS = [0, 1]
VARS = ["robust-unconstrained", "robust-constrained"]


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    res = sweep(DOMS, SEEDS, VARS, out_dir=out, jobs=1, progress=False, **SMALL)
    return res, out


def _by_key(res):
    return {r["key"]: comparable(r) for r in res.records}


def test_serial_sweep_writes_one_file_per_run(serial):
    res, out = serial
    keys = sorted(s.key for s in make_specs(DOMS, SEEDS, VARS, **SMALL))
    assert len(keys) == 8
    assert sorted(res.computed) == keys and res.skipped == ()
    assert sorted(p.stem for p in (out / "runs").glob("*.json")) == keys
    for k in keys:
        rec = json.loads((out / "runs" / f"{k}.json").read_text())
        assert comparable(rec) == _by_key(res)[k]
    assert (out / "sweep_summary.md").read_text().count("| inventory |") == 2


def test_run_record_values_recomputed(serial):
    res, _ = serial
    rec = next(r for r in res.records if r["key"] == "river_swim__seed1__robust-constrained")
    dom = domains.river_swim()
    counts = dom.sample_counts(rec["spec"]["n"], rng=1)
    m = dom.model
    est = estimate(counts, costs=m.costs, constraint_costs=m.constraint_costs, budget=rec["d0"], gamma=m.gamma,
                   initial=m.initial, delta=rec["spec"]["delta"])
    assert est.digest() == rec["model_digest"]
    pi = np.array(rec["policy"])
    # value iteration route (the record used adversary policy iteration); tolerance 1e-7 relative
    u = robust_evaluate(est, pi, which="constraint", method="vi", tol=1e-12).value
    assert abs(u - rec["robust_constraint"]) <= 1e-7 * max(1.0, abs(u)), (u, rec["robust_constraint"])
    assert rec["verdict"] == ("meets" if rec["constraint_upper"] <= rec["d0"] else "violates")
    assert rec["u_lo"] <= rec["d0"] <= rec["u_hi"]


def test_resume_recomputes_only_the_missing_run(serial, tmp_path):
    res, out = serial
    # copy the finished sweep, delete one result, rerun
    import shutil

    work = tmp_path / "sweep"
    shutil.copytree(out, work)
    victim = "inventory__seed1__robust-constrained"
    (work / "runs" / f"{victim}.json").unlink()
    # a file with a different spec must be recomputed as well (stale result)
    stale = "river_swim__seed0__robust-unconstrained"
    rec = json.loads((work / "runs" / f"{stale}.json").read_text())
    rec["spec"]["iterations"] = 999
    (work / "runs" / f"{stale}.json").write_text(json.dumps(rec))
    log_before = (work / "sweep.log").read_text().count("computed ")
    again = sweep(DOMS, SEEDS, VARS, out_dir=work, jobs=1, progress=False, **SMALL)
    assert sorted(again.computed) == sorted([victim, stale]), again.computed
    assert len(again.skipped) == 6
    assert (work / "sweep.log").read_text().count("computed ") == log_before + 2
    assert _by_key(again) == _by_key(res)
    # nothing left to do: a third call computes nothing
    third = sweep(DOMS, SEEDS, VARS, out_dir=work, jobs=1, progress=False, **SMALL)
    assert third.computed == () and len(third.skipped) == 8


def test_joblib_processes_match_serial(serial, tmp_path):
    res, _ = serial
    par = sweep(DOMS, SEEDS, VARS, out_dir=tmp_path, jobs=2, progress=False, **SMALL)
    assert par.backend == "joblib(n_jobs=2)"
    assert _by_key(par) == _by_key(res)
    assert {r["pid"] for r in par.records} != {os.getpid()}
    # the keys computed are listed in one order whatever the workers' completion order (review: they were
    # listed as the runs finished, so sweep.json differed between --jobs 1 and 2)
    assert par.computed == res.computed == tuple(sorted(res.computed)), (par.computed, res.computed)
    assert json.loads((tmp_path / "sweep.json").read_text())["computed"] == list(res.computed)


@pytest.mark.slow
def test_dask_local_cluster_matches_serial(serial, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    res, _ = serial
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        got = sweep(DOMS, SEEDS, VARS, out_dir=tmp_path, scheduler=cl.scheduler_address, progress=False, **SMALL)
    assert got.backend.startswith("dask(")
    assert sorted(got.computed) == sorted(_by_key(res))
    a, b = _by_key(got), _by_key(res)
    diff = [k for k in b if a[k] != b[k]]
    assert not diff, f"dask records differ from serial for {diff}"
    assert os.getpid() not in {r["pid"] for r in got.records}


def test_missing_dask_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    with pytest.raises(ImportError, match=r"needs dask\.distributed.*pip install"):
        sweep(["inventory"], [0], ["robust-constrained"], out_dir=tmp_path, scheduler="tcp://127.0.0.1:1",
              progress=False, **SMALL)


def test_sweep_argument_errors(tmp_path):
    with pytest.raises(ValueError, match="`jobs` must be a positive integer"):
        sweep(["inventory"], [0], ["robust-constrained"], out_dir=tmp_path, jobs=0, **SMALL)
    with pytest.raises(ValueError, match="`variants` must be one of"):
        make_specs(["inventory"], [0], ["robust"])
    with pytest.raises(ValueError, match="duplicates"):
        make_specs(["inventory"], [0, 0], ["robust-constrained"])
    with pytest.raises(ValueError, match="`domain` must be one of"):
        make_specs(["chess"], [0], ["robust-constrained"])
    pytest.importorskip("dask.distributed")
    with pytest.raises(ValueError, match="`scheduler` must be a scheduler address"):
        sweep(["inventory"], [0], ["robust-constrained"], out_dir=tmp_path, scheduler=5, progress=False, **SMALL)


def test_run_one_is_deterministic():
    spec = make_specs(["garnet"], [3], ["robust-constrained"], **SMALL)[0]
    assert comparable(run_one(spec)) == comparable(run_one(spec.to_dict()))


def test_interrupted_sweep_resumes(tmp_path):
    calls = []

    def stop_after_first(line):
        calls.append(line)
        if len(calls) == 2:
            raise KeyboardInterrupt

    specs = make_specs(["inventory"], [0, 1], ["robust-constrained", "nonrobust-unconstrained"], **SMALL)
    with pytest.raises(KeyboardInterrupt):
        sweep(["inventory"], [0, 1], ["robust-constrained", "nonrobust-unconstrained"], out_dir=tmp_path, jobs=1,
              progress=stop_after_first, **SMALL)
    # two runs finished (the second was written before the progress report that interrupted), two did not
    written = sorted(p.stem for p in (tmp_path / "runs").glob("*.json"))
    assert len(written) == 2 and not list((tmp_path / "runs").glob(".*.tmp")), written
    res = sweep(["inventory"], [0, 1], ["robust-constrained", "nonrobust-unconstrained"], out_dir=tmp_path, jobs=1,
                progress=False, **SMALL)
    assert sorted(res.skipped) == written
    assert sorted(res.computed) == sorted(set(s.key for s in specs) - set(written))


def test_cli_sweep_command(tmp_path, capsys, monkeypatch):
    import argparse

    from rcmdp_pg._cli_study import register

    parser = argparse.ArgumentParser(prog="rcmdp")
    register(parser.add_subparsers(dest="command"))
    argv = ["sweep", "--domains", "machine-replacement", "--seeds", "0-1", "--variants", "robust-constrained",
            "--quick", "--iterations", "60", "--jobs", "1", "--out", str(tmp_path), "--no-progress"]
    args = parser.parse_args(argv)
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "| machine_replacement | robust-constrained | 2 |" in out and "2 run(s) computed, 0 reused" in out
    args = parser.parse_args(argv)
    assert args.func(args) == 0
    assert "0 run(s) computed, 2 reused" in capsys.readouterr().out
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    args = parser.parse_args(argv + ["--scheduler", "tcp://127.0.0.1:1"])
    from rcmdp_lp.cli import CLIError

    with pytest.raises(CLIError, match="needs dask.distributed"):
        args.func(args)


def test_claims_counting_on_synthetic_records(serial):
    from rcmdp_pg._sweep import SweepResult

    res, _ = serial
    assert res.claims_rows() == []  # the fixture has no non-robust run: no claim can be judged

    def rec(seed, variant, ret, verdict="violates"):
        return {"spec": {"domain": "inventory", "seed": seed, "variant": variant}, "true_cost": -ret,
                "verdict": verdict}

    records = (
        rec(0, "nonrobust-unconstrained", 10.0), rec(0, "robust-unconstrained", 5.0),
        rec(0, "robust-constrained", 7.0, "meets"),
        rec(1, "nonrobust-unconstrained", 6.0), rec(1, "robust-unconstrained", 5.0),
        rec(1, "robust-constrained", 7.0, "violates"),
    )
    sr = SweepResult(records=records, computed=(), skipped=(), backend="serial", out_dir=".", seconds=0.0)
    rows = sr.claims_rows()
    assert [(r["nonrobust_higher_return"], r["rc_beats_ru"], r["rc_meets"]) for r in rows] == [
        (True, True, True), (False, True, False)]
    assert "| inventory | 2 | 1/2 | 2/2 | 1/2 |" in sr.claims_markdown()


def test_summary_spread_is_the_sample_sd_and_undefined_for_one_seed():
    """Regression (new-user review): one seed gave ``6136.131 ± 0.000`` and ``true_return_sd: 0.0``, which
    reads as a measured spread; it is NaN (None in the JSON, n/a in the table), and two or more seeds give
    the sample standard deviation (ddof 1)."""
    import math

    from rcmdp_pg._sweep import SweepResult

    def rec(seed, dom, cost):
        return {"spec": {"domain": dom, "seed": seed, "variant": "robust-constrained"}, "true_cost": cost,
                "robust_cost": cost + 1, "true_constraint": 0.5, "robust_constraint": 0.7, "d0": 1.0,
                "verdict": "meets"}

    records = (rec(0, "inventory", -3.0), rec(1, "inventory", -5.0), rec(0, "river-swim", -2.0))
    sr = SweepResult(records=records, computed=(), skipped=(), backend="serial", out_dir=".", seconds=0.0)
    inv, riv = sr.summary_rows()
    assert inv["true_return_mean"] == 4.0 and inv["true_return_sd"] == float(np.std([3.0, 5.0], ddof=1)), inv
    assert inv["true_constraint_sd"] == 0.0 and riv["seeds"] == 1 and math.isnan(riv["true_return_sd"]), riv
    md = sr.summary_markdown()
    assert "| inventory | robust-constrained | 2 | 4.000 ± 1.414 |" in md, md
    assert "| river-swim | robust-constrained | 1 | 2.000 ± n/a | 1.000 ± n/a |" in md, md
    from rcmdp_pg.study import _jsonable

    assert json.loads(json.dumps(_jsonable(sr.summary_rows()), allow_nan=False))[1]["true_return_sd"] is None


def test_rows_csv_round_trips_floats_exactly():
    """The one CSV writer of the sweeps: header from the first row, floats as repr (read back bit-exact)."""
    import csv
    import io

    from rcmdp_pg._sweep import rows_csv

    rows = [{"domain": "inventory", "seed": 3, "value": 0.1 + 0.2, "meets": True},
            {"domain": "garnet", "seed": 4, "value": -1e-300, "meets": False}]
    back = list(csv.DictReader(io.StringIO(rows_csv(rows))))
    assert [r["domain"] for r in back] == ["inventory", "garnet"]
    assert [float(r["value"]) for r in back] == [0.1 + 0.2, -1e-300]
    assert [r["seed"] for r in back] == ["3", "4"] and back[0]["meets"] == "True"
    assert rows_csv([]) == ""


def test_budget_sweep_defaults_to_the_four_paper_domains():
    # regression: adding the gridworld to DOMAIN_NAMES silently added it to the budget sweep's default domains
    from rcmdp_pg.study import DOMAIN_NAMES
    from rcmdp_pg.study.budget_sweep import budget_sweep_specs

    specs = budget_sweep_specs(seeds=[0], positions=[0.5], algorithms=[], reference_seeds=[])
    assert sorted({s.domain for s in specs}) == ["garnet", "inventory", "machine_replacement", "river_swim"]
    assert "gridworld" in DOMAIN_NAMES


@pytest.mark.parametrize("argv, message", [
    (["--positions", "5"], "--positions needs --budget"),
    (["--compare-seeds", "0-2"], "--compare-seeds needs --budget"),
    (["--reference-time", "3"], "--reference-time needs --budget"),
    (["--budget", "--variants", "robust-constrained"], "--variants does not apply to --budget"),
    (["--budget", "--compare-seeds", "x"], "--compare-seeds: expected integers or ranges"),
    (["--budget", "--compare-seeds", ""], "--compare-seeds: expected non-negative integers"),
    (["--domains", "foo"], "--domains: `domain` must be one of"),
    (["--variants", "foo"], "--variants: `variants` must be one of"),
    (["--iterations", "0"], "--iterations: `iterations` must be a positive integer"),
])
def test_cli_sweep_refuses_options_of_the_other_mode_and_names_the_option(tmp_path, argv, message):
    """CLI review: `rcmdp sweep --positions 5` (no --budget) started a full seed sweep, --variants was dropped by
    --budget, and errors named `--seeds` for --compare-seeds or an internal field for an option; now each is a
    one-line error naming the option the user typed (exit 2), and no output folder is created."""
    import argparse

    from rcmdp_lp.cli import CLIError
    from rcmdp_pg._cli_study import register

    parser = argparse.ArgumentParser(prog="rcmdp")
    register(parser.add_subparsers(dest="command"))
    out = tmp_path / "out"
    args = parser.parse_args(["sweep", *argv, "--out", str(out), "--no-progress", "--jobs", "1"])
    with pytest.raises(CLIError) as exc:
        args.func(args)
    assert str(exc.value).startswith(message) and "\n" not in str(exc.value), str(exc.value)
    assert not out.exists()
