"""Exact, vectorised numpy worst-case rows (docs/sets.md).

These are the numpy implementations (``method="numpy"``): the compiled
kernels in ``_kernels`` are the default; the tests compare the two.

All functions take a batch ``P`` of nominal rows of shape ``(R, S)``, one
value vector ``v`` of shape ``(S,)`` shared by every row, and per-row radii
``psi`` of shape ``(R,)``; they return the maximising rows ``(R, S)``.
"""

from __future__ import annotations

import numpy as np
from scipy import optimize, sparse

from ._errors import SolverError

__all__ = ["l1_worst", "linf_worst", "weighted_l1_worst"]


def _walk(G_of, need: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-row cumulative walk over sorted positions ``0..n-1``.

    ``G_of(rows, lo, hi)`` returns the entries at sorted positions
    ``lo..hi-1`` for the given rows. For each row, returns the first position
    ``k`` where the running sum reaches ``need`` (or ``n - 1`` if it never
    does) and the running sum just before ``k``. Rows are dropped as soon as
    they finish and the block size doubles, so the work is proportional to
    the positions actually walked.
    """
    R = need.shape[0]
    cut = np.full(R, n - 1, dtype=np.intp)
    before = np.zeros(R)
    active = np.nonzero(need > 0)[0]
    cut[need <= 0] = -1  # nothing to walk
    acc = np.zeros(active.size)
    need_a = need[active]
    lo, block = 0, 16
    while active.size and lo < n:
        hi = min(n, lo + block)
        G = G_of(active, lo, hi)
        C = np.cumsum(G, axis=1)
        C += acc[:, None]
        hit = C >= need_a[:, None]
        done = hit[:, -1]
        if done.any():
            k = np.argmax(hit[done], axis=1)
            rows = active[done]
            cut[rows] = lo + k
            Cd, Gd = C[done], G[done]
            ar = np.arange(rows.size)
            before[rows] = Cd[ar, k] - Gd[ar, k]
        keep = ~done
        if hi == n and keep.any():
            # Rounding left a little of `need` unmet: remove everything walked.
            rows = active[keep]
            cut[rows] = n - 1
            before[rows] = C[keep, -1] - G[keep, -1]
            keep[:] = False
        acc = C[keep, -1]
        active, need_a = active[keep], need_a[keep]
        lo, block = hi, block * 2
    return cut, before


def _prefix_index(order: np.ndarray, cut: np.ndarray, S: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices ``r*S + order[j]`` for ``j < cut[r]`` and their rows; work ~ sum(cut)."""
    counts = np.maximum(cut, 0)
    total = int(counts.sum())
    rows = np.repeat(np.arange(cut.shape[0]), counts)
    starts = np.cumsum(counts) - counts
    pos = np.arange(total) - np.repeat(starts, counts)
    return rows * S + order[pos], rows


def l1_worst(
    P: np.ndarray, v: np.ndarray, psi: np.ndarray, support_only: bool = False, out: np.ndarray | None = None
) -> np.ndarray:
    """Exact greedy for ``max {p.v : p in simplex, ||p - pbar||_1 <= psi}``.

    One ``argsort(v)`` serves all rows. Each row moves
    ``eps = min(psi/2, 1 - pbar[i*])`` to ``i* = argmax v`` (over the
    support with ``support_only``) and removes ``eps`` from the other
    entries in increasing order of ``v``, each down to 0 (docs/sets.md).
    The walk from the lowest values stops as soon as ``eps`` is used up, so
    beyond one copy of ``P`` into ``out`` the work is proportional to the
    entries actually changed.
    """
    R, S = P.shape
    p = np.empty_like(P) if out is None else out
    np.copyto(p, P)
    order = np.argsort(v, kind="stable")
    ar = np.arange(R)
    if support_only:
        rank = np.empty(S, dtype=np.intp)
        rank[order] = np.arange(S)
        top = np.where(P > 0, rank[None, :], -1).max(axis=1)
        istar = order[top]
    else:
        istar = np.full(R, order[-1])
    pstar = P[ar, istar]
    eps = np.clip(np.minimum(0.5 * psi, 1.0 - pstar), 0.0, None)
    full = 0.5 * psi >= 1.0 - pstar  # everything moves to i*
    need = np.where(full, 0.0, eps)

    if support_only:
        def G_of(rows, lo, hi):
            cols = order[lo:hi]
            G = P[rows[:, None], cols[None, :]]
            G[cols[None, :] == istar[rows][:, None]] = 0.0
            return G
    else:
        def G_of(rows, lo, hi):
            return P[rows[:, None], order[None, lo:hi]]

    cut, before = _walk(G_of, need, S - 1 if not support_only else S)
    flat, _ = _prefix_index(order, cut, S)
    p.reshape(-1)[flat] = 0.0
    part = cut >= 0
    rows = ar[part]
    ccol = order[cut[part]]
    p[rows, ccol] = np.maximum(P[rows, ccol] - (need[part] - before[part]), 0.0)
    p[ar, istar] = pstar + need
    if full.any():
        p[full] = 0.0
        p[ar[full], istar[full]] = 1.0
    return p


def linf_worst(
    P: np.ndarray, v: np.ndarray, psi: np.ndarray, support_only: bool = False, out: np.ndarray | None = None
) -> np.ndarray:
    """Exact greedy for ``max {p.v : p in simplex, |p_i - pbar_i| <= psi}``.

    Start from ``lo = max(pbar - psi, 0)`` and give the remaining mass
    ``1 - sum(lo)`` to the states in decreasing order of ``v``, each up to
    ``hi = min(pbar + psi, 1)`` (docs/sets.md). With ``support_only``,
    ``lo = hi = 0`` off the support.
    """
    R, S = P.shape
    order = np.argsort(v, kind="stable")[::-1].copy()  # decreasing value
    p = np.empty_like(P) if out is None else out
    np.subtract(P, psi[:, None], out=p)
    np.maximum(p, 0.0, out=p)  # p = lo
    rest = np.clip(1.0 - p.sum(axis=1), 0.0, None)

    def hi_of(Pg, psig):
        h = np.minimum(Pg + psig, 1.0)
        if support_only:
            h = np.where(Pg > 0, h, 0.0)
        return h

    def G_of(rows, a, b):
        cols = order[None, a:b]
        Pg = P[rows[:, None], cols]
        return hi_of(Pg, psi[rows][:, None]) - np.maximum(Pg - psi[rows][:, None], 0.0)

    cut, before = _walk(G_of, rest, S)
    flat, frows = _prefix_index(order, cut, S)
    p.reshape(-1)[flat] = hi_of(P.reshape(-1)[flat], psi[frows])
    part = cut >= 0
    rows = np.nonzero(part)[0]
    ccol = order[cut[part]]
    lo_c = np.maximum(P[rows, ccol] - psi[rows], 0.0)
    p[rows, ccol] = np.minimum(lo_c + (rest[part] - before[part]), hi_of(P[rows, ccol], psi[rows]))
    return p


#: HiGHS methods tried in turn by :func:`weighted_l1_worst`: dual simplex, then
#: the interior point with crossover (also a vertex), then HiGHS' own choice.
_HIGHS_METHODS = ("highs-ds", "highs-ipm", "highs")


def _radius_zero_lam(P: np.ndarray, v: np.ndarray, W: np.ndarray, support_only: bool) -> np.ndarray:
    """A multiplier that makes ``pbar`` dual-optimal in a ball of radius 0.

    With ``psi = 0`` the dual bound ``g(lam)`` of docs/sets.md equals
    ``pbar . v`` as soon as ``v_j - lam w_j <= v_i + lam w_i`` for every
    allowed receiver ``j`` and every ``i`` on the support, i.e. for
    ``lam >= max (v_j - v_i) / (w_j + w_i)``. The bound
    ``(max_j v_j - min_i v_i) / (min_j w_j + min_i w_i)`` (maxima and minima
    over the same index sets) is at least that, plus a few ulps of margin.
    """
    sup = P > 0
    allowed = sup if support_only else np.ones_like(sup)
    vmax = np.where(allowed, v[None, :], -np.inf).max(axis=1)
    vmin = np.where(sup, v[None, :], np.inf).min(axis=1)
    wa = np.where(allowed, W, np.inf).min(axis=1)
    ws = np.where(sup, W, np.inf).min(axis=1)
    lam = np.maximum(vmax - vmin, 0.0) / (wa + ws)
    return lam * (1.0 + 16 * np.finfo(float).eps)


def weighted_l1_worst(
    P: np.ndarray, v: np.ndarray, psi: np.ndarray, W: np.ndarray, support_only: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Weighted L1 rows by one batched simplex LP (HiGHS), exact to its tolerances.

    ``max p.v`` s.t. ``p >= 0, sum p = 1, -t <= p - pbar <= t, w.t <= psi``
    for every row, solved as one block-diagonal sparse LP by HiGHS' dual
    simplex, which returns a vertex. Returns ``(p, lam)`` where ``lam >= 0``
    is the multiplier of each row's budget constraint, in the units of ``v``
    (used as evidence in certificates, docs/certificates.md). The homotopy
    of Ho, Petrik and Wiesemann (2018) would be O(S log S) per row; it is
    not implemented.

    Rows of radius 0 need no LP: ``p = pbar`` with a multiplier that makes
    it dual-optimal (:func:`_radius_zero_lam`); so does a constant ``v``
    (``lam = 0``). The LP is solved with ``v`` shifted and scaled to
    ``[-1, 1]`` (the maximiser does not change, ``lam`` scales back) and
    the radii capped at ``2 max_i w_i`` (the whole simplex); if the dual
    simplex does not return an optimal vertex, the interior point with
    crossover and then HiGHS' default are tried before :class:`SolverError`.
    """
    P = np.asarray(P, dtype=np.float64)
    p_out = np.array(P, copy=True)
    lam_out = np.zeros(P.shape[0])
    mid = 0.5 * (float(v.max()) + float(v.min()))
    half = 0.5 * (float(v.max()) - float(v.min()))
    if half <= 0:
        return p_out, lam_out
    zero = psi <= 0
    if zero.any():
        lam_out[zero] = _radius_zero_lam(P[zero], v, W[zero], support_only)
    rows = np.nonzero(~zero)[0]
    if rows.size == 0:
        return p_out, lam_out
    p, lam = _weighted_l1_highs(
        P[rows], (v - mid) / half, np.minimum(psi[rows], 2.0 * W[rows].max(axis=1)), W[rows], support_only
    )
    p_out[rows] = p
    lam_out[rows] = lam * half
    return p_out, lam_out


def _weighted_l1_highs(
    P: np.ndarray, v: np.ndarray, psi: np.ndarray, W: np.ndarray, support_only: bool
) -> tuple[np.ndarray, np.ndarray]:
    R, S = P.shape
    n = R * S
    # variables x = [p (n), t (n)]
    c = np.concatenate([-np.tile(v, R), np.zeros(n)])
    I = sparse.identity(n, format="csr")
    # p - t <= pbar ; -p - t <= -pbar
    A1 = sparse.hstack([I, -I])
    A2 = sparse.hstack([-I, -I])
    rows_w = np.repeat(np.arange(R), S)
    Aw = sparse.csr_matrix((W.reshape(-1), (rows_w, n + np.arange(n))), shape=(R, 2 * n))
    A_ub = sparse.vstack([A1, A2, Aw], format="csr")
    b_ub = np.concatenate([P.reshape(-1), -P.reshape(-1), psi])
    A_eq = sparse.csr_matrix((np.ones(n), (rows_w, np.arange(n))), shape=(R, 2 * n))
    ub_p = np.ones(n)
    if support_only:
        ub_p = np.where(P.reshape(-1) > 0, 1.0, 0.0)
    bounds = np.column_stack([np.zeros(2 * n), np.concatenate([ub_p, np.full(n, np.inf)])])
    tried = []
    for method in _HIGHS_METHODS:
        res = optimize.linprog(
            c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=np.ones(R), bounds=bounds, method=method,
            options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10},
        )
        if res.status == 0:
            p = np.clip(res.x[:n].reshape(R, S), 0.0, None)
            lam = np.clip(-res.ineqlin.marginals[2 * n:], 0.0, None)
            return p, lam
        tried.append(f"{method}: {res.message}")
    raise SolverError(f"HiGHS failed on the weighted L1 worst case of {R} rows ({'; '.join(tried)})")
