"""The adversary's best response to a fixed policy: adversary policy iteration for every set (docs/evaluation.md).

One loop serves :func:`rcmdp_lp.robust_evaluate`, the reference routes and
the policy-gradient solvers. It talks to the ambiguity set only through the
protocol (:class:`rcmdp_lp.sets.AmbiguitySet`): ``policy_worst_kernel`` (the
worst kernel against values ``v`` for the policy ``pi``), ``improving``
(which rows to replace) and ``best_response`` (a set's own answer, for sets
whose adversary is not a policy iteration, e.g. a finite set of kernels).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy import linalg, sparse
from scipy.sparse import linalg as splinalg

from ._errors import ConvergenceError
from ._porteus import porteus_solve

__all__ = ["best_response", "best_response_values", "policy_values", "policy_matrix", "policy_matrix_csr", "sparse_policy_values",
           "sparse_occupancy", "SparseSolve", "SPLU_MAX_STATES", "SPLU_MAX_BANDED_STATES", "SPLU_MAX_FILL",
           "splu_fill_bound", "sparse_solver_for",
           "dense_krylov", "DENSE_KRYLOV_MIN_STATES", "DENSE_PORTEUS_MIN_STATES", "gain_threshold", "NOISE_ULPS",
           "row_magnitudes"]


def policy_matrix(K: Any, pi: np.ndarray, out: np.ndarray | None = None) -> Any:
    """``P^pi_K[s, s'] = sum_a pi(a|s) K[s, a, s']`` (a batched matmul: no einsum path search per call).

    A sparse ``K`` ``(S*A, S)`` gives a sparse ``(S, S)`` (:func:`policy_matrix_csr`). ``out``
    (dense only): a C-contiguous float64 ``(S, S)`` array to write into (no new array).
    """
    if sparse.issparse(K):
        return policy_matrix_csr(K, pi)
    if out is not None:
        np.matmul(pi[:, None, :], K, out=out.reshape(out.shape[0], 1, out.shape[1]))
        return out
    return np.matmul(pi[:, None, :], K)[:, 0, :]


#: Dense policy evaluations with at least this many states try restarted GMRES first (:func:`dense_krylov`);
#: smaller ones (and any system GMRES does not finish within its budget) use the dense LU. The crossover
#: measured on random mixing rows (gamma 0.95, one BLAS thread, 2-core machine, two runs): LU 0.5-0.8 ms vs
#: GMRES 1.3-2.0 ms at 150 states, 1.1-1.6 vs 2.2-4.5 at 200, 2.0-3.9 vs 1.8-5.1 at 300, 4.0 vs 3.0 at 400,
#: 11 vs 5 at 600 (the Python overhead of GMRES's steps dominates below a few hundred states).
DENSE_KRYLOV_MIN_STATES = 300
#: Dense policy evaluations with at least this many states try value iteration with Porteus's extrapolation
#: first (:func:`rcmdp_lp._porteus.porteus_solve`, compiled sweeps, at most ``DENSE_PORTEUS_SWEEPS``; it
#: stops early when its error bound stalls), then GMRES, then the LU. Measured on random mixing rows at
#: gamma 0.95 (one BLAS thread): 0.55 ms against the LU's 1.45 ms at 200 states, 3.3 ms against GMRES's
#: 7.5 ms at 600; on a slowly mixing ring it gives up after about six sweeps (0.3 ms at 200 states).
DENSE_PORTEUS_MIN_STATES = 64
DENSE_PORTEUS_SWEEPS = 60
#: The dense GMRES stops when ``max |c^pi - M v| <= _DENSE_KRYLOV_ULPS eps (max|v| + max|c^pi|)`` (the float floor).
_DENSE_KRYLOV_ULPS = 16
_DENSE_KRYLOV_RESTART = 20


def policy_values(K: Any, c: np.ndarray, pi: np.ndarray, gamma: float, *, x0: np.ndarray | None = None,
                  work: np.ndarray | None = None) -> np.ndarray:
    """Solve ``(I - gamma P^pi_K) v = c^pi`` (float64; sparse ``K``: :func:`sparse_policy_values`).

    Dense: from ``DENSE_PORTEUS_MIN_STATES`` states on, extrapolated value
    iteration from ``x0`` first (:func:`rcmdp_lp._porteus.porteus_solve`,
    accepted only at the float floor of the true residual); from
    ``DENSE_KRYLOV_MIN_STATES`` states on, restarted GMRES from ``x0``
    (:func:`dense_krylov`, ``O(S^2)`` per step) to the float floor within a
    budget of about a fifth of the LU's work; the LU otherwise. ``work``
    (dense only): a scratch ``(S, S)`` float64 array that ``P^pi`` is built
    in (overwritten), so that a loop of solves reuses one array.
    """
    if sparse.issparse(K):
        return sparse_policy_values(K, c, pi, gamma, x0=x0).values
    S = K.shape[0]
    Ppi = policy_matrix(K, pi, out=work)
    b = (pi * c).sum(axis=1)
    if S >= DENSE_PORTEUS_MIN_STATES:
        v = porteus_solve(Ppi, b, gamma, x0, DENSE_PORTEUS_SWEEPS)
        if v is not None:
            return v
    M = Ppi
    M *= -gamma  # I - gamma P^pi in place (no identity temporary)
    M.flat[:: S + 1] += 1.0
    if S >= DENSE_KRYLOV_MIN_STATES:
        v = dense_krylov(M, b, x0, max(24, S // 16))
        if v is not None:
            return v
    return np.linalg.solve(M, b)


def _rows_dot_abs(K: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(K @ v, K @ |v|)`` for a dense kernel ``(..., S)`` in one compiled pass, shapes ``K.shape[:-1]``."""
    from .sets._kernels import matvec_abs

    S = K.shape[-1]
    kv, mag = matvec_abs(np.ascontiguousarray(K, dtype=np.float64).reshape(-1, S), v)
    return kv.reshape(K.shape[:-1]), mag.reshape(K.shape[:-1])


def row_magnitudes(K: Any, v: np.ndarray, shape: tuple[int, int], states: np.ndarray) -> np.ndarray:
    """``K[s] @ |v|`` for the ``states`` (indices), shape ``(len(states), A)``, of a dense ``(S, A, S)`` or CSR
    ``(S*A, S)`` kernel ``K``; ``shape = (S, A)``.

    Each row's rounding scale: the float error of ``K[s, a] @ v`` is a small multiple of ``eps`` times it,
    and it does not see the values of states the row does not reach.
    """
    S, A = shape
    if sparse.issparse(K):
        rows = (np.asarray(states)[:, None] * A + np.arange(A)).reshape(-1)
        return np.asarray(K[rows] @ np.abs(v)).reshape(-1, A)
    return np.asarray(K).reshape(S, A, -1)[states] @ np.abs(v)


#: The solves' float floor in units of ``eps * max|v|``: no gain below it counts, whatever the row.
NOISE_ULPS = 64


def gain_threshold(rtol: float, floor: Any, mag: np.ndarray, Kv: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The improvement threshold of each kernel row, ``(S, A)``:
    ``rtol (floor_s + K_sa . |v| + |Knew_sa . v|) + NOISE_ULPS eps max|v|``.

    ``mag = K @ |v|`` (the current row's rounding scale), ``Kv = Knew @ v`` (the candidate's value),
    ``floor`` a scalar or one number per state (``rcmdp_lp._mdp._floor``: the cost the policy pays
    there). The first part is local to the row, so that a state the row cannot reach does not blunt it:
    with one threshold ``rtol * (floor + max|v|)`` for every row, an unreachable state of cost ``1e11``
    made it 10, and the adversary ignored gains of 0.3 elsewhere (a robust value of 8.39 reported for a
    policy whose exact worst case is 10). The second is the linear solves' float floor, which is global
    (a solve's error at a state is relative to the values it is coupled with): without it, rows of states
    whose values are 0 up to rounding would be replaced on the solves' noise. It still blunts gains below
    ``1.4e-14 max|v|`` (0.014 beside that unreachable state), 700 times less than before.
    """
    f = np.asarray(floor, dtype=np.float64)
    if f.ndim == 1:
        f = f[:, None]
    noise = NOISE_ULPS * np.finfo(float).eps * (float(np.max(np.abs(v))) if v.size else 0.0)
    return rtol * (f + mag + np.abs(Kv)) + noise


def pow2_unit(top: float) -> float:
    """The power of two ``2^e`` with ``top / 2^e`` in ``[1/2, 1)`` (1.0 for 0, inf or NaN).

    Dividing data by it is exact, so a computation in those units takes the same steps whatever the data's
    scale, and its squares neither over- nor underflow (as :func:`dense_krylov` scales its right-hand side).
    """
    return math.ldexp(1.0, math.frexp(top)[1]) if 0.0 < top < math.inf else 1.0


def dense_krylov(M: np.ndarray, b: np.ndarray, x0: np.ndarray | None, max_products: int) -> np.ndarray | None:
    """``M x = b`` by GMRES(20) restarted on the true residual, or ``None`` if it needs more than ``max_products`` products.

    Each cycle is Arnoldi with classical Gram-Schmidt applied twice (CGS2)
    and Givens rotations (the residual estimate costs nothing per step); a
    cycle ends early once the estimate is below half the target. The
    solve ends when the TRUE residual ``b - M x`` (recomputed at each
    restart) is at the float floor,
    ``max |b - M x| <= 16 eps (max|x| + max|b|)``. For ``M = I - gamma P``
    with ``P`` stochastic, ``||M^-1||_inf <= 1 / (1 - gamma)``, so ``x`` is
    then within ``16 eps (max|x| + max|b|) / (1 - gamma)`` of the exact
    solution, the accuracy of the LU. Random dense rows (mixing) converge in
    a handful of products. ``None`` sends the caller to the LU: the budget
    is used up, or the rate of the cycles so far predicts it would be. The
    data are first scaled by a power of two (exact) to order 1, so that the
    2-norms neither underflow nor overflow: the answer for ``2^k b`` is
    ``2^k`` times the answer for ``b``, bit for bit among normal floats.
    """
    S = b.shape[0]
    M = np.ascontiguousarray(M, dtype=np.float64)
    eps = np.finfo(float).eps
    x = np.zeros(S) if x0 is None else np.array(x0, dtype=np.float64)
    # b and x0 scaled by a power of two (exactly) to a largest entry in [1/2, 1): the 2-norms below would
    # otherwise underflow to 0 for values near 1e-300 (a division by zero) and overflow near 1e300
    top = max(float(np.max(np.abs(b))), float(np.max(np.abs(x)))) if S else 0.0
    if top == 0.0 or not np.isfinite(top):
        return x if top == 0.0 else None
    e = math.frexp(top)[1]
    b, x = np.ldexp(b, -e), np.ldexp(x, -e)
    v = _gmres_scaled(M, b, x, max_products, S, eps)
    return None if v is None else np.ldexp(v, e)


def _gmres_scaled(M: np.ndarray, b: np.ndarray, x: np.ndarray, max_products: int, S: int, eps: float) -> np.ndarray | None:
    """The restarted GMRES of :func:`dense_krylov` on data of order 1."""
    from scipy.linalg import solve_triangular

    from .sets._kernels import matvec

    bscale = float(np.max(np.abs(b))) if S else 0.0
    m = _DENSE_KRYLOV_RESTART
    V = np.empty((m + 1, S))
    used = 0
    first = None
    while True:
        r = b - matvec(M, x)
        used += 1
        tol = _DENSE_KRYLOV_ULPS * eps * (float(np.max(np.abs(x))) + bscale)
        rn = float(np.max(np.abs(r)))
        if not np.isfinite(tol) or not np.isfinite(rn):
            return None
        if rn <= tol:
            return x
        if used >= max_products:
            return None
        if first is None:
            first = (rn, used)
        elif rn < first[0]:
            # the rate so far predicts the products still needed: give up early when over budget
            rate = np.log(rn / first[0]) / (used - first[1])
            if used + np.log(tol / rn) / rate > max_products:
                return None
        else:
            return None  # no progress in a whole cycle
        beta = float(np.linalg.norm(r))
        V[0] = r / beta
        R = np.zeros((m, m))
        cs = np.zeros(m)
        sn = np.zeros(m)
        g = np.zeros(m + 1)
        g[0] = beta
        k = 0
        for j in range(min(m, max_products - used)):
            w = matvec(M, V[j])
            used += 1
            h = V[: j + 1] @ w
            w -= h @ V[: j + 1]
            h2 = V[: j + 1] @ w
            w -= h2 @ V[: j + 1]
            h += h2
            hn = float(np.linalg.norm(w))
            for i in range(j):  # the earlier rotations
                t = cs[i] * h[i] + sn[i] * h[i + 1]
                h[i + 1] = -sn[i] * h[i] + cs[i] * h[i + 1]
                h[i] = t
            den = float(np.hypot(h[j], hn))
            if den == 0.0:
                break
            cs[j], sn[j] = h[j] / den, hn / den
            h[j] = den
            R[: j + 1, j] = h
            g[j + 1] = -sn[j] * g[j]
            g[j] = cs[j] * g[j]
            k = j + 1
            if abs(g[j + 1]) <= 0.5 * tol or hn <= 1e-300:
                break
            V[j + 1] = w / hn
        if k == 0:
            return None
        x = x + solve_triangular(R[:k, :k], g[:k], check_finite=False) @ V[:k]


# ---------------------------------------------------------------------------
# sparse kernels (docs/sparse.md)
# ---------------------------------------------------------------------------
#: Sparse policy evaluations with at most this many states use the sparse LU
#: (``scipy.sparse.linalg.splu``); larger ones restarted GMRES (docs/sparse.md) unless
#: :func:`sparse_solver_for` predicts a small fill-in.
SPLU_MAX_STATES = 1_000
#: Above :data:`SPLU_MAX_STATES` and up to this many states the LU is still used when
#: :func:`splu_fill_bound` is at most :data:`SPLU_MAX_FILL` entries (none above: GMRES, no check).
SPLU_MAX_BANDED_STATES = 20_000
SPLU_MAX_FILL = 1_000_000


def splu_fill_bound(Ppi: Any) -> int:
    """An upper bound on the entries of ``L + U`` of an LU of ``I - gamma Ppi`` (states in their own order).

    Rows and columns with more than ``max(16, 10 sqrt(S))`` entries (COLAMD's
    dense threshold) are set aside and eliminated last: each adds at most
    ``2 S`` entries. For the rest, an LU without pivoting in the states' own
    order fills only inside the envelopes: row ``i`` of ``L`` from its first
    entry left of the diagonal, column ``j`` of ``U`` from its first entry
    above it. The bound is ``2 S`` (both diagonals, as SuperLU stores
    them) plus the two envelope sizes plus the dense part; ``O(nnz)``, no
    factorisation. SuperLU's own ordering (COLAMD) fills
    less (2-3 times on the gridworld); a model whose states are numbered at
    random gets a large bound, hence GMRES (docs/sparse.md).
    """
    S = Ppi.shape[0]
    C = sparse.csr_array(Ppi)
    rows = np.repeat(np.arange(S, dtype=np.int64), np.diff(C.indptr))
    cols = np.asarray(C.indices, dtype=np.int64)
    lim = max(16.0, 10.0 * math.sqrt(S))
    dense = (np.diff(C.indptr) > lim) | (np.bincount(cols, minlength=S) > lim)
    n_dense = int(dense.sum())
    if n_dense:
        keep = ~(dense[rows] | dense[cols])
        rank = np.cumsum(~dense) - 1  # the sparse states renumbered in their order
        rows, cols = rank[rows[keep]], rank[cols[keep]]
    n = S - n_dense
    first_l = np.arange(n, dtype=np.int64)  # row envelope of L: first column <= i
    np.minimum.at(first_l, rows, cols)
    first_u = np.arange(n, dtype=np.int64)  # column envelope of U: first row <= j
    np.minimum.at(first_u, cols, rows)
    idx = np.arange(n, dtype=np.int64)
    return int(2 * S + (idx - first_l).sum() + (idx - first_u).sum() + 2 * n_dense * S)


def sparse_solver_for(Ppi: Any) -> str:
    """``"splu"`` or ``"gmres"``: the solver of ``(I - gamma Ppi) x = b`` (and its transpose) for a CSR ``Ppi`` ``(S, S)``.

    The sparse LU when ``S <=`` :data:`SPLU_MAX_STATES` (1,000), or when
    ``S <=`` :data:`SPLU_MAX_BANDED_STATES` (20,000) and
    :func:`splu_fill_bound` is at most :data:`SPLU_MAX_FILL` (10^6 entries:
    a factorisation of about 0.02-0.05 s here, e.g. the gridworld up to
    about 70 x 70); GMRES otherwise. On the 50 x 50 gridworld
    (near-deterministic policies, gamma 0.99) the LU took 0.02 s per solve
    and GMRES 0.05-0.12 s, stopping at its 12-round cap with a residual of
    1e-8 (docs/sparse.md).
    """
    S = Ppi.shape[0]
    if S <= SPLU_MAX_STATES:
        return "splu"
    if S > SPLU_MAX_BANDED_STATES:
        return "gmres"
    return "splu" if splu_fill_bound(Ppi) <= SPLU_MAX_FILL else "gmres"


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


#: A GMRES solve stops when ``max |r| <= _KRYLOV_ULPS eps (max|x| + max|b|)`` (the float floor) ...
_KRYLOV_ULPS = 64
#: ... or after this many refinement rounds (each one GMRES cycle of _KRYLOV_RESTART steps on the residual).
#: 12 until 2026-12-18: on the 100 x 100 gridworld at gamma 0.99 (a policy of robust policy iteration) the
#: 12th round ended at a residual of 1.9e-7 on values of 100, and solve_robust_mdp's ok() failed on its own
#: gap bound (1.9e-5 against 1e-5); the 17th reaches the float floor (5.7e-14), 77 ms against 58 ms.
_KRYLOV_ROUNDS = 40
_KRYLOV_RESTART = 30


def _gmres_cycle(P: Any, gamma: float, r: np.ndarray, m: int, atol: float = 0.0) -> tuple[np.ndarray, int]:
    """One GMRES(m) cycle for ``(I - gamma P) d = r`` from ``d = 0``: ``(d, steps)``.

    The Arnoldi process runs on ``P`` (``P @ x``: a sparse matrix or its
    transpose view): ``I - gamma P`` has the same Krylov spaces and the
    Hessenberg matrix ``[I; 0] - gamma H_P``. Classical Gram-Schmidt with one
    reorthogonalisation pass when the first one cancels (``||w'|| < ||w|| /
    sqrt 2``: "twice is enough", Daniel, Gragg, Kaufman and Stewart 1976),
    which on ``P`` (eigenvalues mostly small) is needed less often than on
    ``I - gamma P``. The Hessenberg matrix is reduced by Givens rotations as
    it grows (Saad 2003, Algorithm 6.9), so the small least-squares residual
    is known at every step at ``O(j)`` cost; the cycle stops early once it is
    below ``eps`` times ``||r||`` or below ``atol`` (an absolute 2-norm target,
    which bounds the max-norm; the refinement round recomputes the true
    residual).
    """
    S = r.shape[0]
    beta = float(np.linalg.norm(r))
    if beta == 0.0:
        return np.zeros(S), 0
    eps = np.finfo(float).eps
    V = np.empty((m + 1, S))
    R = np.zeros((m, m))  # the rotated Hessenberg matrix: upper triangular
    cs = np.zeros(m)
    sn = np.zeros(m)
    g = np.zeros(m + 1)
    g[0] = beta
    V[0] = r / beta
    k = 0
    for j in range(m):
        w = P @ V[j]
        w0 = float(np.linalg.norm(w))
        h = V[: j + 1] @ w
        w -= h @ V[: j + 1]
        hn = float(np.linalg.norm(w))
        if hn < 0.7071067811865476 * w0:  # cancellation: orthogonalise again
            h2 = V[: j + 1] @ w
            w -= h2 @ V[: j + 1]
            h += h2
            hn = float(np.linalg.norm(w))
        col = (-gamma * h).tolist()
        col[j] += 1.0
        sub = -gamma * hn
        for i in range(j):  # the previous rotations applied to the new column
            a, b = col[i], col[i + 1]
            col[i] = cs[i] * a + sn[i] * b
            col[i + 1] = -sn[i] * a + cs[i] * b
        a = col[j]
        den = float(np.hypot(a, sub))
        if den == 0.0:  # singular on the Krylov space (not for I - gamma P with gamma < 1): stop here
            break
        cs[j], sn[j] = a / den, sub / den
        col[j] = den
        R[: j + 1, j] = col[: j + 1]
        g[j + 1] = -sn[j] * g[j]
        g[j] = cs[j] * g[j]
        k = j + 1
        if hn <= 1e-300 or abs(g[j + 1]) <= max(eps * beta, atol):
            break
        V[j + 1] = w / hn
    if k == 0:
        return np.zeros(S), 0
    y = linalg.solve_triangular(R[:k, :k], g[:k])
    return y @ V[:k], k


class _Square:
    """``P^2`` as an operator (``P @ (P @ x)``): the right-preconditioned system of :func:`_krylov`."""

    __slots__ = ("P",)

    def __init__(self, P: Any) -> None:
        self.P = P

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        return self.P @ (self.P @ x)


class _Shifted:
    """``I - gamma P`` as an operator (``M @ x = x - gamma (P @ x)``) without forming the matrix."""

    __slots__ = ("P", "gamma")

    def __init__(self, P: Any, gamma: float) -> None:
        self.P, self.gamma = P, gamma

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        return x - self.gamma * (self.P @ x)


def _krylov(P: Any, gamma: float, b: np.ndarray, x0: np.ndarray | None) -> tuple[np.ndarray, int, float]:
    """GMRES in refinement rounds for ``(I - gamma P) x = b`` from ``x0``: ``(x, inner steps, max |b - M x|)``.

    Each round is one GMRES(30) cycle (:func:`_gmres_cycle`) on the true
    residual ``r = b - M x``, itself stopping once its 2-norm estimate is
    below half the float floor (so a warm start close to the answer takes
    few steps); the rounds stop at the float floor,
    ``max |r| <= 64 eps (max|x| + max|b|)``, or after 40 rounds. As in
    :func:`dense_krylov`, ``b`` and ``x0`` are first scaled by a power of two
    (exact) to a largest entry in ``[1/2, 1)``: the cycle's 2-norms
    overflowed for data near ``1e298`` (a ``ValueError`` of the triangular
    solve) and underflowed to 0 near ``1e-300`` (a value of 0 returned for
    one of ``1e-300``). The answer for ``2^k b`` is ``2^k`` times the answer
    for ``b``, bit for bit among normal floats.
    """
    S = b.shape[0]
    x0a = None if x0 is None else np.asarray(x0, dtype=np.float64)
    top = max(float(np.max(np.abs(b))), float(np.max(np.abs(x0a))) if x0a is not None else 0.0) if S else 0.0
    if top == 0.0 or not np.isfinite(top):
        return _krylov_scaled(P, gamma, b, x0a)
    e = math.frexp(top)[1]
    x, its, rn = _krylov_scaled(P, gamma, np.ldexp(b, -e), None if x0a is None else np.ldexp(x0a, -e))
    return np.ldexp(x, e), its, math.ldexp(rn, e)


def _krylov_scaled(P: Any, gamma: float, b: np.ndarray, x0: np.ndarray | None) -> tuple[np.ndarray, int, float]:
    """The refinement rounds of :func:`_krylov` on data of order 1."""
    eps = np.finfo(float).eps
    S = b.shape[0]
    bscale = float(np.max(np.abs(b))) if S else 0.0
    M = _Shifted(P, gamma)
    x = np.zeros(S) if x0 is None else np.array(x0, dtype=np.float64)
    its = 0
    rn = 0.0
    for _ in range(_KRYLOV_ROUNDS + 1):
        r = b - M @ x
        rn = float(np.max(np.abs(r))) if S else 0.0
        if rn <= _KRYLOV_ULPS * eps * ((float(np.max(np.abs(x))) if S else 0.0) + bscale) or _ == _KRYLOV_ROUNDS:
            break
        # the cycle's target: half the float floor, with max|x| >= max|b| / (1 + gamma) (||I - gamma P||_inf)
        xs = max(float(np.max(np.abs(x))) if S else 0.0, bscale / (1.0 + gamma))
        # right preconditioner I + gamma P: (I - gamma P)(I + gamma P) = I - gamma^2 P^2, whose eigenvalues
        # 1 - gamma^2 lambda^2 cluster twice as fast (|lambda| < 1 off the Perron root), and whose residual
        # r - (I - gamma^2 P^2) y is the true one of d = y + gamma P y
        y, k = _gmres_cycle(_Square(P), gamma * gamma, r, _KRYLOV_RESTART, 0.5 * _KRYLOV_ULPS * eps * (xs + bscale))
        d = y + gamma * (P @ y)
        its += k
        x = x + d
    return x, its, rn


def _int32_csr(P: Any) -> Any:
    """``P`` with int32 index arrays when they fit (a smaller, faster mat-vec); ``P`` itself otherwise."""
    if P.indices.dtype == np.int32 or max(P.shape) >= 2**31 - 1 or P.nnz >= 2**31 - 1:
        return P
    Q = sparse.csr_array((P.data, P.indices.astype(np.int32), P.indptr.astype(np.int32)), shape=P.shape)
    Q.has_sorted_indices = bool(P.has_sorted_indices)
    return Q


def sparse_policy_values(K: Any, c: np.ndarray, pi: np.ndarray, gamma: float, *, x0: np.ndarray | None = None,
                         method: str | None = None, Ppi: Any = None) -> SparseSolve:
    """Solve ``(I - gamma P^pi_K) v = c^pi`` for CSR rows ``K`` ``(S*A, S)``.

    :func:`sparse_solver_for` ``"splu"`` (or ``method="splu"``): sparse LU
    (SuperLU, COLAMD ordering) and one step of iterative refinement.
    Otherwise (or ``method="gmres"``): GMRES from ``x0`` in refinement
    rounds (:func:`_krylov`), each one GMRES(30) cycle (:func:`_gmres_cycle`)
    on the true residual ``r = c^pi - (v - gamma P^pi v)`` (the operator is
    applied as ``v - gamma (P^pi @ v)``, never formed); it stops at the float
    floor, ``max |r| <= 64 eps (max|v| + max|c^pi|)``, or after 40 rounds;
    one that ends above the floor is redone by the LU up to
    :data:`SPLU_FALLBACK_MAX_STATES` states (unless ``method`` is given).
    The residual achieved is reported either way. ``I - gamma P``
    is strictly diagonally dominant (``||gamma P||_inf = gamma < 1``), so
    GMRES converges at least as fast as the Neumann series. ``Ppi``: the
    policy matrix :func:`policy_matrix_csr` ``(K, pi)`` if the caller has it.
    """
    S = pi.shape[0]
    Ppi = policy_matrix_csr(K, pi) if Ppi is None else Ppi
    cpi = (pi * c).sum(axis=1)
    use = method or sparse_solver_for(Ppi)
    its = 0
    if use != "splu":
        v, its, rn = _krylov(_int32_csr(Ppi), gamma, cpi, x0)
        if method is None and S <= SPLU_FALLBACK_MAX_STATES and not _at_floor(rn, v, cpi):
            use = "splu"  # GMRES ended above the float floor (a slowly mixing P^pi): the exact route
    if use == "splu":
        M = sparse.csr_array(sparse.identity(S, format="csr") - gamma * Ppi)
        lu = splinalg.splu(M.tocsc(), permc_spec="COLAMD")
        v = lu.solve(cpi)
        r = cpi - M @ v
        v = v + lu.solve(r)
    res = float(np.max(np.abs(cpi + gamma * (Ppi @ v) - v))) if S else 0.0
    return SparseSolve(v, use, res, its)


#: Up to this many states a GMRES solve that ends above the float floor is redone by the sparse LU
#: (:func:`sparse_policy_values`, :func:`sparse_occupancy`): on a 30,000-state cycle at gamma 0.999 the
#: 40 rounds ended at a residual of 0.08 on values of 500.
SPLU_FALLBACK_MAX_STATES = 200_000


def _at_floor(rn: float, x: np.ndarray, b: np.ndarray) -> bool:
    """Whether GMRES's last residual ``rn`` is at its float floor ``64 eps (max|x| + max|b|)``."""
    if not x.size:
        return True
    return rn <= _KRYLOV_ULPS * np.finfo(float).eps * (float(np.max(np.abs(x))) + float(np.max(np.abs(b))))


def sparse_occupancy(Ppi: Any, p0: np.ndarray, gamma: float, *, x0: np.ndarray | None = None,
                     method: str | None = None) -> SparseSolve:
    """Solve ``(I - gamma P^pi^T) d = p0`` (the unnormalised discounted occupancy) for a CSR ``Ppi`` ``(S, S)``.

    The transposed system of :func:`sparse_policy_values`, by the same rule
    (:func:`sparse_solver_for`): sparse LU of ``I - gamma P^pi`` solved with
    its transpose (``trans="T"``), else GMRES from ``x0``
    to the float floor (``max |r| <= 64 eps (max|d| + max|p0|)``) on the
    transposed matrix (a CSC view, no copy); ``residual`` is
    ``max |p0 + gamma P^T d - d|`` recomputed.
    """
    S = Ppi.shape[0]
    b = np.asarray(p0, dtype=np.float64)
    use = method or sparse_solver_for(Ppi)
    its = 0
    PT = Ppi.T
    if use != "splu":
        d, its, rn = _krylov(_int32_csr(sparse.csr_array(Ppi)).T, gamma, b, x0)
        if method is None and S <= SPLU_FALLBACK_MAX_STATES and not _at_floor(rn, d, b):
            use = "splu"  # GMRES ended above the float floor: the exact route (sparse_policy_values)
    if use == "splu":
        # factor I - gamma P^pi itself and solve with its transpose: a worst-case kernel sends mass to one
        # state from every row (a dense column of P^pi, which COLAMD orders last), and P^pi^T's dense row
        # made SuperLU's column ordering and pivoting fill in (29 million entries, 3.6 s at S = 10^4,
        # against 77 thousand and 0.016 s this way; validation/docs_figures.py)
        M = sparse.csr_array(sparse.identity(S, format="csr") - gamma * sparse.csr_array(Ppi))
        lu = splinalg.splu(M.tocsc(), permc_spec="COLAMD")
        d = lu.solve(b, trans="T")
        d = d + lu.solve(b - M.T @ d, trans="T")
    res = float(np.max(np.abs(b + gamma * (PT @ d) - d))) if S else 0.0
    return SparseSolve(d, use, res, its)


def best_response(model, pi: np.ndarray, c: np.ndarray, K0: np.ndarray | None = None, *, max_iter: int = 1000,
                  rtol: float = 1e-11, floor: Any = 0.0) -> tuple[np.ndarray, np.ndarray, int]:
    """``(v, K, iterations)``: :func:`best_response_values` without the last worst-case values."""
    return best_response_values(model, pi, c, K0, max_iter=max_iter, rtol=rtol, floor=floor)[:3]


def best_response_values(model, pi: np.ndarray, c: np.ndarray, K0: Any = None, *, max_iter: int = 1000,
                         rtol: float = 1e-11, floor: Any = 0.0,
                         k0_owned: bool = False) -> tuple[np.ndarray, Any, int, np.ndarray | None]:
    """``(v, K, iterations)``: a worst-case kernel ``K`` for the fixed policy ``pi`` and ``v = v^pi_K``.

    Adversary policy iteration (docs/evaluation.md): solve
    ``(I - gamma P^pi_K) v = c^pi``, replace the rows the set's
    ``improving`` selects (those whose worst case against ``v`` gains more
    than :func:`gain_threshold`, ``rtol * (floor_s + K_sa . |v| + |Knew_sa . v|)``, local to the row, plus
    the solves' float floor; ``floor`` a scalar or one number per state), repeat until nothing improves. Every
    step is a vertex of a polyhedral set and the value increases strictly,
    so it terminates; ``iterations`` counts the replacements. A set that
    answers :meth:`AmbiguitySet.best_response` itself (non-rectangular
    sets) is asked first. Unvalidated: callers check ``pi`` and ``c``.

    The fourth element is ``Kv`` ``(S, A)``: the worst-case values against the
    returned ``v`` from the final (non-improving) check, so that the caller
    gets the robust Bellman operator ``T^pi v`` without another worst case;
    None for a set's own answer. The kernel is copied only once a row is
    replaced: when no row improves, the returned ``K`` is ``K0`` itself or
    the model's read-only nominal array (never written to). ``k0_owned``:
    the caller gives ``K0`` away (a dense C-contiguous float64 array nobody
    else reads), so rows are replaced in it in place rather than in a copy.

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
    if amb.rectangularity == "sa" and model.S > 1:
        work = np.empty((model.S, model.S))  # P^pi of every solve (one array: no page faults per solve)
        v = policy_values(K, c, pi, g, work=work)
        own = (k0_owned and K0 is not None and K is K0 and K.flags.c_contiguous and K.flags.writeable)
        return _best_response_rows(model, pi, c, K, v, max_iter=max_iter, rtol=rtol, floor=floor, owned=own,
                                   work=work)
    v = policy_values(K, c, pi, g)
    for it in range(max_iter + 1):
        Knew, Kv = amb.policy_worst_kernel(model, pi, v)
        kv, mag = _rows_dot_abs(K, v)
        improve = amb.improving(pi, Kv - kv, gain_threshold(rtol, floor, mag, Kv, v))
        if not improve.any():
            return v, K, it, Kv
        if it == max_iter:
            break
        if improve.all():
            K, owned = Knew, False  # every row replaced: the set's answer itself (not written to)
        elif owned:
            np.copyto(K, Knew, where=improve[..., None])
        else:
            K = np.where(improve[..., None], Knew, K)  # one pass: the copy and the replacement
            owned = True
        v = policy_values(K, c, pi, g, x0=v)
    raise ConvergenceError(f"adversary policy iteration did not converge in {max_iter} iterations")


def _best_response_rows(model, pi: np.ndarray, c: np.ndarray, K: np.ndarray, v: np.ndarray, *, max_iter: int,
                        rtol: float, floor: float, owned: bool = False,
                        work: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
    """Adversary policy iteration on dense rows of an s,a-rectangular set, values first.

    The improvement check needs only the worst-case values against ``v``
    (:meth:`AmbiguitySet.worst_values`: the L1 ball reads each row once and
    writes nothing of its size); the worst-case rows are formed only for the
    rows that improve. The iterates, the replaced rows and the answer are
    those of the generic loop of :func:`best_response_values` (the same
    greedy against the same ``v``). ``owned``: ``K`` may be written in
    place from the start; ``work``: the ``(S, S)`` scratch array of the
    solves.
    """
    amb = model.ambiguity
    S, A = model.S, model.A
    g = model.gamma
    P = model.transitions.reshape(S * A, S)
    psi = np.ascontiguousarray(amb.radius_for((S, A)), dtype=np.float64).reshape(-1)
    W = amb.row_weights((S, A, S))
    for it in range(max_iter + 1):
        Knew = None
        if it == 0 and K is model.transitions:
            # from the nominal kernel nearly every row improves: form the worst rows at once (their values
            # come with them) rather than a values pass followed by a rows pass
            Knew, Kv = amb.worst_rows(P, v, psi, W, "fast")
            Knew, Kv = Knew.reshape(S, A, S), Kv.reshape(S, A)
        else:
            Kv = np.asarray(amb.worst_values(P, v, psi, W)).reshape(S, A)
        kv, mag = _rows_dot_abs(K, v)
        improve = amb.improving(pi, Kv - kv, gain_threshold(rtol, floor, mag, Kv, v))
        if not improve.any():
            return v, K, it, Kv
        if it == max_iter:
            break
        if Knew is not None:
            K, owned = (Knew, True) if improve.all() else (np.where(improve[..., None], Knew, K), True)
        elif not owned and improve.all():
            Knew, _ = amb.worst_rows(P, v, psi, W, "fast")
            K, owned = Knew.reshape(S, A, S), True  # every row replaced: a fresh array
        else:
            if not owned:
                K, owned = np.array(K, dtype=np.float64, order="C"), True
            # the improving rows written into K in place (no temporaries of the kernel's size: on this machine
            # a fresh 1.6 MB array costs about as much in page faults as the kernel pass itself)
            amb.worst_rows_into(P, v, psi, W, np.flatnonzero(improve.reshape(-1)), K.reshape(S * A, S))
        v = policy_values(K, c, pi, g, x0=v, work=work)
    raise ConvergenceError(f"adversary policy iteration did not converge in {max_iter} iterations")


def _best_response_csr(model, pi: np.ndarray, c: np.ndarray, K0: Any, *, max_iter: int, rtol: float,
                       floor: float, x0: np.ndarray | None = None) -> tuple[np.ndarray, Any, int, np.ndarray]:
    """:func:`best_response` on CSR rows: ``K`` a ``csr_array`` ``(S*A, S)``; sparse solves warm-started.

    ``x0`` (values near ``v^pi_K0``, e.g. the previous policy's) starts the first solve's Krylov
    iteration; each later solve starts from the previous one's values. The answer does not depend on
    the starts beyond the solves' float floor.
    """
    from .sets._sparse_kernels import replace_rows_csr

    amb = model.ambiguity
    S, A = model.S, model.A
    g = model.gamma
    K = model.transitions if K0 is None else K0
    v = sparse_policy_values(K, c, pi, g, x0=x0).values
    # the check needs only the worst-case values (worst_values_csr does not write rows); the worst rows
    # are formed only for the rows that improve (sparse sets are all s,a-rectangular: row by row)
    P = model.transitions
    psi = np.ascontiguousarray(amb.radius_for((S, A)), dtype=np.float64).reshape(-1)
    W = amb.csr_weights(P, (S, A, S))
    for it in range(max_iter + 1):
        Kv = np.asarray(amb.worst_values_csr(P, v, psi, W)).reshape(S, A)
        both = np.asarray(K @ np.column_stack([v, np.abs(v)]))  # K @ v and its rounding scale K @ |v|
        improve = amb.improving(pi, Kv - both[:, 0].reshape(S, A), gain_threshold(rtol, floor, both[:, 1].reshape(S, A), Kv, v))
        if not improve.any():
            return v, K, it, Kv
        if it == max_iter:
            break
        mask = improve.reshape(-1)
        if W is None:  # the improving rows only
            rows = np.flatnonzero(mask)
            Knew, _ = amb.worst_rows_csr(sparse.csr_array(P[rows]), v, psi[rows], None)
            K = replace_rows_csr(K, Knew, mask, compact=True)
        else:  # per-entry set data aligned with P.data: all rows
            Knew, _ = amb.worst_rows_csr(P, v, psi, W)
            K = replace_rows_csr(K, Knew, mask)
        v = sparse_policy_values(K, c, pi, g, x0=v).values
    raise ConvergenceError(f"adversary policy iteration did not converge in {max_iter} iterations")
