"""Nominal and robust policy evaluation (docs/evaluation.md)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from scipy import sparse

from ._adversary import (  # noqa: F401 - policy_matrix, policy_values: re-exported for the package
    best_response, best_response_values, policy_matrix, policy_matrix_csr, policy_values, sparse_policy_values,
)
from ._errors import ConvergenceError
from ._lp import lp_robust_values, lp_worst_rows
from ._model import RCMDP, WHICH, require_dense
from ._validation import as_float_array, check_choice, check_stochastic, is_sparse, normalize_rows, sparse_transitions
from ._worst import worst_rows

__all__ = ["Evaluation", "RobustEvaluation", "evaluate", "robust_evaluate", "bellman_operator", "check_policy"]


#: Adversary policy iteration replaces a row only when it gains more than this
#: multiple of ``max |v|``: a few hundred ulps, i.e. more than rounding.
_PI_RTOL = 256 * np.finfo(float).eps
#: Default kernel tolerances of :meth:`RobustEvaluation.ok`: exact greedy rows, and rows from an LP solver.
_EXACT_KTOL, _LP_KTOL = 1e-12, 1e-9


def check_policy(policy: Any, model: RCMDP, name: str = "policy") -> np.ndarray:
    """Validate an ``(S, A)`` policy for ``model`` and normalise its rows.

    Entries must be finite and >= 0, rows must sum to 1 within 1e-9; rows off
    by more than rounding are divided by their sum (as the model does for its
    transition rows), so every route evaluates the distribution the agent
    executes, not rows that sum to ``1 - 1e-9``.
    """
    if not isinstance(model, RCMDP):
        raise ValueError(f"`model` must be an RCMDP, got {type(model).__name__}")
    pi = as_float_array(policy, name, shape=(model.S, model.A))
    return normalize_rows(check_stochastic(pi, name))


# ---------------------------------------------------------------------------
# unvalidated kernels shared by the package
# ---------------------------------------------------------------------------
# policy_matrix and policy_values: one implementation, in rcmdp_lp._adversary (imported above)


def model_rows(model: RCMDP) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Nominal rows ``(S*A, S)``, radii ``(S*A,)`` and the set's row data (``row_weights``: ``(S*A, S)`` or None)."""
    S, A = model.S, model.A
    P = model.transitions.reshape(S * A, S)
    psi = np.ascontiguousarray(model.radius, dtype=np.float64).reshape(-1)
    W = model.ambiguity.row_weights((S, A, S))
    return P, psi, W


def worst_kernel_values(model: RCMDP, v: np.ndarray, method: str = "fast",
                        pi: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The worst-case kernel ``(S, A, S)`` against ``v`` and its values ``K @ v`` ``(S, A)``.

    ``pi`` is the policy, needed by sets whose worst case depends on it
    (s-rectangular sets: :meth:`AmbiguitySet.policy_worst_kernel`); row-wise
    (``"sa"``) sets ignore it.
    """
    return model.ambiguity.policy_worst_kernel(model, pi, v, method)


def worst_kernel(model: RCMDP, v: np.ndarray, method: str = "fast", pi: np.ndarray | None = None) -> np.ndarray:
    """The worst-case kernel ``(S, A, S)`` against the value vector ``v`` (``pi``: see :func:`worst_kernel_values`)."""
    return worst_kernel_values(model, v, method, pi)[0]


def robust_bellman_values(model: RCMDP, pi: np.ndarray, c: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``T^pi v`` without forming the kernel where the set allows (sparse rows: ``worst_values_csr``)."""
    if model.is_sparse:
        S, A = model.S, model.A
        amb = model.ambiguity
        P = model.transitions
        psi = np.ascontiguousarray(amb.radius_for((S, A)), dtype=np.float64).reshape(-1)
        Kv = amb.worst_values_csr(P, v, psi, amb.csr_weights(P, (S, A, S))).reshape(S, A)
        return (pi * (c + model.gamma * Kv)).sum(axis=1)
    return robust_bellman(model, pi, c, v)[0]


def bellman_operator(model: RCMDP, values: Any, *, policy: Any = None, which: str = "cost") -> np.ndarray:
    """One application of the robust Bellman operator of ``model`` to ``values``.

    Without ``policy``, the optimality operator
    ``(T v)(s) = min_a [c(s, a) + gamma max_{p in P_sa} p . v]``; with one,
    the policy's operator
    ``(T^pi v)(s) = sum_a pi(a|s) [c(s, a) + gamma max_{p in P_sa} p . v]``
    (s-rectangular sets: the joint per-state worst case against ``pi``,
    docs/sets.md). ``which`` picks the stage cost ``c`` (``"constraint"``:
    the constraint cost ``d``).

    The model's rows were validated when it was built (and are read-only),
    so only ``values`` and ``policy`` are checked here; the worst-case
    values are computed without forming the worst-case rows where the set
    allows (the L1 ball: dense rows are read once and nothing of their size
    is written; sparse rows: one pass over the CSR arrays). The same
    numbers as ``c + gamma * worst_case(P, v, amb)[1]`` to rounding.

    Parameters
    ----------
    model : RCMDP
        An s,a- or s-rectangular model (non-rectangular sets have no robust
        Bellman operator: ``ValueError``).
    values : array_like, shape (S,)
        Finite value vector ``v``.
    policy : array_like, shape (S, A), optional
        Rows on the simplex (within 1e-9). Required by s-rectangular sets.
    which : {"cost", "constraint"}, default "cost"

    Returns
    -------
    ndarray, shape (S,)
        ``T v`` (or ``T^pi v``).

    References
    ----------
    docs/evaluation.md (the robust Bellman operator); the paper, Section 2.

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import RCMDP, L1Ball, bellman_operator
    >>> P = np.array([[[1.0, 0.0], [0.0, 1.0]], [[0.0, 1.0], [0.0, 1.0]]])
    >>> m = RCMDP(transitions=P, costs=[[1.0, 2.0], [0.0, 0.0]], constraint_costs=[0.0, 0.0],
    ...           budget=0.0, gamma=0.5, initial=[1.0, 0.0], ambiguity=L1Ball(0.5))
    >>> bellman_operator(m, [2.0, 0.0]).tolist()
    [2.0, 0.25]
    >>> bellman_operator(m, [2.0, 0.0], policy=[[0.5, 0.5], [1.0, 0.0]]).tolist()
    [2.125, 0.25]
    """
    if not isinstance(model, RCMDP):
        raise ValueError(f"`model` must be an RCMDP, got {type(model).__name__}")
    check_choice(which, "which", WHICH)
    S, A = model.S, model.A
    v = as_float_array(values, "values", shape=(S,))
    pi = None if policy is None else check_policy(policy, model)
    amb = model.ambiguity
    if amb.rectangularity == "none":
        raise ValueError(f"the ambiguity set {amb.describe()} is not rectangular: it has no robust Bellman operator "
                         "(docs/sets.md); use robust_evaluate for a policy's worst-case value")
    c = model.stage_costs(which)
    g = model.gamma
    if amb.has_joint_worst_case():  # s-rectangular: the worst case depends on the policy
        if pi is None:
            raise ValueError("`policy` (S, A) is required: the worst case of an s-rectangular set depends on the "
                             "policy (docs/sets.md)")
        return robust_bellman(model, pi, c, v)[0]
    if model.is_sparse:
        amb.check_sparse("bellman_operator")
        P = model.transitions
        psi = np.ascontiguousarray(amb.radius_for((S, A)), dtype=np.float64).reshape(-1)
        Kv = np.asarray(amb.worst_values_csr(P, v, psi, amb.csr_weights(P, (S, A, S)))).reshape(S, A)
    elif S == 1:
        Kv = np.full((S, A), float(v[0]))
    else:
        P, psi, W = model_rows(model)
        Kv = np.asarray(amb.worst_values(P, v, psi, W)).reshape(S, A)
    q = c + g * Kv
    if pi is not None:
        return np.einsum("sa,sa->s", pi, q)
    out = q[:, 0].copy()  # a column at a time: numpy's reduction over a short last axis is slow (0.3 ms at 5000 x 5)
    for a in range(1, A):
        np.minimum(out, q[:, a], out=out)
    return out


def robust_bellman(model: RCMDP, pi: np.ndarray, c: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, Any]:
    """``(T^pi v, K)``: the robust Bellman operator of a fixed policy and its maximising kernel."""
    K, Kv = worst_kernel_values(model, v, pi=pi)
    q = c + model.gamma * Kv
    return (pi * q).sum(axis=1), K


# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Evaluation:
    """Value of a policy under one fixed transition model.

    Attributes
    ----------
    values : ndarray, shape (S,)
        ``v = (I - gamma P^pi)^{-1} c^pi``.
    value : float
        ``initial @ values``.
    which : str
        ``"cost"`` or ``"constraint"``.
    residual : float
        ``max |c^pi + gamma P^pi v - v|``, recomputed after the solve.
    method : str
        ``"solve"`` (dense LU); sparse models: ``"splu"`` (sparse LU) or
        ``"gmres"`` (restarted GMRES to the float floor; docs/sparse.md).
    """

    values: np.ndarray
    value: float
    which: str
    residual: float
    method: str = "solve"


@dataclass(frozen=True)
class RobustEvaluation:
    """Robust value of a fixed policy and the worst-case kernel.

    Attributes
    ----------
    values : ndarray, shape (S,)
        ``vhat^pi`` (or ``uhat^pi``): the fixed point of the robust Bellman
        operator ``T^pi``.
    value : float
        ``initial @ values``: the paper's ``vhat(p0)`` or ``uhat(p0)``.
    kernel : ndarray, shape (S, A, S), or scipy.sparse.csr_array, shape (S*A, S)
        Worst-case transitions (CSR rows ``s*A + a`` for a sparse model, docs/sparse.md), inside the set: for s,a-rectangular sets every row maximises
        ``p . values`` in its ball; for s-rectangular sets every state's rows maximise
        ``sum_a pi(a|s) p_{s,a} . values`` jointly; for a scenario set the kernel worst from ``p0``.
    iterations : int
        Adversary improvements (``"pi"``), Bellman sweeps (``"vi"``), or the
        interior-point iterations are not counted (``"lp"``: 1).
    residual : float
        Sup-norm robust Bellman residual ``||T^pi v - v||_inf``, recomputed
        with the exact greedy after the method finished: the achieved
        residual, whatever the method's own stopping rule.
    error_bound : float
        ``(residual + floor) / (1 - gamma)``: a bound on ``||values -
        vhat^pi||_inf``, since ``T^pi`` is a gamma-contraction, with ``floor =
        (n + A + 5) eps (max|c| + max|values|)`` the rounding of the float
        residual itself (``n`` the entries of a kernel row: ``S``, or the
        largest row of a sparse model plus one); :func:`error_bound`.
    kernel_violation : float
        Largest float violation of the kernel's membership in the set (sum,
        sign and radius), recomputed after the method finished.
    method : str
        ``"pi"``, ``"vi"`` or ``"lp"``.
    which : str
        ``"cost"`` or ``"constraint"``.
    seconds : float
        Wall-clock time of the computation.
    stop : str
        Why the method stopped: ``"exact"`` (``"pi"``: no kernel row
        improves by more than rounding), ``"tol"`` (``"vi"``: the sweep
        residual met ``tol``), ``"float-floor"`` (``"vi"``: the residual
        reached the rounding level of the values, or stopped decreasing,
        before meeting ``tol``; ``residual`` and ``error_bound`` say what
        was achieved), ``"solver"`` (``"lp"``: the solver's optimality).
    solver : str
        ``"lp"``: the solver that returned the values (``"Clarabel"`` or, on
        its fallback, ``"HiGHS"``); empty otherwise.
    per_kernel : ndarray, shape (K, S), or None
        :class:`ScenarioSet` only: ``v^pi_{P_k}`` for every kernel; then
        ``values`` is the row of the kernel maximising ``p0 . v_k``,
        ``kernel`` that kernel, and ``residual`` the largest linear-solve
        residual (docs/evaluation.md, "Scenario sets"). None otherwise.
    worst_index : int or None
        :class:`ScenarioSet` only: the index of that kernel (first on ties).
    policy, initial : ndarray or None
        The policy evaluated and ``p0``, for :meth:`ok`'s reached states (None in results built elsewhere:
        then every state counts).
    """

    values: np.ndarray
    value: float
    kernel: np.ndarray
    iterations: int
    residual: float
    error_bound: float
    kernel_violation: float
    method: str
    which: str
    seconds: float
    stop: str = ""
    solver: str = ""
    per_kernel: np.ndarray | None = None
    worst_index: int | None = None
    policy: np.ndarray | None = None
    initial: np.ndarray | None = None

    def ok(self, rtol: float = 1e-9, atol: float = 0.0, ktol: float | None = None) -> bool:
        """True when ``error_bound <= rtol * max|values| + atol`` and ``kernel_violation <= ktol``.

        ``max|values|`` is over the states the policy reaches from ``initial`` under ``kernel`` (a graph
        search over the nonzeros; every state when ``policy`` or ``initial`` is not recorded): an
        unreachable state with costs of ``1e20`` made the tolerance ``1e12`` and passed a value 32% off.

        The value tolerance is relative to the values' scale (``atol`` adds
        an absolute allowance, e.g. when the values cancel to nearly 0); the
        kernel tolerance is on probabilities, which have no unit. Its default
        is the accuracy of the route that built the kernel: ``1e-12`` for
        ``"pi"`` and ``"vi"`` (the exact greedy: rounding only), ``1e-9`` for
        ``"lp"`` (the solvers' feasibility tolerance is ``1e-10`` per
        constraint, and a row's norm adds ``S`` entries).
        """
        rtol = float(as_float_array(rtol, "rtol", shape=(), nonnegative=True))
        atol = float(as_float_array(atol, "atol", shape=(), nonnegative=True))
        if ktol is None:
            ktol = _LP_KTOL if self.method == "lp" else _EXACT_KTOL
        ktol = float(as_float_array(ktol, "ktol", shape=(), nonnegative=True))
        vals = self.values
        if self.policy is not None and self.initial is not None and vals.size:
            vals = vals[reached_states(self.kernel, self.policy, self.initial)]
        scale = float(np.max(np.abs(vals))) if vals.size else 0.0
        return bool(self.error_bound <= rtol * scale + atol and self.kernel_violation <= ktol)


def reached_states(K: Any, pi: np.ndarray, initial: np.ndarray) -> np.ndarray:
    """Boolean ``(S,)``: the states ``pi`` reaches from ``initial`` under ``K`` (:func:`rcmdp_lp._reach.reached_states`)."""
    from ._reach import reached_states as search

    return search(K, pi, initial)


def error_bound(residual: float, c: np.ndarray, v: np.ndarray, gamma: float, terms: int) -> float:
    """``(residual + floor) / (1 - gamma)``: a bound on ``||v - vhat^pi||_inf`` from a float residual.

    ``T^pi`` is a gamma-contraction, so ``||v - vhat|| <= ||T v - v|| / (1 - gamma)`` for the *exact*
    residual. The float one can be off by the rounding of computing it, up to ``floor = (terms + A + 5)
    eps (max|c| + max|v|)`` (a dot product of ``terms`` entries of a row summing to 1, the costs, the
    policy's sum over ``A`` actions, the subtraction; twice the first-order bound), and it can read 0
    while the values are off: at gamma = 1 - 2^-30 a residual of 0 came with an error of 37 (1.2e-7 of
    the values), which ``ok()`` passed. Adding the floor keeps the bound true.
    """
    c = np.asarray(c, dtype=np.float64)
    A = c.shape[1] if c.ndim == 2 else 1
    cmag = float(np.max(np.abs(c))) if c.size else 0.0
    vmag = float(np.max(np.abs(v))) if np.size(v) else 0.0
    return (float(residual) + residual_floor(terms, A, cmag, vmag)) / (1.0 - gamma)


def residual_floor(terms: int, A: int, cmag: float, vmag: float) -> float:
    """``(terms + A + 5) eps (cmag + vmag)``: the float rounding of one Bellman residual ``T v - v``.

    A dot product of ``terms`` entries of a row summing to 1, the costs (of size ``cmag``), the sum over ``A``
    actions and the subtraction, for values of size ``vmag``; twice the first-order bound. Shared by
    :func:`error_bound` and the deflated bounds of :func:`rcmdp_lp._reference.deflation_rounding`.
    """
    return (terms + A + 5) * np.finfo(float).eps * (cmag + vmag)


def evaluate(model: RCMDP, policy: Any, *, which: str = "cost", transitions: Any = None) -> Evaluation:
    """Value of ``policy`` under the nominal model (or a given kernel), by an exact linear solve.

    Parameters
    ----------
    model : RCMDP
    policy : array_like, shape (S, A)
        Rows on the simplex.
    which : {"cost", "constraint"}
        Which stage cost to discount.
    transitions : array_like, shape (S, A, S), or scipy.sparse, shape (S*A, S), optional
        Evaluate under this kernel instead of the nominal one.

    Returns
    -------
    Evaluation
        ``values = (I - gamma P^pi)^{-1} c^pi`` and ``value = p0 @ values``.

    References
    ----------
    docs/evaluation.md.

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import RCMDP, evaluate
    >>> m = RCMDP(transitions=np.ones((1, 1, 1)), costs=[[1.0]], constraint_costs=[0.0],
    ...           budget=0.0, gamma=0.5, initial=[1.0])
    >>> evaluate(m, [[1.0]]).value
    2.0
    """
    pi = check_policy(policy, model)
    check_choice(which, "which", WHICH)
    K = model.transitions
    if transitions is not None and is_sparse(transitions):
        K = sparse_transitions(transitions, "transitions")
        if K.shape != (model.S * model.A, model.S):
            raise ValueError(f"`transitions` must have shape ({model.S * model.A}, {model.S}) as a sparse matrix, "
                             f"got shape {K.shape}")
    elif transitions is not None:
        K = check_stochastic(as_float_array(transitions, "transitions", shape=(model.S, model.A, model.S)), "transitions")
        if model.is_sparse:
            K = sparse.csr_array(K.reshape(model.S * model.A, model.S))
    c = model.stage_costs(which)
    if sparse.issparse(K):
        sol = sparse_policy_values(K, c, pi, model.gamma)
        return Evaluation(values=sol.values, value=float(model.initial @ sol.values), which=which,
                          residual=sol.residual, method=sol.method)
    v = policy_values(K, c, pi, model.gamma)
    cpi = (pi * c).sum(axis=1)
    res = float(np.max(np.abs(cpi + model.gamma * policy_matrix(K, pi) @ v - v)))
    return Evaluation(values=v, value=float(model.initial @ v), which=which, residual=res)


def _kernel_violation(model: RCMDP, K: Any) -> float:
    amb = model.ambiguity
    if model.is_sparse:
        return _kernel_violation_csr(model, K)
    return amb.kernel_violation(K, model.transitions, model.radius)


def _kernel_violation_csr(model: RCMDP, K: Any) -> float:
    """:func:`_kernel_violation` for CSR kernels ``(S*A, S)``: sign, sums, radius and support, ``O(nnz)``."""
    amb = model.ambiguity
    P = model.transitions
    S, A = model.S, model.A
    K = sparse.csr_array(K)
    K.sum_duplicates()
    viol = max(float(np.max(-K.data)) if K.nnz else 0.0, float(np.max(np.abs(K @ np.ones(S) - 1.0))), 0.0)
    D = sparse.csr_array(K - P)
    D.sum_duplicates()
    viol = max(viol, float(np.max(amb.norm_csr(D, (S, A, S)) - model.radius.reshape(-1))))
    if amb.support_only:
        on = sparse.csr_array((np.ones(P.nnz), P.indices, P.indptr), shape=P.shape)
        off = K - K.multiply(on)
        viol = max(viol, float(abs(off).max()) if off.nnz else 0.0)
    return viol


#: Value iteration stops at the float floor: a residual within this many ulps
#: of the values' (and costs') magnitude is rounding.
_VI_FLOOR_ULPS = 16


def _robust_vi(model: RCMDP, pi: np.ndarray, c: np.ndarray, tol: float, limit: int) -> tuple[np.ndarray, np.ndarray, int, str]:
    """Robust value iteration for :func:`robust_evaluate`: ``(values, kernel, sweeps, stop)``.

    With ``delta_k = ||T v_k - v_k||_inf`` measured at sweep ``k``, the
    contraction gives a bound on the exact residual that does not depend on
    later measurements: ``B_k = min(delta_k, gamma B_{k-1})``; each measured
    ``delta`` is exact up to rounding, so the exact residual is at most
    ``B_k`` plus one rounding error. Stops when ``delta_k`` meets the
    relative target ``tol max|v| (1 - gamma) / gamma`` (``"tol"``), or when
    ``delta_k`` or ``B_k`` reaches ``max(target, 16 eps (max|v| +
    max|c^pi|))`` first (``"float-floor"``: the measured residual is
    rounding, the exact one has met the target or the float floor). The
    sweeps are therefore at most about
    ``log(delta_1 / floor) / log(1 / gamma)``, whatever ``tol``.
    """
    g = model.gamma
    eps = np.finfo(float).eps
    cscale = float(np.max(np.abs((pi * c).sum(axis=1))))
    v = policy_values(model.transitions, c, pi, g)
    rate = (1.0 - g) / g if g > 0 else np.inf
    bound = np.inf
    delta = vscale = np.inf
    sp = model.is_sparse
    K = None
    for it in range(1, limit + 1):
        if sp:  # values only; the kernel is formed once at the end
            Tv = robust_bellman_values(model, pi, c, v)
        else:
            Tv, K = robust_bellman(model, pi, c, v)
        delta = float(np.max(np.abs(Tv - v)))
        v = Tv
        vscale = float(np.max(np.abs(v)))
        target = tol * vscale * rate if g > 0 else np.inf  # gamma = 0: one sweep is exact
        if delta <= target:
            return v, (K if not sp else worst_kernel(model, v, pi=pi)), it, "tol"
        bound = min(delta, g * bound)
        if bound <= max(target, _VI_FLOOR_ULPS * eps * (vscale + cscale)):
            return v, (K if not sp else worst_kernel(model, v, pi=pi)), it, "float-floor"
    raise ConvergenceError(
        f"robust value iteration did not reach tol={tol:g} (relative to max|v| = {vscale:.6g}) in {limit} sweeps; "
        f"last residual {delta:.3g} (it contracts by gamma = {g!r} a sweep: method='pi' is exact and needs no "
        f"sweeps, or raise max_iter)"
    )


def robust_evaluate(
    model: RCMDP,
    policy: Any,
    *,
    which: str = "cost",
    method: str = "pi",
    tol: float = 1e-10,
    max_iter: int | None = None,
) -> RobustEvaluation:
    """Worst-case value of a fixed policy over the ambiguity set.

    ``vhat^pi`` is the fixed point of the robust Bellman operator
    ``(T^pi v)(s) = sum_a pi(a|s) [c(s,a) + gamma max_{p in P_sa} p.v]``.

    Parameters
    ----------
    model : RCMDP
    policy : array_like, shape (S, A)
    which : {"cost", "constraint"}
        ``"cost"`` gives ``vhat``, ``"constraint"`` gives ``uhat``.
    method : {"pi", "vi", "lp"}, default "pi"
        ``"pi"``: adversary policy iteration: solve the linear system of the
        current kernel, replace each row by a worst case against the values
        where it strictly improves, repeat; exact and finite.
        ``"vi"``: robust value iteration from the nominal values until
        ``||T v - v|| <= tol max|v| (1 - gamma) / gamma``, or until the
        residual reaches the float floor (see ``tol``).
        ``"lp"``: one cvxpy program with the inner maximisations dualised,
        solved by Clarabel (small models only: it has ``S*A*S`` variables).
        A sparse model (docs/sparse.md) supports ``"pi"`` (sparse solves:
        LU up to 1,000 states, GMRES to the float floor beyond) and ``"vi"``
        (value-only sweeps, ``O(nnz)`` each); the kernel is then CSR.
    tol : float, default 1e-10
        Tolerance of ``"vi"``, relative to the values' scale: sup-norm
        distance of the returned values to the fixed point at most
        ``tol * max|v|``, so the answer does not depend on the units of the
        costs. A tolerance below what float64 can resolve does not make the
        iteration run on: it stops at the float floor (once the measured
        residual, or its contraction bound ``min_j gamma^(k-j) delta_j``
        over the earlier sweeps, is within ``16 eps (max|v| + max|c^pi|)``),
        with ``stop="float-floor"``; ``residual`` and ``error_bound`` report
        what was achieved. (``"pi"``
        replaces a kernel row only when it gains more than
        ``256 eps max|v|``, i.e. more than rounding; it is exact.)
    max_iter : int, optional
        Iteration limit (default 1000 for ``"pi"``, 1_000_000 for ``"vi"``);
        reaching it raises :class:`ConvergenceError`.

    Returns
    -------
    RobustEvaluation

    Raises
    ------
    SolverError
        ``"lp"`` only: Clarabel returned anything but optimal.
    ConvergenceError
        The iteration limit was reached.

    References
    ----------
    docs/evaluation.md; the paper, Section 2 (robust Bellman operator).

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import RCMDP, L1Ball, robust_evaluate
    >>> P = np.array([[[1.0, 0.0]], [[0.0, 1.0]]])
    >>> m = RCMDP(transitions=P, costs=[[0.0], [1.0]], constraint_costs=[0.0, 0.0],
    ...           budget=0.0, gamma=0.5, initial=[1.0, 0.0], ambiguity=L1Ball(0.5))
    >>> r = robust_evaluate(m, [[1.0], [1.0]])
    >>> round(r.value, 12), r.kernel[0, 0].tolist()
    (0.4, [0.75, 0.25])
    """
    pi = check_policy(policy, model)
    check_choice(which, "which", WHICH)
    check_choice(method, "method", ("pi", "vi", "lp"))
    if model.is_sparse:
        model.ambiguity.check_sparse("robust_evaluate")
        if method == "lp":
            raise ValueError("robust_evaluate(method='lp') does not support sparse transitions yet; use "
                             "method='pi' or 'vi', or model.to_dense() (docs/sparse.md)")
    own = model.ambiguity.robust_evaluation(model, pi, which=which, method=method)  # non-rectangular sets
    if own is not None:
        return own
    if not model.ambiguity.has_joint_worst_case():  # s-rectangular sets: the joint per-state hooks of the protocol
        model.ambiguity.require("sa", "robust_evaluate")
    tol = float(as_float_array(tol, "tol", shape=(), positive=True))
    if max_iter is not None and (
        isinstance(max_iter, (bool, np.bool_)) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1
    ):
        raise ValueError(f"`max_iter` must be a positive integer, got {max_iter!r}")
    c = model.stage_costs(which)
    g = model.gamma
    solver = ""
    Kv_last = None
    t0 = time.perf_counter()
    if method == "pi":
        limit = 1000 if max_iter is None else int(max_iter)
        # a row is replaced only when it gains more than the rounding of K @ v, which scales with max |v|
        v, K, it, Kv_last = best_response_values(model, pi, c, None, max_iter=limit, rtol=_PI_RTOL,
                                                 floor=np.finfo(float).tiny)
        iters, stop = it, "exact"
    elif method == "vi":
        limit = 1_000_000 if max_iter is None else int(max_iter)
        v, K, iters, stop = _robust_vi(model, pi, c, tol, limit)
    elif (own := model.ambiguity.lp_robust_values(model, pi, c)) is not None:
        v, K, solver = own  # a set with its own LP (s-rectangular: the joint per-state dual)
        iters, stop = 1, "solver"
    else:
        P, psi, W = model_rows(model)
        v, solver = lp_robust_values(model.transitions, (pi * c).sum(axis=1), pi, g, model.ambiguity, psi.reshape(model.S, model.A), W)
        K = lp_worst_rows(P, v, psi, model.ambiguity, W).reshape(model.S, model.A, model.S)
        iters, stop = 1, "solver"
    seconds = time.perf_counter() - t0
    if method == "pi" and Kv_last is not None:
        # the final check of adversary policy iteration computed the exact greedy against v: T^pi v itself
        Tv = (pi * (c + g * Kv_last)).sum(axis=1)
    else:
        Tv = robust_bellman_values(model, pi, c, v)
    residual = float(np.max(np.abs(Tv - v)))
    terms = int(np.max(np.diff(model.rows_csr().indptr))) + 1 if model.is_sparse else model.S
    return RobustEvaluation(
        values=v,
        value=float(model.initial @ v),
        kernel=K,
        iterations=int(iters),
        residual=residual,
        error_bound=error_bound(residual, c, v, g, terms),
        kernel_violation=_kernel_violation(model, K),
        method=method,
        which=which,
        seconds=seconds,
        stop=stop,
        solver=solver,
        policy=pi,
        initial=np.asarray(model.initial),
    )
