"""Sparse models (docs/sparse.md): robust evaluation time and peak memory against S, and one robust Bellman
sweep against one sparse mat-vec ``P @ v`` of the same matrix (issue 13).

Random sparse models: ``S`` states, ``A = 4`` actions, 5 next states per
row (uniform without replacement, Dirichlet(1) probabilities), L1 ball of
the Hoeffding radius for ``n = 100`` samples (capped at 2), gamma 0.95,
a randomised policy. Each evaluation runs in its own subprocess, which
reports its peak RSS (``resource.getrusage(RUSAGE_SELF).ru_maxrss``,
including the model's construction and the interpreter with numpy, scipy and numba loaded: about
200 MB), after a warm-up evaluation of a 2,000-state model that loads the compiled kernels. The load (``os.getloadavg``) is printed
next to the timings.

    python validation/bench_sparse.py [--sizes 10000 100000] [--sweep-sizes 100000 1000000]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

CHILD = r"""
import json, resource, sys, time
import numpy as np
sys.path.insert(0, {root!r})
import rcmdp_lp as r
import rcmdp_lp._adversary as adv
from validation.bench_sparse import random_sparse_model
S, method, solver = {S}, {method!r}, {solver!r}
if solver == "splu":
    adv.SPLU_MAX_STATES = 10**9
elif solver == "gmres":
    adv.SPLU_MAX_STATES = 0
    adv.SPLU_MAX_BANDED_STATES = 0
w, wpi = random_sparse_model(2000, 4, 5, seed=1)   # warm-up: load the compiled kernels (serial and parallel)
r.robust_evaluate(w, wpi, method=method)
del w, wpi
m, pi = random_sparse_model(S, 4, 5, seed=0)
t0 = time.perf_counter(); e = r.robust_evaluate(m, pi, method=method); t = time.perf_counter() - t0
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
print(json.dumps(dict(S=S, method=method, solver=solver, seconds=t, iterations=e.iterations, residual=e.residual,
                      error_bound=e.error_bound, kernel_violation=e.kernel_violation, value=e.value, ok=e.ok(),
                      nnz=m.nnz, rss_mb=rss)))
"""


def random_sparse_model(S: int, A: int, k: int, seed: int = 0):
    """A random sparse RCMDP (``k`` next states per row) and a randomised policy."""
    from scipy import sparse

    import rcmdp_lp as r

    rng = np.random.default_rng(seed)
    R = S * A
    cols = rng.integers(0, S, size=(R, k))  # distinct per row: draw, then fix duplicates by resampling
    cols.sort(axis=1)
    dup = np.zeros_like(cols, dtype=bool)
    dup[:, 1:] = cols[:, 1:] == cols[:, :-1]
    while dup.any():
        cols[dup] = rng.integers(0, S, size=int(dup.sum()))
        cols.sort(axis=1)
        dup[:] = False
        dup[:, 1:] = cols[:, 1:] == cols[:, :-1]
    w = rng.dirichlet(np.ones(k), size=R)
    P = sparse.csr_array((w.reshape(-1), cols.reshape(-1), np.arange(0, R * k + 1, k)), shape=(R, S))
    psi = min(float(r.hoeffding_radius(100, S, A, 0.9)), 2.0)
    m = r.RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random(S), budget=1.0, gamma=0.95,
                initial=np.full(S, 1.0 / S), ambiguity=r.L1Ball(psi))
    return m, rng.dirichlet(np.ones(A), size=S)


def run_child(S: int, method: str, solver: str) -> dict:
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    code = CHILD.format(root=root, S=S, method=method, solver=solver)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root)
    if out.returncode:
        return dict(S=S, method=method, solver=solver, error=out.stderr.strip().splitlines()[-1][:300])
    return json.loads(out.stdout.strip().splitlines()[-1])


def sweep_vs_matvec(S: int, repeat: int = 7) -> dict:
    """One robust Bellman sweep (values only, L1, the compiled CSR kernel) against one ``P @ v``."""
    from rcmdp_lp._evaluate import robust_bellman_values

    m, pi = random_sparse_model(S, 4, 5, seed=1)
    P = m.transitions
    v = np.random.default_rng(2).normal(size=S)
    c = m.costs
    robust_bellman_values(m, pi, c, v)
    P @ v

    def best(fn):
        ts = []
        for _ in range(repeat):
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
        return min(ts)

    t_mv = best(lambda: P @ v)
    t_sw = best(lambda: robust_bellman_values(m, pi, c, v))
    amb, psi = m.ambiguity, np.ascontiguousarray(m.radius, dtype=np.float64).reshape(-1)
    t_wc = best(lambda: amb.worst_values_csr(P, v, psi, None))
    return dict(S=S, nnz=m.nnz, matvec=t_mv, sweep=t_sw, worst_values=t_wc, ratio_sweep=t_sw / t_mv,
                ratio_worst=t_wc / t_mv)


def compare_solvers(S: int) -> dict:
    """One nominal policy evaluation by the sparse LU and by GMRES (same model, same process)."""
    from rcmdp_lp._adversary import sparse_policy_values

    m, pi = random_sparse_model(S, 4, 5, seed=0)
    out = {"S": S}
    for meth in ("splu", "gmres"):
        t = time.perf_counter()
        sol = sparse_policy_values(m.transitions, m.costs, pi, m.gamma, method=meth)
        out[meth] = dict(seconds=time.perf_counter() - t, residual=sol.residual, iterations=sol.iterations)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", type=int, nargs="*", default=[10_000, 100_000])
    ap.add_argument("--sweep-sizes", type=int, nargs="*", default=[100_000, 1_000_000])
    ap.add_argument("--solvers", nargs="*", default=["auto"])
    ap.add_argument("--compare-solvers-at", type=int, nargs="*", default=[2000],
                    help="sizes at which one policy evaluation is timed with the sparse LU and with GMRES")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    res = {"load_before": os.getloadavg(), "evaluations": [], "sweeps": [], "solves": []}
    for S in args.compare_solvers_at:
        row = compare_solvers(S)
        print(json.dumps(row), flush=True)
        res["solves"].append(row)
    for S in args.sizes:
        for solver in args.solvers:
            row = run_child(S, "pi", solver)
            print(json.dumps(row), flush=True)
            res["evaluations"].append(row)
        row = run_child(S, "vi", "auto")
        print(json.dumps(row), flush=True)
        res["evaluations"].append(row)
    for S in args.sweep_sizes:
        row = sweep_vs_matvec(S)
        print(json.dumps(row), flush=True)
        res["sweeps"].append(row)
    res["load_after"] = os.getloadavg()
    print("load", res["load_before"], "->", res["load_after"])
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(res, fh, indent=1)


if __name__ == "__main__":
    main()
