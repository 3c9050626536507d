"""Python (rcmdp_lp) side of the CRAAM comparison: one instance, one process.

usage: OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 \
       python validation/craam/py_side.py <inst> <repeats> [--support-only] [--out DIR]

Builds the instance with validation/bench_scale.py's own _setup_a (seed 0), warms up
as bench_scale.worker_a does (a small instance of the same kind, then one untimed call of each
operation on the instance itself), then times, best of <repeats>:
  bellman  : rcmdp_lp.bellman_operator(model, v)
  evaluate : rcmdp_lp.robust_evaluate(model, pi, method="pi")
  solve    : rcmdp_lp.solve_robust_mdp(model, certified=False)
--support-only replaces the ambiguity by L1Ball(psi, support_only=True) (nature restricted to
the support of each nominal row, as CRAAM's L1 nature is); default: bench_scale's L1Ball(psi).
Value vectors are written to DIR/py_<inst>[_so]_<op>.f64 (float64, cost convention).
"""
import argparse
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # validation/
import bench_scale as bs  # noqa: E402
import rcmdp_lp as r  # noqa: E402


best = bs._best  # best of n runs: (seconds, last result), the bench's own timer


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("inst", choices=list(bs.INSTANCES))
    ap.add_argument("repeats", type=int)
    ap.add_argument("--support-only", action="store_true")
    ap.add_argument("--out", default=str(Path(os.environ.get("CRAAM_WORK", "/tmp/craam")) / "out"))
    ap.add_argument("--ops", default="bellman,evaluate,solve")
    a = ap.parse_args()
    spec = bs.INSTANCES[a.inst]
    S, A, k = spec["S"], spec["A"], spec["k"]
    ops = a.ops.split(",")

    def setup(S_, A_, k_, seed):
        m, Prows, costs, pi, v, amb, psi, route = bs._setup_a(r, S_, A_, k_, seed)
        if a.support_only:
            m = m.replace(ambiguity=r.L1Ball(psi, support_only=True))
        return m, pi, v, psi, route

    calls = {
        "bellman": lambda m, pi, v: r.bellman_operator(m, v),
        "evaluate": lambda m, pi, v: r.robust_evaluate(m, pi, method="pi"),
        "solve": lambda m, pi, v: r.solve_robust_mdp(m, certified=False),
    }
    # warm-up as in bench_scale.worker_a: a small instance, then the instance itself once
    ms, pis, vs, _, _ = setup(24, A, None if k is None else min(k, 6), 99)
    for op in ops:
        calls[op](ms, pis, vs)
    m, pi, v, psi, route = setup(S, A, k, 0)
    for op in ops:
        calls[op](m, pi, v)

    tag = a.inst + ("_so" if a.support_only else "")
    amb = repr(m.ambiguity)
    for op in ops:
        t, out = best(lambda: calls[op](m, pi, v), a.repeats)
        if op == "bellman":
            vals, extra = np.asarray(out, dtype=np.float64), ""
        elif op == "evaluate":
            vals = np.asarray(out.values, dtype=np.float64)
            extra = f" iterations={out.iterations} residual={out.residual:.3e} stop={out.stop}"
        else:
            vals = np.asarray(out.values, dtype=np.float64)
            extra = f" iterations={out.iterations} residual={out.residual:.3e} status={out.status}"
        vals.tofile(Path(a.out) / f"py_{tag}_{op}.f64")
        print(f"RESULT inst={tag} op={op} threads=1 best_s={t!r} v0={float(vals[0])!r} v1={float(vals[1])!r} "
              f"v2={float(vals[2])!r} checksum={float(vals.sum())!r}{extra} route={route} amb={amb}",
              flush=True)


if __name__ == "__main__":
    main()
