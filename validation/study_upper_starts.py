"""Is the reference's upper end a local optimum? The epigraph solver from random starting policies.

On the study's models (``rcmdp_pg.study.study_data``, seed 0, the study's binding budget), runs
``rcmdp_lp._epigraph.epigraph_solve`` warm-started at random policies (rows Dirichlet(alpha) with
alpha cycling through ``--alphas``, default 0.1, 0.3, 1; ``numpy.random.default_rng(--seed)``, default 123) and prints each run's robust
cost, feasibility and time. The warm start is where the first inner solve starts; the bisection's
first upper end is still the solver's own incumbent (the uhat-minimiser mixed towards the Lagrangian
minimiser up to the budget), so the runs differ in their path, not in their first threshold. If every start lands on the same value as the search's upper end, the
open bracket is the lower end's doing (docs/reference.md, "Where the lower end loses").

``--domain gridworld50`` takes the 50 x 50 gridworld of ``bench_gridworld_epigraph.py`` (gamma 0.99,
``L1Ball(0.3, support_only=True)``, the midpoint budget), where the default run's policy is not the best.

Run: ``python validation/study_upper_starts.py [--domain inventory|...|gridworld50] [--starts 8]
[--seconds 45]`` (results: validation/results/study_upper_starts.txt and
validation/results/scale/study_upper_starts_gridworld50.txt).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from rcmdp_lp._epigraph import epigraph_solve


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domain", default="inventory")
    ap.add_argument("--starts", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=45.0)
    ap.add_argument("--seed", type=int, default=123, help="seed of the starting policies (default 123)")
    ap.add_argument("--alphas", type=float, nargs="+", default=[0.1, 0.3, 1.0],
                    help="Dirichlet parameters, cycled over the starts (default 0.1 0.3 1)")
    args = ap.parse_args()
    from rcmdp_pg.study import StudyConfig, study_data

    if args.domain == "gridworld50":  # the 50 x 50 gridworld of bench_gridworld_epigraph (gamma 0.99, radius 0.3)
        import sys
        from pathlib import Path

        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from bench_gridworld_epigraph import instance

        m = instance(50, 0.3, 0.99, support_only=True)[0]
    else:
        _, _, m, _, _ = study_data(StudyConfig(domain=args.domain))
    print(f"study_upper_starts.py: {args.domain} (S={m.S}, A={m.A}, gamma={m.gamma}, d0={m.budget:.6f}), "
          f"{args.starts} starts, {args.seconds:g} s each, seed {args.seed}, alphas {args.alphas}; load {os.getloadavg()[0]:.2f}")
    rng = np.random.default_rng(args.seed)
    vals = []
    for i in range(args.starts):
        alpha = args.alphas[i % len(args.alphas)]
        warm = rng.dirichlet(np.full(m.A, alpha), size=m.S)
        t = time.perf_counter()
        s = epigraph_solve(m, rng=i, time_limit=args.seconds, certify=True, warm=warm)
        vals.append(s.vhat)
        print(f"  start {i} (Dirichlet({alpha:g})): vhat {s.vhat:.6f}, uhat {s.uhat:.6f} (d0 {m.budget:.6f}), "
              f"{s.status}, certified {s.certified and s.certificate is not None and s.certificate.verdict}, "
              f"{time.perf_counter() - t:.1f} s")
    print(f"best {min(vals):.6f}, median {float(np.median(vals)):.6f}, worst {max(vals):.6f}; "
          f"load after {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
