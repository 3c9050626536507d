"""Benchmark: ``reference_optimum`` on s-rectangular L1 models (issue 12; docs/reference.md, "s-rectangular sets").

1. The tiny instances of ``tests/test_srect_reference.py`` (2-3 states, 2
   actions, binding budgets): the bracket, its relative gap, the boxes, the
   time, how the lower end was checked, and the brute-force optimum (a
   zooming grid over randomised policies, batched adversary policy
   iteration, the best feasible grid policy confirmed by ``robust_evaluate``)
   with the check ``lower <= brute force``.
2. Study domains at an s-rectangular radius: the study's estimated model
   (:func:`rcmdp_pg.study.study_data`, seed 0) with its L1 ball replaced by
   ``SRectL1Ball(r_s = sum_a psi_sa)``, the per-state sum of the Hoeffding
   radii (the s-rectangular set then contains the s,a-rectangular one), and
   a binding robust budget: the midpoint between ``min_pi uhat`` and
   ``uhat`` of the robust cost-optimal policy (both by ``solve_robust_mdp``
   on the s-rectangular model). ``reference_optimum`` at 60 s
   (``--quick``: 15 s) after a warm-up run.

The load (``os.getloadavg``) is printed next to every timing.

Run: ``python validation/bench_srect_reference.py [--quick] [--out validation/results/srect_reference.md]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

import rcmdp_lp as r

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def load() -> str:
    return "/".join(f"{x:.1f}" for x in os.getloadavg())


def tiny(lines: list[str]) -> None:
    import test_srect_reference as T

    lines.append("## Tiny instances (A = 2, gamma 0.9; tol 8e-4 relative, time limit 20 s)\n")
    lines.append("| seed | S | lower | upper | rel. gap | boxes | seconds | lower check | upper from | "
                 "brute force | lower <= brute force | load (1/5/15 min) |")
    lines.append("|---|---|---|---|---|---|---|---|---|---|---|---|")
    r.reference_optimum(T._tiny(1, 2), time_limit=5.0)  # warm-up: numba caches, HiGHS
    for seed, S in T.CASES + T.SLOW_CASES:
        m = T._tiny(seed, S)
        opt, _ = T._brute_force(m)
        ld = load()
        t0 = time.perf_counter()
        ref = r.reference_optimum(m, time_limit=20.0, tol=8e-4 * abs(opt))
        secs = time.perf_counter() - t0
        rel = ref.gap / abs(ref.upper)
        lines.append(f"| {seed} | {S} | {ref.lower:.8f} | {ref.upper:.8f} | {rel:.2e} | {ref.boxes} | {secs:.1f} | "
                     f"{ref.lower_check} | {ref.upper_source} | {opt:.8f} | {ref.lower <= opt} | {ld} |")
        print(lines[-1], flush=True)


def study_srect(domain: str):
    from rcmdp_pg.study import StudyConfig, study_data

    _, _, est, _, _ = study_data(StudyConfig(domain=domain))
    rad = np.asarray(est.radius, dtype=float).sum(axis=1)
    m = est.replace(ambiguity=r.SRectL1Ball(rad, support_only=est.ambiguity.support_only))
    umin = r.solve_robust_mdp(m, which="constraint", certified=False).value
    pc = r.solve_robust_mdp(m, certified=False).policy
    uc = r.robust_evaluate(m, pc, which="constraint").value
    return m.replace(budget=0.5 * (umin + uc)), rad, umin, uc, est.budget


def study(lines: list[str], time_limit: float) -> None:
    lines.append(f"\n## Study domains with SRectL1Ball(sum_a psi_sa), time limit {time_limit:g} s, tol 1e-4\n")
    lines.append("| domain | S, A | r_s range | d0 (midpoint) | lower | upper | rel. gap | status | boxes (open) | "
                 "seconds | lower check | upper from | epigraph | load at start / end |")
    lines.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for domain in ("machine_replacement", "river_swim"):
        m, rad, umin, uc, d_study = study_srect(domain)
        r.reference_optimum(m, time_limit=3.0, tol=1e-4)  # warm-up
        ld = load()
        t0 = time.perf_counter()
        ref = r.reference_optimum(m, time_limit=time_limit, tol=1e-4)
        secs = time.perf_counter() - t0
        rel = ref.gap / max(abs(ref.upper), 1e-12)
        lines.append(f"| {domain} | {m.S}, {m.A} | [{rad.min():.4f}, {rad.max():.4f}] | {m.budget:.6g} (min uhat "
                     f"{umin:.6g}, uhat of the cost optimum {uc:.6g}; study's L1 budget {d_study:.6g}) | "
                     f"{ref.lower:.6f} | {ref.upper:.6f} | {100 * rel:.4f}% | {ref.status} | {ref.boxes} "
                     f"({ref.open_boxes}) | {secs:.1f} | {ref.lower_check} | {ref.upper_source} | {ref.epigraph} | "
                     f"{ld} / {load()} |")
        print(lines[-1], flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--study-only", action="store_true")
    args = ap.parse_args()
    lines = ["# reference_optimum on s-rectangular L1 models", "",
             f"`python validation/bench_srect_reference.py{' --quick' if args.quick else ''}`, "
             f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {os.cpu_count()} cores (shared).", ""]
    if not args.study_only:
        tiny(lines)
    study(lines, 15.0 if args.quick else 60.0)
    text = "\n".join(lines) + "\n"
    if args.out is not None:
        args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
