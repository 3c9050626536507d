"""Ambiguity sets from data: the Hoeffding radius and the empirical model (docs/sets.md)."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from ._model import RCMDP
from ._sets import L1Ball
from ._validation import as_float_array

__all__ = ["hoeffding_radius", "estimate", "UnvisitedPairWarning", "SPARSE_MIN_STATES", "SPARSE_MAX_DENSITY"]

#: :func:`estimate` makes the nominal sparse (``sparse=None``) when ``S`` is at least this ...
SPARSE_MIN_STATES = 200
#: ... and at most this fraction of the nominal's ``S*A*S`` entries is nonzero (docs/sparse.md).
SPARSE_MAX_DENSITY = 0.1


class UnvisitedPairWarning(UserWarning):
    """Some (s, a) pairs have no samples; they get a uniform nominal and radius 2."""


def hoeffding_radius(n: Any, S: int, A: int, delta: float) -> np.ndarray:
    """The paper's Hoeffding L1 radius ``psi = sqrt(2/n * log(S*A*2^S/delta))``.

    Parameters
    ----------
    n : array_like of int
        Sample counts ``n_sa`` (any shape; elementwise).
    S, A : int
        Numbers of states and actions.
    delta : float
        The paper's confidence parameter in ``(0, 1]`` (its experiments use
        0.9; the usual Hoeffding reading would take the failure probability,
        0.1 for 90 percent: the caller chooses, docs/sets.md).

    Returns
    -------
    ndarray
        Radii of ``n``'s shape, float64. ``n = 0`` gives 2, the whole simplex.
        Values above 2 are returned as computed (they are equivalent to 2).

    Notes
    -----
    The logarithm is computed as ``log S + log A + S log 2 - log delta`` so
    that ``2^S`` never overflows (S = 2000 works).

    References
    ----------
    The paper, Section 2; docs/sets.md.

    Examples
    --------
    >>> from rcmdp_lp import hoeffding_radius
    >>> float(hoeffding_radius(100, 2, 1, 0.9).round(6))
    0.209036
    """
    n = as_float_array(n, "n", nonnegative=True)
    for name, val in (("S", S), ("A", A)):
        _check_count(val, name)
    try:
        delta = float(delta)
    except (TypeError, ValueError):
        raise ValueError(f"`delta` must be a number in (0, 1], got {delta!r}") from None
    if not (0.0 < delta <= 1.0):
        raise ValueError(f"`delta` must be in (0, 1], got {delta!r}")
    log_term = np.log(S) + np.log(A) + S * np.log(2.0) - np.log(delta)
    with np.errstate(divide="ignore"):
        psi = np.sqrt(2.0 / n * log_term)
    return np.where(n > 0, psi, 2.0)


def _check_count(val: Any, name: str) -> int:
    if isinstance(val, (bool, np.bool_)) or not isinstance(val, (int, np.integer)) or val < 1:
        raise ValueError(f"`{name}` must be a positive integer, got {val!r}")
    return int(val)


def _first_bad(mask: np.ndarray) -> str:
    return ", ".join(str(int(i)) for i in np.argwhere(mask)[0])


def _ndim(data: Any) -> int:
    """``np.ndim(data)``, or -1 when ``data`` is not an array (:func:`_counts_from` then names the problem)."""
    try:
        return int(np.asarray(data, dtype=np.float64).ndim)
    except (TypeError, ValueError):
        return -1


def _counts_from(data: Any, S: int | None, A: int | None, as_csr: bool = False, name: str = "data") -> Any:
    try:
        arr = np.asarray(data, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"`{name}` must be an (S, A, S) count array or a sequence of (s, a, s') triples: {exc}"
        ) from None
    if arr.ndim == 3:
        counts = as_float_array(arr, name, nonnegative=True)
        if counts.shape[0] != counts.shape[2]:
            raise ValueError(f"`{name}` as counts must have shape (S, A, S), got shape {counts.shape}")
        for dim, val, got in (("S", S, counts.shape[0]), ("A", A, counts.shape[1])):
            if val is not None and int(val) != got:  # a contradictory S or A is not silently ignored
                raise ValueError(f"`{dim}` is {int(val)}, but `{name}` as counts has shape {counts.shape} "
                                 f"({dim} = {got})")
        frac = counts != np.round(counts)
        if np.any(frac):
            i = _first_bad(frac)
            raise ValueError(f"`{name}[{i}]` is {float(counts[tuple(np.argwhere(frac)[0])])!r}, expected a whole-number count")
        return counts
    if arr.ndim == 2 and arr.shape[1] == 3 or (arr.ndim == 1 and arr.size == 0):
        if S is None or A is None:
            raise ValueError(f"`S` and `A` are required when `{name}` is a sequence of (s, a, s') transitions")
        S, A = _check_count(S, "S"), _check_count(A, "A")
        tr = np.asarray(arr, dtype=np.float64).reshape(-1, 3)
        bad = ~np.isfinite(tr) | (tr != np.round(tr)) | (tr < 0)
        if np.any(bad):
            i, j = (int(x) for x in np.argwhere(bad)[0])
            raise ValueError(f"`{name}[{i}, {j}]` is {float(tr[i, j])!r}, expected a non-negative integer index")
        tr = tr.astype(np.intp)
        for j, (col, lim) in enumerate((("s", S), ("a", A), ("s'", S))):
            if tr.size and tr[:, j].max() >= lim:
                i = int(np.argmax(tr[:, j]))
                raise ValueError(f"`{name}[{i}]` has {col} = {tr[i, j]}, expected < {lim}")
        if as_csr:  # never the dense (S, A, S) array: duplicates are summed by the conversion
            from scipy import sparse

            C = sparse.csr_array((np.ones(tr.shape[0]), (tr[:, 0] * A + tr[:, 1], tr[:, 2])), shape=(S * A, S))
            C.sum_duplicates()
            return C
        counts = np.zeros((S, A, S))
        np.add.at(counts, (tr[:, 0], tr[:, 1], tr[:, 2]), 1.0)
        return counts
    raise ValueError(
        f"`{name}` must be an (S, A, S) count array or a sequence of (s, a, s') triples, got shape {arr.shape}"
    )


def estimate(
    data: Any,
    *,
    costs: Any,
    constraint_costs: Any,
    budget: float,
    gamma: float,
    initial: Any,
    delta: float = 0.9,
    S: int | None = None,
    A: int | None = None,
    support_only: bool = False,
    sparse: bool | None = None,
) -> RCMDP:
    """The empirical nominal model and its Hoeffding :class:`L1Ball`.

    Parameters
    ----------
    data : array_like
        Either counts ``n[s, a, s']`` of shape ``(S, A, S)``, or a sequence of
        ``(s, a, s')`` integer triples (then ``S`` and ``A`` are required).
    costs, constraint_costs, budget, gamma, initial
        As in :class:`RCMDP`.
    delta : float, default 0.9
        The paper's confidence parameter in :func:`hoeffding_radius`.
    S, A : int, optional
        Numbers of states and actions (for transition triples).
    support_only : bool, default False
        Passed to the :class:`L1Ball`.
    sparse : bool or None, default None
        The nominal's representation (docs/sparse.md): ``True`` sparse CSR
        rows, ``False`` a dense ``(S, A, S)`` array, ``None`` sparse when
        ``S >= 200`` (:data:`SPARSE_MIN_STATES`) and at most 10 percent
        (:data:`SPARSE_MAX_DENSITY`) of the nominal's ``S*A*S`` entries are
        nonzero (each unvisited pair counts ``S``), dense otherwise. With
        ``(s, a, s')`` triples and a sparse result, no dense ``(S, A, S)``
        array is ever formed.

    Returns
    -------
    RCMDP
        ``transitions = n[s, a, :] / n_sa`` and
        ``ambiguity = L1Ball(hoeffding_radius(n_sa, S, A, delta))``.

    Notes
    -----
    A pair never visited (``n_sa = 0``) gets the uniform distribution as
    nominal and radius 2, so its ambiguity set is the whole simplex: nothing
    is known about it. An :class:`UnvisitedPairWarning` names how many pairs
    were treated so, and the first one.

    References
    ----------
    The paper, Section 2; docs/sets.md.

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import estimate
    >>> counts = np.array([[[8, 2]], [[5, 5]]])
    >>> m = estimate(counts, costs=[[1.0], [0.0]], constraint_costs=[0.0, 1.0],
    ...              budget=3.0, gamma=0.9, initial=[1.0, 0.0])
    >>> m.transitions[0, 0].tolist()
    [0.8, 0.2]
    """
    for name, val in (("S", S), ("A", A)):
        if val is not None:
            _check_count(val, name)
    if sparse is not None and not isinstance(sparse, (bool, np.bool_)):
        raise ValueError(f"`sparse` must be True, False or None, got {sparse!r}")
    triples = S is not None and A is not None and _ndim(data) in (1, 2)
    if triples and sparse is not False:
        C = _counts_from(data, S, A, as_csr=True)
        n = (C @ np.ones(S)).reshape(S, A)
        nnz = C.nnz + int((n == 0).sum()) * S
        if sparse or (S >= SPARSE_MIN_STATES and nnz <= SPARSE_MAX_DENSITY * S * A * S):
            return _estimate_csr(C, n, costs=costs, constraint_costs=constraint_costs, budget=budget, gamma=gamma,
                                 initial=initial, delta=delta, support_only=support_only)
    counts = _counts_from(data, S, A)
    S_, A_ = counts.shape[0], counts.shape[1]
    if sparse or (sparse is None and S_ >= SPARSE_MIN_STATES):
        from scipy import sparse as sp

        C = sp.csr_array(counts.reshape(S_ * A_, S_))
        n = counts.sum(axis=2)
        nnz = C.nnz + int((n == 0).sum()) * S_
        if sparse or nnz <= SPARSE_MAX_DENSITY * S_ * A_ * S_:
            return _estimate_csr(C, n, costs=costs, constraint_costs=constraint_costs, budget=budget, gamma=gamma,
                                 initial=initial, delta=delta, support_only=support_only)
    n = counts.sum(axis=2)
    unvisited = n == 0
    with np.errstate(invalid="ignore", divide="ignore"):
        P = np.where(unvisited[:, :, None], 1.0 / S_, counts / np.where(unvisited, 1.0, n)[:, :, None])
    if unvisited.any():
        s0, a0 = (int(i) for i in np.argwhere(unvisited)[0])
        warnings.warn(
            f"{int(unvisited.sum())} of {S_ * A_} (s, a) pairs have no samples (first: ({s0}, {a0})); "
            "they get a uniform nominal and radius 2 (the whole simplex)",
            UnvisitedPairWarning,
            stacklevel=2,
        )
    psi = hoeffding_radius(n, S_, A_, delta)
    return RCMDP(
        transitions=P,
        costs=costs,
        constraint_costs=constraint_costs,
        budget=budget,
        gamma=gamma,
        initial=initial,
        ambiguity=L1Ball(psi, support_only=support_only),
    )


#: Most entries of the uniform rows that a sparse :func:`estimate` gives unvisited pairs (2**27: 1.5 GiB as CSR).
MAX_UNIFORM_ENTRIES = 1 << 27


def _estimate_csr(C: Any, n: np.ndarray, *, costs: Any, constraint_costs: Any, budget: float, gamma: float,
                  initial: Any, delta: float, support_only: bool) -> RCMDP:
    """:func:`estimate` with a sparse nominal from CSR counts ``C`` ``(S*A, S)`` and ``n`` ``(S, A)``."""
    from scipy import sparse as sp

    S = C.shape[1]
    A = C.shape[0] // S
    unvisited = n == 0
    scale = np.where(unvisited, 1.0, n).reshape(-1)
    P = sp.csr_array((C.data / np.repeat(scale, np.diff(C.indptr)), C.indices, C.indptr), shape=C.shape)
    if unvisited.any():
        s0, a0 = (int(i) for i in np.argwhere(unvisited)[0])
        dense = int(unvisited.sum()) * S  # a uniform row is dense: refuse before building a matrix beyond memory
        if dense > MAX_UNIFORM_ENTRIES:
            raise ValueError(f"`data` leaves {int(unvisited.sum()):,} of {S * A:,} (s, a) pairs without samples "
                             f"(first: ({s0}, {a0})); their uniform rows would hold {dense:,} entries, more than "
                             f"{MAX_UNIFORM_ENTRIES:,}: give samples for every pair, or build the model with "
                             "RCMDP(transitions=...) and the rows you mean")
        warnings.warn(
            f"{int(unvisited.sum())} of {S * A} (s, a) pairs have no samples (first: ({s0}, {a0})); "
            "they get a uniform nominal and radius 2 (the whole simplex)",
            UnvisitedPairWarning,
            stacklevel=3,
        )
        rows = np.flatnonzero(unvisited.reshape(-1))
        U = sp.csr_array((np.full(rows.size * S, 1.0 / S), (np.repeat(rows, S), np.tile(np.arange(S), rows.size))),
                         shape=C.shape)
        P = sp.csr_array(P + U)
    psi = hoeffding_radius(n, S, A, delta)
    return RCMDP(transitions=P, costs=costs, constraint_costs=constraint_costs, budget=budget, gamma=gamma,
                 initial=initial, ambiguity=L1Ball(psi, support_only=support_only))
