"""validation/bench_scale.py: its --quick mode runs, and what it reports agrees with an independent route."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "validation" / "bench_scale.py"


def _bench_module():
    spec = importlib.util.spec_from_file_location("bench_scale", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_quick_mode_runs_and_agrees_with_dense(tmp_path):
    """``--quick --parts bc`` (in process: the subprocess form is the same workers) and its numbers."""
    _bench_module().main(["--quick", "--parts", "bc", "--inprocess", "--out", str(tmp_path)])
    res = json.loads((tmp_path / "results_bc_quick.json").read_text())
    b, cert = res["b"]
    # the certify / verify row ran (this tree supports sparse certificates) or says why not
    assert cert["certify_row"] and (cert.get("verify_ok") is True or "error" in cert), cert
    assert "certify / verify" in (tmp_path / "results_bc_quick.md").read_text()
    assert b["S"] == 45 * 45 and b["sparse"] and b.get("t_eval") is not None, b
    assert (tmp_path / "scale_bc_quick.png").stat().st_size > 1000
    assert "(b) Gridworld" in (tmp_path / "results_bc_quick.md").read_text()
    # independent route: the same robust evaluation on the dense copy of the model, in this process
    import rcmdp_lp as r
    from rcmdp_lp import domains

    m = domains.gridworld(45, budget=1.0, rng=0).model.to_dense().replace(ambiguity=r.L1Ball(b["psi"]))
    pi = np.random.default_rng(1).dirichlet(np.ones(m.A), size=m.S)
    ref = r.robust_evaluate(m, pi).value
    assert abs(b["value"] - ref) <= 1e-10 * (1.0 + abs(ref)), (b["value"], ref)
    c = res["c"]
    assert c["t_matvec"] > 0 and c["t_values"] is not None and c["values_agree"] <= 1e-12 * (1 + c["S"]), c


def test_craam_rows_inferred_from_the_side_by_side_ratio():
    """summarise_a multiplies the measured now/e1baeee ratio into the quoted CRAAM range, per row."""
    mod = _bench_module()
    run = lambda t: {"bellman": {"t": t, "value": 1.0}, "evaluate": {"t": 2 * t, "value": 2.0},  # noqa: E731
                     "solve": {"t": 3 * t, "value": 3.0}, "route": "dense"}
    res = {"dense200": {"instance": {"S": 200, "A": 5}, "runs": {"old": [run(2.0), run(1.0)], "now": [run(0.5)]}}}
    rows = {x["op"]: x for x in mod.summarise_a(res)}
    assert rows["bellman"]["now_over_e1baeee"] == 0.5  # best of the old runs: 1.0
    lo, hi = mod.QUOTED[("evaluate", "dense200")]
    assert rows["evaluate"]["inferred_vs_craam"] == [0.5 * lo, 0.5 * hi]
    assert rows["solve_mpi"]["t_now"] == 1.5 and rows["solve_ppi"]["value_diff"] == 0.0


@pytest.mark.slow
def test_quick_mode_in_subprocesses(tmp_path):
    """The real thing: every worker in a fresh interpreter (about 20 s idle, 90 s at load 8)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, str(BENCH), "--quick", "--parts", "bc", "--out", str(tmp_path)],
                          capture_output=True, text=True, env=env, cwd=str(ROOT), timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    res = json.loads((tmp_path / "results_bc_quick.json").read_text())
    assert res["b"][0]["S"] == 2025 and res["b"][0]["rss_peak_mb"] > 0 and res["c"]["values_agree"] <= 1e-9
