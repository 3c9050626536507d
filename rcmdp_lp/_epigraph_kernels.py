"""Compiled kernels of the epigraph solver's prox-linear step (:mod:`rcmdp_lp._epigraph`).

Kept in their own module so that editing the solver does not invalidate numba's on-disk cache.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["_prox_dual_nb"]


@njit(cache=True, nogil=True)
def _insertion_sort_desc(y: np.ndarray, u: np.ndarray) -> None:  # pragma: no cover - compiled
    """``u[:] = y`` sorted in decreasing order (insertion sort; ``u`` and ``y`` distinct)."""
    for k in range(y.shape[0]):
        x = y[k]
        i = k
        while i > 0 and u[i - 1] < x:
            u[i] = u[i - 1]
            i -= 1
        u[i] = x


@njit(cache=True, nogil=True)
def _proj_tail(y: np.ndarray, u: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """The projection of ``y`` onto the simplex into ``out``, given ``u``: ``y`` in decreasing order (may be ``out``)."""
    n = y.shape[0]
    css = 0.0
    theta = 0.0
    for k in range(n):
        css += u[k]
        t = (css - 1.0) / (k + 1)
        if u[k] - t > 0.0:
            theta = t
    tot = 0.0
    for k in range(n):
        x = y[k] - theta
        out[k] = x if x > 0.0 else 0.0
        tot += out[k]
    for k in range(n):
        out[k] /= tot


@njit(cache=True, nogil=True)
def _proj_row(y: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """Euclidean projection of one vector onto the simplex (sort-based), written into ``out`` (not ``y``).

    Up to 16 entries (the number of actions) the decreasing order is an insertion sort into ``out``
    (no allocation; the same order as ``np.sort``, so the same result to the bit); beyond, ``np.sort``.
    """
    if y.shape[0] <= 16:
        _insertion_sort_desc(y, out)
        _proj_tail(y, out, out)
    else:
        _proj_tail(y, np.sort(y)[::-1], out)


@njit(cache=True, nogil=True)
def _dual_at(lam, a, G, pi, m, eta, P, lin):  # pragma: no cover - compiled
    """Primal point ``P(lam)``, the pieces ``lin`` at it; returns ``(dual, primal)``."""
    n, S, A = G.shape
    y = np.empty(A)
    prox = 0.0
    for j in range(n):
        lin[j] = a[j]
    for s in range(S):
        for k in range(A):
            g = 0.0
            for j in range(n):
                g += lam[j] * G[j, s, k]
            y[k] = pi[s, k] - eta * g / m[s]
        _proj_row(y, P[s])
        for k in range(A):
            dk = P[s, k] - pi[s, k]
            prox += m[s] * dk * dk
            for j in range(n):
                lin[j] += G[j, s, k] * dk
    prox /= 2.0 * eta
    dual = prox
    mx = -np.inf
    for j in range(n):
        dual += lam[j] * lin[j]
        if lin[j] > mx:
            mx = lin[j]
    return dual, mx + prox


@njit(cache=True, nogil=True)
def _prox_dual_nb(a, G, pi, m, eta, lam0, F, floor, L, iters):  # pragma: no cover - compiled
    """Accelerated projected ascent on the concave dual, with a backtracking curvature estimate.

    ``L`` is an upper bound on the curvature (``eta`` times the largest eigenvalue of the pieces'
    Gram matrix); the projection usually clips many coordinates, so the actual curvature is far
    smaller: each step starts from half the last accepted estimate and doubles it until the
    quadratic lower model holds (Beck and Teboulle's backtracking, for a maximisation).
    """
    n, S, A = G.shape
    P = np.empty((S, A))
    Pn = np.empty((S, A))
    bestP = np.empty((S, A))
    lin = np.empty(n)
    linn = np.empty(n)
    lam = lam0.copy()
    y = lam0.copy()
    best_lam = lam0.copy()
    tmp = np.empty(n)
    new = np.empty(n)
    tk = 1.0
    best_prim = np.inf
    best_dual = -np.inf
    Lk = L * 1e-3
    for _ in range(iters):
        dual, prim = _dual_at(y, a, G, pi, m, eta, P, lin)
        if prim < best_prim:
            best_prim = prim
            bestP[:, :] = P
        if dual > best_dual:
            best_dual = dual
            best_lam[:] = y
        gapd = F - best_dual
        if gapd < 0.0:
            gapd = 0.0
        if best_dual >= F - floor or best_prim - best_dual <= 0.5 * gapd:
            break
        Lk = 0.5 * Lk
        while True:
            for j in range(n):
                tmp[j] = y[j] + lin[j] / Lk
            _proj_row(tmp, new)
            dn, pn = _dual_at(new, a, G, pi, m, eta, Pn, linn)
            lhs = dual
            sq = 0.0
            for j in range(n):
                lhs += lin[j] * (new[j] - y[j])
                sq += (new[j] - y[j]) ** 2
            if dn >= lhs - 0.5 * Lk * sq - 1e-15 * abs(dual) or Lk >= L:
                break
            Lk = 2.0 * Lk
        if pn < best_prim:
            best_prim = pn
            bestP[:, :] = Pn
        if dn > best_dual:
            best_dual = dn
            best_lam[:] = new
        tk1 = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * tk * tk))
        for j in range(n):
            tmp[j] = new[j] + ((tk - 1.0) / tk1) * (new[j] - lam[j])
        _proj_row(tmp, y)
        lam[:] = new
        tk = tk1
    return bestP, best_lam, best_prim, best_dual


_WARM = [False]


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels above on a one-state problem, once per process.

    :func:`rcmdp_lp._epigraph.epigraph_solve` calls it before starting its
    clock, so that a ``time_limit`` is not spent compiling: on a fresh
    install the first compilation takes 20-40 s on this project's 2-core
    machine, which used to exhaust a 12 s budget before the first threshold.
    """
    if _WARM[0]:
        return
    G = np.zeros((2, 1, 2))
    G[0, 0, 0] = 1.0
    G[1, 0, 1] = 1.0
    _prox_dual_nb(np.zeros(2), G, np.full((1, 2), 0.5), np.ones(1), 1.0, np.full(2, 0.5), 1.0, 1e-12, 1.0, 3)
    _WARM[0] = True
