"""Float linear algebra on sparse models for the certificate builder and the exact-gradient solvers.

- :func:`policy_matrix`: ``P^pi_K`` ``(S, S)`` as CSR from CSR kernel rows ``(S*A, S)``;
- :func:`sparse_values`: ``v = (I - gamma P^pi_K)^-1 c^pi``, with its relative residual;
- :func:`occupancy`: discounted occupancy ``d = (1 - gamma) (I - gamma P^pi_K^T)^-1 p0``;
- :func:`solve_discounted`: the linear solve behind both. ``I - gamma P`` with
  ``P`` row-stochastic is well conditioned (``cond_inf <= (1 + gamma) / (1 - gamma)``),
  so a Krylov solve converges fast on any sparsity pattern, where a sparse LU
  can fill in completely (random transition graphs are expanders: at S = 3000
  with 5 next states per row, ``splu`` took 13 s per factorisation). Rule:
  dense LU up to 300 states; above, BiCGSTAB (GMRES with restart 40 if it breaks
  down or does not converge) to a relative 2-norm residual of ``1e-13``, then
  iterative refinement (the same solve on the residual) until the max-norm residual
  ``||M x - b||_inf`` is at most ``32 eps (||b||_inf + ||x||_inf)`` or stops
  decreasing; the achieved relative residual is returned (and reported by the
  callers).
- :func:`l1_adversary_pi`: float adversary policy iteration for an L1 ball on
  CSR rows (the compiled greedy :func:`rcmdp_lp.sets._sparse_kernels.l1_rows_csr`),
  used when :func:`rcmdp_lp.robust_evaluate` does not take sparse models.

Stopping rule of the policy iteration: stop when no row gains more than
``64 eps max(|v|, 1) `` against the current values (the float floor), or
after ``max_iter`` steps (``RcmdpError``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import sparse
from scipy.sparse import linalg as spla

from ._errors import RcmdpError

#: Systems up to this size are solved by a dense LU (``numpy.linalg.solve``).
_DENSE_SOLVE = 300

__all__ = ["policy_matrix", "solve_discounted", "sparse_values", "occupancy", "l1_adversary_pi"]


def policy_matrix(K: Any, pi: np.ndarray) -> sparse.csr_array:
    """``P^pi_K[s, t] = sum_a pi(a|s) K[s*A + a, t]`` as a CSR ``(S, S)``."""
    S, A = pi.shape
    W = sparse.csr_array((np.ascontiguousarray(pi, dtype=np.float64).reshape(-1),
                          np.arange(S * A), np.arange(S + 1) * A), shape=(S, S * A))
    return (W @ sparse.csr_array(K)).tocsr()


def solve_discounted(Pm: Any, b: np.ndarray, gamma: float, x0: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Solve ``(I - gamma Pm) x = b`` for a sparse ``Pm`` ``(S, S)`` (module docstring): ``(x, relative residual)``.

    The relative residual is ``||(I - gamma Pm) x - b||_inf / max(||b||_inf, tiny)``.
    """
    S = Pm.shape[0]
    Pm = sparse.csr_array(Pm)
    if S <= _DENSE_SOLVE:  # small: a dense LU is faster and accurate to rounding
        Md = np.eye(S) - gamma * Pm.toarray()
        bd = np.asarray(b, dtype=np.float64)
        x = np.linalg.solve(Md, bd)
        bn = float(np.max(np.abs(bd))) if bd.size else 0.0
        return x, (float(np.max(np.abs(Md @ x - bd))) / bn if bn > 0 else 0.0)
    M = spla.LinearOperator((S, S), matvec=lambda x: x - gamma * (Pm @ x), dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    bn = float(np.max(np.abs(b))) if b.size else 0.0
    if bn == 0.0:
        return np.zeros(S), 0.0
    x, info = spla.bicgstab(M, b, x0=x0, rtol=1e-13, atol=0.0, maxiter=2000)
    if info != 0 or not np.all(np.isfinite(x)):  # breakdown or no convergence: GMRES
        x, _ = spla.gmres(M, b, x0=x0, rtol=1e-13, atol=0.0, restart=40, maxiter=50)
    eps = np.finfo(np.float64).eps
    r = b - (x - gamma * (Pm @ x))
    rn = float(np.max(np.abs(r)))
    for _ in range(6):
        if rn <= 32 * eps * (bn + float(np.max(np.abs(x)))):
            break
        dx, info = spla.bicgstab(M, r, rtol=1e-10, atol=0.0, maxiter=2000)
        if info != 0 or not np.all(np.isfinite(dx)):
            dx, _ = spla.gmres(M, r, rtol=1e-10, atol=0.0, restart=40, maxiter=2)  # a step, not a solve
        xn = x + dx
        rnew = b - (xn - gamma * (Pm @ xn))
        rnn = float(np.max(np.abs(rnew)))
        if rnn >= rn:
            break
        x, r, rn = xn, rnew, rnn
    return x, rn / bn


def sparse_values(K: Any, pi: np.ndarray, c: np.ndarray, gamma: float,
                  x0: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """``v^pi_K`` ``(S,)`` and the solve's relative residual (:func:`solve_discounted`)."""
    Ppi = policy_matrix(K, pi)
    cpi = (pi * c).sum(axis=1)
    return solve_discounted(Ppi, cpi, gamma, x0)


def occupancy(K: Any, pi: np.ndarray, p0: np.ndarray, gamma: float) -> tuple[np.ndarray, float]:
    """Normalised discounted state occupancy ``d`` ``(S,)`` (sums to 1) and the solve's relative residual.

    ``d = (1 - gamma) (I - gamma P^pi_K^T)^-1 p0`` (:func:`solve_discounted`
    on the transposed matrix).
    """
    Ppi = policy_matrix(K, pi)
    return solve_discounted(Ppi.T.tocsr(), (1.0 - gamma) * np.asarray(p0, dtype=np.float64), gamma)


def l1_adversary_pi(model: Any, pi: np.ndarray, c: np.ndarray, *, max_iter: int = 1000) -> tuple[np.ndarray, Any, int]:
    """Float adversary policy iteration for an L1 ball around CSR rows: ``(v, K, iterations)``.

    ``K`` is a ``scipy.sparse.csr_array`` ``(S*A, S)`` of worst-case rows
    against ``v = v^pi_K``.
    """
    from .sets._sparse_kernels import l1_rows_csr

    S, A = model.S, model.A
    P = model.rows_csr()
    psi = np.ascontiguousarray(model.radius, dtype=np.float64).reshape(-1)
    so = model.ambiguity.support_only
    K = P
    v, _ = sparse_values(K, pi, c, model.gamma)
    for it in range(1, max_iter + 1):
        ip, ix, dt, kv = l1_rows_csr(P.indptr, P.indices, P.data, v, psi, so)
        Knew = sparse.csr_array((dt, ix, ip), shape=(S * A, S))
        gain = kv - K @ v
        if not (gain > 64 * np.finfo(float).eps * max(float(np.max(np.abs(v))), 1.0)).any():
            return v, K, it - 1
        K = Knew
        v, _ = sparse_values(K, pi, c, model.gamma, x0=v)
    raise RcmdpError(f"sparse adversary policy iteration did not stop in {max_iter} steps")  # pragma: no cover
