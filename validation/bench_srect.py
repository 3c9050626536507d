"""Benchmarks of the s-rectangular L1 set (issue 12), ratios measured side by side in one run.

(a) the joint per-state worst case for a randomised policy at S = 1000, A = 10, dense rows
    (the compiled knapsack) vs one nominal ``P @ v`` on the (S*A, S) matrix, interleaved
    in the same loop; goal: within 20x;
(b) the same worst case vs the joint per-state LP (cvxpy/Clarabel) timed on a subsample of
    states and scaled linearly to all S states (the per-state problems are independent);
    goal: at least 1000x faster; the numpy second implementation alongside;
(c) robust_evaluate(method="pi") of a randomised policy at S = 1000, A = 10; goal < 5 s.

Run: ``python validation/bench_srect.py [--quick] [--out validation/results/srect.json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

import rcmdp_lp as r
from rcmdp_lp.sets._srect_kernels import srect_worst
from rcmdp_lp.sets.srect_l1 import srect_worst_lp, srect_worst_numpy


def load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:  # pragma: no cover
        return "n/a"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    repeat = 3 if args.quick else 15
    rng = np.random.default_rng(0)
    S, A = 1000, 10
    P = rng.dirichlet(np.ones(S), size=(S, A))
    P2 = P.reshape(S * A, S)
    v = rng.normal(size=S)
    pi = rng.dirichlet(np.ones(A), size=S)
    rows = []
    srect_worst(P[:2], v, pi[:2], np.full(2, 0.1), False)  # compile (cached on disk) before timing
    srect_worst(P, v, pi, np.full(S, 0.1), False)
    load_before = load()
    hoeff = float(r.hoeffding_radius(100, S, A, 0.9))  # the per-row L1 radius of n = 100 samples; 2 < it here
    for label, rad in (("0.1", 0.1), ("0.5", 0.5), ("2.0", 2.0), ("5.0", 5.0), ("10.0", 10.0), ("19.0", 19.0),
                       (f"A x hoeffding(n=100) = {A * hoeff:.3g}: covers every choice", A * hoeff)):
        radv = np.full(S, rad)
        mv, wc = [], []
        for _ in range(repeat):
            t0 = time.perf_counter(); P2 @ v; t1 = time.perf_counter()
            srect_worst(P, v, pi, radv, False); t2 = time.perf_counter()
            mv.append(t1 - t0); wc.append(t2 - t1)
        t_mv, t_wc = min(mv), min(wc)
        # on a shared machine the two minima can come from different moments: also the median of the
        # ratios of the interleaved pairs (each pair timed back to back)
        med = float(np.median(np.array(wc) / np.array(mv)))
        rows.append({"bench": f"(a) s-rect worst case S=1000 A=10, budget {label} vs P @ v "
                              f"(median of {repeat} paired ratios {med:.1f}x)",
                     "t": t_wc, "t_ref": t_mv, "ratio": t_wc / t_mv, "median_paired_ratio": med, "goal": "<= 20x",
                     "met": t_wc / t_mv <= 20})
    # (b) LP on a subsample of states, scaled to S
    n_sub = 10 if args.quick else 25
    rad = 0.5
    sub = rng.choice(S, size=n_sub, replace=False)
    Ps, pis = P[sub], pi[sub]
    # the LP solves the subsample's states with the full value vector: a (n_sub, A, S) problem
    t0 = time.perf_counter()
    KL = _lp_states(Ps, v, pis, rad)
    t_lp = (time.perf_counter() - t0) * S / n_sub
    radv = np.full(S, rad)
    t_fast = min(_timed(lambda: srect_worst(P, v, pi, radv, False)) for _ in range(repeat))
    t_np = min(_timed(lambda: srect_worst_numpy(P, v, pi, radv, False)) for _ in range(max(1, repeat // 3)))
    K, Kv, _ = srect_worst(P, v, pi, radv, False)
    Kn, Kvn, _ = srect_worst_numpy(P, v, pi, radv, False)
    dv_lp = float(np.max(np.abs((pis * (KL @ v)).sum(1) - (pi[sub] * Kv[sub]).sum(1))))
    dv_np = float(np.max(np.abs((pi * Kvn).sum(1) - (pi * Kv).sum(1))))
    rows.append({"bench": f"(b) s-rect fast vs joint LP, S=1000 A=10 budget 0.5 (LP timed on {n_sub} states, "
                          f"scaled x{S / n_sub:.0f}; max |dv| {dv_lp:.1e})",
                 "t": t_fast, "t_ref": t_lp, "ratio": t_lp / t_fast, "goal": ">= 1000x", "met": t_lp / t_fast >= 1000})
    rows.append({"bench": f"(b') s-rect fast vs numpy sort of all segments (max |dv| {dv_np:.1e})",
                 "t": t_fast, "t_ref": t_np, "ratio": t_np / t_fast, "goal": "(info)", "met": None})
    # (c) robust evaluation
    m = r.RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random((S, A)), budget=1.0,
                gamma=0.95, initial=np.ones(S) / S, ambiguity=r.SRectL1Ball(0.5))
    t0 = time.perf_counter()
    r.robust_evaluate(m, pi)  # the first call in a process pays one-time costs (page faults, BLAS threads)
    t_first = time.perf_counter() - t0
    t_ev, e = np.inf, None
    for _ in range(2):
        t0 = time.perf_counter()
        e = r.robust_evaluate(m, pi)
        t_ev = min(t_ev, time.perf_counter() - t0)
    rows.append({"bench": f"(c) robust_evaluate pi, S=1000 A=10, budget 0.5, gamma 0.95, randomised policy "
                          f"({e.iterations} adversary steps, residual {e.residual:.1e}; best of 2 after a first "
                          f"call of {t_first:.2f} s)",
                 "t": t_ev, "t_ref": 5.0, "ratio": t_ev / 5.0, "goal": "< 5 s", "met": t_ev < 5.0})
    m1 = m.replace(ambiguity=r.L1Ball(0.05))  # the same size with the row-wise L1 ball, for scale
    t_l1 = min(_timed(lambda: r.robust_evaluate(m1, pi)) for _ in range(2))
    rows.append({"bench": "(c') robust_evaluate pi, same model with L1Ball(0.05) (s,a-rectangular), for scale",
                 "t": t_l1, "t_ref": t_ev, "ratio": t_l1 / t_ev, "goal": "(info)", "met": None})
    load_after = load()
    info = {"machine": platform.platform(), "cpus": os.cpu_count(), "load_before": load_before,
            "load_after": load_after, "repeat": repeat, "rows": rows}
    print(f"load average before {load_before}, after {load_after} (1, 5, 15 min); {os.cpu_count()} cpus")
    for row in rows:
        met = "" if row["met"] is None else ("met" if row["met"] else "NOT MET")
        print(f"{row['bench']}\n    {row['t'] * 1e3:10.2f} ms  vs  {row['t_ref'] * 1e3:10.2f} ms   "
              f"ratio {row['ratio']:9.2f}   goal {row['goal']} {met}")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(info, fh, indent=2)


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _lp_states(Ps, v, pis, rad):
    """The joint LP of each subsampled state on its own (the per-state LP), against the full value vector."""
    return np.concatenate([srect_worst_lp(Ps[k:k + 1], v, pis[k:k + 1], np.array([rad]), False)
                           for k in range(Ps.shape[0])])


if __name__ == "__main__":
    main()
