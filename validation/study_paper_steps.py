"""How much of the paper's Algorithm 1's result is its step constants? The printed method at scaled steps.

The paper gives no step constants for Algorithm 1 (only "step size schedules zeta_2 and zeta_1" that
"satisfy the standard conditions for stochastic approximation"); the library sets them from the data's
scale (``rcmdp_pg._paper.paper_steps``: ``a = (1 - gamma) / max|c|``, ``b = (1 - gamma)^2 max|c| /
max|d|^2``, exponents 0.6 and 1). This script trains ``PGConfig.paper_algorithm1(a=k a0, b=k b0)`` with
``gradient="monte-carlo"``, the study's 3000 episodes and seed 0, on the study's estimated models (the
files ``validation/results/<domain>_model_estimated.json``, whose budget is the study's d0), for ``k`` in
``--scales`` (default 1, 10, 100, 1000), and certifies each policy: the certified upper end of vhat and
the exact verdict against d0. ``k = 1`` is the study's row ("paper Algorithm 1 as printed, library step
constants").

Run: ``python validation/study_paper_steps.py [--domains inventory river_swim] [--scales 1 10 100 1000]``
(results: validation/results/study_paper_steps.txt).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

RES = Path(__file__).resolve().parent / "results"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domains", nargs="+", default=["inventory", "river_swim"])
    ap.add_argument("--scales", type=float, nargs="+", default=[1.0, 10.0, 100.0, 1000.0])
    ap.add_argument("--iterations", type=int, default=3000)
    args = ap.parse_args()

    import numpy as np

    from rcmdp_lp import certify, load_model
    from rcmdp_pg import PGConfig, train
    from rcmdp_pg._paper import paper_steps

    print(f"# {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load {os.getloadavg()[0]:.1f}; "
          f"Algorithm 1 as printed, {args.iterations} episodes, seed 0")
    print("| domain | step scale k | a | b | certified vhat (upper) | certified uhat (upper) | d0 | verdict "
          "| largest row deviation from uniform | seconds |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for dom in args.domains:
        m = load_model(RES / f"{dom}_model_estimated.json")
        a0, b0 = paper_steps(m)
        for k in args.scales:
            t = time.perf_counter()
            cfg = PGConfig.paper_algorithm1(a=a0 * k, b=b0 * k, iterations=args.iterations)
            r = train(m, variant="robust-constrained", gradient="monte-carlo", config=cfg, rng=0)
            cost = certify(m, r.policy, which="cost")
            cons = certify(m, r.policy)
            dev = float(np.max(np.abs(r.policy - 1.0 / m.A)))
            print(f"| {dom} | {k:g} | {a0 * k:.3g} | {b0 * k:.3g} | {float(cost.upper):.3f} | {float(cons.upper):.3f} "
                  f"| {m.budget:.4f} | {cons.verdict} | {dev:.3f} | {time.perf_counter() - t:.1f} |", flush=True)


if __name__ == "__main__":
    main()
