"""check_optimality on the cases of issue 10: what it flags, why, and how long each check takes.

Cases (the study's data, ``rcmdp_pg.study.study_data``):

- inventory S = 20: the minimum-stock-out policy and "always order the maximum", saturated logits, lam = 0;
- a 5-iteration run of the Lagrangian PG (the paper's method) on inventory, river swim, machine replacement;
- with ``--long``: 3,000- and 20,000-iteration Lagrangian runs on inventory, checked with a 60 s reference
  (``regression_check`` must raise on both; the second is within 1% of the bracket's lower end).

Goal: every case is flagged (``ok`` False); the time of each check is printed next to it with the load.

Run: ``python validation/bench_optimality.py [--long]``.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from rcmdp_lp import reference_optimum
from rcmdp_lp._reference import solve_robust_mdp
from rcmdp_pg import PGConfig, check_optimality, regression_check, train
from rcmdp_pg._policy import _softmax
from rcmdp_pg.study import StudyConfig, study_data


def lagrangian(cfg: PGConfig) -> PGConfig:
    import dataclasses

    kw = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
    if "algorithm" in kw:
        kw["algorithm"] = "lagrangian"
    return PGConfig(**kw)


def row(name: str, m, policy, reference=None) -> None:
    t = time.perf_counter()
    rep = check_optimality(m, policy, reference=reference)
    secs = time.perf_counter() - t
    why = "; ".join(f.split(":")[0] for f in rep.failures) or "-"
    print(f"| {name} | {rep.vhat:.4f} | {rep.feasible} | {rep.decrease:.3g} | "
          f"{'yes' if rep.improvement is not None else 'no'} | {rep.ok} | {why} | {secs:.2f} |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--long", action="store_true")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print("| case | vhat | certified feasible | first-order decrease | certified improvement | ok | failures | check s |")
    print("|---|---|---|---|---|---|---|---|")
    inv_cfg = StudyConfig()
    _, _, inv, _, inv_b = study_data(inv_cfg)
    pmin = solve_robust_mdp(inv, which="constraint", certified=False).policy
    pmax = np.zeros((inv.S, inv.A))
    pmax[:, -1] = 1.0
    row("inventory: min stock-out, saturated", inv, _softmax(60.0 * pmin))
    row("inventory: order the maximum, saturated", inv, _softmax(60.0 * pmax))
    for domain in ("inventory", "river_swim", "machine_replacement"):
        cfg = StudyConfig(domain=domain)
        _, _, m, _, b = study_data(cfg)
        r = train(m, variant="robust-constrained", config=lagrangian(cfg.pg_config(b.u_hi - b.u_lo)), iterations=5, rng=0)
        row(f"{domain}: 5 iterations (Lagrangian)", m, r.policy)
    if args.long:
        ref = reference_optimum(inv, time_limit=60)
        print(f"inventory reference [{ref.lower:.4f}, {ref.upper:.4f}] ({ref.status}, {ref.seconds:.0f} s)")
        for its in (3000, 20000):
            t = time.perf_counter()
            r = train(inv, variant="robust-constrained", config=lagrangian(inv_cfg.pg_config(inv_b.u_hi - inv_b.u_lo)),
                      iterations=its, rng=0)
            print(f"trained {its} iterations in {time.perf_counter() - t:.0f} s")
            row(f"inventory: {its} iterations (Lagrangian), with the reference", inv, r.policy, ref)
            try:
                regression_check(inv, r, ref)
                print("regression_check PASSED (goal: it raises)")
            except AssertionError as exc:
                print(f"regression_check raised: {str(exc).splitlines()[0][:220]}")
    print(f"load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
