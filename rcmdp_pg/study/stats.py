"""Confidence intervals of the study's sweep tables: Student t for means, Wilson for shares.

Every mean over seeds is reported with a two-sided 95% Student-t interval
``mean +- t_{0.975, n-1} sd / sqrt(n)`` (the seeds are independent data
draws); every share of seeds for which a claim holds with the Wilson score
interval (Wilson 1927), which stays inside [0, 1] and is sensible at 0/n
and n/n, unlike the normal approximation.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["mean_ci", "wilson_ci"]


def _level(level: Any) -> float:
    if isinstance(level, bool) or not isinstance(level, (int, float, np.floating)) or not 0.0 < float(level) < 1.0:
        raise ValueError(f"`level` must be a number in (0, 1), got {level!r}")
    return float(level)


def mean_ci(x: Any, level: float = 0.95) -> tuple[float, float, float]:
    """``(mean, lower, upper)``: the Student-t confidence interval of the mean of ``x``.

    Parameters
    ----------
    x : array_like, shape (n,)
        Finite values (one per seed); ``n >= 1`` (``n = 1``: the interval is
        ``(nan, nan)`` around the single value).
    level : float, default 0.95

    Examples
    --------
    >>> m, lo, hi = mean_ci([1.0, 2.0, 3.0])
    >>> m, round(lo, 4), round(hi, 4)
    (2.0, -0.4841, 4.4841)
    """
    from scipy.stats import t

    a = np.asarray(x, dtype=np.float64).ravel()
    if a.size == 0 or not np.all(np.isfinite(a)):
        raise ValueError(f"`x` must be a non-empty array of finite numbers, got {a.size} values")
    q = _level(level)
    m = float(a.mean())
    if a.size == 1:
        return m, math.nan, math.nan
    half = float(t.ppf(0.5 + q / 2, a.size - 1)) * float(a.std(ddof=1)) / math.sqrt(a.size)
    return m, m - half, m + half


def wilson_ci(k: Any, n: Any, level: float = 0.95) -> tuple[float, float, float]:
    """``(k / n, lower, upper)``: the Wilson score interval of a binomial share.

    ``center = (k + z^2/2) / (n + z^2)``,
    ``half = z / (n + z^2) * sqrt(k (n - k) / n + z^2 / 4)``, ``z`` the
    normal quantile of ``(1 + level) / 2``.

    Examples
    --------
    >>> p, lo, hi = wilson_ci(20, 20)
    >>> p, round(lo, 4), hi
    (1.0, 0.8389, 1.0)
    """
    from scipy.stats import norm

    for name, v in (("k", k), ("n", n)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise ValueError(f"`{name}` must be a non-negative integer, got {v!r}")
    k, n = int(k), int(n)
    if n == 0 or k > n:
        raise ValueError(f"`k` and `n` must satisfy 0 <= k <= n and n >= 1, got k={k}, n={n}")
    z = float(norm.ppf(0.5 + _level(level) / 2))
    den = n + z * z
    center = (k + z * z / 2) / den
    half = z / den * math.sqrt(k * (n - k) / n + z * z / 4)
    return k / n, max(0.0, center - half), min(1.0, center + half)
