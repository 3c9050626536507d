"""Simulated returns on the true model and batched exact values over many kernels."""

from __future__ import annotations

from typing import Any

import numpy as np

from rcmdp_lp import RCMDP
from rcmdp_lp._validation import as_rng

from ._common import _posint

__all__ = ["simulate_returns", "batch_policy_values"]


def simulate_returns(
    model: RCMDP,
    policy: Any,
    *,
    episodes: int = 1000,
    horizon: int = 1000,
    rng: Any = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Discounted cost and constraint totals of simulated episodes under the model's nominal kernel.

    ``G = sum_{t<T} gamma^t c(s_t, a_t)`` and ``H = sum_{t<T} gamma^t d(s_t, a_t)``,
    ``s_0 ~ p0``, ``a_t ~ pi(.|s_t)``, ``s_{t+1} ~ P[s_t, a_t]``. All episodes
    advance together (a loop over the ``T`` steps only); each step draws one
    uniform per episode for the action and one for the next state, by
    inverse CDF, so two policies simulated with the same seed share their
    random numbers (common random numbers).

    Parameters
    ----------
    model : RCMDP
        Simulated under ``model.transitions`` (pass the TRUE model).
    policy : array_like, shape (S, A)
    episodes, horizon : int
        ``horizon <=`` :data:`rcmdp_pg.study.config.MAX_HORIZON` (10**6),
        ``episodes x horizon <=`` :data:`~rcmdp_pg.study.config.MAX_SIMULATED_STEPS`
        (10**8) and ``episodes x max(S, A) <=``
        :data:`~rcmdp_pg.study.config.MAX_STEP_ENTRIES` (2**27).
    rng : Generator, int or None

    Returns
    -------
    (G, H) : two ndarrays of shape (episodes,)
        Truncation: ``|G - G_inf| <= gamma^T / (1 - gamma) * max|c|``.

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import domains, evaluate
    >>> from rcmdp_pg.study import simulate_returns
    >>> m = domains.inventory(6).model
    >>> pi = np.full((6, 6), 1 / 6)
    >>> G, H = simulate_returns(m, pi, episodes=4000, horizon=800, rng=0)
    >>> bool(abs(G.mean() - evaluate(m, pi).value) < 4 * G.std() / np.sqrt(4000) + 0.01)
    True
    """
    from rcmdp_lp._evaluate import check_policy

    if not isinstance(model, RCMDP):
        raise ValueError(f"`model` must be an RCMDP, got {type(model).__name__}")
    pi = check_policy(policy, model)
    B = _posint(episodes, "episodes")
    T = _posint(horizon, "horizon")
    from .config import MAX_HORIZON, MAX_SIMULATED_STEPS, MAX_STEP_ENTRIES

    if T > MAX_HORIZON:
        raise ValueError(f"`horizon` must be at most {MAX_HORIZON:,} steps, got {T:,}")
    if B * T > MAX_SIMULATED_STEPS:
        raise ValueError(f"`episodes` x `horizon` must be at most {MAX_SIMULATED_STEPS:,} simulated steps, got "
                         f"{B:,} x {T:,} = {B * T:,}")
    if B * max(model.S, model.A) > MAX_STEP_ENTRIES:
        raise ValueError(f"`episodes` x max(S, A) must be at most {MAX_STEP_ENTRIES:,} (the arrays of one step), "
                         f"got {B:,} x {max(model.S, model.A):,}")
    gen = as_rng(rng)
    S = model.S
    Pcdf = np.cumsum(np.asarray(model.transitions), axis=2)
    pcdf = np.cumsum(pi, axis=1)
    p0cdf = np.cumsum(np.asarray(model.initial))
    c, d, g = np.asarray(model.costs), np.asarray(model.constraint_costs), model.gamma
    s = np.minimum(np.searchsorted(p0cdf, gen.random(B), side="right"), S - 1)
    G = np.zeros(B)
    H = np.zeros(B)
    disc = 1.0
    for _ in range(T):
        u = gen.random((2, B))
        a = np.minimum((pcdf[s] <= u[0][:, None]).sum(axis=1), pi.shape[1] - 1)
        G += disc * c[s, a]
        H += disc * d[s, a]
        s = np.minimum((Pcdf[s, a] <= u[1][:, None]).sum(axis=1), S - 1)
        disc *= g
    return G, H


def batch_policy_values(P: np.ndarray, c: np.ndarray, pi: np.ndarray, gamma: float, p0: np.ndarray) -> np.ndarray:
    """``p0 . v`` for a batch of kernels: ``(I - gamma P^pi_m) v_m = c^pi`` for each ``m`` (one batched solve).

    Parameters
    ----------
    P : ndarray, shape (M, S, A, S)
    c, pi : ndarray, shape (S, A)
    gamma : float
    p0 : ndarray, shape (S,)

    Returns
    -------
    ndarray, shape (M,)

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_pg.study import batch_policy_values
    >>> P = np.ones((1, 2, 1, 2)) / 2
    >>> batch_policy_values(P, np.array([[1.0], [1.0]]), np.ones((2, 1)), 0.5, np.array([1.0, 0.0])).tolist()
    [2.0]
    """
    P = np.asarray(P, dtype=np.float64)
    Ppi = np.einsum("msat,sa->mst", P, pi)
    S = P.shape[1]
    cpi = (pi * c).sum(axis=1)
    M = np.eye(S)[None] - gamma * Ppi
    v = np.linalg.solve(M, np.broadcast_to(cpi, (P.shape[0], S))[..., None])[..., 0]
    return v @ p0
