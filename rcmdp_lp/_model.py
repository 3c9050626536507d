"""The RCMDP model (docs/conventions.md)."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .sets import AmbiguitySet, L1Ball
from .sets.base import check_ambiguity
from ._validation import (
    as_float_array, check_choice, check_gamma, check_stochastic, is_sparse, normalize_rows, restore_frozen,
    sparse_transitions,
)

__all__ = ["RCMDP", "require_dense", "DENSE_LIMIT"]

#: Most entries ``S * A * S`` a sparse model expands to in :meth:`RCMDP.dense_transitions` (1 GiB of float64).
DENSE_LIMIT = 2**27


def require_dense(model: Any, who: str) -> None:
    """Refuse a sparse model in ``who``, which does not support sparse transitions yet (docs/sparse.md)."""
    if getattr(model, "is_sparse", False):
        raise ValueError(f"{who} does not support sparse transitions yet; use model.to_dense() (a dense copy, "
                         f"S*A*S = {model.S * model.A * model.S} entries) or see docs/sparse.md for what supports "
                         "sparse models")

WHICH = ("cost", "constraint")


#: Largest admissible ``max|c| / (1 - gamma)``: discounted values and their sums stay finite in float64.
_VALUE_LIMIT = 2.0**1000


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class RCMDP:
    """A robust constrained MDP: nominal model, costs, budget and ambiguity set.

    All arguments are keyword-only and validated once; the arrays are stored
    as read-only float64 copies, so a model is immutable. Use
    :meth:`replace` to derive a modified model (it is validated again).

    Parameters
    ----------
    transitions : array_like, shape (S, A, S), or scipy.sparse matrix/array, shape (S*A, S)
        Nominal transition probabilities ``pbar[s, a, s']``; every row
        ``transitions[s, a]`` must be non-negative and sum to 1 within 1e-9.
        A row that is off by more than rounding is divided by its sum, so
        that every route (float, LP, exact certificate) describes the same
        model; ``initial`` likewise. A ``scipy.sparse`` input (row
        ``s*A + a`` holds ``pbar[s, a, :]``; ``A`` is the row count over the
        column count) is kept sparse: stored as a canonical, read-only
        ``scipy.sparse.csr_array`` (sorted indices, no duplicates, no
        explicit zeros; docs/sparse.md). Dense input stays dense.
    costs : array_like, shape (S, A)
        Objective costs ``c(s, a)`` (minimised).
    constraint_costs : array_like, shape (S,) or (S, A)
        Constraint costs: a state cost ``d(s)`` as in the paper, broadcast
        over actions, or ``d(s, a)``. Stored as ``(S, A)``.
    budget : float
        The budget ``d0`` on the worst-case discounted constraint cost.
    gamma : float
        Discount factor in ``[0, 1)``.
    initial : array_like, shape (S,)
        Initial distribution ``p0`` on the simplex.
    ambiguity : AmbiguitySet, default ``L1Ball(0.0)``
        The s,a-rectangular ambiguity set; its radius must broadcast to
        ``(S, A)`` (and the weights of a :class:`WeightedL1Ball` to
        ``(S, A, S)``). The default is the nominal model itself.

    Attributes
    ----------
    S, A : int
        Numbers of states and actions.
    is_sparse : bool
        Whether ``transitions`` is the sparse ``(S*A, S)`` CSR form.
    nnz : int
        Stored nonzeros of the nominal rows.

    References
    ----------
    docs/conventions.md (conventions) and section 1 (sets); the paper, Section 2.

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import RCMDP, L1Ball
    >>> P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.0, 1.0]]])
    >>> m = RCMDP(transitions=P, costs=[[1.0, 2.0], [0.0, 0.5]],
    ...           constraint_costs=[0.0, 1.0], budget=5.0, gamma=0.9,
    ...           initial=[1.0, 0.0], ambiguity=L1Ball(0.2))
    >>> m.S, m.A, m.constraint_costs.shape
    (2, 2, (2, 2))
    """

    transitions: Any
    costs: Any
    constraint_costs: Any
    budget: Any
    gamma: Any
    initial: Any
    ambiguity: AmbiguitySet = field(default_factory=lambda: L1Ball(0.0))

    def __post_init__(self) -> None:
        sp = is_sparse(self.transitions)
        if sp:
            P = sparse_transitions(self.transitions, "transitions")
            S = P.shape[1]
            A = P.shape[0] // S
        else:
            P = as_float_array(self.transitions, "transitions", ndim=3)
            S, A, S2 = P.shape
            if S == 0 or A == 0 or S2 != S:
                raise ValueError(f"`transitions` must have shape (S, A, S) with S, A >= 1, got shape {P.shape} "
                                 "(or pass a scipy.sparse matrix of shape (S*A, S))")
            check_stochastic(P, "transitions")
            P = normalize_rows(P)
        c = as_float_array(self.costs, "costs", shape=(S, A))
        d = as_float_array(self.constraint_costs, "constraint_costs")
        if d.shape == (S,):
            d = np.repeat(d[:, None], A, axis=1)
        elif d.shape != (S, A):
            raise ValueError(f"`constraint_costs` must have shape ({S},) or ({S}, {A}), got shape {d.shape}")
        if isinstance(self.budget, (bool, np.bool_)):  # True would read as d0 = 1 (certify's threshold refuses it too)
            raise ValueError(f"`budget` must be a number, got {self.budget!r}")
        b = as_float_array(self.budget, "budget", shape=())
        g = check_gamma(self.gamma)
        p0 = as_float_array(self.initial, "initial", shape=(S,))
        check_stochastic(p0, "initial")
        p0 = normalize_rows(p0)
        amb = self.ambiguity
        check_ambiguity(amb).validate(S, A)
        for name, val in (("costs", c), ("constraint_costs", d)):
            # values are bounded by max|c| / (1 - gamma); beyond 2**1000 sums of them overflow float64
            big = float(np.max(np.abs(val))) / (1.0 - g) if val.size else 0.0
            if not big <= _VALUE_LIMIT:
                raise ValueError(f"`{name}` are too large for float64 values: max|{name}| / (1 - gamma) = {big:.3g} "
                                 f"exceeds 2**1000 ~ {_VALUE_LIMIT:.3g}; rescale the costs")
        object.__setattr__(self, "transitions", P if sp else _ro(P))
        for name, val in (("costs", c), ("constraint_costs", d), ("initial", p0)):
            object.__setattr__(self, name, _ro(val))
        object.__setattr__(self, "budget", float(b))
        object.__setattr__(self, "gamma", g)

    def __setstate__(self, state: dict) -> None:
        """Unpickling (and ``copy.deepcopy``) keeps the arrays read-only (:func:`restore_frozen`)."""
        restore_frozen(self, state)

    # ------------------------------------------------------------------
    @property
    def S(self) -> int:
        """Number of states."""
        return int(self.transitions.shape[1] if self.is_sparse else self.transitions.shape[0])

    @property
    def A(self) -> int:
        """Number of actions."""
        sh = self.transitions.shape
        return int(sh[0] // sh[1] if self.is_sparse else sh[1])

    @property
    def is_sparse(self) -> bool:
        """Whether the nominal transitions are stored sparse (a ``(S*A, S)`` CSR array; docs/sparse.md)."""
        return self.transitions.ndim == 2

    @property
    def nnz(self) -> int:
        """Stored nonzeros of the nominal rows (for a dense model: its entries that are not 0)."""
        return int(self.rows_csr().nnz)

    def rows_csr(self) -> Any:
        """The nominal rows as a ``scipy.sparse.csr_array`` of shape ``(S*A, S)`` (row ``s*A + a``).

        For a sparse model, ``transitions`` itself (read-only arrays); for a
        dense model, a CSR copy built once and cached. Never mutate it.
        """
        if self.is_sparse:
            return self.transitions
        cached = self.__dict__.get("_rows_csr")
        if cached is None:
            from scipy import sparse

            S, A = self.S, self.A
            cached = sparse.csr_array(self.transitions.reshape(S * A, S))
            cached.sum_duplicates()
            for arr in (cached.data, cached.indices, cached.indptr):
                arr.setflags(write=False)
            object.__setattr__(self, "_rows_csr", cached)
        return cached

    def dense_transitions(self) -> np.ndarray:
        """The nominal transitions as a read-only dense ``(S, A, S)`` array, for both representations.

        A sparse model is expanded (``toarray()``), refused with ValueError
        above :data:`DENSE_LIMIT` entries (``S * A * S``).
        """
        if not self.is_sparse:
            return self.transitions
        S, A = self.S, self.A
        n = S * A * S
        if n > DENSE_LIMIT:
            raise ValueError(f"`transitions` is sparse with S*A*S = {n} entries as a dense array (S = {S}, A = {A}), "
                             f"more than {DENSE_LIMIT} (1 GiB); work with model.rows_csr() instead")
        out = self.transitions.toarray().reshape(S, A, S)
        out.setflags(write=False)
        return out

    def to_sparse(self) -> "RCMDP":
        """The same model with sparse (CSR) transitions (itself if already sparse)."""
        return self if self.is_sparse else replace(self, transitions=self.rows_csr())

    def to_dense(self) -> "RCMDP":
        """The same model with dense ``(S, A, S)`` transitions (itself if already dense; size guard as
        :meth:`dense_transitions`)."""
        return replace(self, transitions=self.dense_transitions()) if self.is_sparse else self

    @property
    def radius(self) -> np.ndarray:
        """The ambiguity radius broadcast to ``(S, A)`` (read-only; computed once per model)."""
        r = self.__dict__.get("_radius_cache")
        if r is None:
            r = _ro(np.broadcast_to(self.ambiguity.radius_for((self.S, self.A)), (self.S, self.A)))
            object.__setattr__(self, "_radius_cache", r)
        return r

    def stage_costs(self, which: str = "cost") -> np.ndarray:
        """``costs`` for ``which="cost"``, ``constraint_costs`` for ``"constraint"``."""
        check_choice(which, "which", WHICH)
        return self.costs if which == "cost" else self.constraint_costs

    def replace(self, **changes: Any) -> "RCMDP":
        """A copy with some fields changed, validated again."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of the model (floats round-trip exactly)."""
        if self.is_sparse:
            P = self.transitions
            tr: Any = {"csr": {"shape": [int(n) for n in P.shape], "indptr": P.indptr.tolist(),
                               "indices": P.indices.tolist(), "data": P.data.tolist()}}
        else:
            tr = self.transitions.tolist()
        return {
            "transitions": tr,
            "costs": self.costs.tolist(),
            "constraint_costs": self.constraint_costs.tolist(),
            "budget": self.budget,
            "gamma": self.gamma,
            "initial": self.initial.tolist(),
            "ambiguity": self.ambiguity.to_dict(),
        }

    def digest(self) -> str:
        """SHA-256 hex digest of the model's exact content.

        The digest covers the float64 bytes (little-endian) of every array,
        the budget, gamma and the ambiguity set, so any change to any number
        changes it. A sparse model's digest covers its canonical CSR arrays
        (shape, ``indptr``, ``indices`` as little-endian int64, ``data`` as
        float64) under another domain tag: the dense and the sparse
        representation of one model have different digests (docs/sparse.md).
        """
        h = hashlib.sha256()
        if self.is_sparse:
            P = self.transitions
            h.update(b"rcmdp-model-sparse-csr-v1")
            h.update(repr(tuple(int(n) for n in P.shape)).encode())
            for arr, dt in ((P.indptr, "<i8"), (P.indices, "<i8"), (P.data, "<f8")):
                a = np.ascontiguousarray(arr, dtype=dt)
                h.update(repr(a.shape).encode())
                h.update(a.tobytes())
            rest: tuple[np.ndarray, ...] = (self.costs, self.constraint_costs, self.initial)
        else:
            h.update(b"rcmdp-model-v1")
            rest = (self.transitions, self.costs, self.constraint_costs, self.initial)
        for arr in rest:
            a = np.ascontiguousarray(arr, dtype="<f8")
            h.update(repr(a.shape).encode())
            h.update(a.tobytes())
        h.update(np.array([self.budget, self.gamma], dtype="<f8").tobytes())
        h.update(self.ambiguity.digest_bytes())
        return h.hexdigest()

    def __eq__(self, other: object) -> bool:
        return isinstance(other, RCMDP) and self.digest() == other.digest()

    def __hash__(self) -> int:
        return hash(self.digest())

    def __repr__(self) -> str:
        return (
            f"RCMDP(S={self.S}, A={self.A}, {'sparse nnz=' + str(self.nnz) + ', ' if self.is_sparse else ''}gamma={self.gamma}, budget={self.budget}, "
            f"ambiguity={self.ambiguity!r})"
        )
