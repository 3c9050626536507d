"""A general-purpose global solver on the same RCMDPs (issue 10): SCIP's bracket against the reference's.

The robust-constrained problem with an L1 ball (``support_only=False``) written as a nonconvex
quadratically constrained program in value space and handed to SCIP (spatial branch and bound with
McCormick relaxations, bound tightening and its own primal heuristics):

    min  p0 . v
    s.t. v(s) >= sum_a pi(s, a) (c(s, a) + gamma t(s, a)),   t(s, a) >= max_{p in P_sa} p . v
         u(s) >= sum_a pi(s, a) (d(s, a) + gamma t'(s, a)),  t'(s, a) >= max_{p in P_sa} p . u
         p0 . u <= d0,   pi(s, .) in the simplex

Each support function is replaced by its LP dual (``t >= alpha + pbar . y + r eta``, ``alpha + y_j >= v_j``,
``|y_j| <= eta``), so the only nonconvexity is the bilinear ``pi(s, a) t(s, a)``. ``v`` and ``u`` are
super-solutions of the robust evaluation equations of the same stationary policy, hence above its robust
values: the program's optimum is the RCMDP optimum. Variable bounds (SCIP needs them to branch): ``v`` and
``u`` between the minimum and the maximum over all policies of the robust value, and ``t`` between the
support functions of those ends.

SCIP (through PySCIPOpt) is not a dependency of rcmdp: ``pip install pyscipopt`` to run this. Each domain
gets SCIP with ``--seconds`` and ``reference_optimum(time_limit=--seconds)``, one after the other in the
same run. Measured (``validation/results/study_global_solver.txt``, load about 2): SCIP's dual bound stays
below the reference's lower end on both domains tried. Machine replacement: SCIP [29.63, 34.728] after 120 s
(its incumbent is the optimum), while ``reference_optimum`` closes the bracket at 34.728 in 13 s. Garnet:
SCIP [5.2450, 7.2124] after 120 s, below even the root's shared bound 5.3607, against the reference's
[5.4675, 5.6490] in the same time. A generic spatial branch and bound over this formulation is no way
round the shared-adversary bound.

``--two-kernel``: the relaxation with the kernels FIXED at the epigraph policy's two worst cases ``Kc``, ``Kd``
(``vhat^pi >= v^pi_Kc(c)`` and ``uhat^pi >= v^pi_Kd(d)`` for every ``pi``, so ``min {v_Kc(c) : v_Kd(d) <= d0}`` is a
lower bound on the optimum): a two-model constrained MDP, bilinear in occupancy form (``x(s, a) = pi(s, a)
X(s)`` under each kernel), solved by SCIP, next to its local minima by sequential LP from the epigraph policy and
from five random policies (Dirichlet(0.3) rows), and to the one-kernel CMDP LPs under ``Kc`` and under ``Kd``.
Measured (same results file): on Garnet SCIP solves it in 9 s, 5.26787, below the shared root bound 5.3607
(with the kernels fixed, other policies exploit them). On the inventory its local minima go down to
-256.6954 (SCIP's incumbent, the same point, and one of the sequential-LP minima), which would be within the
issue's 0.25% of the epigraph policy (-256.3430) if it were the global minimum, but SCIP's dual bound is
-270.94 after 120 s, so nothing is proven; the one-kernel LP under ``Kc`` is -257.424305, the shared root
bound itself.

Run: ``python validation/study_global_solver.py [--domains machine_replacement garnet] [--seconds 120]
[--two-kernel]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

from rcmdp_lp import reference_optimum, worst_case_values


def value_range(m, P, cost, sense):
    """Per-state minimum (sense "min") or maximum over policies of the robust value (value iteration)."""
    S, A, v = m.S, m.A, np.zeros(m.S)
    for _ in range(200000):
        q = cost + m.gamma * np.asarray(worst_case_values(P, v, m.ambiguity)).reshape(S, A)
        nv = q.min(axis=1) if sense == "min" else q.max(axis=1)
        if np.max(np.abs(nv - v)) < 1e-12 * (1.0 + np.max(np.abs(nv))):
            return nv
        v = nv
    return v


def scip_solve(m, seconds: float):
    from pyscipopt import Model, quicksum

    S, A, g = m.S, m.A, m.gamma
    P = m.dense_transitions().reshape(S, A, S)
    r = np.broadcast_to(np.asarray(m.radius, dtype=float), (S, A))
    sig = lambda v: np.asarray(worst_case_values(P, v, m.ambiguity)).reshape(S, A)
    M = Model()
    M.hideOutput()
    M.setParam("limits/time", seconds)
    pi = {(s, a): M.addVar(lb=0.0, ub=1.0) for s in range(S) for a in range(A)}
    for s in range(S):
        M.addCons(quicksum(pi[s, a] for a in range(A)) == 1)

    def block(cost):
        lo, hi = value_range(m, P, cost, "min"), value_range(m, P, cost, "max")
        pad = 1e-6 * (1.0 + float(np.max(np.abs(hi))))
        v = [M.addVar(lb=lo[s] - pad, ub=hi[s] + pad) for s in range(S)]
        tlo, thi = sig(lo), sig(hi)
        for s in range(S):
            t = []
            for a in range(A):
                ts = M.addVar(lb=tlo[s, a] - pad, ub=thi[s, a] + pad)
                al, eta = M.addVar(lb=None), M.addVar(lb=0.0)
                y = [M.addVar(lb=None) for _ in range(S)]
                for j in range(S):
                    M.addCons(al + y[j] >= v[j])
                    M.addCons(y[j] <= eta)
                    M.addCons(-y[j] <= eta)
                M.addCons(ts >= al + quicksum(float(P[s, a, j]) * y[j] for j in range(S) if P[s, a, j] > 0)
                          + float(r[s, a]) * eta)
                t.append(ts)
            M.addCons(v[s] >= quicksum(pi[s, a] * (float(cost[s, a]) + g * t[a]) for a in range(A)))
        return v

    v, u = block(m.costs), block(m.constraint_costs)
    M.addCons(quicksum(float(m.initial[s]) * u[s] for s in range(S)) <= m.budget)
    M.setObjective(quicksum(float(m.initial[s]) * v[s] for s in range(S)), "minimize")
    t = time.perf_counter()
    M.optimize()
    primal = M.getPrimalbound() if M.getNSols() > 0 else float("inf")
    return M.getStatus(), primal, M.getDualbound(), time.perf_counter() - t, M.getNNodes()


def two_kernel(m, seconds: float):
    """The fixed two-kernel relaxation at the epigraph policy: SCIP's bracket, local minima, one-kernel LPs."""
    from pyscipopt import Model, quicksum
    from scipy import sparse
    from scipy.optimize import linprog

    from rcmdp_lp._epigraph import epigraph_solve
    from rcmdp_lp._mdp import robust_values

    S, A, g = m.S, m.A, m.gamma
    c, d, p0, d0 = m.costs, m.constraint_costs, m.initial, m.budget
    pis = epigraph_solve(m, time_limit=30, rng=0).policy
    vc, Kc = robust_values(m, c, pis)
    vd, Kd = robust_values(m, d, pis)
    dense = lambda K: (K.toarray() if hasattr(K, "toarray") else np.asarray(K)).reshape(S, A, S)
    Kc, Kd = dense(Kc), dense(Kd)
    out = {"vhat": float(p0 @ vc), "uhat": float(p0 @ vd)}

    def cmdp(K):
        E = np.kron(np.eye(S), np.ones((1, A))) - g * K.reshape(S * A, S).T
        return float(linprog(c.ravel(), A_ub=d.ravel()[None], b_ub=[d0], A_eq=E, b_eq=p0, bounds=(0, None),
                             method="highs").fun)

    out["cmdp_Kc"], out["cmdp_Kd"] = cmdp(Kc), cmdp(Kd)

    def val(K, cost, pi):
        return np.linalg.solve(np.eye(S) - g * np.einsum("sa,sat->st", pi, K), (pi * cost).sum(1))

    def occ(K, pi):
        return np.linalg.solve((np.eye(S) - g * np.einsum("sa,sat->st", pi, K)).T, p0)

    n = S * A
    rows = sparse.kron(sparse.identity(S), np.ones((1, A)), format="csr")
    I = sparse.identity(n, format="csr")
    Aeq = sparse.hstack([rows, sparse.csr_matrix((S, n))], format="csr")

    def slp(pi, iters=300):
        """Sequential LP with an L1 trust region per state, accepting feasible descent steps only."""
        F, U, rad = p0 @ val(Kc, c, pi), p0 @ val(Kd, d, pi), 0.3
        for _ in range(iters):
            gc = (occ(Kc, pi)[:, None] * (c + g * Kc @ val(Kc, c, pi))).ravel()
            gd = (occ(Kd, pi)[:, None] * (d + g * Kd @ val(Kd, d, pi))).ravel()
            x0 = pi.ravel()
            Aub = sparse.vstack([sparse.hstack([sparse.csr_matrix(gd[None]), sparse.csr_matrix((1, n))]),
                                 sparse.hstack([I, -I]), sparse.hstack([-I, -I]),
                                 sparse.hstack([sparse.csr_matrix((S, n)), rows])], format="csr")
            r = linprog(np.concatenate([gc, np.zeros(n)]), A_ub=Aub,
                        b_ub=np.concatenate([[d0 - U + gd @ x0], x0, -x0, np.full(S, rad)]), A_eq=Aeq,
                        b_eq=np.ones(S), bounds=(0, 1), method="highs")
            if r.x is not None:
                new = np.clip(r.x[:n].reshape(S, A), 0, None)
                new /= new.sum(1, keepdims=True)
                F2, U2 = p0 @ val(Kc, c, new), p0 @ val(Kd, d, new)
                if U2 <= d0 * (1 + 1e-12) + 1e-12 and F2 < F - 1e-12 * abs(F):
                    pi, F, U, rad = new, F2, U2, min(1.0, 1.5 * rad)
                    continue
            rad /= 2
            if rad < 1e-8:
                break
        return float(F), float(U)

    rng = np.random.default_rng(0)
    out["local"] = [slp(pis.copy())] + [slp(rng.dirichlet(np.full(A, 0.3), size=S)) for _ in range(5)]
    M = Model()
    M.hideOutput()
    M.setParam("limits/time", seconds)
    H = 1.0 / (1.0 - g)
    pi = {(s, a): M.addVar(lb=0.0, ub=1.0) for s in range(S) for a in range(A)}
    blocks = []
    for K in (Kc, Kd):
        X = [M.addVar(lb=float(p0[s]), ub=H) for s in range(S)]
        x = {(s, a): M.addVar(lb=0.0, ub=H) for s in range(S) for a in range(A)}
        for s in range(S):
            M.addCons(quicksum(x[s, a] for a in range(A)) == X[s])
            for a in range(A):
                M.addCons(x[s, a] == pi[s, a] * X[s])
        for t in range(S):
            M.addCons(X[t] == float(p0[t]) + g * quicksum(float(K[s, a, t]) * x[s, a] for s in range(S)
                                                          for a in range(A) if K[s, a, t] > 0))
        blocks.append(x)
    for s in range(S):
        M.addCons(quicksum(pi[s, a] for a in range(A)) == 1)
    M.addCons(quicksum(float(d[s, a]) * blocks[1][s, a] for s in range(S) for a in range(A)) <= d0)
    M.setObjective(quicksum(float(c[s, a]) * blocks[0][s, a] for s in range(S) for a in range(A)), "minimize")
    t = time.perf_counter()
    M.optimize()
    out["scip"] = (M.getDualbound(), M.getPrimalbound() if M.getNSols() > 0 else float("inf"), M.getStatus(),
                   time.perf_counter() - t)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--domains", nargs="+", default=["machine_replacement", "garnet"])
    ap.add_argument("--seconds", type=float, default=120.0)
    ap.add_argument("--two-kernel", action="store_true", help="the fixed two-kernel relaxation instead")
    args = ap.parse_args()
    try:
        import pyscipopt
    except ImportError:
        print("study_global_solver.py: needs PySCIPOpt (pip install pyscipopt); it is not a dependency of rcmdp",
              file=sys.stderr)
        raise SystemExit(2)
    from rcmdp_pg.study import StudyConfig, study_data

    print(f"# python validation/study_global_solver.py --seconds {args.seconds:g}; PySCIPOpt {pyscipopt.__version__}, "
          f"SCIP {pyscipopt.Model().version()}; {platform.machine()} / {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.2f}", flush=True)
    for name in args.domains:
        _, _, m, _, _ = study_data(StudyConfig(domain=name))
        if type(m.ambiguity).__name__ != "L1Ball" or m.ambiguity.support_only:
            print(f"{name}: skipped (the formulation is written for L1Ball(support_only=False))")
            continue
        if args.two_kernel:
            o = two_kernel(m, args.seconds)
            loc = ", ".join(f"{f:.6f}" for f, _ in o["local"])
            print(f"{name} (S={m.S}, A={m.A}): epigraph policy vhat {o['vhat']:.6f} (uhat {o['uhat']:.6f}, d0 "
                  f"{m.budget:.6f}); one-kernel CMDP LP under Kc {o['cmdp_Kc']:.6f}, under Kd {o['cmdp_Kd']:.6f}; "
                  f"two-kernel local minima (from pi*, then 5 random) {loc}; SCIP two-kernel "
                  f"[{o['scip'][0]:.6f}, {o['scip'][1]:.6f}] status {o['scip'][2]}, {o['scip'][3]:.0f} s", flush=True)
            continue
        status, primal, dual, secs, nodes = scip_solve(m, args.seconds)
        print(f"{name} (S={m.S}, A={m.A}, gamma={m.gamma}): SCIP [{dual:.6f}, {primal:.6f}] status {status}, "
              f"{nodes} nodes, {secs:.0f} s", flush=True)
        t = time.perf_counter()
        ref = reference_optimum(m, time_limit=args.seconds)
        print(f"{name}: reference_optimum [{ref.lower:.6f}, {ref.upper:.6f}] status {ref.status}, lower_check "
              f"{ref.lower_check}, {ref.boxes} boxes, {time.perf_counter() - t:.0f} s", flush=True)
    print(f"load after {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
