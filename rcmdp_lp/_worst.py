"""Front door for worst-case rows: :func:`worst_case` (docs/sets.md)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ._lp import lp_worst_rows
from .sets import AmbiguitySet
from .sets.base import check_ambiguity
from ._validation import (
    as_float_array, check_choice, check_stochastic, check_stochastic_stats, is_sparse, normalize_rows,
    sparse_transitions,
)

__all__ = ["worst_case", "worst_case_values", "worst_rows", "METHODS"]

#: ``"fast"``: compiled greedy; ``"numpy"``: the same greedy in numpy (a second,
#: independent implementation kept for cross-checks); ``"lp"``: cvxpy/Clarabel.
METHODS = ("fast", "numpy", "lp")


def worst_rows(
    P: np.ndarray, v: np.ndarray, amb: AmbiguitySet, psi: np.ndarray, W: np.ndarray | None, method: str = "fast"
) -> tuple[np.ndarray, np.ndarray]:
    """Unvalidated core: ``(p, p @ v)`` for rows ``P`` ``(R, S)``, radii ``psi`` ``(R,)``, row data ``W``.

    ``W`` is what ``amb.row_weights`` returns (``(R, S)`` weights or None).
    ``"fast"`` and ``"numpy"`` are the set's own two implementations
    (:meth:`AmbiguitySet.worst_rows`), ``"lp"`` the cvxpy reference.
    """
    R, S = P.shape
    if R == 0:
        return P.copy(), np.zeros(0)
    if S == 1:
        return np.ones_like(P), np.full(R, float(v[0]))
    if method == "lp":
        p = lp_worst_rows(P, v, psi, amb, W)
        return p, p @ v
    return amb.worst_rows(P, v, psi, W, method)


def worst_case(
    nominal: Any, values: Any, ambiguity: AmbiguitySet, *, method: str = "fast", policy: Any = None
) -> tuple[np.ndarray, np.ndarray]:
    """The maximising distribution in the ambiguity set, row by row (or state by state).

    Solves ``max { p . values : p in P(nominal_row) }`` for every row. For an
    s-rectangular set (:class:`SRectL1Ball`, ``rectangularity == "s"``) the
    adversary's budget is shared by the actions of a state, so the worst case
    depends on the policy: pass ``policy`` (S, A) and ``nominal`` (S, A, S);
    the answer maximises ``sum_a policy(a|s) p[s, a] . values`` jointly at
    every state (docs/sets.md, "s-rectangular L1").

    Parameters
    ----------
    nominal : array_like, shape (..., S), or scipy.sparse matrix, shape (R, S)
        Nominal rows ``pbar``, each on the simplex (within 1e-9; a row off by
        more than rounding is divided by its sum first). Sparse rows
        (docs/sparse.md) give a sparse ``p`` (a canonical
        ``scipy.sparse.csr_array``); ``method`` must then be ``"fast"``, and
        the set must support sparse rows (L1, L-infinity, weighted L1 with
        ``support_only``).
    values : array_like, shape (S,)
        The value vector ``v`` shared by all rows.
    ambiguity : AmbiguitySet
        An s,a-rectangular set (``rectangularity == "sa"``: L1Ball, LInfBall,
        WeightedL1Ball or any registered set of docs/sets.md). Its radius
        broadcasts against ``nominal.shape[:-1]``; the weights of a
        :class:`WeightedL1Ball` against ``nominal.shape``.
    policy : array_like, shape (S, A), optional
        Required by s-rectangular sets (rows on the simplex within 1e-9);
        s,a-rectangular sets do not depend on it and ignore it (its shape is
        still checked against ``nominal``).
    method : {"fast", "numpy", "lp"}, default "fast"
        ``"fast"``: exact algorithms, compiled, rows in parallel: the greedy
        of docs/sets.md for L1 and L-infinity (one fused pass per row
        over one shared sort of ``values``); for the weighted L1 ball, the
        1-D dual in ``lam`` with ``alpha`` eliminated, its kink bracketed
        between adjacent floats and the primal recovered by mixing the two
        Lagrangian maximisers (see ``rcmdp_lp._kernels.weighted_l1_rows``).
        ``"numpy"``: a second implementation, used for cross-checks: the
        same greedy written in numpy, and for the weighted ball one batched
        HiGHS dual-simplex LP (values shifted and scaled to ``[-1, 1]``
        first; the interior point with crossover if the simplex fails).
        ``"lp"``: the same problem in cvxpy, all rows in one problem, solved
        by Clarabel (the reference; interior point, accurate to about 1e-9)
        and, if Clarabel does not reach "optimal", by HiGHS. Neither
        reference route calls a solver for rows of radius 0 (the answer is
        the nominal row) or for a constant ``values``.

    Returns
    -------
    p : ndarray, shape (..., S)
        A maximising distribution for each row. Ties are broken by a stable
        sort of ``values``; the value does not depend on the choice.
    value : ndarray, shape (...)
        ``p @ values`` (s-rectangular: per row; the state's joint objective is
        ``(policy * value).sum(axis=1)``).

    Raises
    ------
    SolverError
        ``"lp"`` or weighted ``"numpy"`` only: every solver of the chain
        failed (not observed on valid input in 2,000 random batches each).

    References
    ----------
    docs/sets.md; the paper, Section 2 (the L1 set).

    Examples
    --------
    The published minimisation example of docs/sets.md, negated:

    >>> import numpy as np
    >>> from rcmdp_lp import worst_case, L1Ball
    >>> pbar = np.array([0.4, 0.3, 0.1, 0.2]); z = np.array([1.0, 2.0, 5.0, 4.0])
    >>> [round(-float(worst_case(pbar, -z, L1Ball(r))[1]), 12) for r in (0, 1, 2)]
    [2.3, 1.1, 1.0]
    """
    check_choice(method, "method", METHODS)
    if check_ambiguity(ambiguity).rectangularity == "s" and ambiguity.has_joint_worst_case():
        return _worst_case_joint(nominal, values, ambiguity, method, policy)
    if is_sparse(nominal):
        return _worst_case_csr(nominal, values, ambiguity, method)
    P = as_float_array(nominal, "nominal", finite=False)
    if P.ndim < 1:
        raise ValueError("`nominal` must have shape (..., S), got a scalar")
    if P.shape[-1] == 0:
        raise ValueError("`nominal` has an empty last axis, expected at least one entry")
    S = P.shape[-1]
    v = as_float_array(values, "values", shape=(S,))
    check_ambiguity(ambiguity).require("sa", "worst_case")
    batch = P.shape[:-1]
    if policy is not None:
        pi = as_float_array(policy, "policy")
        if pi.shape != batch:
            raise ValueError(f"`policy` must have the shape of the nominal's rows {batch}, got shape {pi.shape}")
        check_stochastic(pi, "policy")
    psi = np.ascontiguousarray(ambiguity.radius_for(batch), dtype=np.float64).reshape(-1)
    W = ambiguity.row_weights(P.shape)
    Pr = np.ascontiguousarray(P.reshape(-1, S))
    fused = ambiguity.worst_rows_checked(Pr, v, psi, W) if method == "fast" and S > 1 else None
    if fused is not None:
        # a set with a fused kernel (the L1 ball): the input check (row sums
        # and minima) ran in the same pass over the data as the greedy
        p, val, sums, mins = fused
        check_stochastic_stats(P, "nominal", sums, mins)
        if np.any(np.abs(sums - 1.0) > 8.0 * np.finfo(float).eps * S):
            p, val = worst_rows(normalize_rows(Pr), v, ambiguity, psi, W, method)
        return p.reshape(P.shape), val.reshape(batch)
    check_stochastic(P, "nominal")
    Pr = normalize_rows(Pr)
    p, val = worst_rows(Pr, v, ambiguity, psi, W, method)
    return p.reshape(P.shape), val.reshape(batch)


def worst_case_values(
    nominal: Any, values: Any, ambiguity: AmbiguitySet, *, method: str = "fast", policy: Any = None
) -> np.ndarray:
    """The worst-case values ``max { p . values : p in P(nominal_row) }`` row by row, without the rows.

    The same numbers as ``worst_case(nominal, values, ambiguity)[1]`` (to
    rounding: the same greedy, the sums in the same order where the kernel
    walks from the lowest values), with the same validation, but the
    maximising rows ``p`` are not formed. This is what a robust Bellman
    operator needs, ``(T v)(s) = min_a c(s, a) + gamma worst_case_values(P, v, amb)[s, a]``:
    on the L1 ball each row is read once and nothing of the rows' size is
    written (dense rows: one fused pass with the input check; sparse rows:
    the check of the canonical CSR rows runs in the same pass as the value).
    Other sets, ``method="numpy"``/``"lp"`` and s-rectangular sets return
    :func:`worst_case`'s values.

    Parameters
    ----------
    nominal, values, ambiguity, method, policy
        As for :func:`worst_case`.

    Returns
    -------
    value : ndarray, shape (...)
        One value per row (``nominal.shape[:-1]``; ``(R,)`` for sparse rows ``(R, S)``).

    References
    ----------
    docs/sets.md; docs/evaluation.md (the robust Bellman operator).

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import worst_case_values, L1Ball
    >>> pbar = np.array([[0.4, 0.3, 0.1, 0.2]]); z = np.array([1.0, 2.0, 5.0, 4.0])
    >>> [round(-float(worst_case_values(pbar, -z, L1Ball(r))[0]), 12) for r in (0, 1, 2)]
    [2.3, 1.1, 1.0]
    """
    check_choice(method, "method", METHODS)
    amb = check_ambiguity(ambiguity)
    if method != "fast" or (amb.rectangularity == "s" and amb.has_joint_worst_case()):
        return worst_case(nominal, values, ambiguity, method=method, policy=policy)[1]
    if is_sparse(nominal):
        amb.require("sa", "worst_case_values")
        amb.check_sparse("worst_case_values")
        if len(nominal.shape) != 2 or nominal.shape[1] == 0:
            raise ValueError(f"`nominal` as a sparse matrix must have shape (R, S) with S >= 1, got shape {nominal.shape}")
        R, S = (int(n) for n in nominal.shape)
        if R == 0:
            raise ValueError("`nominal` has no rows, expected at least one")
        from ._validation import tol_sum

        v = as_float_array(values, "values", shape=(S,))
        psi = np.ascontiguousarray(amb.radius_for((R,)), dtype=np.float64).reshape(-1)
        val = amb.worst_values_csr_checked(nominal, v, psi, S, tol_sum(S))  # None: not such rows, or no such kernel
        if val is not None:
            return val
        P = sparse_transitions(nominal, "nominal", rows=True)
        return np.asarray(amb.worst_values_csr(P, v, psi, amb.csr_weights(P, (R, S))))
    P = as_float_array(nominal, "nominal", finite=False)
    if P.ndim < 1 or P.shape[-1] == 0 or policy is not None:
        return worst_case(nominal, values, ambiguity, method=method, policy=policy)[1]
    S = P.shape[-1]
    v = as_float_array(values, "values", shape=(S,))
    amb.require("sa", "worst_case_values")
    batch = P.shape[:-1]
    psi = np.ascontiguousarray(amb.radius_for(batch), dtype=np.float64).reshape(-1)
    W = amb.row_weights(P.shape)
    Pr = np.ascontiguousarray(P.reshape(-1, S))
    fused = amb.worst_values_checked(Pr, v, psi, W) if S > 1 else None
    if fused is None:
        return worst_case(nominal, values, ambiguity, method=method)[1]
    val, sums, mins = fused
    check_stochastic_stats(P, "nominal", sums, mins)
    if np.any(np.abs(sums - 1.0) > 8.0 * np.finfo(float).eps * S):
        _, val = worst_rows(normalize_rows(Pr), v, amb, psi, W, method)
    return val.reshape(batch)


def _worst_case_joint(nominal: Any, values: Any, ambiguity: AmbiguitySet, method: str, policy: Any
                      ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`worst_case` for an s-rectangular set: the joint per-state choice against ``policy``."""
    if is_sparse(nominal):
        raise ValueError(f"`nominal` must be dense (S, A, S) for an s-rectangular set ({ambiguity.describe()}); "
                         "sparse rows are not supported by it yet")
    P = as_float_array(nominal, "nominal")
    if P.ndim != 3 or P.shape[0] == 0 or P.shape[1] == 0 or P.shape[2] != P.shape[0]:
        raise ValueError(f"`nominal` must have shape (S, A, S) for an s-rectangular set, got shape {P.shape}")
    S, A = P.shape[:2]
    if policy is None:
        raise ValueError("`policy` (S, A) is required: the worst case of an s-rectangular set shares the state's "
                         "budget among its actions, so it depends on the policy (docs/sets.md)")
    pi = as_float_array(policy, "policy", shape=(S, A))
    pi = normalize_rows(check_stochastic(pi, "policy"))
    v = as_float_array(values, "values", shape=(S,))
    P = normalize_rows(check_stochastic(P, "nominal"))
    ambiguity.validate(S, A)
    return ambiguity.joint_worst_case(P, v, pi, method)


def _worst_case_csr(nominal: Any, values: Any, ambiguity: AmbiguitySet, method: str) -> tuple[Any, np.ndarray]:
    """:func:`worst_case` on sparse rows ``(R, S)``: ``(p csr_array (R, S), values (R,))``."""
    check_ambiguity(ambiguity).require("sa", "worst_case")
    ambiguity.check_sparse("worst_case")
    if method != "fast":
        raise ValueError(f"`method` must be 'fast' for sparse `nominal` rows (docs/sparse.md), got {method!r}")
    if len(nominal.shape) != 2 or nominal.shape[1] == 0:
        raise ValueError(f"`nominal` as a sparse matrix must have shape (R, S) with S >= 1, got shape {nominal.shape}")
    R, S = (int(n) for n in nominal.shape)
    if R == 0:
        raise ValueError("`nominal` has no rows, expected at least one")
    # the model's validation: canonical CSR, finite, >= 0, rows sum to 1 (normalised past rounding)
    from .sets._sparse_kernels import csr_rows_ok
    from ._validation import tol_sum

    # canonical, valid rows are used as they are (one compiled pass); others get the model's validation
    P = nominal if csr_rows_ok(nominal, S, tol_sum(S)) else sparse_transitions(nominal, "nominal", rows=True)
    v = as_float_array(values, "values", shape=(S,))
    psi = np.ascontiguousarray(ambiguity.radius_for((R,)), dtype=np.float64).reshape(-1)
    return ambiguity.worst_rows_csr(P, v, psi, ambiguity.csr_weights(P, (R, S)))
