"""Export the bench_scale (a) instances for the CRAAM driver (run: python validation/craam/export.py).

Builds each instance with validation/bench_scale.py's own make_instance / _setup_a
(seed 0) and writes /tmp/craam/data/<name>/:
  meta.txt         S A k gamma nnz psi  (one line, space separated)
  trip_s.i32, trip_a.i32, trip_t.i32, trip_p.f64   nonzero transitions (s, a, s', p), sorted by (s, a, s')
  costs.f64        (S, A) row-major, costs c(s, a) (rcmdp_lp convention: minimised)
  radius.f64       (S, A) L1 radius per (s, a)
  policy.f64       (S, A) the Dirichlet(1) policy
  v.f64            (S,) the v of the Bellman row
  gamma.f64        scalar
"""
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # validation/
import bench_scale as bs  # noqa: E402
import rcmdp_lp as r  # noqa: E402

OUT = Path(os.environ.get("CRAAM_WORK", "/tmp/craam")) / "data"


def export(name, S, A, k, seed=0):
    m, Prows, costs, pi, v, amb, psi, route = bs._setup_a(r, S, A, k, seed)
    d = OUT / name
    d.mkdir(parents=True, exist_ok=True)
    if k is None:
        P = np.asarray(Prows).reshape(S * A, S)
        rr, tt = np.nonzero(P)
        pp = P[rr, tt]
        zeros = int(P.size - rr.size)
    else:
        C = Prows.tocoo()
        order = np.lexsort((C.col, C.row))
        rr, tt, pp = C.row[order], C.col[order], C.data[order]
        keep = pp != 0
        zeros = int((~keep).sum())
        rr, tt, pp = rr[keep], tt[keep], pp[keep]
    ss, aa = rr // A, rr % A
    ss.astype(np.int32).tofile(d / "trip_s.i32")
    aa.astype(np.int32).tofile(d / "trip_a.i32")
    tt.astype(np.int32).tofile(d / "trip_t.i32")
    pp.astype(np.float64).tofile(d / "trip_p.f64")
    np.ascontiguousarray(costs, dtype=np.float64).tofile(d / "costs.f64")
    np.full((S, A), psi, dtype=np.float64).tofile(d / "radius.f64")
    np.ascontiguousarray(pi, dtype=np.float64).tofile(d / "policy.f64")
    np.ascontiguousarray(v, dtype=np.float64).tofile(d / "v.f64")
    np.array([bs.GAMMA], dtype=np.float64).tofile(d / "gamma.f64")
    (d / "meta.txt").write_text(f"{S} {A} {0 if k is None else k} {bs.GAMMA!r} {pp.size} {psi!r}\n")
    rowsum = np.bincount(rr, weights=pp, minlength=S * A)
    print(f"{name}: S={S} A={A} k={k} nnz={pp.size} zero_entries_dropped={zeros} psi={psi:.6f} "
          f"route={route} max|rowsum-1|={np.abs(rowsum - 1).max():.2e} "
          f"policy entries <= 1e-6: {int((pi <= 1e-6).sum())} (min {pi.min():.3e})")


if __name__ == "__main__":
    for name, spec in bs.INSTANCES.items():
        export(name, **spec)
