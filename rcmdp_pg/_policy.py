"""Softmax tabular policy and exact (Danskin) policy gradients (docs/policy_gradient.md).

Unvalidated kernels used by :mod:`rcmdp_pg._train` and
:mod:`rcmdp_pg._saddle`; the public entry points validate their inputs once.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from scipy import sparse

from rcmdp_lp._evaluate import policy_matrix
from rcmdp_lp._validation import as_float_array

__all__ = ["softmax_policy", "kernel_gradient", "KernelGradient"]


def norm2(x: Any) -> float:
    """The 2-norm of ``x`` without overflow: ``max|x| * ||x / max|x|||_2``.

    ``numpy.linalg.norm`` squares the entries and is ``inf`` once they pass
    about ``1e154``; a gradient of costs that large is finite (0 for a zero
    array, NaN where ``x`` holds one).
    """
    a = np.abs(np.asarray(x, dtype=np.float64))
    m = float(np.max(a)) if a.size else 0.0
    if not m > 0.0 or not np.isfinite(m):
        return m if a.size else 0.0
    return m * float(np.linalg.norm(a / m))


def softmax_policy(theta: Any) -> np.ndarray:
    """The softmax tabular policy ``pi(a|s; theta) = exp(theta_sa) / sum_b exp(theta_sb)``.

    Stable: the row maximum is subtracted before exponentiating, so any
    finite ``theta`` (even entries of 1e300 magnitude differences) gives rows
    on the simplex without overflow.

    Parameters
    ----------
    theta : array_like, shape (S, A)
        Finite logits.

    Returns
    -------
    ndarray, shape (S, A)
        Rows on the simplex.

    References
    ----------
    docs/policy_gradient.md; the paper, Section 3 (``pi(.|s; theta)``).

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_pg import softmax_policy
    >>> softmax_policy([[0.0, np.log(3.0)], [1000.0, 0.0]]).round(6).tolist()
    [[0.25, 0.75], [1.0, 0.0]]
    """
    th = as_float_array(theta, "theta", ndim=2)
    return _softmax(th)


def _softmax(theta: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore"):  # logits 1e308 apart: z = -inf, whose exp 0 is the right answer
        z = theta - theta.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


class KernelGradient:
    """Value, advantages and softmax gradient of ``v^pi_K(p0)`` for one fixed kernel ``K``.

    Attributes: ``value`` (float, ``p0 . V``), ``V`` (S,), ``occupancy``
    ``dK = p0^T (I - gamma P^pi_K)^{-1}`` (S,), ``advantage`` ``Q - V`` (S, A)
    and ``grad`` (S, A) with ``grad[s, a] = dK(s) pi(a|s) (Q(s,a) - V(s))``.
    """

    __slots__ = ("value", "V", "occupancy", "advantage", "grad")

    def __init__(self, value, V, occupancy, advantage, grad):
        self.value = value
        self.V = V
        self.occupancy = occupancy
        self.advantage = advantage
        self.grad = grad


def kernel_gradient(K: np.ndarray, c: np.ndarray, pi: np.ndarray, gamma: float, p0: np.ndarray) -> KernelGradient:
    """Exact value and policy gradient under a fixed kernel (docs/policy_gradient.md).

    ``V = (I - gamma P^pi_K)^{-1} c^pi``, ``Q = c + gamma K V``,
    ``dK = p0^T (I - gamma P^pi_K)^{-1}`` and
    ``d v^pi_K(p0) / d theta_sa = dK(s) pi(a|s) (Q(s,a) - V(s))``.
    With ``K`` a worst-case kernel of ``pi`` this is Danskin's gradient of
    the robust value (one element of the subdifferential where the worst
    case is not unique). ``K`` may be dense ``(S, A, S)`` (LU solves) or a
    ``scipy.sparse`` array ``(S*A, S)`` of CSR rows (two sparse solves,
    :func:`sparse_gradient_parts`: sparse LU or GMRES to the float floor by
    :func:`rcmdp_lp._adversary.sparse_solver_for`; docs/policy_gradient.md, "Sparse models"). Unvalidated.
    """
    if sparse.issparse(K):  # CSR rows (S*A, S): sparse solves (sparse_gradient_parts)
        return _kernel_gradient_csr(K, c, pi, gamma, p0)
    S = K.shape[0]
    M = np.eye(S) - gamma * policy_matrix(K, pi)
    lu_rhs = np.stack([(pi * c).sum(axis=1), p0], axis=1)
    V = np.linalg.solve(M, lu_rhs[:, 0])
    d = np.linalg.solve(M.T, lu_rhs[:, 1])
    Q = c + gamma * (K @ V)
    adv = Q - V[:, None]
    grad = d[:, None] * pi * adv
    return KernelGradient(float(p0 @ V), V, d, adv, grad)


def _kernel_gradient_csr(K: Any, c: np.ndarray, pi: np.ndarray, gamma: float, p0: np.ndarray) -> KernelGradient:
    """:func:`kernel_gradient` for CSR kernel rows ``K`` ``(S*A, S)`` (cold solves)."""
    return sparse_gradient_parts(K, c, pi, gamma, p0)


def sparse_gradient_parts(K: Any, c: np.ndarray, pi: np.ndarray, gamma: float, p0: np.ndarray, *,
                          V: np.ndarray | None = None, occupancy: np.ndarray | None = None, Ppi: Any = None,
                          x0: np.ndarray | None = None, d0: np.ndarray | None = None) -> KernelGradient:
    """:func:`kernel_gradient` on CSR rows ``K`` with the solves the caller can share or warm-start.

    ``V`` (``v^pi_K``, e.g. from the adversary's last solve) and
    ``occupancy`` (``p0^T (I - gamma P^pi_K)^{-1}``, the same for every
    stage cost under one kernel) are used as given; the missing ones are
    solved (:func:`rcmdp_lp._adversary.sparse_policy_values`,
    :func:`rcmdp_lp._adversary.sparse_occupancy`: sparse LU or GMRES to
    the float floor from ``x0`` / ``d0``, by
    :func:`rcmdp_lp._adversary.sparse_solver_for`). ``Ppi`` is
    ``P^pi_K`` if the caller has it. Unvalidated.
    """
    from rcmdp_lp._adversary import policy_matrix_csr, sparse_occupancy, sparse_policy_values

    S, A = pi.shape
    if (V is None or occupancy is None) and Ppi is None:
        Ppi = policy_matrix_csr(K, pi)
    if V is None:
        V = sparse_policy_values(K, c, pi, gamma, x0=x0, Ppi=Ppi).values
    d = sparse_occupancy(Ppi, p0, gamma, x0=d0).values if occupancy is None else occupancy
    Q = c + gamma * (K @ V).reshape(S, A)
    adv = Q - V[:, None]
    grad = d[:, None] * pi * adv
    return KernelGradient(float(p0 @ V), V, d, adv, grad)
