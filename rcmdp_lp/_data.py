"""Ambiguity sets from data: the Hoeffding radius and the empirical model (docs/sets.md)."""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np

from ._model import RCMDP
from ._sets import L1Ball
from ._validation import _fmt_index, as_float_array

__all__ = ["hoeffding_radius", "estimate", "UnvisitedPairWarning", "SupportOnlyWarning", "SPARSE_MIN_STATES",
           "SPARSE_MAX_DENSITY", "MAX_DIM", "MAX_DENSE_ENTRIES"]

#: :func:`estimate` makes the nominal sparse (``sparse=None``) when ``S`` is at least this ...
SPARSE_MIN_STATES = 200
#: ... and at most this fraction of the nominal's ``S*A*S`` entries is nonzero (docs/sparse.md).
SPARSE_MAX_DENSITY = 0.1
#: Most entries of the uniform rows that a sparse :func:`estimate` gives unvisited pairs (2**27: 1.5 GiB as CSR).
MAX_UNIFORM_ENTRIES = 1 << 27
#: Largest ``S`` or ``A`` of :func:`estimate` and :func:`hoeffding_radius` (as for model files, ``rcmdp_lp._io``).
MAX_DIM = 10**7
#: Most entries of a dense ``(S, A, S)`` array built from user input (counts, nominal, a Gymnasium table,
#: a domain's transitions): 2**25 = 33,554,432 float64 entries, 256 MiB per array. Checked before allocating.
MAX_DENSE_ENTRIES = 1 << 25


class UnvisitedPairWarning(UserWarning):
    """Some (s, a) pairs have no samples; they get a uniform nominal and radius 2."""


class SupportOnlyWarning(UserWarning):
    """``support_only=True`` with a radius from data: the set need not contain the true model (docs/sets.md)."""


def warn_support_only(who: str, stacklevel: int = 3) -> None:
    """Warn that a data-driven ``support_only`` set loses the Hoeffding radius's coverage (docs/sets.md)."""
    warnings.warn(
        f"{who}(support_only=True) keeps each row on the next states seen in the data, so the set contains the "
        "true model with the Hoeffding radius's probability 1 - delta only if every next state the true model "
        "reaches was seen (one reached with probability q goes unseen in n samples with probability (1 - q)^n); "
        "a certificate then proves nothing about the true model beyond that assumption (docs/sets.md)",
        SupportOnlyWarning,
        stacklevel=stacklevel,
    )


def hoeffding_radius(n: Any, S: int, A: int, delta: float) -> np.ndarray:
    """The paper's Hoeffding L1 radius ``psi = sqrt(2/n * log(S*A*2^S/delta))``.

    Parameters
    ----------
    n : array_like of int
        Sample counts ``n_sa`` (any shape; elementwise).
    S, A : int
        Numbers of states and actions, each from 1 to :data:`MAX_DIM` (10**7).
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
    frac = n != np.floor(n)
    if frac.any():  # counts, as estimate requires (100.5 samples is a mistake, not a radius)
        idx = np.unravel_index(int(np.argmax(frac)), n.shape)
        where = f"[{_fmt_index(idx)}]" if n.ndim else ""
        raise ValueError(f"`n{where}` is {float(n[idx])!r}, expected a whole number of samples")
    S, A = _check_count(S, "S"), _check_count(A, "A")
    delta = _check_delta(delta)
    log_term = math.log(S) + math.log(A) + S * math.log(2.0) - math.log(delta)
    with np.errstate(divide="ignore"):
        psi = np.sqrt(2.0 / n * log_term)
    return np.where(n > 0, psi, 2.0)


def _check_count(val: Any, name: str) -> int:
    """``S`` or ``A``: an integer from 1 to :data:`MAX_DIM` (never a bool)."""
    if isinstance(val, (bool, np.bool_)) or not isinstance(val, (int, np.integer)) or val < 1:
        raise ValueError(f"`{name}` must be a positive integer, got {val!r:.60}")
    if val > MAX_DIM:
        shown = f"an integer of {len(str(int(val)))} digits" if val > 10**15 else f"{int(val):,}"
        raise ValueError(f"`{name}` must be an integer from 1 to {MAX_DIM:,} (rcmdp_lp._data.MAX_DIM), got {shown}")
    return int(val)


def _check_delta(delta: Any) -> float:
    """The confidence parameter: a real number in ``(0, 1]``."""
    if isinstance(delta, (bool, np.bool_, str, bytes, complex)) or (
            isinstance(delta, np.ndarray) and delta.ndim != 0):
        raise ValueError(f"`delta` must be a number in (0, 1], got {delta!r:.60}")
    try:
        d = float(delta)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"`delta` must be a number in (0, 1], got {delta!r:.60}") from None
    if not (0.0 < d <= 1.0):
        raise ValueError(f"`delta` must be in (0, 1], got {delta!r:.60}")
    return d


def _dense_error(name: str, S: int, A: int, what: str) -> str | None:
    """Why a dense ``(S, A, S)`` array for ``what`` is refused (more than :data:`MAX_DENSE_ENTRIES`), or None."""
    entries = S * A * S
    if entries <= MAX_DENSE_ENTRIES:
        return None
    return (f"{what}: a dense (S, A, S) array with S = {S:,}, A = {A:,} would hold {entries:,} float64 entries "
            f"({entries * 8 / 2**30:,.1f} GiB), more than the limit of {MAX_DENSE_ENTRIES:,} "
            f"(rcmdp_lp._data.MAX_DENSE_ENTRIES, 256 MiB)")


def _first_bad(mask: np.ndarray) -> str:
    return ", ".join(str(int(i)) for i in np.argwhere(mask)[0])


def _ndim(data: Any) -> int:
    """``np.ndim(data)``, or -1 when ``data`` is not an array (:func:`_counts_from` then names the problem)."""
    try:
        return int(as_float_array(data, "data", finite=False).ndim)
    except ValueError:
        return -1


def _counts_from(data: Any, S: int | None, A: int | None, as_csr: bool = False, name: str = "data") -> Any:
    try:  # refuses complex (numpy would drop the imaginary part), text, objects and ragged lists
        arr = as_float_array(data, name, finite=False)
    except ValueError as exc:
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
        for j, (col, lim) in enumerate((("s", S), ("a", A), ("s'", S))):
            if tr.size and tr[:, j].max() >= lim:  # on the floats: 1e20 must not wrap in the integer cast
                i = int(np.argmax(tr[:, j]))
                raise ValueError(f"`{name}[{i}]` has {col} = {float(tr[i, j]):.17g}, expected < {lim}")
        tr = tr.astype(np.intp)
        if as_csr:  # never the dense (S, A, S) array: duplicates are summed by the conversion
            least = S * A - tr.shape[0]  # pairs without samples, at least (each triple visits one pair)
            if least * S > MAX_UNIFORM_ENTRIES:  # refused before any array of S*A or S entries is allocated
                raise ValueError(f"`{name}` has {tr.shape[0]:,} (s, a, s') triples for {S * A:,} (s, a) pairs: "
                                 f"at least {least:,} pairs have no samples, and their uniform rows would hold "
                                 f"{least * S:,} entries (or more), more than {MAX_UNIFORM_ENTRIES:,} "
                                 "(rcmdp_lp._data.MAX_UNIFORM_ENTRIES): give samples for every pair, or build the "
                                 "model with RCMDP(transitions=...) and the rows you mean")
            from scipy import sparse

            C = sparse.csr_array((np.ones(tr.shape[0]), (tr[:, 0] * A + tr[:, 1], tr[:, 2])), shape=(S * A, S))
            C.sum_duplicates()
            return C
        err = _dense_error(name, S, A, f"`{name}` as (s, a, s') triples")
        if err:
            raise ValueError(err)
        counts = np.zeros((S, A, S))
        np.add.at(counts, (tr[:, 0], tr[:, 1], tr[:, 2]), 1.0)
        return counts
    raise ValueError(
        f"`{name}` must be an (S, A, S) count array or a sequence of (s, a, s') triples, got shape {arr.shape}"
    )


def _refuse_dense(S: int, A: int) -> None:
    """``sparse=False``: refuse a dense nominal beyond :data:`MAX_DENSE_ENTRIES`, before allocating it."""
    err = _dense_error("data", S, A, "`data` with sparse=False")
    if err:
        raise ValueError(err + "; use sparse=None or True")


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
        Either counts ``n[s, a, s']`` of shape ``(S, A, S)`` (real, finite,
        whole numbers >= 0; complex or text entries are refused), or a
        sequence of ``(s, a, s')`` integer triples (then ``S`` and ``A`` are
        required).
    costs, constraint_costs, budget, gamma, initial
        As in :class:`RCMDP`.
    delta : float, default 0.9
        The paper's confidence parameter in :func:`hoeffding_radius`.
    S, A : int, optional
        Numbers of states and actions (for transition triples), each from 1
        to :data:`MAX_DIM` (10**7).
    support_only : bool, default False
        Passed to the :class:`L1Ball`. True keeps the adversary on the next
        states seen in the data, which voids the radius's coverage unless
        every next state of the true model was seen: a
        :class:`SupportOnlyWarning` says so (docs/sets.md, "What the radius
        guarantees").
    sparse : bool or None, default None
        The nominal's representation (docs/sparse.md): ``True`` sparse CSR
        rows, ``False`` a dense ``(S, A, S)`` array, ``None`` sparse when
        ``S >= 200`` (:data:`SPARSE_MIN_STATES`) and at most 10 percent
        (:data:`SPARSE_MAX_DENSITY`) of the nominal's ``S*A*S`` entries are
        nonzero (each unvisited pair counts ``S``), or when ``S*A*S`` exceeds
        :data:`MAX_DENSE_ENTRIES` (2**25), dense otherwise. ``False`` with
        ``S*A*S > MAX_DENSE_ENTRIES`` is refused before anything is
        allocated. With ``(s, a, s')`` triples and a sparse result, no dense
        ``(S, A, S)`` array is ever formed; a sparse estimate whose unvisited
        pairs would need more than :data:`MAX_UNIFORM_ENTRIES` (2**27)
        entries of uniform rows is refused (from triples: before any array
        is allocated).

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
    m = _estimate(data, costs=costs, constraint_costs=constraint_costs, budget=budget, gamma=gamma, initial=initial,
                  delta=delta, S=S, A=A, support_only=support_only, sparse=sparse)
    if m.ambiguity.support_only:
        warn_support_only("estimate")
    return m


def _estimate(data: Any, *, costs: Any, constraint_costs: Any, budget: float, gamma: float, initial: Any,
              delta: float, S: int | None, A: int | None, support_only: bool, sparse: bool | None) -> RCMDP:
    """:func:`estimate` without the :class:`SupportOnlyWarning`."""
    for name, val in (("S", S), ("A", A)):
        if val is not None:
            _check_count(val, name)
    if sparse is not None and not isinstance(sparse, (bool, np.bool_)):
        raise ValueError(f"`sparse` must be True, False or None, got {sparse!r:.60}")
    triples = S is not None and A is not None and _ndim(data) in (1, 2)
    if triples and sparse is False:
        _refuse_dense(S, A)
    if triples and sparse is not False:
        C = _counts_from(data, S, A, as_csr=True)
        n = (C @ np.ones(S)).reshape(S, A)
        nnz = C.nnz + int((n == 0).sum()) * S
        too_big = S * A * S > MAX_DENSE_ENTRIES  # the dense form is refused: the sparse one is the only one
        if sparse or too_big or (S >= SPARSE_MIN_STATES and nnz <= SPARSE_MAX_DENSITY * S * A * S):
            return _estimate_csr(C, n, costs=costs, constraint_costs=constraint_costs, budget=budget, gamma=gamma,
                                 initial=initial, delta=delta, support_only=support_only)
    counts = _counts_from(data, S, A)
    S_, A_ = counts.shape[0], counts.shape[1]
    too_big = S_ * A_ * S_ > MAX_DENSE_ENTRIES
    if sparse is False:
        _refuse_dense(S_, A_)
    if sparse or (sparse is None and (S_ >= SPARSE_MIN_STATES or too_big)):
        from scipy import sparse as sp

        C = sp.csr_array(counts.reshape(S_ * A_, S_))
        n = counts.sum(axis=2)
        nnz = C.nnz + int((n == 0).sum()) * S_
        if sparse or too_big or nnz <= SPARSE_MAX_DENSITY * S_ * A_ * S_:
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
            stacklevel=3,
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
            stacklevel=4,
        )
        rows = np.flatnonzero(unvisited.reshape(-1))
        U = sp.csr_array((np.full(rows.size * S, 1.0 / S), (np.repeat(rows, S), np.tile(np.arange(S), rows.size))),
                         shape=C.shape)
        P = sp.csr_array(P + U)
    psi = hoeffding_radius(n, S, A, delta)
    return RCMDP(transitions=P, costs=costs, constraint_costs=constraint_costs, budget=budget, gamma=gamma,
                 initial=initial, ambiguity=L1Ball(psi, support_only=support_only))
