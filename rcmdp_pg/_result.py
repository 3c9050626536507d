"""The result of :func:`rcmdp_pg.train`, with JSON / .npz persistence."""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ._config import PGConfig

__all__ = ["PGResult", "HISTORY_FIELDS", "EPIGRAPH_HISTORY_FIELDS"]

#: Per-iteration history entries (each an array of length ``iterations``).
HISTORY_FIELDS = ("lagrangian", "vhat", "uhat", "lam", "grad_norm", "time")
#: Per-iteration history of the epigraph solver (``algorithm="epigraph"``): the epigraph objective
#: ``F = max{vhat - b, uhat - d0}``, the threshold ``b``, the values, the stationarity measure and the time.
EPIGRAPH_HISTORY_FIELDS = ("F", "b", "vhat", "uhat", "grad_norm", "time")


def _fields(algorithm: str) -> tuple[str, ...]:
    return EPIGRAPH_HISTORY_FIELDS if algorithm == "epigraph" else HISTORY_FIELDS

_FORMAT = "rcmdp-pg-result-v1"


def _io():
    try:
        from rcmdp_lp import _io
    except ImportError as exc:  # pragma: no cover - only while rcmdp_lp._io is being written
        raise ImportError("rcmdp_lp._io (atomic writes, policy files) is not available") from exc
    return _io


def _suffix(path: Any, name: str = "path") -> tuple[Path, str]:
    p = Path(path)
    suf = p.suffix.lower()
    if suf not in (".json", ".npz"):
        raise ValueError(f"`{name}` must end in .json or .npz, got {str(p)!r}")
    return p, suf


@dataclass(frozen=True, eq=False)
class PGResult:
    """Outcome of one policy-gradient run.

    Attributes
    ----------
    theta : ndarray, shape (S, A)
        Last iterate of the logits.
    lam : float
        Last iterate of the Lagrange multiplier (>= 0; 0 for unconstrained variants).
    policy : ndarray, shape (S, A)
        ``softmax(theta)``, rows on the simplex.
    history : dict of str to ndarray, each of shape (iterations,)
        Per iteration ``k``, at the iterate before its update: ``lagrangian``,
        ``vhat``, ``uhat``, ``lam``, ``grad_norm`` (Frobenius norm of the
        theta gradient, estimated for Monte Carlo) and ``time`` (seconds since
        the start). For ``gradient="exact"`` ``vhat``/``uhat`` are exact
        (robust for robust variants, nominal otherwise); for Monte Carlo they
        are batch means of the discounted returns from ``t = 0``.
    config : PGConfig
        The configuration used, with ``iterations`` (and for Monte Carlo the
        episode length ``horizon``) resolved.
    seed : int or None
        The integer seed of the run (None when a Generator was passed).
    variant, gradient : str
        As passed to :func:`rcmdp_pg.train`.
    status : str
        ``"completed"``, ``"stopped"`` (the callback asked) or ``"interrupted"``
        (KeyboardInterrupt; the last completed iterate is kept).
    iterations : int
        Iterations completed.
    model_digest : str
        :meth:`rcmdp_lp.RCMDP.digest` of the model trained on.
    seconds : float
        Wall-clock time of the run.
    algorithm : {"lagrangian", "epigraph", "paper"}, default "lagrangian"
        The solver used. For ``"epigraph"`` the history has the fields
        :data:`EPIGRAPH_HISTORY_FIELDS` (``F``, ``b``, ``vhat``, ``uhat``,
        ``grad_norm`` = the bundle model's predicted decrease (exact) or the
        norm of the estimated direction (Monte Carlo), ``time``), one entry
        per inner iteration; ``theta = log(policy)`` (floored at the
        smallest positive float) and ``lam = 0`` (the epigraph form has no
        multiplier iterate).
    epigraph : dict or None
        Epigraph only: the bisection's summary (``status``, bracket ``b_lo`` /
        ``b_hi``, certified ``lower_bound`` and its source, ``undecided``
        steps, ``feasible``, ``trace`` of the bisection steps).
    certificate : rcmdp_lp.Certificate or None
        Epigraph, robust variant: the constraint certificate of ``policy``
        (``rcmdp_lp.certify``); saved with the result.
    """

    theta: np.ndarray
    lam: float
    policy: np.ndarray
    history: dict
    config: PGConfig
    seed: int | None
    variant: str
    gradient: str
    status: str
    iterations: int
    model_digest: str
    seconds: float
    algorithm: str = "lagrangian"
    epigraph: dict | None = None
    certificate: Any = None

    # ------------------------------------------------------------------
    def check(self, model: Any, *, reference: Any = None, **tolerances: Any):
        """:func:`rcmdp_pg.check_saddle` of this result (a :class:`SaddleReport`)."""
        from ._saddle import check_saddle

        return check_saddle(model, self, reference=reference, **tolerances)

    def _meta(self) -> dict[str, Any]:
        return {
            "format": _FORMAT,
            "lam": self.lam,
            "config": self.config.to_dict(),
            "seed": self.seed,
            "variant": self.variant,
            "gradient": self.gradient,
            "status": self.status,
            "iterations": self.iterations,
            "model_digest": self.model_digest,
            "seconds": self.seconds,
            "algorithm": self.algorithm,
            "epigraph": self.epigraph,
            "certificate": None if self.certificate is None else self.certificate.to_json(),
        }

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (floats round-trip exactly through ``json``)."""
        d = self._meta()
        d["theta"] = np.asarray(self.theta).tolist()
        d["policy"] = np.asarray(self.policy).tolist()
        d["history"] = {k: np.asarray(v).tolist() for k, v in self.history.items()}
        return d

    def save(self, path: Any) -> None:
        """Write the result to ``path`` (``.json`` or ``.npz`` by suffix), atomically.

        Uses ``rcmdp_lp._io.atomic_write_text`` / ``atomic_write_bytes``: a
        reader never sees a half-written file.
        """
        p, suf = _suffix(path)
        io_mod = _io()
        if suf == ".json":
            io_mod.atomic_write_text(p, json.dumps(self.to_dict(), allow_nan=False) + "\n")
            return
        buf = io.BytesIO()
        arrays = {"theta": np.asarray(self.theta), "policy": np.asarray(self.policy)}
        for k, v in self.history.items():
            arrays[f"history_{k}"] = np.asarray(v, dtype=np.float64)
        np.savez(buf, meta=np.array(json.dumps(self._meta(), allow_nan=False)), **arrays)
        io_mod.atomic_write_bytes(p, buf.getvalue())

    @classmethod
    def load(cls, path: Any) -> "PGResult":
        """Read a result written by :meth:`save` (``.json`` or ``.npz``)."""
        p, suf = _suffix(path)
        try:
            if suf == ".json":
                d = json.loads(p.read_text())
                meta = d
                theta = np.array(d["theta"], dtype=np.float64)
                policy = np.array(d["policy"], dtype=np.float64)
                history = {k: np.array(v, dtype=np.float64) for k, v in d["history"].items()}
            else:
                with np.load(p, allow_pickle=False) as z:
                    meta = json.loads(str(z["meta"]))
                    theta = np.array(z["theta"])
                    policy = np.array(z["policy"])
                    history = {k[len("history_"):]: np.array(z[k]) for k in z.files if k.startswith("history_")}
            if meta.get("format") != _FORMAT:
                raise ValueError(f"expected format {_FORMAT!r}, got {meta.get('format')!r}")
            algorithm = meta.get("algorithm", "lagrangian")  # files written before the epigraph solver
            cert = meta.get("certificate")
            if cert is not None:
                from rcmdp_lp import Certificate

                cert = Certificate.from_json(cert)
            return cls(
                theta=theta,
                lam=float(meta["lam"]),
                policy=policy,
                history={k: history[k] for k in _fields(algorithm)},
                config=PGConfig.from_dict(meta["config"]),
                seed=meta["seed"],
                variant=meta["variant"],
                gradient=meta["gradient"],
                status=meta["status"],
                iterations=int(meta["iterations"]),
                model_digest=meta["model_digest"],
                seconds=float(meta["seconds"]),
                algorithm=algorithm,
                epigraph=meta.get("epigraph"),
                certificate=cert,
            )
        except (KeyError, TypeError, json.JSONDecodeError, OSError, ValueError) as exc:
            if isinstance(exc, FileNotFoundError):
                raise ValueError(f"`path` {str(p)!r} does not exist") from None
            raise ValueError(f"`path` {str(p)!r} is not a PGResult file: {exc}") from None

    def save_policy(self, path: Any) -> None:
        """Write ``policy`` as the policy file ``rcmdp certify`` takes (``rcmdp_lp._io.save_policy``)."""
        _io().save_policy(self.policy, path)

    def same_as(self, other: "PGResult") -> bool:
        """Bit-identical comparison of everything except timing (``history['time']``, ``seconds``)."""
        if not isinstance(other, PGResult):
            return False
        if self._meta() | {"seconds": 0} != other._meta() | {"seconds": 0}:
            return False
        if not (np.array_equal(self.theta, other.theta) and np.array_equal(self.policy, other.policy)):
            return False
        if set(self.history) != set(other.history):
            return False
        return all(np.array_equal(self.history[k], other.history[k]) for k in _fields(self.algorithm) if k != "time")

    def __repr__(self) -> str:
        return (
            f"PGResult(algorithm={self.algorithm!r}, variant={self.variant!r}, gradient={self.gradient!r}, status={self.status!r}, "
            f"iterations={self.iterations}, lam={self.lam:.6g}, seed={self.seed})"
        )
