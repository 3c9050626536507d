"""Where the reference bracket's lower end loses (issue 10, the goals still open).

On the study's inventory (S = 20) and Garnet (S = 20, A = 4) models
(``rcmdp_pg.study.study_data``, seed 0, the study's binding budget d0), with
``pi*`` the epigraph solver's certified-feasible policy (the upper end):

(a) shared against separate adversaries: the shared-adversary Lagrangian
    value ``max_K v_K(c + lam d)(p0) - lam d0`` against the separate one
    ``vhat + lam (uhat - d0)``, at ``pi*`` and at the root's Lagrangian
    minimiser, at the root's best multiplier ``lam*``;
(b) the separate-adversary Lagrangian dual ``D(lam) = min_pi [vhat + lam
    (uhat - d0)]`` estimated from ABOVE (the smallest of sequential-LP local
    minima from five starts: ``pi*``, the shared minimiser, the cost and the
    constraint optima, a random policy) on a grid of ``lam``: no Lagrangian
    bound, shared or separate, can exceed ``max_lam D(lam)``, so
    ``vhat(pi*) - max_lam D`` is a lower estimate of what the Lagrangian
    route leaves open;
(c) how bounds on a box improve with its width: boxes
    ``{pi : |pi - pi*| <= w}`` (every state, every action) for the best shared
    Lagrangian bound (grid and golden section in ``lam``), its ``lam = 0``
    bound ``min_B vhat``, and the float two-kernel McCormick bound of
    :mod:`rcmdp_lp._bnb_mccormick` (the separate worst cases of ``pi*``);
(d) Garnet only: the epigraph solver from random starting policies
    (Dirichlet(0.3) rows), to see whether the upper end is a local optimum.

Run: ``python validation/study_lower_bound.py [--quick]``; prints to stdout
(the results file is validation/results/bench_reference_lower_study.txt).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from scipy import sparse
from scipy.optimize import linprog

from rcmdp_lp._bnb_mccormick import mccormick_bound
from rcmdp_lp._epigraph import epigraph_solve
from rcmdp_lp._mdp import full_box, occupancy, robust_values
from rcmdp_lp._reference import _Lagrangian, default_lam_max


def values(m, pi):
    vc, Kc = robust_values(m, m.costs, pi)
    vd, Kd = robust_values(m, m.constraint_costs, pi)
    return float(m.initial @ vc), float(m.initial @ vd), vc, vd, Kc, Kd


def separate_local_min(m, pi, lam, iters=200, seconds=20.0):
    """Sequential LP on ``vhat + lam uhat`` (each term under its own worst case), L1 trust region per state."""
    S, A, g = m.S, m.A, m.gamma
    n = S * A
    rows = sparse.kron(sparse.identity(S), np.ones((1, A)), format="csr")
    I = sparse.identity(n, format="csr")
    Aub = sparse.vstack([sparse.hstack([I, -I]), sparse.hstack([-I, -I]),
                         sparse.hstack([sparse.csr_matrix((S, n)), rows])], format="csr")
    Aeq = sparse.hstack([rows, sparse.csr_matrix((S, n))], format="csr")
    V, U, vc, vd, Kc, Kd = values(m, pi)
    F, rad, t_end = V + lam * U, 0.5, time.perf_counter() + seconds
    for _ in range(iters):
        if rad < 1e-9 or time.perf_counter() > t_end:
            break
        oc, od = occupancy(m, Kc, pi), occupancy(m, Kd, pi)
        gr = (oc[:, None] * (m.costs + g * (Kc @ vc)) + lam * od[:, None] * (m.constraint_costs + g * (Kd @ vd))).ravel()
        x0 = pi.ravel()
        res = linprog(np.concatenate([gr / np.abs(gr).max(), np.zeros(n)]), A_ub=Aub,
                      b_ub=np.concatenate([x0, -x0, np.full(S, rad)]), A_eq=Aeq, b_eq=np.ones(S), bounds=(0, 1),
                      method="highs")
        if res.x is None:
            rad *= 0.5
            continue
        new = np.clip(res.x[:n].reshape(S, A), 0, None)
        new /= new.sum(1, keepdims=True)
        V2, U2, vc2, vd2, Kc2, Kd2 = values(m, new)
        if V2 + lam * U2 < F - 1e-12 * (1 + abs(F)):
            pi, vc, vd, Kc, Kd, F = new, vc2, vd2, Kc2, Kd2, V2 + lam * U2
            rad = min(2.0, 1.5 * rad)
        else:
            rad *= 0.5
    return F - lam * m.budget


def study(name, m, quick, rng):
    print(f"== {name} (S={m.S}, A={m.A}, gamma={m.gamma}, d0={m.budget:.6g}); load average {os.getloadavg()[0]:.1f}",
          flush=True)
    sol = epigraph_solve(m, rng=0, time_limit=60.0, certify=False)
    pistar = sol.policy
    V, U, vc, vd, Kc, Kd = values(m, pistar)
    occ = occupancy(m, Kc, pistar)
    mixed = [s for s in range(m.S) if np.sum(pistar[s] > 1e-6) > 1 and occ[s] > 1e-9]
    print(f"pi* (epigraph, {sol.status}): vhat {V:.6f}, uhat {U:.6f}; randomised at the reached states {mixed}; "
          f"reached states (occupancy > 1e-9): {int(np.sum(occ > 1e-9))} of {m.S}")
    lo, hi = full_box(m.S, m.A)
    lmax, sd, s0 = default_lam_max(m, lo, hi)
    L = _Lagrangian(m, lo, hi, warm=(s0.policy, s0.kernel))
    e = L.grid_search(lmax, 25, 40, 1e-10 * (1 + lmax))
    lam = e.lam
    print(f"root shared Lagrangian bound {e.bound:.6f} at lam* = {lam:.6g}")
    # (a)
    vl, _ = robust_values(m, m.costs + lam * m.constraint_costs, pistar)
    Vl, Ul, *_ = values(m, e.sol.policy)
    print(f"(a) at pi*: shared {float(m.initial @ vl) - lam * m.budget:.6f}, separate {V + lam * (U - m.budget):.6f} "
          f"(loss {V + lam * (U - m.budget) - float(m.initial @ vl) + lam * m.budget:.4f}); at the shared minimiser: "
          f"shared {float(m.initial @ e.sol.values) - lam * m.budget:.6f}, separate {Vl + lam * (Ul - m.budget):.6f}")
    # (b)
    starts = [pistar, e.sol.policy, s0.policy, sd.policy, rng.dirichlet(np.ones(m.A), size=m.S)]
    factors = (0.5, 1.0, 6.0) if quick else (0.0, 0.25, 0.5, 1.0, 1.5, 2.0, 4.0, 6.0, 8.0, 16.0)
    best = -np.inf
    for f in factors:
        t = time.perf_counter()
        d = min(separate_local_min(m, p.copy(), f * lam, seconds=5.0 if quick else 20.0) for p in starts)
        best = max(best, d)
        print(f"(b) separate Lagrangian at lam = {f:g} lam*: D <= {d:.6f} ({time.perf_counter() - t:.1f} s)", flush=True)
    print(f"(b) max_lam D <= {best:.6f}: the Lagrangian route leaves at least {V - best:.4f} "
          f"({100 * (V - best) / abs(V):.2f}% of |vhat(pi*)|) between its best bound and pi*")
    # (c)
    for w in ((0.1, 0.03, 0.01) if quick else (1.0, 0.3, 0.1, 0.05, 0.03, 0.01, 0.003)):
        blo, bhi = np.clip(pistar - w, 0, 1), np.clip(pistar + w, 0, 1)
        Lb = _Lagrangian(m, blo, bhi)
        eb = Lb.grid_search(lmax, 15, 20, 1e-10 * (1 + lmax))
        b0 = Lb(0.0)
        t = time.perf_counter()
        mc = mccormick_bound(m, blo, bhi, pistar).bound
        print(f"(c) half-width {w:g}: shared best {eb.bound:.5f} (lam {eb.lam:.4g}), lam = 0 {b0:.5f}, "
              f"two-kernel McCormick {mc:.5f} ({time.perf_counter() - t:.2f} s)", flush=True)
    return pistar, V


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    from rcmdp_pg.study import StudyConfig, study_data

    rng = np.random.default_rng(0)
    for name in ("inventory", "garnet"):
        _, _, m, _, _ = study_data(StudyConfig(domain=name))
        pistar, V = study(name, m, args.quick, rng)
        if name == "garnet":
            vals = []
            for i in range(3 if args.quick else 10):
                warm = rng.dirichlet(np.full(m.A, 0.3), size=m.S)
                s = epigraph_solve(m, rng=i, time_limit=20.0, certify=False, warm=warm)
                vals.append(s.vhat if s.uhat <= m.budget else np.inf)
            print(f"(d) epigraph from {len(vals)} random starts: best {min(vals):.6f}, median {np.median(vals):.6f}, "
                  f"worst {max(vals):.6f} (pi*: {V:.6f})", flush=True)


if __name__ == "__main__":
    main()
