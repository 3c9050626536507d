"""A value-space McCormick bound on a box of policies (issue 10): a valid lower bound, tried, measured, not used.

The RCMDP restricted to a box ``B`` of policies is, in value space (every robust value is the least
super-solution of its robust Bellman operator),

    min p0 . V   s.t.  V_s >= sum_a pi_sa q_sa,   q_sa >= c_sa + gamma sigma_sa(V),
                       U_s >= sum_a pi_sa r_sa,   r_sa >= d_sa + gamma sigma_sa(U),   p0 . U <= d0,
                       pi in B (rows on the simplex),

with ``sigma_sa(x) = max_{p in P_sa} p . x`` the row's support function: convex, so ``q >= c + gamma
sigma(V)`` is a convex constraint, written exactly through its LP dual (for the L1 ball of radius
``kappa`` around ``phat``: ``sigma(x) = phat . x + min_{nu, mu >= 0} kappa ||x - nu 1 + mu||_inf + mu .
phat``). Each term keeps its **own** worst case (no shared adversary); the only non-convexity is the
bilinear ``pi_sa q_sa``. Replacing it by ``z_sa`` above its McCormick envelope over ``pi_sa in [lo,
hi]`` and ``q_sa in [qL, qH]`` (``qL``, ``qH`` from the box's smallest and largest robust values,
``sigma`` being monotone) gives an LP whose value is a lower bound on the box's RCMDP optimum, exact at
a point box. ``V >= min_B vhat`` is added, so it is never below the ``lam = 0`` bound.

Measured (``python validation/study_value_mccormick.py``; results in
``validation/results/study_value_mccormick.txt``) on boxes ``|pi - pi*| <= w`` around the epigraph
policy ``pi*``, against the best shared Lagrangian bound and its ``lam = 0`` bound on the same box:
the envelope's error is of the order ``(hi - lo)(qH - qL)``, and ``qH - qL`` itself grows with the width
times the horizon, so the bound is hardly better than ``lam = 0``. Garnet: 5.5422 at ``w = 0.1``
(shared 5.5576, ``lam = 0`` 5.5368), 5.6241 at ``w = 0.03`` (shared and ``lam = 0`` 5.6150), 5.6448 at
``w = 0.01`` (5.6376). The inventory: -261.097 at ``w = 0.1`` (``lam = 0`` -261.100, shared -257.110),
-257.720 at ``w = 0.03`` (-257.728; shared -257.087), -256.774 at ``w = 0.01`` (-256.801). On the
boxes the branch and bound holds (narrow in a few states, ``[0, 1]`` in the others) it is the ``lam =
0`` bound, and one LP costs 0.3 s (Garnet) to 5-17 s (the inventory). A float study tool: no rounding
allowance, L1 balls with ``support_only=False`` only.

Run: ``python validation/study_value_mccormick.py [--domains garnet inventory] [--widths ...]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
from scipy import sparse
from scipy.optimize import linprog

from rcmdp_lp._epigraph import epigraph_solve
from rcmdp_lp._mdp import box_pi, full_box, greedy_fill, worst
from rcmdp_lp._reference import _Lagrangian, default_lam_max


def sigma(m, v):
    """``max_{p in P_sa} p . v`` for every row, shape ``(S, A)`` (the library's exact worst case)."""
    return (worst(m, v) @ v).reshape(m.S, m.A)


def box_max_values(m, c, lo, hi, tol=1e-12):
    """``max_{pi in B} vhat^pi`` (policy and adversary both maximise) by value iteration, from above.

    Started at ``max c / (1 - gamma)``, a super-solution of the monotone operator, so every iterate stays
    above the fixed point; the iteration stops when it no longer moves (relative ``tol``).
    """
    v = np.full(m.S, float(np.max(c)) / (1.0 - m.gamma))
    for _ in range(200_000):
        q = c + m.gamma * sigma(m, v)
        nv = (greedy_fill(-q, lo, hi) * q).sum(1)
        if np.max(np.abs(nv - v)) <= tol * (1.0 + np.max(np.abs(v))):
            return np.maximum(nv, v)
        v = nv
    raise SystemExit("box_max_values: value iteration did not settle")


def vmc_bound(m, lo, hi):
    """The value-space McCormick LP on the box ``[lo, hi]`` (module docstring); returns (bound, lam0, seconds)."""
    S, A, g, n = m.S, m.A, m.gamma, m.S * m.A
    P = m.dense_transitions().reshape(n, S)
    kap = np.broadcast_to(np.asarray(m.radius, dtype=float), (S, A)).reshape(n)
    terms = []
    for cost in (m.costs, m.constraint_costs):
        L = box_pi(m, cost, lo, hi).lower_values
        H = box_max_values(m, cost, lo, hi)
        terms.append((cost.reshape(n), L, H, (cost + g * sigma(m, L)).reshape(n), (cost + g * sigma(m, H)).reshape(n)))
    # variables: pi (n), then per term: V (S), q (n), z (n), nu (n), t (n), mu (n*S)
    per = S + 4 * n + n * S
    N = n + 2 * per
    rows, cols, vals, rhs = [], [], [], []
    nrow = 0

    def block(r, c, v, b):
        nonlocal nrow
        rows.append(np.asarray(r) + nrow)
        cols.append(np.asarray(c))
        vals.append(np.asarray(v, dtype=float))
        nrow += len(b)
        rhs.append(np.asarray(b, dtype=float))

    ii = np.arange(n)
    s_of = ii // A
    lo_f, hi_f = lo.reshape(n), hi.reshape(n)
    bounds = [(lo_f[i], hi_f[i]) for i in range(n)]
    for k, (cost, L, H, qL, qH) in enumerate(terms):
        b0 = n + k * per
        oV, oq, oz, onu, ot, omu = b0, b0 + S, b0 + S + n, b0 + S + 2 * n, b0 + S + 3 * n, b0 + S + 4 * n
        # V_s >= sum_a z_sa:  sum_a z_sa - V_s <= 0
        block(np.concatenate([s_of, np.arange(S)]), np.concatenate([oz + ii, oV + np.arange(S)]),
              np.concatenate([np.ones(n), -np.ones(S)]), np.zeros(S))
        # q_i >= cost_i + g (phat . V + kap t + phat . mu):  -q + g phat.V + g kap t + g phat.mu <= -cost
        Pc = sparse.coo_matrix(P)
        block(np.concatenate([ii, ii, Pc.row, Pc.row]),
              np.concatenate([oq + ii, ot + ii, oV + Pc.col, omu + Pc.row * S + Pc.col]),
              np.concatenate([-np.ones(n), g * kap, g * Pc.data, g * Pc.data]), -cost)
        # t_i >= |V_j - nu_i + mu_ij| for every j
        I = np.repeat(ii, S)
        J = np.tile(np.arange(S), n)
        r2 = np.arange(n * S)
        for sgn in (1.0, -1.0):
            block(np.concatenate([r2, r2, r2, r2]), np.concatenate([oV + J, onu + I, omu + I * S + J, ot + I]),
                  np.concatenate([np.full(n * S, sgn), np.full(n * S, -sgn), np.full(n * S, sgn), -np.ones(n * S)]),
                  np.zeros(n * S))
        # McCormick: z >= lo q + qL pi - lo qL and z >= hi q + qH pi - hi qH
        for a_, b_ in ((lo_f, qL), (hi_f, qH)):
            block(np.concatenate([ii, ii, ii]), np.concatenate([oq + ii, ii, oz + ii]),
                  np.concatenate([a_, b_, -np.ones(n)]), a_ * b_)
        bounds += [(L[j], H[j]) for j in range(S)] + [(qL[i], qH[i]) for i in range(n)]
        bounds += [(None, None)] * (2 * n) + [(0, None)] * n + [(0, None)] * (n * S)
    oU = n + per
    block(np.zeros(S, dtype=int), oU + np.arange(S), m.initial, [m.budget])
    A_ub = sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(nrow, N))
    A_eq = sparse.csr_matrix((np.ones(n), (s_of, ii)), shape=(S, N))
    obj = np.zeros(N)
    obj[n:n + S] = m.initial
    t = time.perf_counter()
    res = linprog(obj, A_ub=A_ub, b_ub=np.concatenate(rhs), A_eq=A_eq, b_eq=np.ones(S), bounds=bounds,
                  method="highs")
    secs = time.perf_counter() - t
    if res.status == 2:
        return np.inf, float(m.initial @ terms[0][1]), secs
    if res.status != 0:
        raise SystemExit(f"vmc_bound: HiGHS status {res.status}: {res.message}")
    return float(res.fun), float(m.initial @ terms[0][1]), secs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domains", nargs="+", default=["garnet", "inventory"])
    ap.add_argument("--widths", nargs="+", type=float, default=[0.0, 1.0, 0.3, 0.1, 0.03, 0.01])
    args = ap.parse_args()
    from rcmdp_pg.study import StudyConfig, study_data

    print(f"# python validation/study_value_mccormick.py; {platform.machine()} / {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.2f}", flush=True)
    for name in args.domains:
        m = study_data(StudyConfig(domain=name))[2]
        amb = m.ambiguity
        if type(amb).__name__ != "L1Ball" or amb.support_only:
            raise SystemExit("study_value_mccormick.py: the LP is written for L1Ball(support_only=False)")
        sol = epigraph_solve(m, rng=0, time_limit=60.0, certify=False)
        pis = sol.policy
        print(f"== {name} (S={m.S}, A={m.A}, gamma={m.gamma}); pi*: vhat {sol.vhat:.6f}, uhat {sol.uhat:.6f} "
              f"(d0 {m.budget:.6f})", flush=True)
        lo, hi = full_box(m.S, m.A)
        lmax, _, _ = default_lam_max(m, lo, hi)
        for w in args.widths:
            blo, bhi = np.clip(pis - w, 0, 1), np.clip(pis + w, 0, 1)
            eb = _Lagrangian(m, blo, bhi).grid_search(lmax, 15, 20, 1e-10 * (1 + lmax))
            val, lam0, secs = vmc_bound(m, blo, bhi)
            # a valid bound on a box holding the feasible pi* cannot exceed vhat(pi*) (float slack 1e-9 of scale)
            scale = float(np.max(np.abs(m.costs))) / (1.0 - m.gamma)
            flag = "" if val <= sol.vhat + 1e-9 * scale else "  ** ABOVE vhat(pi*): not a bound **"
            print(f"w {w:g}: shared best {eb.bound:.5f} (lam {eb.lam:.4g}), lam = 0 {lam0:.5f}, "
                  f"value-space McCormick {val:.5f} ({secs:.2f} s LP){flag}", flush=True)
    print(f"load after {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
