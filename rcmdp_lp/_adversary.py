"""The adversary's best response to a fixed policy: adversary policy iteration for every set (docs/evaluation.md).

One loop serves :func:`rcmdp_lp.robust_evaluate`, the reference routes and
the policy-gradient solvers. It talks to the ambiguity set only through the
protocol (:class:`rcmdp_lp.sets.AmbiguitySet`): ``policy_worst_kernel`` (the
worst kernel against values ``v`` for the policy ``pi``), ``improving``
(which rows to replace) and ``best_response`` (a set's own answer, for sets
whose adversary is not a policy iteration, e.g. a finite set of kernels).
"""

from __future__ import annotations

import numpy as np

from ._errors import ConvergenceError

__all__ = ["best_response", "policy_values", "policy_matrix"]


def policy_matrix(K: np.ndarray, pi: np.ndarray) -> np.ndarray:
    """``P^pi_K[s, s'] = sum_a pi(a|s) K[s, a, s']`` (a batched matmul: no einsum path search per call)."""
    return np.matmul(pi[:, None, :], K)[:, 0, :]


def policy_values(K: np.ndarray, c: np.ndarray, pi: np.ndarray, gamma: float) -> np.ndarray:
    """Solve ``(I - gamma P^pi_K) v = c^pi`` (LU, float64)."""
    M = np.eye(K.shape[0]) - gamma * policy_matrix(K, pi)
    return np.linalg.solve(M, (pi * c).sum(axis=1))


def best_response(model, pi: np.ndarray, c: np.ndarray, K0: np.ndarray | None = None, *, max_iter: int = 1000,
                  rtol: float = 1e-11, floor: float = 1.0) -> tuple[np.ndarray, np.ndarray, int]:
    """``(v, K, iterations)``: a worst-case kernel ``K`` for the fixed policy ``pi`` and ``v = v^pi_K``.

    Adversary policy iteration (docs/evaluation.md): solve
    ``(I - gamma P^pi_K) v = c^pi``, replace the rows the set's
    ``improving`` selects (those whose worst case against ``v`` gains more
    than ``rtol * (floor + max|v|)``), repeat until nothing improves. Every
    step is a vertex of a polyhedral set and the value increases strictly,
    so it terminates; ``iterations`` counts the replacements. A set that
    answers :meth:`AmbiguitySet.best_response` itself (non-rectangular
    sets) is asked first. Unvalidated: callers check ``pi`` and ``c``.

    Raises
    ------
    ConvergenceError
        ``max_iter`` replacements without convergence.
    """
    amb = model.ambiguity
    own = amb.best_response(model, pi, c, K0, max_iter=max_iter, rtol=rtol, floor=floor)
    if own is not None:
        return own
    g = model.gamma
    K = np.array(model.transitions if K0 is None else K0, dtype=np.float64)
    v = policy_values(K, c, pi, g)
    for it in range(max_iter + 1):
        Knew, Kv = amb.policy_worst_kernel(model, pi, v)
        improve = amb.improving(pi, Kv - K @ v, rtol * (floor + float(np.max(np.abs(v)))))
        if not improve.any():
            return v, K, it
        if it == max_iter:
            break
        K[improve] = Knew[improve]
        v = policy_values(K, c, pi, g)
    raise ConvergenceError(f"adversary policy iteration did not converge in {max_iter} iterations")
