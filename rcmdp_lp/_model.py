"""The RCMDP model (docs/conventions.md)."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .sets import AmbiguitySet, L1Ball
from .sets.base import check_ambiguity
from ._validation import as_float_array, check_choice, check_gamma, check_stochastic, normalize_rows

__all__ = ["RCMDP"]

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
    transitions : array_like, shape (S, A, S)
        Nominal transition probabilities ``pbar[s, a, s']``; every row
        ``transitions[s, a]`` must be non-negative and sum to 1 within 1e-9.
        A row that is off by more than rounding is divided by its sum, so
        that every route (float, LP, exact certificate) describes the same
        model; ``initial`` likewise.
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
        P = as_float_array(self.transitions, "transitions", ndim=3)
        S, A, S2 = P.shape
        if S == 0 or A == 0 or S2 != S:
            raise ValueError(f"`transitions` must have shape (S, A, S) with S, A >= 1, got shape {P.shape}")
        check_stochastic(P, "transitions")
        P = normalize_rows(P)
        c = as_float_array(self.costs, "costs", shape=(S, A))
        d = as_float_array(self.constraint_costs, "constraint_costs")
        if d.shape == (S,):
            d = np.repeat(d[:, None], A, axis=1)
        elif d.shape != (S, A):
            raise ValueError(f"`constraint_costs` must have shape ({S},) or ({S}, {A}), got shape {d.shape}")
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
        for name, val in (("transitions", P), ("costs", c), ("constraint_costs", d), ("initial", p0)):
            object.__setattr__(self, name, _ro(val))
        object.__setattr__(self, "budget", float(b))
        object.__setattr__(self, "gamma", g)

    # ------------------------------------------------------------------
    @property
    def S(self) -> int:
        """Number of states."""
        return self.transitions.shape[0]

    @property
    def A(self) -> int:
        """Number of actions."""
        return self.transitions.shape[1]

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
        return {
            "transitions": self.transitions.tolist(),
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
        changes it.
        """
        h = hashlib.sha256()
        h.update(b"rcmdp-model-v1")
        for arr in (self.transitions, self.costs, self.constraint_costs, self.initial):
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
            f"RCMDP(S={self.S}, A={self.A}, gamma={self.gamma}, budget={self.budget}, "
            f"ambiguity={self.ambiguity!r})"
        )
