"""The adversary's best response to a fixed policy: adversary policy iteration for every set (docs/evaluation.md).

One loop serves :func:`rcmdp_lp.robust_evaluate`, the reference routes and
the policy-gradient solvers. It talks to the ambiguity set only through the
protocol (:class:`rcmdp_lp.sets.AmbiguitySet`): ``policy_worst_kernel`` (the
worst kernel against values ``v`` for the policy ``pi``), ``improving``
(which rows to replace) and ``best_response`` (a set's own answer, for sets
whose adversary is not a policy iteration, e.g. a finite set of kernels).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import sparse
from scipy.sparse import linalg as splinalg

from ._errors import ConvergenceError

__all__ = ["best_response", "best_response_values", "policy_values", "policy_matrix", "policy_matrix_csr", "sparse_policy_values",
           "SparseSolve", "SPLU_MAX_STATES"]


def policy_matrix(K: Any, pi: np.ndarray) -> Any:
    """``P^pi_K[s, s'] = sum_a pi(a|s) K[s, a, s']`` (a batched matmul: no einsum path search per call).

    A sparse ``K`` ``(S*A, S)`` gives a sparse ``(S, S)`` (:func:`policy_matrix_csr`).
    """
    if sparse.issparse(K):
        return policy_matrix_csr(K, pi)
    return np.matmul(pi[:, None, :], K)[:, 0, :]


def policy_values(K: Any, c: np.ndarray, pi: np.ndarray, gamma: float) -> np.ndarray:
    """Solve ``(I - gamma P^pi_K) v = c^pi`` (LU, float64; sparse ``K``: :func:`sparse_policy_values`)."""
    if sparse.issparse(K):
        return sparse_policy_values(K, c, pi, gamma).values
    M = np.eye(K.shape[0]) - gamma * policy_matrix(K, pi)
    return np.linalg.solve(M, (pi * c).sum(axis=1))


# ---------------------------------------------------------------------------
# sparse kernels (docs/sparse.md)
# ---------------------------------------------------------------------------
#: Sparse policy evaluations with at most this many states use the sparse LU
#: (``scipy.sparse.linalg.splu``); larger ones restarted GMRES (docs/sparse.md).
SPLU_MAX_STATES = 20_000


def policy_matrix_csr(K: Any, pi: np.ndarray) -> Any:
    """``P^pi_K`` ``(S, S)`` CSR for CSR rows ``K`` ``(S*A, S)`` (row ``s*A + a``): ``Pi @ K`` with ``Pi[s, s*A+a] = pi[s, a]``."""
    S, A = pi.shape
    if A == 1:
        return sparse.csr_array(K)
    Pi = sparse.csr_array((np.ascontiguousarray(pi, dtype=np.float64).reshape(-1), np.arange(S * A),
                           np.arange(0, S * A + 1, A)), shape=(S, S * A))
    return sparse.csr_array(Pi @ K)


class SparseSolve:
    """The outcome of one sparse solve of ``(I - gamma P^pi) v = c^pi`` (:func:`sparse_policy_values`).

    Attributes: ``values`` ``(S,)``; ``method`` (``"splu"`` or ``"gmres"``);
    ``residual`` ``max |c^pi + gamma P^pi v - v|`` recomputed; ``iterations``
    (GMRES inner iterations, 0 for the LU).
    """

    __slots__ = ("values", "method", "residual", "iterations")

    def __init__(self, values: np.ndarray, method: str, residual: float, iterations: int) -> None:
        self.values, self.method, self.residual, self.iterations = values, method, residual, iterations


#: A GMRES solve stops when ``max |r| <= _KRYLOV_ULPS eps (max|v| + max|c^pi|)`` (the float floor) ...
_KRYLOV_ULPS = 64
#: ... or after this many refinement rounds (each a restarted GMRES on the residual).
_KRYLOV_ROUNDS = 8


def sparse_policy_values(K: Any, c: np.ndarray, pi: np.ndarray, gamma: float, *, x0: np.ndarray | None = None,
                         method: str | None = None) -> SparseSolve:
    """Solve ``(I - gamma P^pi_K) v = c^pi`` for CSR rows ``K`` ``(S*A, S)``.

    ``S <= SPLU_MAX_STATES`` (or ``method="splu"``): sparse LU
    (SuperLU, COLAMD ordering) and one step of iterative refinement.
    Otherwise (or ``method="gmres"``): restarted GMRES (restart 30) from
    ``x0``, in refinement rounds on the residual ``r = c^pi - M v``; it stops
    at the float floor, ``max |r| <= 64 eps (max|v| + max|c^pi|)``, or after
    8 rounds; the residual achieved is reported either way. ``I - gamma P``
    is strictly diagonally dominant (``||gamma P||_inf = gamma < 1``), so
    GMRES converges at least as fast as the Neumann series.
    """
    S = pi.shape[0]
    Ppi = policy_matrix_csr(K, pi)
    cpi = (pi * c).sum(axis=1)
    M = (sparse.identity(S, format="csr") - gamma * Ppi).tocsc()
    use = method or ("splu" if S <= SPLU_MAX_STATES else "gmres")
    eps = np.finfo(float).eps
    cscale = float(np.max(np.abs(cpi))) if S else 0.0
    its = 0
    if use == "splu":
        lu = splinalg.splu(M, permc_spec="COLAMD")
        v = lu.solve(cpi)
        r = cpi - M @ v
        v = v + lu.solve(r)
    else:
        v = np.zeros(S) if x0 is None else np.array(x0, dtype=np.float64)
        for _ in range(_KRYLOV_ROUNDS):
            r = cpi - M @ v
            rn = float(np.max(np.abs(r)))
            if rn <= _KRYLOV_ULPS * eps * (float(np.max(np.abs(v))) + cscale):
                break
            count = [0]

            def cb(_x: Any) -> None:
                count[0] += 1

            d, _info = splinalg.gmres(M, r, rtol=1e-13, atol=0.0, restart=30, maxiter=50, callback=cb,
                                      callback_type="pr_norm")
            its += count[0]
            v = v + d
    res = float(np.max(np.abs(cpi + gamma * (Ppi @ v) - v))) if S else 0.0
    return SparseSolve(v, use, res, its)


def best_response(model, pi: np.ndarray, c: np.ndarray, K0: np.ndarray | None = None, *, max_iter: int = 1000,
                  rtol: float = 1e-11, floor: float = 1.0) -> tuple[np.ndarray, np.ndarray, int]:
    """``(v, K, iterations)``: :func:`best_response_values` without the last worst-case values."""
    return best_response_values(model, pi, c, K0, max_iter=max_iter, rtol=rtol, floor=floor)[:3]


def best_response_values(model, pi: np.ndarray, c: np.ndarray, K0: Any = None, *, max_iter: int = 1000,
                         rtol: float = 1e-11, floor: float = 1.0) -> tuple[np.ndarray, Any, int, np.ndarray | None]:
    """``(v, K, iterations)``: a worst-case kernel ``K`` for the fixed policy ``pi`` and ``v = v^pi_K``.

    Adversary policy iteration (docs/evaluation.md): solve
    ``(I - gamma P^pi_K) v = c^pi``, replace the rows the set's
    ``improving`` selects (those whose worst case against ``v`` gains more
    than ``rtol * (floor + max|v|)``), repeat until nothing improves. Every
    step is a vertex of a polyhedral set and the value increases strictly,
    so it terminates; ``iterations`` counts the replacements. A set that
    answers :meth:`AmbiguitySet.best_response` itself (non-rectangular
    sets) is asked first. Unvalidated: callers check ``pi`` and ``c``.

    The fourth element is ``Kv`` ``(S, A)``: the worst-case values against the
    returned ``v`` from the final (non-improving) check, so that the caller
    gets the robust Bellman operator ``T^pi v`` without another worst case;
    None for a set's own answer. The kernel is copied only once a row is
    replaced: when no row improves, the returned ``K`` is ``K0`` itself or
    the model's read-only nominal array (never written to).

    Raises
    ------
    ConvergenceError
        ``max_iter`` replacements without convergence.
    """
    amb = model.ambiguity
    if model.is_sparse:
        amb.check_sparse("adversary policy iteration")
        return _best_response_csr(model, pi, c, K0, max_iter=max_iter, rtol=rtol, floor=floor)
    own = amb.best_response(model, pi, c, K0, max_iter=max_iter, rtol=rtol, floor=floor)
    if own is not None:
        return (*own, None)
    g = model.gamma
    K = np.asarray(model.transitions if K0 is None else K0, dtype=np.float64)
    owned = False  # K is the caller's (or the model's) array until the first replacement
    v = policy_values(K, c, pi, g)
    for it in range(max_iter + 1):
        Knew, Kv = amb.policy_worst_kernel(model, pi, v)
        improve = amb.improving(pi, Kv - K @ v, rtol * (floor + float(np.max(np.abs(v)))))
        if not improve.any():
            return v, K, it, Kv
        if it == max_iter:
            break
        if owned:
            np.copyto(K, Knew, where=improve[..., None])
        else:
            K = np.where(improve[..., None], Knew, K)  # one pass: the copy and the replacement
            owned = True
        v = policy_values(K, c, pi, g)
    raise ConvergenceError(f"adversary policy iteration did not converge in {max_iter} iterations")


def _best_response_csr(model, pi: np.ndarray, c: np.ndarray, K0: Any, *, max_iter: int, rtol: float,
                       floor: float) -> tuple[np.ndarray, Any, int, np.ndarray]:
    """:func:`best_response` on CSR rows: ``K`` a ``csr_array`` ``(S*A, S)``; sparse solves warm-started."""
    from .sets._sparse_kernels import replace_rows_csr

    amb = model.ambiguity
    S, A = model.S, model.A
    g = model.gamma
    K = model.transitions if K0 is None else K0
    v = sparse_policy_values(K, c, pi, g).values
    for it in range(max_iter + 1):
        Knew, Kv = amb.policy_worst_kernel(model, pi, v)
        improve = amb.improving(pi, Kv - (K @ v).reshape(S, A), rtol * (floor + float(np.max(np.abs(v)))))
        if not improve.any():
            return v, K, it, Kv
        if it == max_iter:
            break
        K = replace_rows_csr(K, Knew, improve.reshape(-1))
        v = sparse_policy_values(K, c, pi, g, x0=v).values
    raise ConvergenceError(f"adversary policy iteration did not converge in {max_iter} iterations")
