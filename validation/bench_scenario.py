"""Benchmark: scenario sets (issue 12, goals for ScenarioSet; docs/sets.md, "Scenario sets").

Goal: ``certify`` with K = 20 kernels at S = 200, A = 10 in under 10 s (and
report ``verify``'s time); robust evaluation times at the same size.

Instance: K kernels with rows drawn from Dirichlet(0.5) (dense rows), the
nominal their mean (not a scenario), uniform costs in [0, 1), gamma = 0.95,
p0 uniform, a random randomised policy. Timed side by side in one run, each
``--repeat`` times (min and median reported):

- ``evaluate``: one nominal exact evaluation (the unit: a scenario set costs
  about K of them);
- ``robust_evaluate``: the K per-kernel solves (cost and constraint);
- ``certify``: budget far from the value (the float route decides; the usual
  case), and ``verify`` of that certificate (from its JSON text);
- ``certify (exact)``: the threshold inside the float bracket, which forces
  the exact rational solve (python-flint) of the kernels that can attain the
  maximum; at the small size always, at the full size with ``--exact``.

The load (``uptime``) is recorded before and after: the machine is shared.
Results: ``validation/results/scenario.json``.

``--compare TREE [TREE ...]`` times certify and verify at S = 200, A = 10,
K = 20 for several source trees side by side (alternating, one fresh
process per run) and writes ``validation/results/scenario_witness.md``:
issue 12's "certificate names the witness kernel by index" measured against
the tree before it (``git archive <commit> | tar -x -C DIR``).

Run: ``python validation/bench_scenario.py [--quick] [--exact] [--repeat N] [--out FILE]``. On a loaded
machine multi-threaded BLAS can thrash (a batched 20 x 200 x 200 solve measured 5 s with the default
threads against 0.05 s with ``OPENBLAS_NUM_THREADS=1`` at load 8); the environment is recorded.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from fractions import Fraction
from pathlib import Path

import numpy as np

from rcmdp_lp import RCMDP, ScenarioSet, certify, evaluate, robust_evaluate, verify_report

OUT = Path(__file__).resolve().parent / "results" / "scenario.json"


def _uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()
    except OSError:  # pragma: no cover
        return f"loadavg {os.getloadavg()}"


def instance(S: int, A: int, K: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    Ks = rng.dirichlet(np.full(S, 0.5), size=(K, S, A))
    m = RCMDP(transitions=Ks.mean(axis=0), costs=rng.random((S, A)), constraint_costs=rng.random((S, A)),
              budget=1.0, gamma=0.95, initial=np.full(S, 1.0 / S), ambiguity=ScenarioSet(Ks))
    return m, rng.dirichlet(np.ones(A), size=S)


def _time(fn, repeat: int):
    out, ts = None, []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return out, {"min": min(ts), "median": statistics.median(ts), "runs": ts}


def bench(S: int, A: int, K: int, repeat: int, exact: bool) -> dict:
    m, pi = instance(S, A, K)
    row: dict = {"S": S, "A": A, "K": K, "gamma": m.gamma}
    _, row["evaluate"] = _time(lambda: evaluate(m, pi, which="constraint"), repeat)
    rob, row["robust_evaluate"] = _time(lambda: robust_evaluate(m, pi, which="constraint"), repeat)
    _, row["robust_evaluate_cost"] = _time(lambda: robust_evaluate(m, pi, which="cost"), repeat)
    row["uhat"] = rob.value
    row["worst_index"] = rob.worst_index
    far = m.replace(budget=rob.value + 1.0)  # the float bracket decides: "meets"
    cert, row["certify"] = _time(lambda: certify(far, pi), repeat)
    text = cert.to_json()
    row["certificate_bytes"] = len(text)
    row["certify_method"] = cert.method
    rep, row["verify"] = _time(lambda: verify_report(far, text), max(1, repeat - 1))
    row["verify_ok"] = bool(rep.ok and rep.proves_budget)
    row["bracket_width"] = float(cert.upper - cert.lower)
    if exact:
        mid = (cert.lower + cert.upper) / 2  # inside the float bracket: forces the exact route
        ex, t = _time(lambda: certify(far, pi, threshold=mid), 1)
        row["certify_exact"] = t
        row["certify_exact_method"] = ex.method
        row["certify_exact_solves"] = ex.iterations
        rep2, t2 = _time(lambda: verify_report(far, ex), 1)
        row["verify_exact"] = t2
        row["verify_exact_ok"] = bool(rep2.ok)
    return row


def child(S: int, A: int, K: int) -> None:
    """One run of certify + verify (float route) with whichever rcmdp_lp is importable; prints one JSON line."""
    import rcmdp_lp

    m, pi = instance(S, A, K)
    far = m.replace(budget=robust_evaluate(m, pi, which="constraint").value + 1.0)
    t0 = time.perf_counter()
    cert = certify(far, pi)
    t_c = time.perf_counter() - t0
    text = cert.to_json()
    t_j = time.perf_counter() - t0 - t_c
    t0 = time.perf_counter()
    rep = verify_report(far, text)
    t_v = time.perf_counter() - t0
    print(json.dumps({"tree": str(Path(rcmdp_lp.__file__).parents[1]), "certify": t_c, "to_json": t_j,
                      "verify": t_v, "bytes": len(text), "ok": bool(rep.ok and rep.proves_budget),
                      "kernel_stored": json.loads(text)["evidence"]["kernel"] is not None}))


def compare(trees: list[str], S: int, A: int, K: int, repeat: int, out: Path) -> None:
    """Item 3 of issue 12, before/after side by side: the trees alternate, one fresh process per run."""
    runs: dict[str, list[dict]] = {t: [] for t in trees}
    load_before = _uptime()
    for _ in range(repeat):
        for t in trees:
            env = dict(os.environ, PYTHONPATH=t)
            res = subprocess.run([sys.executable, __file__, "--child", f"{S},{A},{K}"], env=env, capture_output=True,
                                 text=True, check=True)
            row = json.loads(res.stdout.strip().splitlines()[-1])
            runs[t].append(row)
            print(f"{t}: certify {row['certify']:.2f} s (+ to_json {row['to_json']:.2f} s), verify "
                  f"{row['verify']:.2f} s, {row['bytes'] / 1e6:.2f} MB, kernel stored {row['kernel_stored']}, "
                  f"ok {row['ok']}", flush=True)
    load_after = _uptime()
    lines = [f"# Scenario certificates: witness kernel stored vs named by index (S={S}, A={A}, K={K})", "",
             f"`python validation/bench_scenario.py --compare {' '.join(trees)}`; the trees alternate, one fresh "
             f"process per run, {repeat} runs each; {os.cpu_count()} cores shared; BLAS threads "
             f"{os.environ.get('OPENBLAS_NUM_THREADS', 'default')}.", "",
             f"Load before: {load_before}", f"Load after: {load_after}", "",
             "| tree | kernel stored | certify min / median (s) | to_json min (s) | verify min / median (s) | "
             "certificate (MB) | verify ok |", "|---|---|---|---|---|---|---|"]
    for t, rs in runs.items():
        c = [x["certify"] for x in rs]
        v = [x["verify"] for x in rs]
        lines.append(f"| `{t}` | {rs[0]['kernel_stored']} | {min(c):.2f} / {statistics.median(c):.2f} | "
                     f"{min(x['to_json'] for x in rs):.2f} | {min(v):.2f} / {statistics.median(v):.2f} | "
                     f"{rs[0]['bytes'] / 1e6:.2f} | {all(x['ok'] for x in rs)} |")
    if len(trees) == 2:
        a, b = (runs[t] for t in trees)
        lines += ["", f"Ratios first/second tree (min): certify {min(x['certify'] for x in a) / min(x['certify'] for x in b):.2f}x, "
                  f"verify {min(x['verify'] for x in a) / min(x['verify'] for x in b):.2f}x, size "
                  f"{a[0]['bytes'] / b[0]['bytes']:.0f}x."]
    text = "\n".join(lines) + "\n"
    out.write_text(text)
    print(text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--compare", nargs="+", default=None, metavar="TREE",
                    help="source trees to time side by side (certify + verify at S=200, A=10, K=20)")
    ap.add_argument("--quick", action="store_true", help="small sizes only (S = 50, A = 5, K = 5)")
    ap.add_argument("--exact", action="store_true", help="also time the exact route at the full size")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-save", action="store_true")
    ap.add_argument("--out", default=str(OUT), help="results file (default validation/results/scenario.json)")
    a = ap.parse_args(argv)
    if a.child is not None:
        child(*(int(x) for x in a.child.split(",")))
        return 0
    if a.compare is not None:
        compare(a.compare, 200, 10, 20, a.repeat, Path(a.out) if a.out != str(OUT) else
                OUT.parent / "scenario_witness.md")
        return 0
    load_before = _uptime()
    sizes = [(50, 5, 5, True)] + ([] if a.quick else [(200, 10, 20, a.exact)])
    rows = []
    for S, A, K, ex in sizes:
        row = bench(S, A, K, a.repeat, ex)
        rows.append(row)
        print(f"S={S} A={A} K={K}: evaluate {row['evaluate']['min']:.4f} s, robust_evaluate "
              f"{row['robust_evaluate']['min']:.3f} s ({row['robust_evaluate']['min'] / row['evaluate']['min']:.1f}x "
              f"one nominal evaluation), certify {row['certify']['min']:.2f} s (median {row['certify']['median']:.2f}), "
              f"verify {row['verify']['min']:.2f} s, certificate {row['certificate_bytes'] / 1e6:.1f} MB, "
              f"verify ok {row['verify_ok']}", flush=True)
        if ex:
            print(f"    exact route: certify {row['certify_exact']['min']:.2f} s ({row['certify_exact_method']}, "
                  f"{row['certify_exact_solves']} exact solve(s)), verify {row['verify_exact']['min']:.2f} s, "
                  f"ok {row['verify_exact_ok']}", flush=True)
    load_after = _uptime()
    goal = next((r for r in rows if (r["S"], r["A"], r["K"]) == (200, 10, 20)), None)
    summary = {
        "goal": "certify with K = 20 kernels at S = 200, A = 10 in under 10 s",
        "met": None if goal is None else bool(goal["certify"]["min"] < 10.0),
        "load_before": load_before, "load_after": load_after, "cpu_count": os.cpu_count(),
        "blas_threads": {k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")},
        "rows": rows,
    }
    print(f"load before: {load_before}\nload after:  {load_after}")
    if goal is not None:
        print(f"goal certify < 10 s at S=200, A=10, K=20: {goal['certify']['min']:.2f} s (min of {a.repeat}) -> "
              f"{'met' if summary['met'] else 'NOT met'}")
    if not a.no_save:
        out = Path(a.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(summary, indent=1, default=lambda x: float(x) if isinstance(x, Fraction) else x))
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
