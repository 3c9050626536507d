"""The budget sweep of the study (rcmdp_pg.study.budget_sweep): 4 domains x 20 seeds x 9 budget positions.

Per-run sizes (chosen so that the sweep fits about 30 minutes on 2 shared cores): the quick study's
domains (inventory S = 8, river swim, machine replacement, Garnet S = 8, A = 3), n = 100 samples per
(s, a); the epigraph rows with at most 600 inner iterations, the unconstrained and Lagrangian rows 300
exact iterations, the paper's Algorithm 1 rows 300 episodes; the four variants (default algorithms)
for 20 seeds, the comparison algorithms (Lagrangian, paper, paper with separate worst cases) for
``--compare-seeds`` (default all 20; the results committed in validation/results/sweep_budget ran them
for seeds 0-4 only, what fitted the time on the shared machine); reference brackets for seed 0 at 5 s each.
Resumable: rerun the same command and only the missing runs are computed (validation/results/sweep_budget/runs).

    python validation/study_budget_sweep.py [--seeds 0-19] [--compare-seeds 0-19] [--jobs 2] [--out validation/results/sweep_budget]
"""

from __future__ import annotations

import argparse
import math
import subprocess
import time

from rcmdp_pg._cli_study import parse_seeds
from rcmdp_pg.study import budget_sweep
from rcmdp_pg.study._common import PAPER_DOMAINS


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="0-19")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--domains", nargs="+", default=list(PAPER_DOMAINS))
    ap.add_argument("--out", default="validation/results/sweep_budget")
    ap.add_argument("--compare-seeds", default="0-19")
    a = ap.parse_args()
    up0 = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    t0 = time.perf_counter()
    r = budget_sweep(a.domains, parse_seeds(a.seeds), out_dir=a.out, jobs=a.jobs, progress=None,
                     compare_seeds=parse_seeds(a.compare_seeds))
    wall = time.perf_counter() - t0
    up1 = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    done = set(r.computed)
    cpu = sum(float(x.get("cpu_seconds", math.nan)) for x in r.records if x["key"] in done)
    line = (f"budget sweep: {len(r.records)} runs ({len(r.computed)} computed, {len(r.skipped)} reused), "
            f"backend {r.backend}, wall {wall:.1f} s, CPU time of the computed runs {cpu:.1f} s "
            f"(/ {a.jobs} workers = {cpu / a.jobs:.1f} s); uptime before: {up0}; after: {up1}\n")
    with open(f"{a.out}/timing.txt", "a", encoding="utf-8") as fh:
        fh.write(line)
    print(line, end="")


if __name__ == "__main__":
    main()
