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
    ``scipy.sparse`` array ``(S*A, S)`` of CSR rows (two Krylov solves,
    :func:`rcmdp_lp._sparse_float.solve_discounted`: GMRES to the float
    floor with a reported residual; docs/policy_gradient.md, "Sparse
    models"). Unvalidated.
    """
    if sparse.issparse(K):  # CSR rows (S*A, S): Krylov solves (rcmdp_lp._sparse_float.solve_discounted)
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
    """:func:`kernel_gradient` for CSR kernel rows ``K`` ``(S*A, S)``."""
    from rcmdp_lp._sparse_float import policy_matrix as pm_csr, solve_discounted

    S, A = pi.shape
    Ppi = pm_csr(K, pi)
    V, _ = solve_discounted(Ppi, (pi * c).sum(axis=1), gamma)
    d, _ = solve_discounted(Ppi.T.tocsr(), np.asarray(p0, dtype=np.float64), gamma)
    Q = c + gamma * (sparse.csr_array(K) @ V).reshape(S, A)
    adv = Q - V[:, None]
    grad = d[:, None] * pi * adv
    return KernelGradient(float(p0 @ V), V, d, adv, grad)
