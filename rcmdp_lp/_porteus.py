"""Value iteration with Porteus's extrapolation for ``v = b + gamma P v``, ``P`` row-stochastic (docs/evaluation.md).

For a fixed policy and kernel the values solve ``(I - gamma P) v = b``.
Value iteration ``x_{k+1} = b + gamma P x_k`` converges at rate ``gamma``,
but its error along the constant vector (the right Perron vector of a
stochastic ``P``) is known: with ``d = x_{k+1} - x_k``, Porteus's bounds
(Porteus 1971; Puterman 1994, Section 6.6.3) give

``x_{k+1} + gamma / (1 - gamma) min(d) <= v <= x_{k+1} + gamma / (1 - gamma) max(d)``

componentwise, so the midpoint ``x_{k+1} + gamma / (1 - gamma) (min d + max d) / 2``
is within ``gamma / (1 - gamma) (max d - min d) / 2`` of ``v``, and the span
of ``d`` shrinks at the rate of the chain's mixing (``gamma |lambda_2|``),
not at ``gamma``. On rows that mix (random dense rows) a handful of sweeps,
each one compiled ``O(S^2)`` product, reach the float floor: several times
cheaper than the LU at a few hundred states. The caller checks the true
residual of the answer and falls back to the LU when it is not at the
float floor (rows that do not mix: the sweeps stall or the budget ends).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["porteus_solve"]


@njit(cache=True, nogil=True, fastmath={"reassoc"})  # re-association only: the row products vectorise
def _sweeps(P, b, x, g, max_sweeps, floor):  # pragma: no cover - compiled
    """In-place sweeps on ``x``; returns the number of sweeps done (negative: stalled or out of budget)."""
    S = b.shape[0]
    y = np.empty(S)
    c = g / (1.0 - g)
    best = np.inf
    for k in range(max_sweeps):
        lo = np.inf
        hi = -np.inf
        big = 0.0
        for s in range(S):
            acc = 0.0
            row = P[s]
            for j in range(S):
                acc += row[j] * x[j]
            ys = b[s] + g * acc
            d = ys - x[s]
            if d < lo:
                lo = d
            if d > hi:
                hi = d
            y[s] = ys
            a = abs(ys)
            if a > big:
                big = a
        mid = c * 0.5 * (lo + hi)
        for s in range(S):
            x[s] = y[s] + mid
        half = c * 0.5 * (hi - lo)
        if not half == half:  # NaN
            return -(k + 1)
        if half <= floor * big:
            return k + 1
        if k >= 4 and half > 0.5 * best:  # no longer shrinking: at the rounding floor or not mixing
            return -(k + 1)
        if half < best:
            best = half
    return -max_sweeps


def porteus_solve(P: np.ndarray, b: np.ndarray, gamma: float, x0: np.ndarray | None, max_sweeps: int
                  ) -> np.ndarray | None:
    """``(I - gamma P) v = b`` by extrapolated value iteration, or ``None`` if its true residual is not at the float floor.

    ``P`` ``(S, S)`` row-stochastic (C-contiguous float64), ``b`` ``(S,)``,
    ``0 < gamma < 1``. Sweeps until Porteus's bound on the error is within
    ``4 eps max|x|``, the bound stops shrinking, or ``max_sweeps``; the answer
    is accepted only if ``max |b - (I - gamma P) v| <= 16 eps (max|v| + max|b|)``,
    the stopping rule of the dense GMRES (the values are then within
    ``16 eps (max|v| + max|b|) / (1 - gamma)`` of the exact solution).
    """
    if not 0.0 < gamma < 1.0:
        return None
    P = np.ascontiguousarray(P, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    x = np.zeros(b.shape[0]) if x0 is None else np.array(x0, dtype=np.float64)
    eps = np.finfo(float).eps
    _sweeps(P, b, x, float(gamma), int(max_sweeps), 4.0 * eps)
    if not np.all(np.isfinite(x)):
        return None
    r = b - (x - gamma * (P @ x))
    if float(np.max(np.abs(r))) <= 16.0 * eps * (float(np.max(np.abs(x))) + float(np.max(np.abs(b)))):
        return x
    return None
