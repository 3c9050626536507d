"""Separate adversaries coupled through value ranges (issue 10): a valid lower bound, tried, measured, not used.

The shared-adversary bound of a box ``B`` replaces ``sigma_sa(v) + lam sigma_sa(u)`` (each term's own
worst case, ``sigma_sa(x) = max_{p in P_sa} p . x``) by ``sigma_sa(v + lam u)``. If the constraint's
values of every policy in the box lie in a known range, ``uL <= uhat^pi <= uH`` (per state: the
box-restricted minimum and maximum of the robust constraint value), the sum can be bounded through
``w = v + lam u`` alone without sharing the kernel:

    sigma(v) + lam sigma(u) >= phi(w) = min_{uL <= u <= uH} [ sigma(w - lam u) + lam sigma(u) ]
                                      = max_{p, q in P_sa} [ p . w + lam (q - p) . uL
                                                             - lam sum_j (p_j - q_j)^+ (uH_j - uL_j) ]

(minimax over the box of ``u`` and the two rows, both compact convex; the second line is one LP per
row, solved here by HiGHS). The same with the cost's range ``[vL, vH]`` gives a second bound; the
script takes the larger. ``phi >= sigma(w)`` (``p = q``), with equality when the ranges are wide, and
``phi`` is the separate sum itself when ``uL = uH``. Iterating ``w <- min_{pi_s in B_s} sum_a pi_s(a)
[c + lam d + gamma phi_sa(w)]`` upward from the shared bound's values stays below ``vhat^pi + lam
uhat^pi`` for every ``pi`` in the box (a monotone operator, and every such pair is a super-solution),
so ``p0 . w - lam d0`` is a lower bound at every iterate. A float study tool: no rounding allowance.

Measured (``python validation/study_range_bound.py``; results in
``validation/results/study_range_bound.txt``), on boxes ``|pi - pi*| <= w`` around the epigraph policy
``pi*`` at the root's multiplier ``lam*`` and at ``3 lam*``: the bound rises above the shared one only on
the narrowest boxes, and by little. Garnet at ``lam*``: 5.6469 against the shared 5.6345 at the point box
(``w = 0``; the separate value is 5.6489, reached as the sweeps go on), 5.6382 against 5.6320 at ``w =
0.003``, 5.6281 against 5.6262 at ``w = 0.01``, and equal from ``w = 0.03`` on (the first sweep changes no
row by more than rounding); at ``3 lam*`` 5.6213 against 5.6030 at ``w = 0.003``. The inventory gains at
the point box only (-257.008 against -257.070 at ``lam*`` after the 60 s of sweeps) and nowhere from ``w
= 0.003`` on. The penalty ``lam (uH - uL)`` per unit of mass that the two adversaries split is far larger
than what splitting gains (at ``pi*`` on Garnet at most 0.017 per row), and the ranges ``p0 . (uH -
uL)`` grow linearly with the width (Garnet 0.06 at ``w = 0.003``, 12.3 at ``w = 1``).

Run: ``python validation/study_range_bound.py [--domains garnet inventory]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
from scipy import sparse
from scipy.optimize import linprog

from rcmdp_lp import worst_case_values
from rcmdp_lp._epigraph import epigraph_solve
from rcmdp_lp._mdp import robust_values


class Instance:
    def __init__(self, m):
        self.m, self.S, self.A, self.g = m, m.S, m.A, m.gamma
        if type(m.ambiguity).__name__ != "L1Ball" or m.ambiguity.support_only:
            raise SystemExit("study_range_bound.py: the LP of phi is written for L1Ball(support_only=False)")
        self.P = m.dense_transitions().reshape(m.S, m.A, m.S)
        self.R = np.broadcast_to(np.asarray(m.radius, dtype=float), (m.S, m.A))
        self.lps = {(s, a): self._lp(self.P[s, a], float(self.R[s, a])) for s in range(m.S) for a in range(m.A)}

    def sig(self, v):
        return np.asarray(worst_case_values(self.P, v, self.m.ambiguity)).reshape(self.S, self.A)

    def fill(self, q, lo, hi, sense):
        """``min`` (sense +1) or ``max`` (-1) of ``pi_s . q_s`` over the box-simplex of each state."""
        out = np.empty(self.S)
        for s in range(self.S):
            pi, rem = lo[s].copy(), 1.0 - lo[s].sum()
            for a in np.argsort(sense * q[s]):
                add = min(hi[s, a] - lo[s, a], rem)
                pi[a] += add
                rem -= add
                if rem <= 0:
                    break
            out[s] = pi @ q[s]
        return out

    def box_vi(self, cost, lo, hi, sense, tol=1e-10):
        v = np.zeros(self.S)
        for _ in range(100000):
            nv = self.fill(cost + self.g * self.sig(v), lo, hi, sense)
            if np.max(np.abs(nv - v)) < tol * (1.0 + np.max(np.abs(nv))):
                return nv
            v = nv
        return v

    def _lp(self, pbar, r):
        n = self.S
        I, Z = sparse.identity(n, format="csr"), sparse.csr_matrix((n, n))
        row = lambda k: sparse.csr_matrix(np.r_[np.zeros(k * n), np.ones(n), np.zeros((4 - k) * n)][None, :])
        # variables [p, q, ep, eq, z]: |p - pbar| <= ep, |q - pbar| <= eq, sum ep <= r, sum eq <= r, z >= p - q
        Aub = sparse.vstack([sparse.hstack([I, Z, -I, Z, Z]), sparse.hstack([-I, Z, -I, Z, Z]),
                             sparse.hstack([Z, I, Z, -I, Z]), sparse.hstack([Z, -I, Z, -I, Z]),
                             row(2), row(3), sparse.hstack([I, -I, Z, Z, -I])], format="csr")
        bub = np.concatenate([pbar, -pbar, pbar, -pbar, [r, r], np.zeros(n)])
        Aeq = sparse.vstack([row(0), row(1)], format="csr")
        return Aub, bub, Aeq

    def phi(self, w, lam, uL, dU, vL, dV):
        out = np.empty((self.S, self.A))
        z = np.zeros(2 * self.S)
        for (s, a), (Aub, bub, Aeq) in self.lps.items():
            # u-range bound: p weights w - lam uL, q weights lam uL, penalty lam dU on (p - q)^+
            r1 = linprog(-np.concatenate([w - lam * uL, lam * uL, z, -lam * dU]), A_ub=Aub, b_ub=bub, A_eq=Aeq,
                         b_eq=[1.0, 1.0], bounds=(0, None), method="highs")
            # v-range bound: sigma(v) + sigma(w - v) >= max_{p,q} q.w + (p - q).vL - dV.(q - p)^+ (roles swapped)
            r2 = linprog(-np.concatenate([w - vL, vL, z, -dV]), A_ub=Aub, b_ub=bub, A_eq=Aeq,
                         b_eq=[1.0, 1.0], bounds=(0, None), method="highs")
            out[s, a] = max(-r1.fun, -r2.fun)
        return out

    def bounds(self, lo, hi, lam, sweeps, seconds):
        m = self.m
        cl = m.costs + lam * m.constraint_costs
        w0 = self.box_vi(cl, lo, hi, +1)
        uL, uH = self.box_vi(m.constraint_costs, lo, hi, +1), self.box_vi(m.constraint_costs, lo, hi, -1)
        vL, vH = self.box_vi(m.costs, lo, hi, +1), self.box_vi(m.costs, lo, hi, -1)
        w, t, first, k = w0.copy(), time.perf_counter(), None, 0
        for k in range(1, sweeps + 1):
            nw = np.maximum(self.fill(cl + self.g * self.phi(w, lam, uL, uH - uL, vL, vH - vL), lo, hi, +1), w)
            change = float(np.max(nw - w))
            first = change if first is None else first
            w = nw
            if change < 1e-9 * (1.0 + np.max(np.abs(w))) or time.perf_counter() - t > seconds:
                break
        return (float(m.initial @ w0 - lam * m.budget), float(m.initial @ w - lam * m.budget), k, first,
                float(m.initial @ (uH - uL)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--domains", nargs="+", default=["garnet", "inventory"])
    ap.add_argument("--widths", nargs="+", type=float, default=[0.0, 0.003, 0.01, 0.03, 0.1, 1.0])
    ap.add_argument("--sweeps", type=int, default=40)
    ap.add_argument("--seconds", type=float, default=60.0)
    args = ap.parse_args()
    from rcmdp_pg.study import StudyConfig, study_data
    from rcmdp_lp import best_lagrangian_bound
    print(f"# python validation/study_range_bound.py; {platform.machine()} / {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.2f}", flush=True)
    for name in args.domains:
        _, _, m, _, _ = study_data(StudyConfig(domain=name))
        inst = Instance(m)
        pis = epigraph_solve(m, time_limit=30, rng=0).policy
        vc = robust_values(m, m.costs, pis)[0]
        vd = robust_values(m, m.constraint_costs, pis)[0]
        lam_star = float(best_lagrangian_bound(m).lam)
        print(f"== {name} (S={m.S}, A={m.A}, gamma={m.gamma}); pi*: vhat {m.initial @ vc:.6f}, uhat "
              f"{m.initial @ vd:.6f} (d0 {m.budget:.6f}); root lam* {lam_star:.5g}", flush=True)
        for lam in (lam_star, 3 * lam_star):
            sep = float(m.initial @ (vc + lam * vd) - lam * m.budget)
            for w in args.widths:
                lo, hi = np.clip(pis - w, 0.0, 1.0), np.clip(pis + w, 0.0, 1.0)
                t = time.perf_counter()
                sh, ph, k, first, ur = inst.bounds(lo, hi, lam, args.sweeps, args.seconds)
                print(f"lam {lam:.5g} w {w:g}: shared {sh:.6f}  range-coupled {ph:.6f}  (separate at pi* {sep:.6f}; "
                      f"{k} sweeps, first sweep's largest change {first:.2e}, p0.(uH - uL) {ur:.3g}; "
                      f"{time.perf_counter() - t:.1f} s)", flush=True)
    print(f"load after {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
