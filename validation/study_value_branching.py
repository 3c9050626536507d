"""Branching on the constraint's value vector instead of the policy (issue 10): a valid lower bound, tried, measured, not used.

The branch and bound of ``reference_optimum`` splits boxes of *policies* and bounds each box with one
kernel shared by the cost and the constraint. This script measures a search in a different space,
where the two adversaries stay apart. For a policy ``pi`` write ``u = uhat^pi`` (the robust constraint
values, shape ``(S,)``). On an s,a-rectangular set ``u`` solves ``u(s) = pi_s . q_u(s)`` with
``q_u(s, a) = d(s, a) + gamma sigma_sa(u)`` and ``sigma_sa(x) = max_{p in P_sa} p . x``, so, once ``u`` is
fixed, the constraint becomes a condition on each state's action distribution alone:

    Pi_s(u) = { pi_s in simplex : pi_s . q_u(s) <= u(s) }.

Every policy in ``Pi(u) = prod_s Pi_s(u)`` has ``uhat^pi <= u`` (``u`` is a super-solution of its
robust Bellman operator), so with ``R(u) = min_{pi in Pi(u)} vhat^pi``

    OPT = min { R(u) : p0 . u <= d0 }

exactly. For a box ``uL <= u <= uH`` (monotonicity of ``sigma``) every such ``pi_s`` satisfies
``pi_s . q_uL(s) <= uH(s)``, a rectangular policy set, so

    min_{u in box} R(u) >= max_lam [ min { max_K v_K^pi(c + lam d)(p0) : pi_s . q_uL(s) <= uH(s) } - lam d0 ]

is a robust MDP whose minimiser picks, at each state, a point of the simplex cut by one half-space
(a vertex mixing at most two actions, enumerated in closed form), solved by policy iteration with the
cost's *own* worst case; at ``lam = 0`` the constraint's worst case enters only through ``q_uL``. The
bound is exact at a point box (``uL = uH = u``: ``R(u)``), equals the shared root bound on the box of
all values, and a box with ``p0 . uL > d0`` is empty. Boxes are tightened by ``uL(s) >= min_a q_uL(s,
a)``, ``uH(s) <= max_a q_uH(s, a)`` and the budget (``uH(s) <= uL(s) + (d0 - p0 . uL) / p0(s)``).
The search splits, best first (ties deepest first), one state's range at its midpoint: the state
with the largest ``(occ_c + occ_d) x width``, where ``occ_c`` and ``occ_d`` are the discounted
occupancies of the box bound's policy under the cost's and the constraint's worst kernels (``--rule
both``, default: a state's width loosens its predecessors' cuts, so the constraint's own chain counts);
``--rule occ`` uses ``occ_c`` alone, ``--rule slack`` cuts at the policy's own left-hand side, which
excludes it from one child. The upper
end is fixed at the certified value of the study's reference; the bound's policies that are feasible
lower it. A float study tool: no rounding allowance, no exact re-derivation.

Measured (``python validation/study_value_branching.py`` and ``--rule occ``, 60 s a domain; results
in ``validation/results/study_value_branching.txt``):

(a) On boxes ``|u - uhat^pi*| <= h`` around the epigraph policy's constraint values the bound is tight
only when every state's range is narrow: Garnet 5.6279 at ``h = 0.005`` (the 0.5% goal is 5.6174),
5.4850 at ``h = 0.05`` and the root's 5.3607 from ``h = 0.5``, with ``u`` ranging over about 12 per
state; the inventory -256.62 at ``h = 0.0015`` (goal -256.98), -257.098 at ``h = 0.005``, the root's
-257.424 from ``h = 0.15``, with ranges of about 67. The cut at one state is loose by the widths at that
state and at its successors, and at ``gamma = 0.99`` a width costs ``lam`` times the horizon.

(b) The search (``--rule both``): machine replacement closes in 9.7 s and river swim in 9.5 s (the
reference's policy-space branch and bound, exact pass included: 8.3 s and 1.1 s); Garnet reaches 5.4595 in
60 s (the policy-space search: 5.47 at 60 s, 5.4896 at 120 s, the goal 5.6174); the inventory stays at
the root's -257.4243 (goal -256.98). With ``--rule occ`` only machine replacement closes (8.5 s): river
swim, Garnet and the inventory stay at the root's bound, since the cost's occupancy of the bound's
policy can sit on one state whose cut depends on its successors' ranges.

Not used: it is no better than the policy-space search where that search is weak.

Run: ``python validation/study_value_branching.py [--domains ...] [--seconds 60] [--rule both|occ|slack] [--widths ...]``.
"""

from __future__ import annotations

import argparse
import heapq
import os
import platform
import time

import numpy as np

from rcmdp_lp import best_lagrangian_bound
from rcmdp_lp._epigraph import epigraph_solve
from rcmdp_lp._mdp import box_pi, full_box, robust_values, worst

#: The study's certified upper ends (validation/results: bench_reference_study.txt, inventory_reference_300s.txt,
#: garnet_reference_120s.txt), fixed so that the search measures the lower end alone.
UPPER = {"garnet": 5.64546, "inventory": -256.34295, "machine_replacement": 34.728, "river_swim": -82.5485}


def sigma(m, v):
    """``sigma_sa(v)`` for every row, shape ``(S, A)``."""
    return np.asarray(worst(m, v)) @ v


def cut_argmin(Q, g, h, eps=1e-12):
    """``min pi_s . Q_s`` over ``{pi_s in simplex : pi_s . g_s <= h_s}`` for every row: ``(pi, value)``.

    A vertex of the cut simplex is one action with ``g_a <= h`` or the mixture of ``a`` (``g_a <= h``) and
    ``b`` (``g_b > h``) with ``pi . g = h``. ``value`` is inf on rows where the set is empty.
    """
    S, A = Q.shape
    hh = h[:, None]
    single = np.where(g <= hh + eps, Q, np.inf)
    a1 = np.argmin(single, axis=1)
    best = single[np.arange(S), a1]
    ga, gb = g[:, :, None], g[:, None, :]
    mask = (ga <= hh[:, :, None] + eps) & (gb > hh[:, :, None] + eps)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(mask, (h[:, None, None] - ga) / (gb - ga), 0.0)
    val = np.where(mask, Q[:, :, None] + t * (Q[:, None, :] - Q[:, :, None]), np.inf).reshape(S, -1)
    k = np.argmin(val, axis=1)
    pv = val[np.arange(S), k]
    pi = np.zeros((S, A))
    pi[np.arange(S), a1] = 1.0
    ia, ib = np.divmod(k, A)
    for s in np.nonzero(pv < best)[0]:
        tt = t[s, ia[s], ib[s]]
        pi[s] = 0.0
        pi[s, ia[s]], pi[s, ib[s]] = 1.0 - tt, tt
    return pi, np.minimum(best, pv)


def cut_pi(m, cl, g, h, iters=200):
    """Robust policy iteration with the cut policy sets: ``(lower values, policy, kernel)`` or None if empty."""
    pi, val = cut_argmin(cl, g, h)
    if not np.all(np.isfinite(val)):
        return None
    K = None
    for _ in range(iters):
        v, K = robust_values(m, cl, pi, K)
        Q = cl + m.gamma * (np.asarray(K) @ v)
        new, tv = cut_argmin(Q, g, h)
        better = np.sum(pi * Q, axis=1) - tv > 1e-11 * (np.abs(cl).max() + np.abs(v).max())
        if not better.any():
            break
        pi = np.where(better[:, None], new, pi)
    r = max(float(np.max(v - tv)), 0.0)  # deflation: v - r / (1 - gamma) is a sub-solution
    return v - r / (1 - m.gamma), pi, K


def max_values(m, d, iters=5000):
    """``max_pi max_K v_K^pi(d)`` per state (value iteration), rounded up by its last residual."""
    u = np.zeros(m.S)
    r = np.inf
    for _ in range(iters):
        un = np.max(d + m.gamma * sigma(m, u), axis=1)
        r, u = float(np.max(np.abs(un - u))), un
        if r < 1e-12 * (1 + np.abs(u).max()):
            break
    return u + r / (1 - m.gamma)


def box_bound(m, uL, uH, lams):
    """The box's bound, the best of the multipliers ``lams``: ``(bound, (lam, policy, kernel))``."""
    d = m.constraint_costs
    g = d + m.gamma * sigma(m, uL)
    best, arg = -np.inf, None
    for lam in lams:
        res = cut_pi(m, m.costs + lam * d, g, uH)
        if res is None:
            return np.inf, None
        lv, pi, K = res
        b = float(m.initial @ lv - lam * m.budget)
        if b > best:
            best, arg = b, (lam, pi, K)
    return best, arg


def tighten(m, uL, uH, rounds=3):
    """The box's consequences of ``u = T^pi u`` and of the budget; None when it is empty."""
    d, p0 = m.constraint_costs, m.initial
    pos = p0 > 0
    for _ in range(rounds):
        uL = np.maximum(uL, np.min(d + m.gamma * sigma(m, uL), axis=1))
        uH = np.minimum(uH, np.max(d + m.gamma * sigma(m, uH), axis=1))
        slack = m.budget - p0 @ uL
        if slack < -1e-12 * (1 + abs(m.budget)) or np.any(uL > uH + 1e-12):
            return None
        uH = uH.copy()
        uH[pos] = np.minimum(uH[pos], uL[pos] + slack / p0[pos])
    return uL, uH


def occupancy(m, K, pi):
    P = np.einsum("sa,sat->st", pi, np.asarray(K))
    return np.linalg.solve(np.eye(m.S) - m.gamma * P.T, m.initial)


def search(m, upper, lam0, seconds, rule, log):
    uL0 = box_pi(m, m.constraint_costs, *full_box(m.S, m.A)).lower_values
    uH0 = max_values(m, m.constraint_costs)
    tol = 1e-5 * abs(upper)
    uL, uH = tighten(m, uL0, uH0)

    def lams(lam):
        return sorted({0.0, lam, lam0, 1.5 * lam, lam / 1.5} if lam > 0 else {0.0, lam0, 2 * lam0, 4 * lam0})

    b, arg = box_bound(m, uL, uH, lams(lam0))
    # ties (a child inherits its parent's bound) are broken deepest first, then oldest first
    heap, count, t0, report = [(b, 0, 0, uL, uH, arg)], 1, time.perf_counter(), 5.0
    while heap and time.perf_counter() - t0 < seconds:
        b, depth, _, uL, uH, (lam, pi, K) = heapq.heappop(heap)
        if b >= upper - tol:
            heapq.heappush(heap, (b, depth, 0, uL, uH, (lam, pi, K)))
            break
        if m.initial @ robust_values(m, m.constraint_costs, pi)[0] <= m.budget - 1e-9:
            upper = min(upper, float(m.initial @ robust_values(m, m.costs, pi)[0]))
        if rule == "occ":
            s = int(np.argmax(occupancy(m, K, pi) * (uH - uL)))
            cut = 0.5 * (uL[s] + uH[s])
        elif rule == "both":  # the constraint's own chain too: a state's width loosens its predecessors' cuts
            Kd = robust_values(m, m.constraint_costs, pi)[1]
            s = int(np.argmax((occupancy(m, K, pi) + occupancy(m, Kd, pi)) * (uH - uL)))
            cut = 0.5 * (uL[s] + uH[s])
        else:
            lhs = np.sum(pi * (m.constraint_costs + m.gamma * sigma(m, uL)), axis=1)
            cuts = np.clip(lhs, uL + 0.02 * (uH - uL), uH - 0.02 * (uH - uL))
            s = int(np.argmax(occupancy(m, K, pi) * (uH - cuts)))
            cut = cuts[s]
        for side in (0, 1):
            cL, cH = uL.copy(), uH.copy()
            (cH if side == 0 else cL)[s] = cut
            count += 1
            box = tighten(m, cL, cH)
            if box is None:
                continue
            cb, carg = box_bound(m, box[0], box[1], lams(lam))
            if carg is not None and max(cb, b) < upper - tol:
                heapq.heappush(heap, (max(cb, b), depth - 1, count, box[0], box[1], carg))
        if time.perf_counter() - t0 > report:
            lo = heap[0][0] if heap else upper
            log(f"  {time.perf_counter() - t0:6.1f} s  boxes {count}  open {len(heap)}  lower {lo:.6f}  "
                f"upper {upper:.6f}  gap {(upper - lo) / abs(upper) * 100:.3f}%")
            report += 5.0 if report < 30 else 15.0
    lo = heap[0][0] if heap else upper
    log(f"  end {time.perf_counter() - t0:.1f} s: boxes {count}, open {len(heap)}, lower {lo:.6f}, upper {upper:.6f}, "
        f"gap {(upper - lo) / abs(upper) * 100:.3f}%")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--domains", nargs="+", default=["machine_replacement", "river_swim", "garnet", "inventory"])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rule", choices=("occ", "both", "slack"), default="both")
    ap.add_argument("--widths", nargs="*", type=float, default=[0.0, 1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0],
                    help="full widths w of the boxes |u - uhat(pi*)| <= w / 2 of part (a); none: skip (a)")
    args = ap.parse_args()
    from rcmdp_pg.study import StudyConfig, study_data

    def log(line):
        print(line, flush=True)

    log(f"# python validation/study_value_branching.py --rule {args.rule} --seconds {args.seconds:g}; "
        f"{platform.machine()} / {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}")
    for name in args.domains:
        _, _, m, _, _ = study_data(StudyConfig(domain=name))
        lr = best_lagrangian_bound(m)
        log(f"== {name} (S={m.S}, A={m.A}, gamma={m.gamma}): root shared bound {lr.value:.6f} (lam {lr.lam:.5g}), "
            f"upper {UPPER[name]}")
        if name in ("garnet", "inventory") and args.widths:
            ud = robust_values(m, m.constraint_costs, epigraph_solve(m, time_limit=20, rng=0).policy)[0]
            uL0 = box_pi(m, m.constraint_costs, *full_box(m.S, m.A)).lower_values
            uH0 = max_values(m, m.constraint_costs)
            log(f"  (a) u ranges per state: {np.min(uH0 - uL0):.3g} .. {np.max(uH0 - uL0):.3g}")
            lam0 = float(lr.lam)
            for w in args.widths:
                b, arg = box_bound(m, np.maximum(ud - w / 2, uL0), np.minimum(ud + w / 2, uH0),
                                   [0.0] + [lam0 * f for f in (0.5, 1, 2, 4, 6, 8)])
                log(f"  (a) |u - uhat(pi*)| <= {w / 2:g}: bound {b:.6f} (lam {arg[0]:.4g})")
        search(m, UPPER[name], float(lr.lam), args.seconds, args.rule, log)
    log(f"load after {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
