"""Shared numpy helpers of the greedy worst cases (``method="numpy"``): per-row walks over sorted columns."""

from __future__ import annotations

import numpy as np

__all__: list[str] = []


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
