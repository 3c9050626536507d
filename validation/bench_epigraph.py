"""Epigraph solver against the Lagrangian policy gradient and the certified reference (issue 10).

For every study domain (``rcmdp_pg.study.study_data``: inventory S = 20,
river swim, machine replacement, Garnet; the estimated model and the
study's binding budget d0) and for tiny instances (3 states, 2 actions,
a binding budget halfway between ``min uhat`` and the cost optimum's
``uhat``, randomised optima), measured side by side:

- Lagrangian: ``rcmdp_pg.train(algorithm="lagrangian")`` with the study's
  configuration (3000 exact iterations, package defaults);
- epigraph: ``rcmdp_lp._epigraph.epigraph_solve`` (the exact core of
  ``train(algorithm="epigraph")``), time limit 110 s;
- reference: ``rcmdp_lp.reference_optimum`` (certified bracket), time limit
  ``--ref-time`` seconds, and the known certified values of the issue / the
  study (:data:`KNOWN`); the gap is taken to the larger of the two lower ends.

For each solver: the certified worst-case cost ``vhat`` (``robust_evaluate``),
the verdict of ``rcmdp_lp.certify`` on the constraint, the wall time, and
the gap ``(vhat - lower) / |lower|`` to the reference's lower end (goal:
<= 0.5% and certified feasible, in under 2 minutes).

Run: ``python validation/bench_epigraph.py [--quick] [--ref-time 60]``;
writes ``validation/results/epigraph/bench.json`` and ``bench.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from rcmdp_lp import RCMDP, L1Ball, certify, reference_optimum, robust_evaluate
from rcmdp_lp._epigraph import epigraph_solve
from rcmdp_pg import train
from rcmdp_pg.study import choose_budget, default_config, study_data

OUT = Path(__file__).resolve().parent / "results" / "epigraph"

#: Certified values quoted in issue 10 and validation/results/SUMMARY.md (reference brackets measured earlier on
#: the same study data, rounded down at the 4th decimal): the lower end used is the larger of this and the
#: lower end this run's reference_optimum reaches within its time limit (both are proven lower bounds).
KNOWN = {
    "machine_replacement": "[34.7280, 34.7281] (closed)",
    "river_swim": "[-82.5485, -82.5485] (closed)",
    "inventory": "[-257.39, -254.44] (open at 60 s)",
    "garnet": "[5.4439, 6.0043] (open at 60 s)",
}
KNOWN_LOWER = {"machine_replacement": 34.7280, "river_swim": -82.5485, "inventory": -257.39, "garnet": 5.4439}


def tiny(seed: int, S: int = 3, A: int = 2, radius: float = 0.25, gamma: float = 0.9) -> RCMDP:
    """The tests' tiny instance family (tests/test_epigraph.py::_instance)."""
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.ones(S), (S, A))
    m = RCMDP(transitions=P, costs=rng.uniform(0, 1, (S, A)), constraint_costs=rng.uniform(0, 1, (S, A)),
              budget=0.0, gamma=gamma, initial=np.ones(S) / S, ambiguity=L1Ball(radius))
    return m.replace(budget=choose_budget(m, 0.5).d0)


def _judge(m: RCMDP, pi: np.ndarray) -> tuple[float, str]:
    return float(robust_evaluate(m, pi).value), certify(m, pi).verdict


def run_case(name: str, m: RCMDP, ref_time: float, lag_iters: int) -> dict:
    print(f"== {name}: S={m.S} A={m.A} gamma={m.gamma} d0={m.budget:.6g}", flush=True)
    t = time.perf_counter()
    lag = train(m, variant="robust-constrained", iterations=lag_iters, algorithm="lagrangian")
    t_lag = time.perf_counter() - t
    v_lag, verdict_lag = _judge(m, lag.policy)
    t = time.perf_counter()
    sol = epigraph_solve(m, rng=0, time_limit=110.0)
    t_epi = time.perf_counter() - t
    v_epi, verdict_epi = _judge(m, sol.policy)
    t = time.perf_counter()
    ref = reference_optimum(m, time_limit=ref_time)
    t_ref = time.perf_counter() - t
    lo = max(float(ref.lower), KNOWN_LOWER.get(name, -np.inf))

    def gap(v: float) -> float:
        return (v - lo) / abs(lo) if lo != 0 else v - lo

    rec = {
        "name": name, "S": m.S, "A": m.A, "gamma": m.gamma, "d0": m.budget,
        "reference": {"lower": lo, "run_lower": float(ref.lower), "upper": float(ref.upper), "status": ref.status,
                      "seconds": t_ref, "time_limit": ref_time, "known": KNOWN.get(name)},
        "lagrangian": {"vhat": v_lag, "verdict": verdict_lag, "seconds": t_lag, "gap": gap(v_lag),
                       "iterations": lag.iterations},
        "epigraph": {"vhat": v_epi, "verdict": verdict_epi, "seconds": t_epi, "gap": gap(v_epi),
                     "status": sol.status, "bracket": [sol.b_lo, sol.b_hi], "lower_bound": sol.lower_bound,
                     "undecided": sol.undecided, "iterations": sol.iterations, "evaluations": sol.evaluations,
                     "bisections": len(sol.trace),
                     "decisions": {d: sum(s.decision == d for s in sol.trace)
                                   for d in ("feasible", "infeasible-local", "infeasible-proven", "undecided")}},
    }
    rec["epigraph"]["goal_met"] = bool(verdict_epi == "meets" and rec["epigraph"]["gap"] <= 0.005 and t_epi < 120)
    print(json.dumps(rec, indent=1), flush=True)
    return rec


def table(recs: list[dict]) -> str:
    lines = [
        "| case | lower end used (this run's reference [lower, upper], status, s; known) | "
        "Lagrangian vhat / verdict / s / gap | "
        "epigraph vhat / verdict / s / gap | epigraph goal (meets, gap <= 0.5%, < 120 s) |",
        "|---|---|---|---|---|",
    ]
    for r in recs:
        ref, la, ep = r["reference"], r["lagrangian"], r["epigraph"]
        lines.append(
            f"| {r['name']} | {ref['lower']:.6g} ([{ref['run_lower']:.6g}, {ref['upper']:.6g}], {ref['status']}, "
            f"{ref['seconds']:.0f}; {ref['known'] or '-'}) | "
            f"{la['vhat']:.6g} / {la['verdict']} / {la['seconds']:.1f} / {100 * la['gap']:.3f}% | "
            f"{ep['vhat']:.6g} / {ep['verdict']} / {ep['seconds']:.1f} / {100 * ep['gap']:.3f}% | "
            f"{'yes' if ep['goal_met'] else 'NO'} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny instances and river swim only")
    ap.add_argument("--ref-time", type=float, default=60.0, help="reference_optimum time limit (s)")
    ap.add_argument("--lag-iterations", type=int, default=3000, help="Lagrangian iterations (the study's 3000)")
    ap.add_argument("--only", nargs="*", default=None, help="run only these case names")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    cases: list[tuple[str, RCMDP]] = []
    domains = ["river_swim"] if args.quick else ["machine_replacement", "river_swim", "garnet", "inventory"]
    for d in domains:
        _, _, est, _, _ = study_data(default_config(d))
        cases.append((d, est))
    for seed in (0, 4, 5):
        cases.append((f"tiny-3x2-seed{seed}", tiny(seed)))
    if args.only:
        cases = [c for c in cases if c[0] in args.only]
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    print(f"machine: {platform.platform()}, {os.cpu_count()} cores, load {load}", flush=True)
    recs = [run_case(n, m, args.ref_time, args.lag_iterations) for n, m in cases]
    OUT.mkdir(parents=True, exist_ok=True)
    meta = {"load_before": load, "load_after": os.getloadavg() if hasattr(os, "getloadavg") else None,
            "cpu_count": os.cpu_count(), "platform": platform.platform(), "argv": sys.argv[1:]}
    suffix = "_quick" if args.quick else ""
    (OUT / f"bench{suffix}.json").write_text(json.dumps({"meta": meta, "cases": recs}, indent=1) + "\n")
    md = table(recs)
    (OUT / f"bench{suffix}.md").write_text(
        f"Epigraph vs Lagrangian vs reference (validation/bench_epigraph.py); load {meta['load_before']} -> "
        f"{meta['load_after']} on {meta['cpu_count']} cores.\n\n" + md + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
