"""Hostile inputs to the study / sweep configuration (rcmdp_pg): every one a ValueError or one CLI line, exit 2.

Regression tests of an attack review: ``--config`` files that are FIFOs, devices or huge; study sizes that
would run forever or allocate terabytes; numbers and types that raised OverflowError / TypeError /
MemoryError; sweep arguments that were not iterables, paths or bounded; the ``sweep --help`` default.
Every case is refused up front (before training), in well under 2 s.
"""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import numpy as np
import pytest

from rcmdp_lp import cli
from rcmdp_lp import domains as _domains
from rcmdp_pg import PGConfig
from rcmdp_pg import _sweep
from rcmdp_pg._cli_study import MAX_CONFIG_BYTES, parse_seeds, read_config_file
from rcmdp_pg._sweep import MAX_JOBS, MAX_SEEDS, RunSpec, execute, make_specs, sweep
from rcmdp_pg.study import StudyConfig, budget_sweep, default_config, posterior_transitions, run_study, simulate_returns
from rcmdp_pg.study.budget import MAX_POSITIONS, budget_grid
from rcmdp_pg.study.budget_sweep import budget_sweep_specs
from rcmdp_pg.study.config import (MAX_DOMAIN_ENTRIES, MAX_HORIZON, MAX_MODEL_STACK_ENTRIES, MAX_SIMULATED_STEPS,
                                   build_domain, domain_shape)

HUGE = int("1" + "0" * 400)  # beyond the float range: float(HUGE) is an OverflowError


def _cli(capsys, argv: list[str]) -> str:
    """Run ``rcmdp argv`` in this process; it must fail with exit 2 and exactly one stderr line; returns it."""
    t0 = time.perf_counter()
    code = cli.main(argv)
    cap = capsys.readouterr()
    assert code == 2, (code, cap.out, cap.err)
    assert cap.err.startswith("rcmdp: error: ") and cap.err.count("\n") == 1, cap.err
    assert "Traceback" not in cap.err
    assert time.perf_counter() - t0 < 5, "refused only after work"
    return cap.err


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


# ---------------------------------------------------------------------------
# 1. --config: regular files only, bounded size
# ---------------------------------------------------------------------------
@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this platform")
def test_config_fifo_is_refused_not_read(tmp_path, capsys):
    fifo = tmp_path / "f.json"
    os.mkfifo(fifo)
    err = _cli(capsys, ["study", "--config", str(fifo), "--show-config"])
    assert "not a regular file (it is a FIFO)" in err


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="no /dev/zero")
def test_config_device_is_refused_not_read(capsys):
    err = _cli(capsys, ["demo", "--config", "/dev/zero", "--show-config"])
    assert "/dev/zero: not a regular file" in err


def test_config_file_larger_than_the_limit_is_refused_from_its_size(tmp_path, capsys):
    big = tmp_path / "big.json"
    with open(big, "wb") as fh:  # sparse: no disk cost
        fh.truncate(MAX_CONFIG_BYTES + 1)
    err = _cli(capsys, ["study", "--config", str(big), "--show-config"])
    assert f"larger than the limit of {MAX_CONFIG_BYTES:,} bytes" in err and "big.json" in err


def test_config_reader_keeps_bom_duplicate_key_and_utf8_handling(tmp_path):
    # read_config_file's problems are the CLI's one-line errors (CLIError), as before the bounded reader
    p = tmp_path / "bom.json"
    p.write_bytes(b"\xef\xbb\xbf" + b'{"n": 50}')
    assert read_config_file(p) == {"n": 50}
    dup = _write(tmp_path, "dup.json", '{"n": 50, "n": 60}')
    with pytest.raises(cli.CLIError, match="duplicate key 'n'"):
        read_config_file(dup)
    lat = tmp_path / "latin1.json"
    lat.write_bytes('{"domain": "caf\xe9"}'.encode("latin-1"))
    with pytest.raises(cli.CLIError, match="not UTF-8 text"):
        read_config_file(lat)
    with pytest.raises(FileNotFoundError):
        read_config_file(tmp_path / "missing.json")


# ---------------------------------------------------------------------------
# 2. StudyConfig bounds horizon, episodes, posterior models (so --show-config refuses them)
# ---------------------------------------------------------------------------
def test_study_horizon_is_bounded_before_training(tmp_path, capsys):
    c = _write(tmp_path, "c.json", '{"horizon": 1000000000000, "iterations": 5, "reference_time_limit": 0, '
               '"episodes": 10, "posterior_models": 2, "compare": []}')
    for extra in (["--show-config"], ["--out", str(tmp_path / "s")]):
        err = _cli(capsys, ["study", "--quick", "--config", str(c), *extra])
        assert f"`horizon` (the simulated episode length T) must be at most {MAX_HORIZON:,}" in err
    assert not (tmp_path / "s").exists()
    with pytest.raises(ValueError, match=r"`horizon` .* at most 1,000,000 steps, got T = 92,103,400 \(from "
                                         r"`horizon_tol` = 0.0001 at gamma = 0.9999999\)"):
        default_config("inventory", quick=True, domain_kwargs={"S": 8, "gamma": 0.9999999})


def test_study_episodes_times_horizon_is_bounded(tmp_path, capsys):
    err = _cli(capsys, ["study", "--quick", "--iterations", "5", "--reference-time", "0", "--episodes", "100000000",
                        "--no-progress", "--out", str(tmp_path / "s")])
    assert f"`episodes` x horizon must be at most {MAX_SIMULATED_STEPS:,} simulated steps" in err
    assert not (tmp_path / "s").exists()
    err = _cli(capsys, ["study", "--quick", "--episodes", "9000000000000000000", "--show-config"])
    assert err.startswith("rcmdp: error: --episodes: `episodes` x horizon")
    with pytest.raises(ValueError, match=r"`episodes` x max\(S, A\) must be at most"):
        default_config("garnet", quick=True, episodes=10**6, horizon=1,
                       domain_kwargs={"S": 200, "A": 2, "branching": 2})


def test_study_posterior_models_are_bounded_by_memory(capsys):
    err = _cli(capsys, ["study", "--quick", "--models", "1000000", "--show-config"])
    assert f"`posterior_models` x S x A x S must be at most {MAX_MODEL_STACK_ENTRIES:,} entries" in err
    err = _cli(capsys, ["study", "--quick", "--models", "9000000000000000000", "--show-config"])
    assert err.startswith("rcmdp: error: --models: `posterior_models` x S x A x S")
    with pytest.raises(ValueError, match=r"\(`edge_models` \+ 2 x rows\) x S x A x S must be at most"):
        default_config("garnet", quick=True, domain_kwargs={"S": 400, "A": 4, "branching": 2}, posterior_models=1,
                       edge_models=100000)
    # the library functions check the same limits
    with pytest.raises(ValueError, match=r"`models` x S x A x S must be at most"):
        posterior_transitions(np.ones((4, 2, 4)), prior=1.0, models=10**8, rng=0)


def test_study_iterations_and_monte_carlo_batches_are_bounded():
    with pytest.raises(ValueError, match=r"`iterations` must be at most 10,000,000"):
        StudyConfig(iterations=10**8)
    with pytest.raises(ValueError, match=r"Monte Carlo training \(`pg`\): batch_size x horizon must be at most"):
        StudyConfig(gradient="monte-carlo", pg={"batch_size": 10**6})


def test_simulate_returns_bounds_its_sizes():
    m = _domains.inventory(3).model
    pi = np.full((3, 3), 1 / 3)
    with pytest.raises(ValueError, match=r"`horizon` must be at most 1,000,000 steps"):
        simulate_returns(m, pi, episodes=1, horizon=10**12)
    with pytest.raises(ValueError, match=r"`episodes` x `horizon` must be at most 100,000,000"):
        simulate_returns(m, pi, episodes=9 * 10**18, horizon=10)


def test_show_config_still_prints_a_valid_config(capsys):
    assert cli.main(["study", "--quick", "--episodes", "2000", "--models", "300", "--show-config"]) == 0
    assert '"episodes": 2000' in capsys.readouterr().out


# ---------------------------------------------------------------------------
# 3. --config numbers and types: ValueErrors naming the field
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("text, fragment", [
    ('{"pg": {"a": %s}}' % HUGE, "`pg`: `config.a` must be a finite number, got an integer of 401 digits"),
    ('{"domain_kwargs": {"S": 10000000}}', f"more than the study's limit of {MAX_DOMAIN_ENTRIES:,}"),
    ('{"domain_kwargs": {"S": %s}}' % HUGE, "`domain_kwargs.S` of domain inventory must be an integer from 2"),
    ('{"domain_kwargs": {"S": "8"}}', "`domain_kwargs.S` of domain inventory must be an integer"),
    ('{"domain_kwargs": {"S": 8, "gamma": 1.5}}', "`domain_kwargs.gamma` must be in [0, 1)"),
    ('{"pg": {"theta0": [[{"a": 1}]]}}', "`pg`: `config.theta0` must be a numeric array, got an entry {'a': 1}"),
    ('{"pg": {"theta0": [["1", "2"]]}}', "`config.theta0` must be a numeric array"),
])
def test_config_file_numbers_and_types_name_the_field(tmp_path, capsys, text, fragment):
    p = _write(tmp_path, "cfg.json", text)
    err = _cli(capsys, ["study", "--quick", "--config", str(p), "--show-config"])
    assert err.startswith(f"rcmdp: error: {p}: ") and fragment in err, err


def test_domain_builder_errors_become_value_errors_naming_domain_kwargs(monkeypatch):
    with pytest.raises(ValueError, match=r"`domain_kwargs` \{'S': 8, 'demand_std': -1.0\} of domain inventory: "
                                         r"`demand_std`"):
        build_domain("inventory", {"S": 8, "demand_std": -1.0})

    def boom(*a, **k):
        raise MemoryError("Unable to allocate 728. TiB")

    monkeypatch.setitem(_domains.BUILDERS, "river_swim", boom)
    with pytest.raises(ValueError, match=r"`domain_kwargs` \{\} of domain river_swim: Unable to allocate"):
        build_domain("river_swim", {})
    assert domain_shape("gridworld", {"side": 3}) == (9, 4, 0.95)
    with pytest.raises(ValueError, match=r"`domain_kwargs.side` of domain gridworld must be an integer"):
        domain_shape("gridworld", {"side": True})


# ---------------------------------------------------------------------------
# 4. PGConfig numbers and types
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["a", "lam0", "step_offset", "lam_max", "b", "lam_damping", "epigraph_step"])
def test_pgconfig_huge_int_is_a_value_error(name):
    with pytest.raises(ValueError, match=rf"`config.{name}` must be a finite number, got an integer of 401 digits"):
        PGConfig(**{name: HUGE})


@pytest.mark.parametrize("theta0, fragment", [
    ([[1 + 2j, 0]], "must be real, got a complex array"),
    ([[object(), 1]], "must be a numeric array, got an entry <object"),
    ([["1", "2"]], "must be a numeric array, got dtype <U1"),
    ([[{"a": 1}]], "must be a numeric array, got an entry {'a': 1}"),
    ([[1.0], [1.0, 2.0]], "must be a numeric array, got list"),
    ([[HUGE, 1]], "must hold numbers representable as float64"),
    ([[np.inf, 1]], "must be a finite (S, A) array, got shape (1, 2) with a non-finite entry"),
    ([1.0, 2.0], "must be a finite (S, A) array, got shape (2,)"),
])
def test_pgconfig_theta0_real_numbers_only(theta0, fragment):
    with pytest.raises(ValueError, match=re.escape("`config.theta0` " + fragment)):
        PGConfig(theta0=theta0)


def test_pgconfig_and_studyconfig_unknown_keywords_are_value_errors():
    with pytest.raises(ValueError, match=r"`config` has unknown field\(s\) \['foo'\]; expected a subset of"):
        PGConfig(foo=1)
    with pytest.raises(ValueError, match=r"`config` has unknown field\(s\) \['foo'\]"):
        StudyConfig(foo=1)
    with pytest.raises(ValueError, match=r"`config` has unknown field\(s\) \['episode'\]"):
        StudyConfig().replace(episode=5)
    with pytest.raises(ValueError, match=r"`config` takes at most 25 positional fields"):
        PGConfig(*(["separate"] * 26))
    with pytest.raises(ValueError, match=r"`config` got field\(s\) \['adversary'\] both by position and by keyword"):
        PGConfig("cost", adversary="cost")
    with pytest.raises(ValueError, match=r"`config.adversary` must be a string, got \[1\]"):
        PGConfig(adversary=[1])
    # pickling, copying and replace still work
    import copy
    import pickle

    c = PGConfig(theta0=[[1, 2]], a=2)
    assert pickle.loads(pickle.dumps(c)) == c == copy.deepcopy(c)
    s = StudyConfig(n=50)
    assert pickle.loads(pickle.dumps(s)) == s and s.replace(n=60).n == 60


# ---------------------------------------------------------------------------
# 5. rcmdp sweep --budget: positions, jobs, reference time
# ---------------------------------------------------------------------------
def test_budget_positions_are_bounded(tmp_path, capsys):
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=rf"`positions` must be an integer >= 2 and <= {MAX_POSITIONS:,}, got "
                                         r"1000000000000"):
        budget_grid(10**12)
    assert time.perf_counter() - t0 < 0.5
    err = _cli(capsys, ["sweep", "--budget", "--positions", "1000000000000", "--out", str(tmp_path / "o")])
    assert f"--positions must be from 2 to {MAX_POSITIONS}" in err
    assert not (tmp_path / "o").exists()
    with pytest.raises(ValueError, match=r"`positions` must hold at most 1,000 entries"):
        budget_sweep_specs(["river-swim"], [0], iter(np.linspace(0.001, 1, 10**6)), reference_seeds=[])
    with pytest.raises(ValueError, match=r"`positions` must be a finite number, got nan"):
        budget_sweep_specs(["river-swim"], [0], [0.5, float("nan")], reference_seeds=[])
    with pytest.raises(ValueError, match=r"`positions` must not repeat a position"):
        budget_sweep_specs(["river-swim"], [0], [0.5, 0.5], reference_seeds=[])


def test_budget_reference_time_must_be_finite(tmp_path, capsys):
    for bad in ("nan", "inf", "-1"):
        err = _cli(capsys, ["sweep", "--budget", "--reference-time", bad, "--out", str(tmp_path / "o")])
        assert "--reference-time must be a finite number of seconds >= 0" in err
    assert not (tmp_path / "o").exists()
    with pytest.raises(ValueError, match=r"`reference_time` must be a finite number, got nan"):
        budget_sweep(["river-swim"], [0], [0.5], out_dir=tmp_path / "b", reference_time=float("nan"))
    assert not (tmp_path / "b").exists()


def test_jobs_are_capped_at_the_runs_and_bounded(tmp_path, monkeypatch, capsys):
    seen = {}

    def fake_joblib(specs, jobs):
        seen["jobs"] = jobs
        for s in specs:
            yield {"key": s.key, "seconds": 0.0, "verdict": "meets", "true_cost": 0.0}

    monkeypatch.setattr(_sweep, "_iter_joblib", fake_joblib)
    specs = make_specs(["inventory"], [0, 1], ["robust-constrained"], quick=True)
    _, computed, _, backend = execute(specs, tmp_path / "w", jobs=16, progress=False)
    assert seen["jobs"] == 2 and backend == "joblib(n_jobs=2)" and len(computed) == 2
    with pytest.raises(ValueError, match=rf"`jobs` must be a positive integer \(at most {MAX_JOBS}\) or None"):
        execute(specs, tmp_path / "w2", jobs=MAX_JOBS + 1, progress=False)
    err = _cli(capsys, ["sweep", "--jobs", "100000", "--out", str(tmp_path / "o")])
    assert f"--jobs must be from 1 to {MAX_JOBS}" in err


# ---------------------------------------------------------------------------
# 6. Python entry points: sweep, run_study, StudyConfig
# ---------------------------------------------------------------------------
def test_sweep_seeds_are_bounded_without_listing_them(tmp_path):
    import itertools

    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=rf"`seeds` must hold at most {MAX_SEEDS:,} seeds, got 100,000,000"):
        sweep(["inventory"], range(10**8), ["robust-unconstrained"], out_dir=tmp_path / "x", jobs=1, quick=True,
              iterations=2, progress=False)
    with pytest.raises(ValueError, match=rf"`seeds` must hold at most {MAX_SEEDS:,} seeds, got more"):
        make_specs(["inventory"], itertools.count(), ["robust-unconstrained"])
    assert time.perf_counter() - t0 < 1.5
    with pytest.raises(ValueError, match=r"`seeds` must be non-negative integers below 2\*\*63, got an entry -1"):
        make_specs(["inventory"], [-1], ["robust-unconstrained"])
    with pytest.raises(cli.CLIError, match=r"--seeds: at most 100,000 seeds"):
        parse_seeds(",".join(["1"] * (MAX_SEEDS + 1)))
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("args, fragment", [
    ((5, [0], ["robust-unconstrained"]), r"`domains` must be a name \(str\) or an iterable of names, got int"),
    ((["inventory"], 1.5, ["robust-unconstrained"]), r"`seeds` must be an int or an iterable of ints, got float"),
    ((["inventory"], [0], 5), r"`variants` must be a name \(str\) or an iterable of names, got int"),
    (([3], [0], ["robust-unconstrained"]), r"`domains` must be a name or an iterable of names \(str\), got an entry 3"),
])
def test_sweep_argument_types_are_value_errors(tmp_path, args, fragment):
    with pytest.raises(ValueError, match=fragment):
        sweep(*args, out_dir=tmp_path, jobs=1, quick=True, iterations=2, progress=False)


def test_out_dir_must_be_a_path(tmp_path):
    for bad in (5, None, b"/tmp/x", ""):
        with pytest.raises(ValueError, match=r"`out_dir` must be a directory path \(str or os.PathLike\)"):
            sweep(["inventory"], [0], ["robust-unconstrained"], out_dir=bad, jobs=1, progress=False)
    with pytest.raises(ValueError, match=r"`out_dir` must be a directory path"):
        run_study(StudyConfig(), out_dir=5)
    with pytest.raises(ValueError, match=r"`out_dir` must be a directory path"):
        budget_sweep(["river-swim"], [0], [0.5], out_dir=5)
    with pytest.raises(ValueError, match=r"`out` must be a directory path"):
        execute([], 5)
    with pytest.raises(ValueError, match=r"`specs` must be a list of RunSpec"):
        execute([{"domain": "inventory"}], tmp_path)
    assert isinstance(RunSpec, type)


# ---------------------------------------------------------------------------
# 7. sweep --help: the --budget default of --iterations
# ---------------------------------------------------------------------------
def test_sweep_help_gives_the_budget_default_iterations(capsys):
    assert cli.main(["sweep", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "3000; 1500 with --quick; with --budget: 300" in text and "at most 600" in text


def test_run_spec_from_dict_refuses_unknown_and_missing_fields():
    spec = make_specs(["inventory"], [0], ["robust-constrained"], quick=True)[0]
    assert RunSpec.from_dict(spec.to_dict()) == spec
    with pytest.raises(ValueError, match=r"`spec` has unknown field\(s\) \['colour'\]; expected the fields"):
        RunSpec.from_dict({**spec.to_dict(), "colour": 1})
    with pytest.raises(ValueError, match=r"`spec` has missing field\(s\) \['domain_kwargs', 'seed'"):
        RunSpec.from_dict({"domain": "inventory"})
    with pytest.raises(ValueError, match=r"`spec` must be a dict of RunSpec fields, got int"):
        RunSpec.from_dict(5)
    with pytest.raises(ValueError, match=r"`spec` must be a RunSpec or dict, got int"):
        _sweep.run_one(5)


def test_sweep_bad_domain_creates_no_output_folder(tmp_path, monkeypatch, capsys):
    from rcmdp_lp import cli

    monkeypatch.chdir(tmp_path)
    assert cli.main(["sweep", "--domains", "bogus", "--seeds", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "`domain` must be one of" in err, err
    assert not (tmp_path / "rcmdp_results").exists()  # before: the default folder was made first
