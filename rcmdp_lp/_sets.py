"""s,a-rectangular ambiguity sets (NOTES section 1).

Each set is an immutable description: a radius (a scalar, or an array that
broadcasts against the batch of nominal rows, usually ``(S, A)``) and a flag
``support_only`` that keeps ``p`` on the support of the nominal row. The
algorithms that optimise over the sets live in ``_worst_fast`` and ``_lp``;
only the definitions live here, so the exact verifier shares nothing else
with the code that builds certificates.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ._validation import as_float_array

__all__ = ["AmbiguitySet", "L1Ball", "LInfBall", "WeightedL1Ball", "ambiguity_from_dict"]


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class AmbiguitySet:
    """Base class of the s,a-rectangular ambiguity sets.

    Attributes
    ----------
    radius : ndarray
        Read-only float64 array of radii ``psi >= 0``: 0-d, or any shape that
        broadcasts against the batch of nominal rows (``(S, A)`` in a model).
    support_only : bool
        If True, ``p`` must vanish wherever the nominal row does. Off by
        default: the paper's set is the whole simplex around ``pbar``.
    """

    radius: Any
    support_only: bool = field(default=False, kw_only=True)
    kind: ClassVar[str] = "base"

    def __post_init__(self) -> None:
        r = as_float_array(self.radius, "radius", nonnegative=True)
        object.__setattr__(self, "radius", _readonly(r))
        if not isinstance(self.support_only, (bool, np.bool_)):
            raise ValueError(f"`support_only` must be a bool, got {self.support_only!r}")
        object.__setattr__(self, "support_only", bool(self.support_only))

    # -- shape handling ---------------------------------------------------
    def radius_for(self, batch_shape: tuple[int, ...]) -> np.ndarray:
        """Broadcast the radius to ``batch_shape`` (the nominal's ``shape[:-1]``)."""
        try:
            return np.broadcast_to(self.radius, batch_shape)
        except ValueError:
            raise ValueError(
                f"`radius` has shape {self.radius.shape}, expected a scalar or a shape "
                f"that broadcasts to {tuple(batch_shape)}"
            ) from None

    def weights_for(self, shape: tuple[int, ...]) -> np.ndarray:
        """Weights of the norm, broadcast to the nominal's ``shape`` (ones here)."""
        return np.ones(shape)

    def norm(self, diff: np.ndarray) -> np.ndarray:
        """The set's norm of ``p - pbar`` along the last axis (float)."""
        raise TypeError(f"{type(self).__name__} is abstract: use L1Ball, LInfBall or WeightedL1Ball")

    def contains(self, p: Any, nominal: Any, *, tol: float = 1e-9) -> np.ndarray:
        """Float membership test, row by row, with absolute tolerance ``tol``.

        Returns a boolean array of shape ``nominal.shape[:-1]``: rows of ``p``
        that are on the simplex, within the radius and (with
        ``support_only``) on the nominal's support.
        """
        p = np.asarray(p, dtype=np.float64)
        nominal = np.asarray(nominal, dtype=np.float64)
        ok = (p >= -tol).all(axis=-1) & (np.abs(p.sum(axis=-1) - 1.0) <= tol)
        ok &= self.norm(p - nominal) <= self.radius_for(nominal.shape[:-1]) + tol
        if self.support_only:
            ok &= (np.where(nominal > 0, 0.0, np.abs(p)) <= tol).all(axis=-1)
        return ok

    # -- serialisation ----------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready description (floats are exact: repr round-trips)."""
        return {"kind": self.kind, "radius": self.radius.tolist(), "support_only": self.support_only}

    def _key(self) -> tuple:
        return (self.kind, self.support_only, self.radius.shape, self.radius.tobytes())

    def __eq__(self, other: object) -> bool:
        return isinstance(other, AmbiguitySet) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def __repr__(self) -> str:
        r = self.radius.item() if self.radius.ndim == 0 else f"<array {self.radius.shape}>"
        return f"{type(self).__name__}(radius={r}, support_only={self.support_only})"


@dataclass(frozen=True, eq=False, repr=False)
class L1Ball(AmbiguitySet):
    """The paper's set ``{p in simplex : ||p - pbar||_1 <= psi}`` (NOTES section 1).

    ``psi >= 2`` is the whole simplex.

    Examples
    --------
    >>> from rcmdp_lp import L1Ball
    >>> L1Ball(0.5)
    L1Ball(radius=0.5, support_only=False)
    """

    kind: ClassVar[str] = "l1"

    def norm(self, diff: np.ndarray) -> np.ndarray:
        return np.abs(diff).sum(axis=-1)


@dataclass(frozen=True, eq=False, repr=False)
class LInfBall(AmbiguitySet):
    """``{p in simplex : |p_i - pbar_i| <= psi for all i}`` (NOTES section 1).

    Examples
    --------
    >>> from rcmdp_lp import LInfBall
    >>> LInfBall(0.1, support_only=True)
    LInfBall(radius=0.1, support_only=True)
    """

    kind: ClassVar[str] = "linf"

    def norm(self, diff: np.ndarray) -> np.ndarray:
        return np.abs(diff).max(axis=-1)


@dataclass(frozen=True, eq=False, repr=False)
class WeightedL1Ball(AmbiguitySet):
    """``{p in simplex : sum_i w_i |p_i - pbar_i| <= psi}`` with ``w > 0`` (NOTES section 1).

    Parameters
    ----------
    radius : float or array_like
        ``psi >= 0``, broadcasting against the nominal's ``shape[:-1]``.
    weights : array_like
        Positive weights; in a model they have shape ``(S, A, S)``, in
        :func:`rcmdp_lp.worst_case` they broadcast against the nominal.
    support_only : bool, default False

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import WeightedL1Ball
    >>> WeightedL1Ball(0.3, np.ones((2, 1, 2)))
    WeightedL1Ball(radius=0.3, support_only=False)
    """

    weights: Any = field(default=None)
    kind: ClassVar[str] = "weighted_l1"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.weights is None:
            raise ValueError("`weights` is required for WeightedL1Ball, expected positive weights of shape (S, A, S)")
        w = as_float_array(self.weights, "weights", positive=True)
        if w.ndim == 0:
            raise ValueError("`weights` must be an array with a last axis over next states, got a scalar")
        object.__setattr__(self, "weights", _readonly(w))

    def weights_for(self, shape: tuple[int, ...]) -> np.ndarray:
        try:
            return np.broadcast_to(self.weights, shape)
        except ValueError:
            raise ValueError(
                f"`weights` has shape {self.weights.shape}, expected a shape that broadcasts to {tuple(shape)}"
            ) from None

    def norm(self, diff: np.ndarray) -> np.ndarray:
        return (self.weights_for(diff.shape) * np.abs(diff)).sum(axis=-1)

    def to_dict(self) -> dict[str, Any]:
        d = super().to_dict()
        d["weights"] = self.weights.tolist()
        return d

    def _key(self) -> tuple:
        return super()._key() + (self.weights.shape, self.weights.tobytes())


_KINDS = {cls.kind: cls for cls in (L1Ball, LInfBall, WeightedL1Ball)}


def ambiguity_from_dict(d: dict[str, Any]) -> AmbiguitySet:
    """Inverse of :meth:`AmbiguitySet.to_dict`."""
    if not isinstance(d, dict) or d.get("kind") not in _KINDS:
        kinds = ", ".join(repr(k) for k in _KINDS)
        got = d.get("kind") if isinstance(d, dict) else type(d).__name__
        raise ValueError(f"`ambiguity.kind` must be one of {kinds}, got {got!r}")
    cls = _KINDS[d["kind"]]
    allowed = {"kind", "radius", "support_only"} | ({"weights"} if cls is WeightedL1Ball else set())
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise ValueError(f"`ambiguity` has unknown field(s) {', '.join(repr(k) for k in unknown)} for kind "
                         f"{d['kind']!r}; allowed: {', '.join(sorted(allowed))}")
    if "radius" not in d:
        raise ValueError("`ambiguity.radius` is missing, expected a number or an (S, A) array")
    if cls is WeightedL1Ball and "weights" not in d:
        raise ValueError("`ambiguity.weights` is missing, expected positive weights of shape (S, A, S)")
    kw: dict[str, Any] = {"radius": d["radius"], "support_only": d.get("support_only", False)}
    if cls is WeightedL1Ball:
        kw["weights"] = d.get("weights")
    return cls(**kw)
