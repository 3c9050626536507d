"""Benchmark of the reference optima (issue 4, item 8).

1. The nominal CMDP occupancy LP at S = 200, A = 10 (a Garnet model):
   :func:`rcmdp_lp.solve_cmdp` (cvxpy + Clarabel, interior point) against the
   same LP given to HiGHS through ``scipy.optimize.linprog`` (dual simplex,
   sparse matrices), side by side in one run, with their values compared.
2. :func:`rcmdp_lp.reference_optimum` on the inventory domain of docs/domains.md at S = 10: the model estimated from n = 100 samples per (s, a)
   (Hoeffding L1 ball, delta = 0.9, gamma = 0.99), with a binding budget
   (the midpoint between ``min_pi uhat`` and ``uhat`` of the robust
   cost-optimal policy of the estimated model): the gap reached in 60 s.

3. The closure of the study's brackets (issue 10, item 3): the estimated
   models and budgets of :func:`rcmdp_pg.study.study_data` (the study's own
   data, seed 0) for inventory S = 20, river swim, machine replacement and
   Garnet. Inventory runs at 60 s, 120 s and 300 s (separate runs, each
   certified at the end), Garnet at 120 s, the others at 60 s (after a
   short warm-up run, so that no timed run compiles numba kernels). Each line gives the bracket,
   the relative gap ``(upper - lower) / |upper|`` (goal for inventory:
   <= 0.25% within 300 s), where the upper end came from, how the lower end
   was checked, and the machine load.

Run: ``python validation/bench_reference.py [--quick] [--study-only]``
(``--quick``: 10 s time limit, one repetition, inventory closure at 10/20/30 s).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from scipy import sparse
from scipy.optimize import linprog

from rcmdp_lp import domains, reference_optimum, robust_evaluate, solve_cmdp, solve_robust_mdp


def highs_cmdp(model):
    S, A = model.S, model.A
    E = sparse.kron(sparse.identity(S), np.ones((1, A)))
    M = (E - model.gamma * sparse.csr_matrix(model.transitions.reshape(S * A, S)).T).tocsr()
    res = linprog(model.costs.reshape(-1), A_ub=model.constraint_costs.reshape(1, -1), b_ub=[model.budget],
                  A_eq=M, b_eq=model.initial, bounds=(0, None), method="highs")
    assert res.status == 0, res.message
    return float(res.fun)


def bench_cmdp(reps: int) -> None:
    S, A = 200, 10
    for branching, label in ((10, "sparse, 10 next states"), (200, "dense")):
        model = domains.garnet(S, A, branching, rng=1, gamma=0.95).model
        t_cl, t_hi = [], []
        for _ in range(reps):
            t0 = time.perf_counter()
            r = solve_cmdp(model)
            t_cl.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            v_hi = highs_cmdp(model)
            t_hi.append(time.perf_counter() - t0)
        a, b = statistics.median(t_cl), statistics.median(t_hi)
        print(f"CMDP LP S={S} A={A} ({label}): cvxpy+Clarabel {a:.3f} s, HiGHS (scipy) {b:.3f} s, "
              f"ratio Clarabel/HiGHS {a / b:.2f}; values {r.value:.10g} vs {v_hi:.10g} "
              f"(|diff| {abs(r.value - v_hi):.1e}), status {r.status}, budget multiplier {r.multiplier:.4g}")


def bench_inventory(time_limit: float, seed: int) -> None:
    dom = domains.inventory(10)
    m = dom.sample(100, rng=seed, delta=0.9)
    umin = solve_robust_mdp(m, which="constraint", certified=False).value
    pi_c = solve_robust_mdp(m, certified=False).policy
    u_c = robust_evaluate(m, pi_c, which="constraint").value
    m = m.replace(budget=0.5 * (umin + u_c))
    print(f"inventory S=10 (seed {seed}): psi = {float(m.radius.max()):.4f}, gamma = {m.gamma}, "
          f"min uhat = {umin:.6g}, uhat(robust cost-optimal) = {u_c:.6g}, budget d0 = {m.budget:.6g} (binding)")
    t0 = time.perf_counter()
    r = reference_optimum(m, time_limit=time_limit, tol=1e-4)
    secs = time.perf_counter() - t0
    rel = r.gap / max(abs(r.upper), 1e-12)
    print(f"  reference_optimum({time_limit:g} s): status {r.status}, {r.lower:.8g} <= OPT <= {r.upper:.8g}, "
          f"gap {r.gap:.4g} ({100 * rel:.2f}% of |upper|), root Lagrangian bound {r.lagrangian_lower:.8g} "
          f"(lam {r.lam:.4g}), {r.boxes} boxes ({r.open_boxes} open), {secs:.1f} s including certification; "
          f"constraint certificate: {r.certificate.verdict if r.certificate is not None else None}")


def study_model(domain: str):
    from rcmdp_pg.study import StudyConfig, study_data

    _, _, est, _, _ = study_data(StudyConfig(domain=domain))
    return est


def bench_study(time_limits: dict) -> None:
    import os

    # compile the numba kernels (or load them from numba's cache) before anything is timed
    from rcmdp_lp._epigraph_kernels import warm_up

    warm_up()
    reference_optimum(study_model("river_swim"), time_limit=2.0, tol=1e-4)
    for domain, tls in time_limits.items():
        m = study_model(domain)
        for tl in tls:
            load = os.getloadavg()[0]
            t0 = time.perf_counter()
            r = reference_optimum(m, time_limit=tl, tol=1e-4)
            secs = time.perf_counter() - t0
            rel = r.gap / max(abs(r.upper), 1e-12)
            print(f"study {domain} (S={m.S}, A={m.A}, d0={m.budget:.6g}) time_limit {tl:g} s: status {r.status}, "
                  f"[{r.lower:.6f}, {r.upper:.6f}], gap {r.gap:.4g} ({100 * rel:.3f}%), {secs:.1f} s wall, "
                  f"{r.boxes} boxes ({r.open_boxes} open), upper from {r.upper_source}, epigraph: {r.epigraph}, "
                  f"lower check {r.lower_check}, load avg {load:.1f} at start / {os.getloadavg()[0]:.1f} at end",
                  flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--study-only", action="store_true")
    args = ap.parse_args()
    if not args.study_only:
        reps = 1 if args.quick else 3
        bench_cmdp(reps)
        tl = 10.0 if args.quick else 60.0
        for seed in (0, 1):
            bench_inventory(tl, seed)
    if args.quick:
        bench_study({"inventory": (10.0, 20.0, 30.0), "river_swim": (10.0,), "machine_replacement": (10.0,),
                     "garnet": (10.0,)})
    else:
        bench_study({"inventory": (60.0, 120.0, 300.0), "river_swim": (60.0,), "machine_replacement": (60.0,),
                     "garnet": (120.0,)})


if __name__ == "__main__":
    main()
