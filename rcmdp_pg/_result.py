"""The result of :func:`rcmdp_pg.train`, with JSON / .npz persistence."""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rcmdp_lp._limits import unique_keys
from rcmdp_lp._validation import SUM_TOL

from ._config import PGConfig

__all__ = ["PGResult", "HISTORY_FIELDS", "EPIGRAPH_HISTORY_FIELDS"]

#: Per-iteration history entries (each an array of length ``iterations``).
HISTORY_FIELDS = ("lagrangian", "vhat", "uhat", "lam", "grad_norm", "time")
#: Per-iteration history of the epigraph solver (``algorithm="epigraph"``): the epigraph objective
#: ``F = max{vhat - b, uhat - d0}``, the threshold ``b``, the values, the stationarity measure and the time.
EPIGRAPH_HISTORY_FIELDS = ("F", "b", "vhat", "uhat", "grad_norm", "time")

#: Seeds a result records are below this (docs/file_formats.md); :func:`rcmdp_pg.train` refuses larger ones.
SEED_LIMIT = 2**128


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
        (``rcmdp_lp.certify``); saved with the result. None for the other
        algorithms and variants, and when no policy meets ``d0`` at all
        (``epigraph["status"] == "infeasible"``: the budget is below ``min_pi
        uhat``; ``status`` is still ``"completed"``, since the solver ran to
        its end), so test ``certificate is not None`` before reading its
        verdict (``rcmdp train`` prints "no policy meets d0" then).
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
            "epigraph": _encode_nonfinite(self.epigraph),
            "certificate": None if self.certificate is None else self.certificate.to_json(),
        }

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (floats round-trip exactly through ``json``)."""
        d = self._meta()
        d["theta"] = np.asarray(self.theta).tolist()
        d["policy"] = np.asarray(self.policy).tolist()
        d["history"] = {k: _encode_nonfinite(np.asarray(v).tolist()) for k, v in self.history.items()}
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
    def load(cls, path: Any, *, max_bytes: int | None = None) -> "PGResult":
        """Read a result written by :meth:`save` (``.json`` or ``.npz``), bounded and validated.

        The file may come from someone else, so it is read as the toolkit reads
        every untrusted file (docs/file_formats.md): a regular file only, at most
        ``max_bytes`` (default 256 MiB) read and, for ``.npz``, at most that much
        inflated in all (each member's ``.npy`` header checked before its data,
        no pickles, only stored or deflated members, no member the writer does
        not write); a JSON object with a repeated key is refused. Every field is
        then checked against what :func:`rcmdp_pg.train` writes: ``theta`` and
        ``policy`` finite ``(S, A)`` arrays, the policy's rows non-negative and
        summing to 1, one history array per field of the algorithm, each of
        length ``iterations``, the strings among their documented values, the
        certificate (if any) parsed with the bounds of ``rcmdp verify`` for
        ``(S, A)``. A ``ValueError`` names the file and the field.

        Examples
        --------
        >>> import tempfile, pathlib
        >>> from rcmdp_lp import RCMDP
        >>> from rcmdp_pg import PGResult, train
        >>> m = RCMDP(transitions=[[[1.0]]], costs=[[1.0]], constraint_costs=[[0.0]], budget=1.0, gamma=0.5,
        ...           initial=[1.0])
        >>> r = train(m, variant="robust-constrained", algorithm="lagrangian", iterations=3, rng=0)
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "run.npz"
        >>> r.save(path)
        >>> PGResult.load(path).same_as(r)
        True
        """
        p, suf = _suffix(path)
        try:
            return _load(cls, p, suf, max_bytes)
        except FileNotFoundError:
            raise ValueError(f"`path` {str(p)!r} does not exist") from None
        except (KeyError, TypeError, json.JSONDecodeError, OSError, ValueError, RecursionError) as exc:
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


# ---------------------------------------------------------------------------
# reading, bounded (PGResult.load)
# ---------------------------------------------------------------------------
_META_KEYS = {"format", "lam", "config", "seed", "variant", "gradient", "status", "iterations", "model_digest",
              "seconds", "algorithm", "epigraph", "certificate"}
_STATUSES = ("completed", "stopped", "interrupted")
_MAX_META = 64 * 2**20  # the meta JSON: config, epigraph summary and certificate text


#: How JSON holds the floats it has no literal for (an infeasible model's ``b_lo = inf``, say).
_NONFINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def _encode_nonfinite(x: Any) -> Any:
    """``x`` with every non-finite float replaced by ``"inf"``, ``"-inf"`` or ``"nan"`` (strict JSON has none)."""
    if isinstance(x, float) and not math.isfinite(x):
        return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    if isinstance(x, dict):
        return {k: _encode_nonfinite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_encode_nonfinite(v) for v in x]
    return x


def _decode_nonfinite(x: Any) -> Any:
    """Inverse of :func:`_encode_nonfinite` (only the three exact strings are numbers)."""
    if isinstance(x, str) and x in _NONFINITE:
        return _NONFINITE[x]
    if isinstance(x, dict):
        return {k: _decode_nonfinite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_decode_nonfinite(v) for v in x]
    return x


def _numbers_only(x: Any, name: str) -> None:
    """``ValueError`` unless the nested lists ``x`` hold only JSON numbers (not text, not bools; an array from
    an ``.npz`` member is numeric already)."""
    stack = [x]
    while stack:
        v = stack.pop()
        if isinstance(v, list):
            stack.extend(v)
        elif isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"`{name}` must hold numbers, got {type(v).__name__} {str(v)[:40]!r}")


def _finite_number(v: Any) -> bool:
    """A JSON number (not a bool) that is a finite float64 (``10**400`` is not)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:
        return False


def _finite_array(x: Any, name: str, ndim: int) -> np.ndarray:
    if isinstance(x, list):
        _numbers_only(x, name)
    try:
        a = np.asarray(x, dtype=np.float64)  # a ragged list fails here (ValueError); 10**400 overflows
    except (ValueError, TypeError, OverflowError) as exc:
        raise ValueError(f"`{name}` must be a finite {ndim}-d array of numbers ({exc})") from None
    if a.ndim != ndim or not np.all(np.isfinite(a)):
        raise ValueError(f"`{name}` must be a finite {ndim}-d array, got shape {a.shape}")
    return a


#: Most JSON arrays and objects outside strings in an ``.npz`` result's ``meta`` (its configuration and the
#: epigraph summary, one small object per bisection step; the certificate is one string): far beyond any run.
MAX_META_CONTAINERS = 100_000


def _meta_count_error(text: str) -> str | None:
    """Why ``meta`` would cost too much to parse, judged before parsing (in linear time); None if it would not."""
    from rcmdp_lp._limits import containers_outside_strings

    n = containers_outside_strings(text)
    if n > MAX_META_CONTAINERS:
        return (f"about {n:,} JSON arrays and objects, more than the {MAX_META_CONTAINERS:,} a result's "
                f"configuration and epigraph summary hold (refused before parsing)")
    return None


def _npz_members(p: Path, raw: bytes, budget: int) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """``meta`` (parsed) and the numeric members of a :meth:`PGResult.save` archive, bounded."""
    import zipfile
    import zlib

    from rcmdp_lp._io import _read_npy

    try:
        z = zipfile.ZipFile(io.BytesIO(raw))
        infos = z.infolist()
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, RuntimeError) as exc:
        raise ValueError(f"not a readable .npz archive ({exc})") from None
    names = [i.filename for i in infos]
    if len(names) != len(set(names)):
        raise ValueError("the archive names a member twice")
    allowed = {"meta.npy", "theta.npy", "policy.npy"} | {f"history_{k}.npy" for k in
                                                          set(HISTORY_FIELDS) | set(EPIGRAPH_HISTORY_FIELDS)}
    meta, arrays = None, {}
    for info in infos:
        if info.filename not in allowed:
            raise ValueError(f"member {info.filename[:80]!r} is not one PGResult.save writes")
        if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
            raise ValueError(f"member {info.filename!r} uses compression method {info.compress_type}")
        if info.file_size > budget:
            raise ValueError(f"member {info.filename!r} inflates to {info.file_size:,} bytes, more than the "
                             f"{budget:,} left of max_bytes")
        budget -= info.file_size
        name = info.filename[:-4]
        try:
            with z.open(info) as fh:
                if name == "meta":  # a 0-d unicode array (np.savez of a str)
                    version = np.lib.format.read_magic(fh)
                    read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                            else np.lib.format.read_array_header_2_0)
                    shape, _, dtype = read(fh)
                    if shape != () or dtype.kind != "U" or dtype.itemsize > 4 * _MAX_META:
                        raise ValueError(f"member `meta` must be one string of at most {_MAX_META:,} characters")
                    data = fh.read(dtype.itemsize)
                    if len(data) != dtype.itemsize:
                        raise ValueError("member `meta` is truncated")
                    text = str(np.frombuffer(data, dtype=dtype)[0])
                    if why := _meta_count_error(text):  # [[],[],...] costs 30-50 bytes per character parsed
                        raise ValueError(f"member `meta` holds {why}")
                    meta = json.loads(text, object_pairs_hook=unique_keys)
                else:
                    arrays[name] = _read_npy(fh, max(info.file_size // 8, 1), info.file_size)
        except (zipfile.BadZipFile, EOFError, RuntimeError, zlib.error, NotImplementedError) as exc:
            raise ValueError(f"member {info.filename!r} is not readable ({exc})") from None
    if meta is None:
        raise ValueError("member `meta` is missing")
    return meta, arrays


def _load(cls: type, p: Path, suf: str, max_bytes: int | None) -> "PGResult":
    from rcmdp_lp._limits import MAX_FILE_BYTES, certificate_count_error, check_max_bytes, read_regular

    limit = MAX_FILE_BYTES if max_bytes is None else check_max_bytes(max_bytes)
    raw = read_regular(p, limit)  # regular files only, at most `limit` bytes
    if suf == ".json":
        text = raw.decode("utf-8-sig")
        meta = json.loads(text, object_pairs_hook=unique_keys)
        if not isinstance(meta, dict):
            raise ValueError("the JSON is not an object")
        extra = set(meta) - _META_KEYS - {"theta", "policy", "history"}
        for k in ("theta", "policy", "history"):
            if k not in meta:
                raise ValueError(f"field `{k}` is missing")
        hist = meta["history"]
        if not isinstance(hist, dict):
            raise ValueError("`history` must be an object of arrays")
        arrays = {"theta": meta["theta"], "policy": meta["policy"], **{f"history_{k}": v for k, v in hist.items()}}
    else:
        meta, arrays = _npz_members(p, raw, limit)
        if not isinstance(meta, dict):
            raise ValueError("member `meta` is not a JSON object")
        extra = set(meta) - _META_KEYS
    if meta.get("format") != _FORMAT:
        raise ValueError(f"expected format {_FORMAT!r}, got {str(meta.get('format'))[:60]!r}")
    if extra:
        raise ValueError(f"unknown field(s) {sorted(extra)[:10]}")
    missing = sorted(_META_KEYS - set(meta) - {"algorithm", "epigraph", "certificate"})  # older files lack these
    if missing:
        raise ValueError(f"field(s) {missing} missing")
    from ._config import GRADIENTS, VARIANTS

    algorithm = meta.get("algorithm", "lagrangian")  # files written before the epigraph solver
    for k, allowed in (("algorithm", ("lagrangian", "epigraph", "paper")), ("variant", VARIANTS),
                       ("gradient", GRADIENTS), ("status", _STATUSES)):
        v = algorithm if k == "algorithm" else meta[k]
        if v not in allowed:
            raise ValueError(f"`{k}` must be one of {allowed}, got {str(v)[:60]!r}")
    theta = _finite_array(arrays.get("theta"), "theta", 2)
    policy = _finite_array(arrays.get("policy"), "policy", 2)
    S, A = policy.shape
    if theta.shape != (S, A) or S < 1 or A < 1:
        raise ValueError(f"`theta` has shape {theta.shape}, `policy` {policy.shape}: expected one (S, A) shape")
    if np.any(policy < 0) or np.any(np.abs(policy.sum(axis=1) - 1.0) > SUM_TOL):  # as every entry point checks
        raise ValueError(f"`policy` must hold non-negative rows summing to 1 (within {SUM_TOL:g})")
    iters = meta["iterations"]
    if isinstance(iters, bool) or not isinstance(iters, int) or iters < 0:
        raise ValueError(f"`iterations` must be a non-negative integer, got {str(iters)[:40]!r}")
    want = _fields(algorithm)
    got = {k[len("history_"):] for k in arrays if k.startswith("history_")}
    if got != set(want):
        raise ValueError(f"`history` must have the fields {list(want)} of algorithm {algorithm!r}, got {sorted(got)}")
    history = {}
    for k in want:
        h = arrays[f"history_{k}"]
        if isinstance(h, list):
            h = _decode_nonfinite(h)
            _numbers_only(h, f"history.{k}")
        try:
            h = np.asarray(h, dtype=np.float64)
        except (ValueError, TypeError, OverflowError) as exc:
            raise ValueError(f"`history.{k}` must be an array of numbers ({exc})") from None
        if h.shape != (iters,):
            raise ValueError(f"`history.{k}` must have shape ({iters},), got {h.shape}")
        history[k] = h
    seed = meta["seed"]
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < SEED_LIMIT):
        raise ValueError(f"`seed` must be an integer in [0, 2**128) or null, got {str(seed)[:40]!r}")
    lam, secs = meta["lam"], meta["seconds"]
    for k, v in (("lam", lam), ("seconds", secs)):
        if not _finite_number(v) or v < 0:
            raise ValueError(f"`{k}` must be a finite non-negative number, got {str(v)[:40]!r}")
    dig = meta["model_digest"]
    if not isinstance(dig, str) or len(dig) != 64 or any(ch not in "0123456789abcdef" for ch in dig):
        raise ValueError(f"`model_digest` must be a 64-character lowercase hex string, got {str(dig)[:70]!r}")
    if not isinstance(meta["config"], dict):
        raise ValueError("`config` must be an object")
    epi = meta.get("epigraph")
    if epi is not None and not isinstance(epi, dict):
        raise ValueError("`epigraph` must be an object or null")
    epi = _decode_nonfinite(epi)
    cert = meta.get("certificate")
    if cert is not None:
        if not isinstance(cert, str):
            raise ValueError("`certificate` must be a certificate's JSON text or null")
        if why := certificate_count_error(cert, S, A):  # refused before parsing, as rcmdp verify does
            raise ValueError(f"`certificate` holds {why}")
        from rcmdp_lp import Certificate

        cert = Certificate.from_json(cert, max_bytes=limit)
        if (cert.S, cert.A) != (S, A) or cert.model_digest != dig:
            raise ValueError("`certificate` is about another model or another (S, A) than the result")
        from rcmdp_lp._certify import _seal_text
        from rcmdp_lp._validation import exact_simplex_rows, normalize_rows

        if cert.seal != _seal_text(cert._canonical()):
            raise ValueError("`certificate`: its seal does not match its content (it was changed after it was built)")
        if not np.array_equal(np.asarray(cert.policy), exact_simplex_rows(normalize_rows(policy))):
            # certify stores the policy that runs: the rows normalised onto the exact simplex
            raise ValueError("`certificate` is about another policy than the result's `policy`")
    return cls(theta=theta, lam=float(lam), policy=policy, history=history, config=PGConfig.from_dict(meta["config"]),
               seed=seed, variant=meta["variant"], gradient=meta["gradient"], status=meta["status"],
               iterations=iters, model_digest=dig, seconds=float(secs), algorithm=algorithm, epigraph=epi,
               certificate=cert)
