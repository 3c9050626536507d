"""Two adversaries against a history-dependent minimiser (issue 10): a valid lower bound, tried, measured, not used.

The shared-adversary Lagrangian bound (docs/reference.md) lets one kernel serve the cost and the
constraint. This script measures the natural relaxation that keeps the two adversaries apart: let the
*minimiser* use any history-dependent policy, and give the cost and the constraint their own
per-step adversaries. Its value sets ``W(s)`` (the upper-right closure of the convex hull of the
achievable pairs ``(cost value, constraint value)`` from ``s``) satisfy a set-valued Bellman
recursion, which in support-function form ``H_s(alpha, beta) = min_{(v, u) in W(s)} alpha v + beta u``
reads

    H_s(alpha, beta) = min_a [ alpha c(s,a) + beta d(s,a)
                               + gamma max_{p, q in P_sa} sum_s' H_s'(alpha p(s'), beta q(s')) ]

(Sion's minimax theorem swaps the minimiser's choice of continuation points and the adversaries'
``p``, ``q``). The bound is ``max_lam [sum_s p0(s) H_s(1, lam) - lam d0]``.

Why it is a valid lower bound on the RCMDP optimum: every stationary policy ``pi`` is a
history-dependent one, and its pair ``(vhat^pi(s), uhat^pi(s))`` is a fixed point of the recursion (the
robust evaluation equations of each term, s,a-rectangular sets). Every iterate started below these
pairs stays below them (the operator is monotone), and it is started at the shared-adversary values
``H^0_s(alpha, beta) = min_pi max_K [alpha v_K(c) + beta v_K(d)](s)`` (robust policy iteration per grid
point), which are below ``alpha vhat^pi + beta uhat^pi`` for every stationary ``pi``. Three
approximations keep it valid: ``h_s(t) = H_s(1 - t, t)`` is stored on a grid of ``t`` and read between
grid points by linear interpolation (below a concave function: a larger set ``W``); the adversaries'
concave maximisation is solved approximately (Frank-Wolfe from ``p = q``, with both one-sided slopes of
the kinks and a step search): any feasible ``(p, q)`` gives a value below the maximum; and ``p = q``
recovers the shared operator, so the bound never falls below the shared one on the same grid. It is a
float study tool: no rounding allowance, no exact re-derivation.

Measured (``python validation/study_belief_bound.py``; results in
``validation/results/study_belief_bound.txt``): the minimiser's history dependence gives back what the
separate adversaries take. By concavity of each ``h_s'``, splitting ``p`` from ``q`` gains the adversaries
only through differences between the next states' frontier slopes, ``beta alpha sum_s' g_s' (q - p)(s')``
to first order: the minimiser re-optimises its point on each next state's frontier after seeing the split,
which a stationary policy cannot do. With the shared bound's best multiplier on the grid: on the study's
inventory the iteration does not move (largest change of the first sweep 7e-10; the bound stays
-257.4243); on Garnet it moves values at some grid points (0.1 in the first sweep) but not the best
multiplier's (5.36066 before and after 143 sweeps), and on boxes ``|pi - pi*| <= w`` around the
epigraph policy (``w`` = 0 to 0.3) it equals the shared bound on the same grid at every width (exact, 5.64892,
at the point box, where the shared bound's ``lam = 0`` is exact too); on river swim both are -100 (the closed bracket is
-82.5485); only machine replacement gains, 17.163 to 20.017, against the optimum 34.728. So it is
not used by ``reference_optimum``: the loss of the shared bound is the stationarity of the policy, which
this relaxation gives away.

Run: ``python validation/study_belief_bound.py [--grid 41] [--sweeps 400] [--seconds 120]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np

from rcmdp_lp import L1Ball, best_lagrangian_bound, worst_case
from rcmdp_lp._epigraph import epigraph_solve
from rcmdp_lp._mdp import box_pi, full_box, greedy_fill
from rcmdp_pg.study import StudyConfig, study_data

OUT = Path(__file__).resolve().parent / "results" / "study_belief_bound.txt"


def l1_worst(P: np.ndarray, V: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """Rows ``P`` (R, S), per-row values ``V`` (R, S), radii ``psi`` (R,): ``argmax p . V`` over the L1 ball (numpy greedy)."""
    order = np.argsort(V, axis=1, kind="stable")
    Po = np.take_along_axis(P, order, axis=1)
    eps = np.minimum(psi / 2.0, 1.0 - Po[:, -1])
    low = Po[:, :-1]
    rem = np.clip(eps[:, None] - (np.cumsum(low, axis=1) - low), 0.0, low)
    Pn = Po.copy()
    Pn[:, :-1] -= rem
    Pn[:, -1] += rem.sum(axis=1)
    out = np.empty_like(P)
    np.put_along_axis(out, order, Pn, axis=1)
    return out


def interp(h: np.ndarray, tau: np.ndarray, tg: np.ndarray, side: str = "right") -> tuple[np.ndarray, np.ndarray]:
    """``h`` (S, G) read at ``tau`` (R, S) (state ``s'`` in column ``s'``): linear interpolation and the segment's slope."""
    k = np.clip(np.searchsorted(tg, tau, side=side) - 1, 0, len(tg) - 2)
    sidx = np.broadcast_to(np.arange(h.shape[0]), tau.shape)
    h0, h1 = h[sidx, k], h[sidx, k + 1]
    slope = (h1 - h0) / (tg[k + 1] - tg[k])
    return h0 + slope * (tau - tg[k]), slope


def g_value(p, q, al, be, h, tg):
    """``sum_s' H_s'(alpha p(s'), beta q(s'))`` per row, with the points ``tau`` and the values and slopes there."""
    w = al[:, None] * p + be[:, None] * q
    pos = w > 0
    tau = np.where(pos, be[:, None] * q / np.where(pos, w, 1.0), 0.0)
    val, slope = interp(h, tau, tg)
    return (w * val).sum(axis=1), tau, val, slope


def belief_bound(m, grid: int, sweeps: int, seconds: float, fw: int = 4, extra: float | None = None,
                 box: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
    """The bound on the box ``lo <= pi <= hi`` (all policies by default): the minimiser's choice is the greedy fill."""
    S, A, gam = m.S, m.A, m.gamma
    lo, hi = full_box(S, A) if box is None else box
    pairs = np.argwhere(hi > 0)  # the state-action pairs the box allows
    P = np.asarray(m.transitions)[pairs[:, 0], pairs[:, 1]]
    psi = np.broadcast_to(np.asarray(m.radius, dtype=float), (S, A))[pairs[:, 0], pairs[:, 1]]
    c, d, p0, d0 = m.costs, m.constraint_costs, m.initial, m.budget
    n = len(pairs)
    lam = np.concatenate([[0.0], np.geomspace(1e-3, 1e4, grid - 2 - (extra is not None))])
    if extra is not None:  # the shared bound's own best multiplier joins the grid
        lam = np.unique(np.append(lam, extra))
    grid = len(lam) + 1
    tg = np.concatenate([lam / (1.0 + lam), [1.0]])
    h = np.stack([box_pi(m, (1.0 - t) * c + t * d, lo, hi).lower_values for t in tg], axis=1)

    def bound(h):
        vals = (p0 @ h[:, :-1] - tg[:-1] * d0) / (1.0 - tg[:-1])
        j = int(np.argmax(vals))
        return float(vals[j]), float(lam[j])

    shared = bound(h)
    R = n * grid
    Pr, psr = np.repeat(P, grid, axis=0), np.repeat(psi, grid)
    al, be = np.tile(1.0 - tg, n), np.tile(tg, n)
    cost = (np.repeat(c[pairs[:, 0], pairs[:, 1]], grid) * al + np.repeat(d[pairs[:, 0], pairs[:, 1]], grid) * be)
    cols = np.tile(np.arange(grid), n)
    prev = None
    t0 = time.perf_counter()
    first_change = None
    for k in range(sweeps):
        p = l1_worst(Pr, h.T[cols], psr)  # the shared adversary's choice, p = q
        q = p.copy()
        if prev is not None:  # or the previous sweep's split, when better
            g_new, *_ = g_value(p, q, al, be, h, tg)
            g_old, *_ = g_value(prev[0], prev[1], al, be, h, tg)
            use = g_old > g_new
            p[use], q[use] = prev[0][use], prev[1][use]
        best, tau, val, slope = g_value(p, q, al, be, h, tg)
        for _ in range(fw):  # Frank-Wolfe on the concave objective; both one-sided slopes at kinks
            _, slope_l = interp(h, tau, tg, "left")
            bp, bq, bg = p.copy(), q.copy(), best.copy()
            for sp in (slope, slope_l):
                pn = l1_worst(Pr, val - tau * sp, psr)
                for sq in (slope, slope_l):
                    qn = l1_worst(Pr, val + (1.0 - tau) * sq, psr)
                    for st in (1.0, 0.5, 0.25, 0.125, 0.0625, 0.03):
                        pc, qc = p + st * (pn - p), q + st * (qn - q)
                        gv, *_ = g_value(pc, qc, al, be, h, tg)
                        up = gv > bg
                        bg[up], bp[up], bq[up] = gv[up], pc[up], qc[up]
            p, q = bp, bq
            best, tau, val, slope = g_value(p, q, al, be, h, tg)
        prev = (p, q)
        Q = np.full((S, A, grid), 1e300)  # pairs outside the box get no mass from the greedy fill
        Q[pairs[:, 0], pairs[:, 1]] = (cost + gam * best).reshape(n, grid)
        new = np.empty_like(h)
        for j in range(grid):
            pi = greedy_fill(Q[:, :, j], lo, hi)
            new[:, j] = (pi * np.where(hi > 0, Q[:, :, j], 0.0)).sum(axis=1)
        change = float(np.max(np.abs(new - h)))
        first_change = change if first_change is None else first_change
        h = new
        if change <= 1e-10 * (1.0 + float(np.max(np.abs(h)))) or time.perf_counter() - t0 > seconds:
            break
    return {"shared_grid": shared, "belief": bound(h), "sweeps": k + 1, "first_change": first_change,
            "last_change": change, "seconds": time.perf_counter() - t0, "rows": R}


def self_check(rng: np.random.Generator) -> float:
    """The numpy greedy against rcmdp_lp's worst case on random rows (largest value difference)."""
    err = 0.0
    for _ in range(50):
        S = int(rng.integers(2, 9))
        pbar = rng.dirichlet(np.ones(S))
        v = rng.normal(size=S)
        r = float(rng.uniform(0, 2.5))
        ours = l1_worst(pbar[None], v[None], np.array([r]))[0]
        err = max(err, abs(float(ours @ v) - float(worst_case(pbar, v, L1Ball(r))[1])))
    return err


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--grid", type=int, default=41, help="grid points in t = lam / (1 + lam), with the shared bound's best lam")
    ap.add_argument("--sweeps", type=int, default=400)
    ap.add_argument("--seconds", type=float, default=120.0)
    ap.add_argument("--domains", nargs="+", default=["machine_replacement", "river_swim", "garnet", "inventory"])
    ap.add_argument("--box-widths", type=float, nargs="*", default=[0.0, 0.01, 0.03, 0.1, 0.3],
                    help="Garnet also on the boxes |pi - pi*| <= w around the epigraph policy pi*")
    args = ap.parse_args()
    lines = [f"study_belief_bound.py: grid {args.grid} multipliers (0, 1e-3..1e4 and the shared bound's best), up to {args.sweeps} sweeps or "
             f"{args.seconds:g} s per domain; {platform.machine()} / {os.cpu_count()} cores, load "
             f"{os.getloadavg()[0]:.2f}",
             f"self-check, numpy L1 greedy against rcmdp_lp.worst_case (50 random rows): max |diff| "
             f"{self_check(np.random.default_rng(0)):.1e}"]
    print(*lines, sep="\n", flush=True)
    for dom in args.domains:
        _, _, m, _, _ = study_data(StudyConfig(domain=dom))
        lb = best_lagrangian_bound(m)
        epi = epigraph_solve(m, rng=0, time_limit=60)
        r = belief_bound(m, args.grid, args.sweeps, args.seconds, extra=lb.lam)
        line = (f"{dom} (S={m.S}, A={m.A}, gamma={m.gamma}): shared bound {lb.value:.6f} (best_lagrangian_bound), "
                f"{r['shared_grid'][0]:.6f} on the grid (lam {r['shared_grid'][1]:.4g}); two adversaries against a "
                f"history-dependent minimiser {r['belief'][0]:.6f} (lam {r['belief'][1]:.4g}); epigraph policy "
                f"{epi.vhat:.6f} ({'meets' if epi.feasible else 'violates'}); {r['sweeps']} sweeps of "
                f"{r['rows']} rows, {r['seconds']:.1f} s, largest change first/last sweep "
                f"{r['first_change']:.2e}/{r['last_change']:.2e}")
        print(line, flush=True)
        lines.append(line)
        if dom != "garnet":
            continue
        for w in args.box_widths:
            box = (np.clip(epi.policy - w, 0.0, 1.0), np.clip(epi.policy + w, 0.0, 1.0))
            r = belief_bound(m, args.grid, args.sweeps, args.seconds, extra=lb.lam, box=box)
            line = (f"  garnet, box |pi - pi*| <= {w:g}: shared {r['shared_grid'][0]:.6f} (lam {r['shared_grid'][1]:.4g}), "
                    f"two adversaries {r['belief'][0]:.6f} (lam {r['belief'][1]:.4g}); {r['sweeps']} sweeps, "
                    f"{r['seconds']:.1f} s")
            print(line, flush=True)
            lines.append(line)
    lines.append(f"load after {os.getloadavg()[0]:.2f}")
    OUT.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
