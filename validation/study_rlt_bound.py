"""The two-kernel McCormick bound tightened by first-level RLT products (issue 10): a float study.

The McCormick LP of :mod:`rcmdp_lp._bnb_mccormick` relaxes ``x(s, a) = pi(s, a) X(s)`` (and ``y``, ``Y``)
by envelopes over the box. The reformulation-linearisation technique (Sherali and Adams) adds the
products of its constraints with the policy's variables, linearised by new variables
``z[(s, a), (t, b)] = x(s, a) pi(t, b)`` (and likewise for ``y``):

* the flow equations times ``pi(t, b)``: for each ``(t, b)``, ``z[., (t, b)]`` is a flow of the same
  kernel from ``p0 pi(t, b)``: ``sum_a z[(s', a), tb] - gamma sum_{s, a} K[s, a, s'] z[(s, a), tb] =
  p0(s') pi(t, b)``;
* the simplex times ``x``: ``sum_b z[(s, a), (t, b)] = x(s, a)``;
* the coupling itself, now linear: ``x(t, b) = pi(t, b) X(t) = sum_a z[(t, a), (t, b)]``, and the
  symmetry ``z[(t, a), (t, b)] = z[(t, b), (t, a)]`` (both are ``X(t) pi(t, a) pi(t, b)``);
* the budget times ``pi(t, b) - lo`` and ``hi - pi(t, b)``;
* McCormick's envelopes of each ``z`` over ``x(s, a) in [lo X_lo, min(hi, 1) X_hi]`` and the box.

Every feasible policy of the box gives a feasible point (the exact products), so the LP's minimum is a
lower bound; it is at least the McCormick bound (same rows plus more). The study measures it on boxes
``|pi - pi*| <= w`` around the epigraph policy, the kernels of ``pi*`` as in the search, against the
McCormick bound and the goal, and times one LP. A float study tool (scipy's HiGHS, no rounding
allowance); not used by the library.

Measured on Garnet (``validation/results/study_rlt_bound.txt``; ``pi*`` with ``vhat`` 5.645462, goal for the
lower end 5.61737): at ``w = 0.1`` the RLT bound is 5.61554 against McCormick's 5.61012 (469 s for one LP of
58,901 rows and 13,080 columns against 0.06 s); at ``w = 0.03`` 5.63912 against 5.63894 (236 s). A small
gain at four to five orders of magnitude the cost of a box: not used.

Run: ``python validation/study_rlt_bound.py [--domain garnet] [--widths 0.1 0.03]``.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from scipy import sparse
from scipy.optimize import linprog

from rcmdp_lp._bnb_mccormick import _lp, mccormick_box, occupancy_ranges, reference_kernels


def rlt_bound(m, lo, hi, kern, *, cross=False):
    S, A, g = m.S, m.A, m.gamma
    n = S * A
    rc = occupancy_ranges(m, kern.Kc, lo, hi)
    rd = occupancy_ranges(m, kern.Kd, lo, hi)
    M, row_lo, row_hi, cost, bounds, n_eq = _lp(m, lo, hi, kern.Kc, kern.Kd, ((rc[0], rc[1]), (rd[0], rd[1])))
    N0 = M.shape[1]
    lo_f, hi_f = lo.ravel(), hi.ravel()
    st = np.repeat(np.arange(S), A)
    R, C, V = [], [], []
    rlo, rhi = [], []
    row = [M.shape[0]]
    zb_lo, zb_hi = [], []

    def put(r, c, v):
        r = np.asarray(r, dtype=np.int64).ravel()
        R.append(r)
        C.append(np.asarray(c, dtype=np.int64).ravel())
        V.append(np.broadcast_to(np.asarray(v, dtype=float), r.shape).ravel() if np.ndim(v) == 0
                 else np.asarray(v, dtype=float).ravel())

    sa = np.arange(n)
    for k, (K, rng_) in enumerate(((kern.Kc, rc), (kern.Kd, rd))):
        xcol = k * n
        Xlo, Xhi = rng_[0], rng_[1]
        xl = lo_f * Xlo[st]
        xh = np.minimum(hi_f, 1.0) * Xhi[st]
        z0 = N0 + k * n * n  # z[(s, a), (t, b)] at z0 + (s*A + a) * n + (t*A + b)

        def zc(i, j):
            return z0 + np.asarray(i) * n + np.asarray(j)

        Kf = K.reshape(n, S)
        # flow x pi(t, b): rows (tb, s')
        for tb in range(n):
            r0 = row[0]
            put(r0 + st, zc(sa, tb), 1.0)  # sum_a z[(s', a), tb]
            ii, jj = np.nonzero(Kf)
            put(r0 + jj, zc(ii, tb), -g * Kf[ii, jj])
            put(r0 + np.arange(S), np.full(S, 2 * n + tb), -m.initial)
            rlo.append(np.zeros(S))
            rhi.append(np.zeros(S))
            row[0] += S
        # simplex x x: rows (sa, t): sum_b z[sa, (t, b)] - x(sa) = 0
        for t in range(S):
            r0 = row[0]
            put(np.repeat(r0 + sa, A), zc(np.repeat(sa, A), np.tile(t * A + np.arange(A), n)), 1.0)
            put(r0 + sa, xcol + sa, -1.0)
            rlo.append(np.zeros(n))
            rhi.append(np.zeros(n))
            row[0] += n
        # coupling: x(t, b) - sum_a z[(t, a), (t, b)] = 0
        r0 = row[0]
        put(r0 + sa, xcol + sa, 1.0)
        put(np.repeat(r0 + sa, A), zc(np.repeat(st, A) * A + np.tile(np.arange(A), n), np.repeat(sa, A)), -1.0)
        rlo.append(np.zeros(n))
        rhi.append(np.zeros(n))
        row[0] += n
        # symmetry at the same state
        pairs = [(t * A + a, t * A + b) for t in range(S) for a in range(A) for b in range(a + 1, A)]
        if pairs:
            i, j = np.array(pairs).T
            r0 = row[0]
            put(r0 + np.arange(len(i)), zc(i, j), 1.0)
            put(r0 + np.arange(len(i)), zc(j, i), -1.0)
            rlo.append(np.zeros(len(i)))
            rhi.append(np.zeros(len(i)))
            row[0] += len(i)
        # McCormick of z = x pi over x in [xl, xh], pi in [lo, hi]
        I = np.repeat(sa, n)
        J = np.tile(sa, n)
        Z = zc(I, J)
        for (sz, cx, cp, b) in ((-1.0, lo_f[J], xl[I], xl[I] * lo_f[J]),  # z >= xl pi + lo x - xl lo
                                (-1.0, hi_f[J], xh[I], xh[I] * hi_f[J]),  # z >= xh pi + hi x - xh hi
                                (1.0, -hi_f[J], -xl[I], -xl[I] * hi_f[J]),  # z <= hi x + xl pi - xl hi
                                (1.0, -lo_f[J], -xh[I], -xh[I] * lo_f[J])):  # z <= lo x + xh pi - xh lo
            r0 = row[0]
            rr = r0 + np.arange(n * n)
            put(rr, Z, sz)
            put(rr, xcol + I, cx)
            put(rr, 2 * n + J, cp)
            rlo.append(np.full(n * n, -np.inf))
            rhi.append(b)
            row[0] += n * n
        zb_lo.append(xl[I] * lo_f[J])
        zb_hi.append(xh[I] * hi_f[J])
        if k == 1:  # the budget times pi - lo >= 0 and hi - pi >= 0
            d = m.constraint_costs.ravel()
            for tb in range(n):
                r0 = row[0]
                # (d0 - d.y)(pi - lo) >= 0:  d.z[., tb] - lo d.y - d0 pi <= -d0 lo
                put(np.full(n, r0), zc(sa, tb), d)
                put(np.full(n, r0), n + sa, -lo_f[tb] * d)
                put([r0], [2 * n + tb], -m.budget)
                # (d0 - d.y)(hi - pi) >= 0: -d.z + hi d.y + d0 pi <= d0 hi
                put(np.full(n, r0 + 1), zc(sa, tb), -d)
                put(np.full(n, r0 + 1), n + sa, hi_f[tb] * d)
                put([r0 + 1], [2 * n + tb], m.budget)
                rlo.append(np.full(2, -np.inf))
                rhi.append(np.array([-m.budget * lo_f[tb], m.budget * hi_f[tb]]))
                row[0] += 2
    Ntot = N0 + 2 * n * n
    Mc = M.tocoo()
    Mx = sparse.coo_matrix((np.concatenate([Mc.data] + V), (np.concatenate([Mc.row] + R), np.concatenate([Mc.col] + C))),
                           shape=(row[0], Ntot)).tocsr()
    lo_r = np.concatenate([row_lo] + rlo)
    hi_r = np.concatenate([row_hi] + rhi)
    eq = lo_r == hi_r
    c = np.concatenate([cost, np.zeros(2 * n * n)])
    bnds = np.vstack([bounds, np.column_stack([np.concatenate(zb_lo), np.concatenate(zb_hi)])])
    t = time.perf_counter()
    res = linprog(c, A_ub=Mx[~eq], b_ub=hi_r[~eq], A_eq=Mx[eq], b_eq=hi_r[eq], bounds=bnds, method="highs")
    return (res.fun if res.status == 0 else -np.inf), time.perf_counter() - t, Mx.shape


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domain", default="garnet")
    ap.add_argument("--widths", type=float, nargs="+", default=[0.1, 0.03])
    args = ap.parse_args()
    from rcmdp_lp._epigraph import epigraph_solve
    from rcmdp_lp._mdp import robust_values
    from rcmdp_pg.study import StudyConfig, study_data

    _, _, m, _, _ = study_data(StudyConfig(domain=args.domain))
    print(f"{args.domain}: S={m.S}, A={m.A}, gamma={m.gamma}, d0={m.budget:.6g}; load {os.getloadavg()}", flush=True)
    sol = epigraph_solve(m, rng=0, time_limit=60.0, certify=False)
    pistar = sol.policy
    V = float(m.initial @ robust_values(m, m.costs, pistar)[0])
    print(f"pi* vhat {V:.6f}; goal for the lower end (0.5%) {V / 1.005:.5f}", flush=True)
    kern = reference_kernels(m, pistar)
    for w in args.widths:
        lo, hi = np.clip(pistar - w, 0, 1), np.clip(pistar + w, 0, 1)
        t = time.perf_counter()
        mc = mccormick_box(m, lo, hi, kern).bound
        tm = time.perf_counter() - t
        rl, tr, shape = rlt_bound(m, lo, hi, kern)
        print(f"half-width {w:g}: McCormick {mc:.5f} ({tm:.2f} s); RLT {rl:.5f} ({tr:.1f} s, LP {shape})", flush=True)


if __name__ == "__main__":
    main()
