"""A separate-adversary box bound through interval values of the constraint (issue 10): tried, measured, not used.

The shared-adversary Lagrangian bound (docs/reference.md) loses 0.73 at the inventory's optimum itself.
This script measures one way to keep the two adversaries apart on a box ``B`` of policies. For a policy
``pi`` with robust constraint values ``u = uhat^pi`` and any kernel ``K`` of the set,

``v_K(c) + lam u = c + lam d + gamma K (v_K(c) + lam u) + gamma lam (sigma(u) - K u)``

(per state-action, ``sigma_sa(u) = max_{p in P_sa} p . u``), so ``vhat + lam uhat`` is at least the value of an
MDP whose adversary picks ``K`` and earns the extra stage cost ``gamma lam h_sa(K)``, where
``h_sa(K) = min_{u in [uL, uH]} sigma_sa(u) - K_sa . u >= max_p sum_i phi_i(p_i - K_i)`` for any box
``[uL, uH]`` holding every ``uhat^pi``, ``pi in B`` (``uL``: policy iteration over the box, deflated;
``uH``: the max-max problem, deflated upwards), ``phi_i(t) = t uL_i`` for ``t >= 0`` and ``t uH_i`` otherwise.
The adversary's row problem (``p`` fixed at the worst case against ``uL``, or ``p = K``) is a separable
concave maximisation over the L1 ball, solved by a greedy over the two slopes of each coordinate. The
fixed point of the box-restricted operator, deflated, is a valid lower bound, exact at a point box
(``uL = uH``) and never below the shared bound.

Measured (``python validation/study_interval_bound.py``; results in
``validation/results/study_interval_bound.txt``; boxes ``|pi - pi*| <= w`` around the epigraph policy
``pi*``, multipliers 0.5-8 times the root's): exact at a point box (inventory -256.34295 at every
multiplier, the separate Lagrangian; the shared bound there needs ``lam = 0``), but already at half-width
0.001 the interval ``uH - uL`` is 0.15 wide (gamma 0.99: a small change of policy moves the constraint's
values by about the horizon times as much) and the bound falls to -256.73 at best (the shared bound's
``lam = 0`` gives -256.39 there); at half-widths 0.01-1 it is no better than the shared bound at the same
multiplier. On Garnet no multiplier of the grid beats the shared bound's best at any width. So it is not
used by ``reference_optimum``.
"""
import sys
import time

import numba as nb
import numpy as np
from rcmdp_lp._mdp import box_pi, greedy_fill, worst, full_box, robust_values
from rcmdp_lp._adversary import policy_matrix

@nb.njit(cache=True)
def row_sep(pbar, psi, v, uL, uH, ps, lam, K):
    S = pbar.size
    # receiver segments
    rs = np.empty(2*S); rc = np.empty(2*S); ri = np.empty(2*S, np.int64); nr = 0
    ds = np.empty(2*S); dc = np.empty(2*S); di = np.empty(2*S, np.int64); nd = 0
    for i in range(S):
        a = v[i] - lam*uL[i]; b = v[i] - lam*uH[i]
        if pbar[i] < ps[i]:
            rs[nr]=a; rc[nr]=ps[i]-pbar[i]; ri[nr]=i; nr+=1
            rs[nr]=b; rc[nr]=1.0-ps[i]; ri[nr]=i; nr+=1
            if pbar[i] > 0:
                ds[nd]=a; dc[nd]=pbar[i]; di[nd]=i; nd+=1
        else:
            rs[nr]=b; rc[nr]=1.0-pbar[i]; ri[nr]=i; nr+=1
            if pbar[i] > ps[i]:
                ds[nd]=b; dc[nd]=pbar[i]-ps[i]; di[nd]=i; nd+=1
            if ps[i] > 0:
                ds[nd]=a; dc[nd]=ps[i]; di[nd]=i; nd+=1
    ro = np.argsort(-rs[:nr]); do = np.argsort(ds[:nd])
    for i in range(S): K[i] = pbar[i]
    eps = min(0.5*psi, 1.0)
    # segment order within a coordinate: receivers a before b (a>=b), donors b before a: sorted order respects it
    # except ties; guard by tracking used capacity per coordinate in order
    rcap = rc[:nr].copy(); dcap = dc[:nd].copy()
    i = 0; j = 0
    while eps > 0 and i < nr and j < nd:
        r = ro[i]; d = do[j]
        if rs[r] <= ds[d]:
            break
        if ri[r] == di[d]:
            # same coordinate: skip the donor segment (never profitable by concavity); try next donor
            j += 1
            continue
        t = min(eps, rcap[r], dcap[d])
        K[ri[r]] += t; K[di[d]] -= t; eps -= t
        rcap[r] -= t; dcap[d] -= t
        if rcap[r] <= 0: i += 1
        if dcap[d] <= 0: j += 1
    for k in range(S):
        if K[k] < 0: K[k] = 0.0
    s = 0.0
    for k in range(S): s += K[k]
    for k in range(S): K[k] /= s
    val = 0.0; h = 0.0
    for k in range(S):
        val += K[k]*v[k]
        t = ps[k]-K[k]
        h += t*uL[k] if t >= 0 else t*uH[k]
    return val + lam*h, h

@nb.njit(cache=True)
def rows_sep(P, psi, v, uL, uH, PS, lam):
    n, S = P.shape
    K = np.empty((n, S)); val = np.empty(n); H = np.empty(n)
    for r in range(n):
        val[r], H[r] = row_sep(P[r], psi[r], v, uL, uH, PS[r], lam, K[r])
    return K, val, H

def maxmax(m, c, lo, hi, iters=2000):
    # max over pi in box, K in set of v_K^pi(c): value iteration with the worst (max) kernel, upper deflation
    S, A, g = m.S, m.A, m.gamma
    u = np.full(S, c.max()/(1-g))
    pi = greedy_fill(-c, lo, hi)
    for it in range(50):
        K = worst(m, u).reshape(S*A, S) if not m.is_sparse else None
        # evaluate pi with max adversary exactly
        u, Kk = robust_values(m, c, pi)
        Kw = worst(m, u)
        q = c + g*np.reshape(Kw @ u, c.shape)
        new = greedy_fill(-q, lo, hi)
        if ((new*q).sum(1) - (pi*q).sum(1) <= 1e-11*(1+abs(u).max())).all():
            break
        pi = new
    Tu = (new*q).sum(1)
    r = max(float(np.max(Tu - u)), 0.0)
    return u + r/(1-g)

def sep_bound(m, lo, hi, lam, max_iter=200):
    S, A, g = m.S, m.A, m.gamma
    c, d = m.costs, m.constraint_costs
    P = np.asarray(m.transitions).reshape(S*A, S)
    psi = np.broadcast_to(m.ambiguity.radius_for((S, A)), (S, A)).reshape(-1).astype(float)
    uL = box_pi(m, d, lo, hi).lower_values
    uH = maxmax(m, d, lo, hi)
    PS = worst(m, uL).reshape(S*A, S)
    cl = c + lam*d
    def R(v):
        Ks, vs, H = rows_sep(P, psi, v, uL, uH, PS, lam)
        Kw = worst(m, v).reshape(S*A, S)
        vw = Kw @ v
        use = vs > vw
        K = np.where(use[:, None], Ks, Kw); val = np.where(use, vs, vw); H = np.where(use, H, 0.0)
        return K, val.reshape(S, A), H.reshape(S, A)
    pi = greedy_fill(cl, lo, hi)
    v = np.zeros(S)
    K, val, H = R(v)
    for it in range(max_iter):
        # inner adversary PI
        for jt in range(200):
            Kpi = np.einsum('sa,sat->st', pi, K.reshape(S, A, S))
            rhs = (pi*(cl + g*lam*H)).sum(1)
            v = np.linalg.solve(np.eye(S) - g*Kpi, rhs)
            K2, val2, H2 = R(v)
            cur = (K.reshape(S,A,S) @ v) + lam*H
            imp = (val2 - cur) > 1e-11*(1+abs(v).max())
            if not imp.any(): break
            Kr = K.reshape(S, A, S).copy(); Kr[imp] = K2.reshape(S,A,S)[imp]; K = Kr.reshape(S*A, S)
            Hn = H.copy(); Hn[imp] = H2[imp]; H = Hn
        q = cl + g*val2
        new = greedy_fill(q, lo, hi)
        imp = (pi*q).sum(1) - (new*q).sum(1) > 1e-11*(1+abs(v).max())
        if not imp.any(): break
        pi = pi.copy(); pi[imp] = new[imp]
    Tv = (new*q).sum(1)
    r = max(float(np.max(v - Tv)), 0.0)
    low = v - r/(1-g)
    return float(m.initial @ low) - lam*m.budget, pi


def main(name):
    from rcmdp_pg.study import StudyConfig, study_data
    from rcmdp_lp._epigraph import epigraph_solve
    from rcmdp_lp._mdp import full_box
    from rcmdp_lp._reference import _Lagrangian, default_lam_max
    _,_,m,_,_ = study_data(StudyConfig(domain=name))
    sol = epigraph_solve(m, rng=0, time_limit=60.0, certify=False)
    ps = sol.policy
    print(name, 'pi*', sol.vhat, sol.uhat, m.budget, flush=True)
    lo, hi = full_box(m.S, m.A)
    lmax, sd, s0 = default_lam_max(m, lo, hi)
    L = _Lagrangian(m, lo, hi, warm=(s0.policy, s0.kernel))
    e = L.grid_search(lmax, 25, 40, 1e-10*(1+lmax))
    print('root shared', e.bound, 'lam*', e.lam, flush=True)
    for w in (1.0, 0.3, 0.1, 0.05, 0.03, 0.01, 0.001, 0.0):
        blo, bhi = np.clip(ps - w, 0, 1), np.clip(ps + w, 0, 1)
        Lb = _Lagrangian(m, blo, bhi); eb = Lb.grid_search(lmax, 15, 20, 1e-10*(1+lmax))
        out = []
        t = time.perf_counter()
        for f in (0.5, 1, 2, 4, 6, 8):
            b, _ = sep_bound(m, blo, bhi, f*e.lam)
            out.append(f"{f}:{b:.5f}")
        print(f"w {w}: shared {eb.bound:.5f} (lam {eb.lam:.4g}) sep", ' '.join(out), f"({time.perf_counter()-t:.1f}s)", flush=True)


if __name__ == "__main__":
    import os
    print(f"# python validation/study_interval_bound.py; load average {os.getloadavg()[0]:.1f}")
    for name in (sys.argv[1:] or ["inventory", "garnet"]):
        main(name)
