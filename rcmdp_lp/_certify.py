"""Exact worst-case certificates: build them (docs/certificates.md).

:func:`certify` proves or refutes ``uhat^pi(p0) <= d0`` (or brackets
``vhat^pi(p0)``) and returns a :class:`Certificate` whose every claim can
be re-checked in exact rational arithmetic by :func:`rcmdp_lp.verify`,
which is written separately (:mod:`rcmdp_lp._verify`) and shares nothing
with this module but the model and the set definitions.

Exactness conventions (both sides apply them; docs/certificates.md):

- every float is the rational it denotes, ``Fraction(x)``, never rounded;
- a nominal row ``transitions[s, a]`` sums to 1 only within 1e-9 in floats,
  so the exact nominal row is the float row divided by its exact sum (the
  identity when it sums to 1 exactly); without this a radius-0 ball around
  a row summing to ``1 - 2**-53`` would contain no distribution at all;
- the policy is the one the agent executes: its rows are normalised and
  brought onto the exact simplex (:func:`rcmdp_lp._validation.exact_simplex_rows`:
  float entries, multiples of ``2**-53``, each row summing to exactly 1), and
  that canonical policy is what the certificate stores and speaks of; a row
  that sums to ``1 - 1e-9`` is never read literally (it would understate the
  value by up to ``1e-9 / (1 - gamma)`` relative);
- ``p0`` is divided by its exact sum, like the rows; costs and ``gamma`` are taken literally.

Verdicts: "meets" means ``value <= threshold`` (proven by ``upper <=
threshold``), "violates" means ``value > threshold`` (proven by ``lower >
threshold``); a value exactly equal to the threshold "meets".
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import time
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from ._errors import RcmdpError
from ._limits import MAX_FILE_BYTES, check_max_bytes, json_cost_error, rational_digit_limit, unique_keys
from ._evaluate import check_policy, model_rows, robust_evaluate
from ._exact import _flint
from ._exact import QA, RowQ, ceil_dyadic, exact_initial, matvec, solve
from ._model import RCMDP, WHICH
from ._validation import as_float_array, as_fraction, check_choice, exact_simplex_rows


__all__ = ["Certificate", "certify"]

SCHEMA = "rcmdp-certificate"
VERSION = 1
SEAL_TAG = b"rcmdp-certificate-seal-v1\n"
VERDICTS = ("meets", "violates")
SOURCES = ("budget", "given", "upper")
_HEX64 = re.compile(r"^[0-9a-f]{64}$")


# ---------------------------------------------------------------------------
# rational <-> text
# ---------------------------------------------------------------------------
_CHUNK = 4000  # decimal digits per piece: stays under Python's int/str conversion limit (4300)
_CHUNK_POW = 10**_CHUNK
_BIG_BITS = 13000  # ints below 2**13000 have < 4000 digits
_BIG_INT = 1 << _BIG_BITS


def _dec(n: int) -> str:
    """Decimal text of an int of any size (chunked below the conversion limit, or python-flint)."""
    if -_BIG_INT < n < _BIG_INT:
        return str(n)
    if _flint is not None:
        return str(_flint.fmpz(n))
    if n < 0:
        return "-" + _dec(-n)
    k = int(n.bit_length() * 0.30102999566398) // 2  # split in halves: subquadratic
    hi, lo = divmod(n, 10**k)
    return _dec(hi) + _dec(lo).zfill(k)


def _int(s: str) -> int:
    """Inverse of :func:`_dec` (``int(s)`` for short strings)."""
    if len(s) <= _CHUNK:
        return int(s)
    if _flint is not None:
        body = s[1:] if s[:1] in "+-" else s
        if not body.isdigit():
            raise ValueError("not an integer")
        v = int(_flint.fmpz(body))
        return -v if s.startswith("-") else v
    if s[:1] in "+-":
        sign, body = s[0], s[1:]
        v = _int(body)
        return -v if sign == "-" else v
    if not s.isdigit():
        raise ValueError("not an integer")
    head, tail = s[:-_CHUNK], s[-_CHUNK:]
    return _int(head) * _CHUNK_POW + int(tail)


def _q(x: Fraction) -> str:
    return f"{_dec(x.numerator)}/{_dec(x.denominator)}"


def _qlist(a: np.ndarray) -> Any:
    if a.ndim == 1:
        return [_q(x) for x in a]
    return [_qlist(r) for r in a]


def _parse_q(s: Any, field: str) -> Fraction:
    if not isinstance(s, str):
        raise ValueError(f"`{field}` must be a rational string 'p/q', got {type(s).__name__} {s!r:.60}")
    p, sep, q = s.partition("/")
    try:
        num, den = _int(p), _int(q) if sep else 1
    except ValueError:
        raise ValueError(f"`{field}` must be a rational string 'p/q' with integers p and q > 0, got {s!r:.60}") from None
    if den <= 0:
        raise ValueError(f"`{field}` must have a positive denominator, got {s!r:.60}")
    return Fraction(num, den)


def _parse_qarray(x: Any, shape: tuple[int, ...], field: str) -> np.ndarray:
    def rec(node: Any, depth: int, path: str) -> list:
        if not isinstance(node, list) or len(node) != shape[depth]:
            got = f"length {len(node)}" if isinstance(node, list) else type(node).__name__
            raise ValueError(f"`{field}{path}` must be a list of length {shape[depth]} (shape {shape}), got {got}")
        if depth == len(shape) - 1:
            try:
                return [_fast_q(s) for s in node]
            except (ValueError, TypeError, AttributeError, ZeroDivisionError):
                for i, s in enumerate(node):
                    _parse_q(s, f"{field}{path}[{i}]")
                raise  # pragma: no cover
        return [rec(n, depth + 1, f"{path}[{i}]") for i, n in enumerate(node)]

    flat = rec(x, 0, "")
    out = np.empty(shape, dtype=object)
    out[...] = np.array(flat, dtype=object).reshape(shape)
    return out


def _check_digits(d: dict[str, Any], digits: int) -> None:
    """Refuse any 'p/q' string in the rational fields with more than ``digits`` digits (before parsing)."""
    stack: list[tuple[Any, str]] = [(d.get(k), k) for k in ("threshold", "lower", "upper", "exact")]
    ev = d.get("evidence")
    if isinstance(ev, dict):
        stack += [(ev.get(k), f"evidence.{k}") for k in ("u", "lam", "kernel", "w", "per_kernel_u")]
        if isinstance(ev.get("kernel_csr"), dict):
            stack += [(ev["kernel_csr"].get(k), f"evidence.kernel_csr.{k}") for k in ("numer", "denom")]
    while stack:
        node, name = stack.pop()
        if isinstance(node, list):
            stack.extend((x, name) for x in node)
        elif isinstance(node, str) and name.startswith("evidence.kernel_csr.") and len(node) > digits + 1:
            longest = max(map(len, node.split(" ")))  # "encoding": "joined": space-separated integers
            if longest > digits + 1:
                raise ValueError(f"`{name}` has a number with {longest:,} digits, more than the limit of "
                                 f"{digits:,} (refused before any arithmetic)")
        elif isinstance(node, str) and len(node) > digits + 2:
            p, _, q = node.partition("/")
            if max(len(p), len(q)) > digits + 1:
                raise ValueError(f"`{name}` has a number with {max(len(p), len(q)):,} digits, more than the "
                                 f"limit of {digits:,} (refused before any arithmetic)")


def _fast_q(s: str) -> Fraction:
    p, sep, q = s.partition("/")
    den = _int(q) if sep else 1
    if den <= 0:
        raise ValueError("denominator")
    return Fraction(_int(p), den)


def _ro(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Certificate:
    """A checkable claim about the worst-case value of one policy (docs/certificates.md).

    Attributes
    ----------
    model_digest : str
        ``model.digest()`` (SHA-256 hex) of the model the claim speaks of.
    which : {"cost", "constraint"}
        ``"constraint"`` brackets ``uhat^pi(p0)``, ``"cost"`` brackets ``vhat^pi(p0)``.
    policy : ndarray, shape (S, A)
        The canonical policy the claim is about: float64 rows that sum to
        exactly 1 as rationals (the caller's rows, normalised; see
        :func:`certify`).
    threshold : Fraction
        The number the value is compared with (``d0`` by default).
    threshold_source : {"budget", "given", "upper"}
        ``"budget"``: ``threshold == d0`` of the model (checked);
        ``"given"``: passed by the caller; ``"upper"``: ``which="cost"``
        without a threshold, where the threshold is the certified upper
        bound itself (the verdict is then "meets" and the content is the
        bracket).
    verdict : {"meets", "violates"}
        ``"meets"``: value <= threshold, proven by ``upper <= threshold``;
        ``"violates"``: value > threshold, proven by ``lower > threshold``.
    lower, upper : Fraction
        ``lower = p0 . w <= value <= p0 . u = upper`` (both always present).
    exact : Fraction or None
        The exact value when exact rational adversary policy iteration was
        run (then ``lower == upper == exact``), else None.
    u : ndarray of Fraction, shape (S,)
        Super-solution: ``T^pi u <= u`` componentwise.
    lam : ndarray of Fraction, shape (S, A), or None
        Weighted L1 only: per-row multipliers ``lam >= 0``; the dual bound
        ``g(lam)`` replaces the (non-exact) greedy in ``T^pi u``. s-rectangular
        L1: one multiplier per state, repeated over the columns (docs/certificates.md).
    kernel : ndarray of Fraction, shape (S, A, S), or None
        Witness transition model ``K`` with every row inside its set (None
        for a sparse model: see ``kernel_csr``).
    w : ndarray of Fraction, shape (S,)
        Sub-solution: ``w <= T^pi_K w`` componentwise.
    method : str
        How the certificate was obtained: ``"float-pi+inflate"`` (float
        adversary policy iteration, evidence repaired exactly) or
        ``"exact-pi/<backend>"`` (exact rational adversary policy iteration,
        backend ``flint`` or ``fraction``).
    iterations : int
        Exact adversary improvement steps (0 for the float route).
    seal : str
        SHA-256 of the canonical content: a certificate changed after it was
        built fails verification even where the changed claim stays true.
    seconds : float
        Wall-clock time of :func:`certify` (not serialised, not sealed).
    per_kernel_u : ndarray of Fraction, shape (K, S), or None
        :class:`ScenarioSet` only: a super-solution ``u_k`` of every kernel's
        linear Bellman operator (``T_k u_k <= u_k``); ``upper = max_k p0 .
        u_k`` and ``u`` is the maximising ``u_k`` (docs/certificates.md,
        "Scenario sets").
    witness : int or None
        :class:`ScenarioSet` only: the index of the scenario ``kernel`` is
        (the lower bound's kernel).
    kernel_sha256 : str or None
        :class:`ScenarioSet` certificates only: the SHA-256 of the witness
        scenario's float data (``ScenarioSet.kernel_sha256``); such a
        certificate stores no ``kernel`` (None): the verifier reads it from
        the model's set by ``witness`` (docs/file_formats.md).
    kernel_csr : RationalCSR or None
        Sparse models only: the witness kernel as rational CSR rows ``(S*A, S)``
        (:class:`rcmdp_lp._sparse_cert.RationalCSR`; docs/certificates.md,
        "Sparse models"); ``kernel`` is then None.

    Examples
    --------
    State 1 is absorbing with constraint cost 1 (value 2 at gamma = 1/2);
    the L1 ball moves 1/4 of state 0's mass there, so ``uhat(p0) = 2/5``
    exactly. A threshold of exactly 2/5 forces the exact route:

    >>> import numpy as np
    >>> from fractions import Fraction
    >>> from rcmdp_lp import RCMDP, L1Ball, certify, verify
    >>> P = np.array([[[1.0, 0.0]], [[0.0, 1.0]]])
    >>> m = RCMDP(transitions=P, costs=[[0.0], [0.0]], constraint_costs=[0.0, 1.0],
    ...           budget=0.4, gamma=0.5, initial=[1.0, 0.0], ambiguity=L1Ball(0.5))
    >>> c = certify(m, [[1.0], [1.0]], threshold=Fraction(2, 5))
    >>> c.verdict, c.exact, c.method.startswith("exact-pi"), verify(m, c)
    ('meets', Fraction(2, 5), True, True)
    """

    model_digest: str
    which: str
    policy: np.ndarray
    threshold: Fraction
    threshold_source: str
    verdict: str
    lower: Fraction
    upper: Fraction
    exact: Fraction | None
    u: np.ndarray
    lam: np.ndarray | None
    kernel: np.ndarray | None
    w: np.ndarray
    method: str
    iterations: int
    seal: str
    seconds: float = 0.0
    per_kernel_u: np.ndarray | None = None
    witness: int | None = None
    kernel_sha256: str | None = None
    kernel_csr: Any = None

    def __repr__(self) -> str:
        ex = "None" if self.exact is None else str(self.exact) if len(str(self.exact.denominator)) < 30 else "<big>"
        return (
            f"Certificate(verdict={self.verdict!r}, which={self.which!r}, lower~{float(self.lower)!r}, "
            f"upper~{float(self.upper)!r}, threshold~{float(self.threshold)!r}, exact={ex}, "
            f"method={self.method!r}, S={self.S}, A={self.A}, model_digest={self.model_digest[:12]}...)"
        )

    @property
    def S(self) -> int:
        """Number of states."""
        return self.policy.shape[0]

    @property
    def A(self) -> int:
        """Number of actions."""
        return self.policy.shape[1]

    # -- serialisation ----------------------------------------------------
    def content(self) -> dict[str, Any]:
        """The sealed content as a JSON-ready dict (everything but ``seal``; a fresh dict on every call)."""
        return self._build_content()

    def _canonical(self) -> str:
        """The canonical JSON of :meth:`content` (sorted keys, no spaces): what the seal hashes.

        Built once and kept (the object is immutable): the seal and :meth:`to_json` share it.
        """
        blob = self.__dict__.get("_canonical_json")
        if blob is None:
            blob = json.dumps(self._build_content(), sort_keys=True, separators=(",", ":"))
            object.__setattr__(self, "_canonical_json", blob)
        return blob

    def _build_content(self) -> dict[str, Any]:
        return {
            "schema": SCHEMA,
            "version": VERSION,
            "model_digest": self.model_digest,
            "which": self.which,
            "S": int(self.S),
            "A": int(self.A),
            # the real floats held, never a cast (a complex policy would lose its imaginary part on the way)
            "policy": [[x.hex() for x in row] for row in as_float_array(self.policy, "certificate.policy",
                                                                          ndim=2, finite=False).tolist()],
            "threshold": _q(self.threshold),
            "threshold_source": self.threshold_source,
            "verdict": self.verdict,
            "lower": _q(self.lower),
            "upper": _q(self.upper),
            "exact": None if self.exact is None else _q(self.exact),
            "evidence": {
                "u": _qlist(self.u),
                "lam": None if self.lam is None else _qlist(self.lam),
                "kernel": None if self.kernel is None else _qlist(self.kernel),
                "w": _qlist(self.w),
                **({} if self.per_kernel_u is None else {"per_kernel_u": _qlist(self.per_kernel_u),
                                                         "witness": int(self.witness)}),
                **({} if self.kernel_sha256 is None else {"kernel_sha256": self.kernel_sha256}),
                **({} if self.kernel_csr is None else {"kernel_csr": self.kernel_csr.to_json()}),
            },
            "method": self.method,
            "iterations": int(self.iterations),
        }

    def to_json(self) -> str:
        """Serialise: rationals as ``"p/q"``, the policy as ``float.hex``, plus the seal.

        The text is the canonical JSON the seal hashes (sorted keys, no
        spaces) with ``seal`` appended as the last key.

        Top-level keys: ``schema`` ("rcmdp-certificate"), ``version`` (1),
        ``model_digest``, ``which``, ``S``, ``A``, ``policy``, ``threshold``,
        ``threshold_source``, ``verdict``, ``lower``, ``upper``, ``exact``
        (or null), ``evidence`` (``u``, ``lam`` or null, ``kernel``, ``w``;
        sparse models: ``kernel`` null and ``kernel_csr``), ``method``,
        ``iterations``, ``seal``.
        """
        blob = self._canonical()  # the sealed content, then the seal as the last key
        return blob[:-1] + ',"seal":' + json.dumps(self.seal) + "}"

    @classmethod
    def from_json(cls, text: str, *, max_bytes: int | None = None, max_digits: int | None = None) -> "Certificate":
        """Parse and validate :meth:`to_json` output; ``ValueError`` names the bad field.

        Hostile input is bounded before any arithmetic: at most ``max_bytes``
        of text (default 256 MiB) and at most ``max_digits`` decimal digits in
        any numerator or denominator (default: the most a certificate with
        this ``S`` and ``A`` can need for any model,
        :func:`rcmdp_lp._limits.rational_digit_limit` with 1100-bit data).
        :func:`rcmdp_lp.verify_report` applies the tighter limit of the model
        it verifies against.

        Memory: ``json.loads`` can take 30-50 bytes per byte of hostile text
        (a file of empty arrays), so the text is refused before it is parsed
        when its counted values would cost more than 20 bytes per byte and
        64 MiB (:func:`rcmdp_lp._limits.json_cost_error`; a certificate needs
        2-5). That still allows about 25 times ``max_bytes``: for text from
        an untrusted source, check it with :func:`rcmdp_lp.verify_report`
        (or ``rcmdp verify``), which counts the arrays, strings and numbers
        an ``(S, A)`` model's certificate can hold before parsing, or pass a
        ``max_bytes`` sized to the model.
        """
        if not isinstance(text, (str, bytes)):
            raise ValueError(f"`text` must be a JSON string, got {type(text).__name__}")
        limit = MAX_FILE_BYTES if max_bytes is None else check_max_bytes(max_bytes)
        if len(text) > limit:
            raise ValueError(f"`text` has {len(text):,} bytes, more than the limit of {limit:,}")
        if why := json_cost_error(text):  # json.loads could cost gigabytes (a file of empty arrays)
            raise ValueError(f"`text` refused before parsing: {why}")
        try:
            d = json.loads(text, object_pairs_hook=unique_keys)
        except json.JSONDecodeError as exc:
            raise ValueError(f"`text` is not valid JSON: {exc}") from None
        except RecursionError:
            raise ValueError("`text` is not valid JSON: nested too deeply") from None
        except ValueError as exc:  # e.g. an integer literal beyond Python's 4300-digit conversion limit
            raise ValueError(f"`text` is not valid JSON: {str(exc).split(';')[0]}") from None
        if not isinstance(d, dict):
            raise ValueError(f"certificate JSON must be an object, got {type(d).__name__}")
        need = ("schema", "version", "model_digest", "which", "S", "A", "policy", "threshold", "threshold_source",
                "verdict", "lower", "upper", "exact", "evidence", "method", "iterations", "seal")
        for k in need:
            if k not in d:
                raise ValueError(f"certificate field `{k}` is missing")
        extra = sorted(set(d) - set(need))
        if extra:  # a field no reader looks at could still mislead a person reading the file
            raise ValueError(f"unknown certificate field(s) {extra[:10]}")
        if isinstance(d["evidence"], dict) and set(d["evidence"]) - set(EVIDENCE_KEYS):
            raise ValueError(f"unknown `evidence` field(s) {sorted(set(d['evidence']) - set(EVIDENCE_KEYS))[:10]}")
        if d["schema"] != SCHEMA:
            raise ValueError(f"`schema` must be {SCHEMA!r}, got {d['schema']!r}")
        if type(d["version"]) is not int or d["version"] != VERSION:
            raise ValueError(f"`version` must be {VERSION}, got {d['version']!r}")
        for k in ("model_digest", "seal"):
            if not isinstance(d[k], str) or not _HEX64.match(d[k]):
                raise ValueError(f"`{k}` must be a 64-character lowercase SHA-256 hex string, got {d[k]!r:.80}")
        if d["which"] not in WHICH:
            raise ValueError(f"`which` must be one of {WHICH}, got {d['which']!r}")
        if d["verdict"] not in VERDICTS:
            raise ValueError(f"`verdict` must be one of {VERDICTS}, got {d['verdict']!r}")
        if d["threshold_source"] not in SOURCES:
            raise ValueError(f"`threshold_source` must be one of {SOURCES}, got {d['threshold_source']!r}")
        for k in ("S", "A", "iterations"):
            if not isinstance(d[k], int) or isinstance(d[k], bool) or d[k] < (0 if k == "iterations" else 1):
                raise ValueError(f"`{k}` must be a {'non-negative' if k == 'iterations' else 'positive'} integer, got {d[k]!r}")
        if not isinstance(d["method"], str):
            raise ValueError(f"`method` must be a string, got {type(d['method']).__name__}")
        S, A = d["S"], d["A"]
        digits = rational_digit_limit(S, A, 1100) if max_digits is None else int(max_digits)
        _check_digits(d, digits)
        pol = d["policy"]
        if not isinstance(pol, list) or len(pol) != S or any(not isinstance(r, list) or len(r) != A for r in pol):
            raise ValueError(f"`policy` must be an {S} x {A} list of float.hex strings")
        try:
            policy = np.array([[float.fromhex(x) for x in r] for r in pol], dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError("`policy` entries must be float.hex strings (e.g. '0x1.0p-1')") from None
        if not np.isfinite(policy).all():
            raise ValueError("`policy` entries must be finite")
        ev = d["evidence"]
        if not isinstance(ev, dict):
            raise ValueError(f"`evidence` must be an object, got {type(ev).__name__}")
        for k in ("u", "lam", "kernel", "w"):
            if k not in ev:
                raise ValueError(f"certificate field `evidence.{k}` is missing")
        lam = None if ev["lam"] is None else _ro(_parse_qarray(ev["lam"], (S, A), "evidence.lam"))
        per, wit = ev.get("per_kernel_u"), ev.get("witness")  # ScenarioSet certificates only
        if per is not None:
            if not isinstance(per, list) or not per or isinstance(wit, bool) or not isinstance(wit, int):
                raise ValueError("`evidence.per_kernel_u` must be a non-empty list of value vectors and "
                                 "`evidence.witness` an integer kernel index")
            per = _ro(_parse_qarray(per, (len(per), S), "evidence.per_kernel_u"))
        ksha = ev.get("kernel_sha256")  # scenario certificates without the kernel: the witness's digest
        if ksha is not None and (per is None or not isinstance(ksha, str) or len(ksha) != 64
                                 or any(ch not in "0123456789abcdef" for ch in ksha)):
            raise ValueError("`evidence.kernel_sha256` must be a 64-digit lowercase hex SHA-256, in a scenario "
                             "certificate (with `per_kernel_u` and `witness`)")
        kcsr = None
        if ev.get("kernel_csr") is not None:
            from ._sparse_cert import parse_kernel_csr

            kcsr = parse_kernel_csr(ev["kernel_csr"], S, A)
        elif ev["kernel"] is None and ksha is None:
            raise ValueError("`evidence.kernel` must be an S x A x S array (only a scenario certificate with "
                             "`evidence.kernel_sha256`, or a sparse model's certificate with "
                             "`evidence.kernel_csr`, may omit it)")
        return cls(
            model_digest=d["model_digest"],
            which=d["which"],
            policy=_ro(policy),
            threshold=_parse_q(d["threshold"], "threshold"),
            threshold_source=d["threshold_source"],
            verdict=d["verdict"],
            lower=_parse_q(d["lower"], "lower"),
            upper=_parse_q(d["upper"], "upper"),
            exact=None if d["exact"] is None else _parse_q(d["exact"], "exact"),
            u=_ro(_parse_qarray(ev["u"], (S,), "evidence.u")),
            lam=lam,
            kernel=None if (kcsr is not None or ev["kernel"] is None) else _ro(_parse_qarray(ev["kernel"], (S, A, S), "evidence.kernel")),
            w=_ro(_parse_qarray(ev["w"], (S,), "evidence.w")),
            method=d["method"],
            iterations=d["iterations"],
            seal=d["seal"],
            per_kernel_u=per,
            witness=None if per is None else wit,
            kernel_sha256=ksha, kernel_csr=kcsr,
        )

    def check(self, model: RCMDP) -> bool:
        """``rcmdp_lp.verify(model, self)``: re-check every claim exactly."""
        from ._verify import verify

        return verify(model, self)


#: The fields a certificate's ``evidence`` object may hold (:meth:`Certificate._build_content`).
EVIDENCE_KEYS = ("u", "lam", "kernel", "w", "per_kernel_u", "witness", "kernel_sha256", "kernel_csr")


def seal_of(content: dict[str, Any]) -> str:
    """SHA-256 hex of the canonical JSON of ``content`` (sorted keys, no spaces)."""
    return _seal_text(json.dumps(content, sort_keys=True, separators=(",", ":")))


def _seal_text(blob: str) -> str:
    """SHA-256 hex of the seal tag followed by canonical JSON text."""
    return hashlib.sha256(SEAL_TAG + blob.encode()).hexdigest()


# ---------------------------------------------------------------------------
# the builder
# ---------------------------------------------------------------------------
def _fr(x: np.ndarray) -> np.ndarray:
    """Exact Fractions of a float array (object array of the same shape)."""
    x = np.asarray(x, dtype=np.float64)
    out = np.empty(x.size, dtype=object)
    out[:] = [Fraction(v) for v in x.reshape(-1).tolist()]
    return out.reshape(x.shape)


class _Exact:
    """Exact views of one model's data (builder side).

    Exact nominal rows are the float rows divided by their exact sums (see
    :mod:`rcmdp_lp._exact`), and ``p0`` likewise (:func:`rcmdp_lp._exact.exact_initial`);
    costs, gamma and the policy are taken literally, ``Fraction(x)``.
    """

    def __init__(self, model: RCMDP, pi: np.ndarray, which: str) -> None:
        S, A = model.S, model.A
        P, psi, W = model_rows(model)
        self.model = model
        self.S, self.A = S, A
        self.amb = model.ambiguity
        self.NP = QA.from_float(P).N
        self.psi = QA.from_float(psi)
        self.W = None if W is None else QA.from_float(W)
        self.Pf, self.psif, self.Wf = P, psi, W
        self.piq = QA.from_float(pi)
        self.pi = _fr(pi)
        self.c = _fr(model.stage_costs(which))
        self.cq = QA.from_float(model.stage_costs(which))
        self.gamma = Fraction(model.gamma)
        p0 = exact_initial(model.initial)  # divided by its exact sum, like the rows
        self.p0 = [Fraction(int(n), p0.D) for n in p0.N.reshape(-1)]
        self.sigma = max(self.pi.sum(axis=1))  # max_s sum_a pi(a|s), exactly (1 up to rounding)

    def exact_rows(self, v: list[Fraction], vq: QA) -> tuple[RowQ, Any]:
        """Exactly optimal rows against exact values ``v`` (and exact multipliers for weighted L1).

        The set's builder side does it (``AmbiguitySet.exact_rows``).
        """
        return self.amb.exact_rows(self, v, vq)

    def apply(self, q_rows: np.ndarray) -> np.ndarray:
        """``sum_a pi(a|s) (c(s,a) + gamma q(s,a))`` for Fraction row values ``q`` (S*A,)."""
        q = q_rows.reshape(self.S, self.A)
        return (self.pi * (self.c + self.gamma * q)).sum(axis=1)

    def dot0(self, v: np.ndarray) -> Fraction:
        return sum((a * b for a, b in zip(self.p0, v)), Fraction(0))


def _exact_pi(X: _Exact, K: RowQ, backend: str = "auto", max_iter: int = 1000) -> tuple[list[Fraction], RowQ, int, str, Any]:
    """Exact rational adversary policy iteration from kernel rows ``K`` (docs/evaluation.md and docs/certificates.md).

    Each step solves ``(I - gamma P^pi_K) v = c^pi`` exactly (each equation
    multiplied by its own common denominator, so the system is integral),
    then replaces every row whose exact greedy row is strictly better
    against ``v``; finite because every row is a vertex of its set.
    """
    S, A = X.S, X.A
    g = X.gamma
    cpi = (X.piq * X.cq).sum(axis=1)  # common dyadic denominator cpi.D
    for it in range(max_iter + 1):
        D3 = K.D.reshape(S, A)
        L = np.array([math.lcm(*[int(x) for x in row]) for row in D3] + [None], dtype=object)[:-1]
        N3 = K.N.reshape(S, A, S)
        mult = (L[:, None] // D3)[:, :, None]
        Pnum = (X.piq.N[:, :, None] * N3 * mult).sum(axis=1)  # P^pi_K over piq.D * L_s
        Pden = X.piq.D * L
        # row s:  g.den * Pden_s * cpi.D * (v_s - g sum_t P_st v_t) = g.den * Pden_s * cpi.N_s
        rowscale = g.denominator * Pden * cpi.D
        M = -(g.numerator * cpi.D) * Pnum
        M[np.arange(S), np.arange(S)] += rowscale
        b = cpi.N * (g.denominator * Pden)
        v, used = solve(M, b, backend=backend)
        vq = QA.from_fracs(v)
        Knew, extra = X.exact_rows(v, vq)
        # sign of Knew.v - K.v per row, by cross-multiplication (positive denominators)
        gain = matvec(Knew.N * K.D[:, None] - K.N * Knew.D[:, None], vq.N)
        improve = X.amb.exact_improving(X, K, Knew, vq, gain)  # "s" sets: whole states
        if not improve.any():
            return v, K, it, used, extra
        N = K.N.copy()
        D = K.D.copy()
        N[improve] = Knew.N[improve]
        D[improve] = Knew.D[improve]
        K = RowQ(N, D)
    raise RcmdpError(f"exact adversary policy iteration did not stop in {max_iter} steps")  # pragma: no cover


def certify(model: RCMDP, policy: Any, *, which: str = "constraint", threshold: Any = None) -> Certificate:
    """Prove or refute ``value <= threshold`` for the worst-case value of a policy.

    The value is ``uhat^pi(p0)`` (``which="constraint"``, threshold ``d0``)
    or ``vhat^pi(p0)`` (``which="cost"``). Steps (docs/certificates.md):

    1. float adversary policy iteration gives values ``v`` and a kernel;
    2. upper bound: ``r = max_s (T^pi v - v)(s)`` exactly (the greedy of
       docs/sets.md on rationals; for a weighted L1 ball the dual bound
       ``g(lam)`` with HiGHS' per-row multipliers), ``u = v + k`` with ``k``
       the dyadic round-up of ``max(r, 0) / (1 - gamma sigma)`` (``sigma``
       the largest exact policy row sum), so ``T^pi u <= u``;
    3. lower bound: a kernel ``K`` exactly inside the set (the exact greedy
       against ``v``; weighted L1: the HiGHS rows repaired exactly), and
       ``w = v - k'`` deflated the same way so ``w <= T^pi_K w``;
    4. if ``p0.u <= threshold`` the verdict is "meets", if ``p0.w >
       threshold`` "violates"; otherwise exact rational adversary policy
       iteration (exact greedy rows; for a weighted L1 ball, rows rebuilt
       exactly from the HiGHS pattern and proven optimal by an exact
       multiplier with ``g(lam) == p.v``; exact linear solves by
       python-flint, or Fractions without it) gives the exact value, the
       certificate records it (``exact``, with ``u = w`` the exact robust
       values and ``lower == upper == exact``), and ``value == threshold``
       is "meets".

    Parameters
    ----------
    model : RCMDP
    policy : array_like, shape (S, A)
        Rows on the simplex (within 1e-9). The certificate speaks of the
        policy the agent executes: each row divided by its sum, rounded to
        multiples of ``2**-53`` with the largest entry taking the remainder,
        so that it sums to exactly 1 (entries move by at most ``A * 2**-53``);
        ``Certificate.policy`` holds it, and :func:`rcmdp_lp.verify` refuses
        stored rows that do not sum to exactly 1.
    which : {"constraint", "cost"}, default "constraint"
    threshold : float, int, Fraction or str, optional
        Compare against this number: a float is taken exactly, a string is
        an exact decimal (``"0.1"`` is 1/10) or ``"p/q"``, as on the command
        line. Default: the budget ``d0`` for ``"constraint"``; for
        ``"cost"`` the certified upper bound itself (verdict "meets", the
        bracket is the content).

    Returns
    -------
    Certificate
        For a :class:`ScenarioSet` model: evidence per kernel
        (``per_kernel_u``, ``witness``; docs/certificates.md, "Scenario sets").

    Raises
    ------
    RcmdpError
        :class:`WeightedL1Ball` only: the float bracket does not separate
        the value from the threshold and the exact weighted rows could not
        be reconstructed from the HiGHS solution (a degenerate pattern with
        more than two free entries, or no exact multiplier among the
        candidate breakpoints closes the duality gap). L1 and L-infinity
        balls are always decided.

    References
    ----------
    docs/sets.md, docs/evaluation.md and docs/certificates.md; the paper, Section 2.

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import RCMDP, L1Ball, certify
    >>> P = np.array([[[0.5, 0.5]], [[0.5, 0.5]]])
    >>> m = RCMDP(transitions=P, costs=[[0.0], [0.0]], constraint_costs=[0.0, 1.0],
    ...           budget=1.0, gamma=0.5, initial=[1.0, 0.0], ambiguity=L1Ball(0.25))
    >>> c = certify(m, [[1.0], [1.0]])
    >>> c.verdict, float(c.lower) <= 0.625 <= float(c.upper)
    ('meets', True)
    """
    t0 = time.perf_counter()
    pi = exact_simplex_rows(check_policy(policy, model))
    check_choice(which, "which", WHICH)
    if threshold is None:
        source = "budget" if which == "constraint" else "upper"
        thr = Fraction(model.budget) if which == "constraint" else None
    else:
        source = "given"
        thr = as_fraction(threshold, "threshold")
    if model.is_sparse:  # CSR rows: docs/certificates.md, "Sparse models"
        return _certify_sparse(model, pi, which, thr, source, t0)
    own = model.ambiguity.certificate(model, pi, which=which, threshold=thr, source=source, t0=t0)
    if own is not None:  # non-rectangular sets build their own evidence (ScenarioSet: per kernel)
        return own
    X = _Exact(model, pi, which)
    amb = model.ambiguity
    if not amb.has_joint_worst_case():  # s-rectangular sets: joint per-state rows and multipliers
        amb.require("sa", "certify")
    weighted = amb.needs_multipliers
    if X.gamma * X.sigma >= 1:
        raise ValueError("`policy` rows sum to more than 1/gamma: no contraction, nothing to certify")

    rob = robust_evaluate(model, pi, which=which, method="pi")
    v = np.asarray(rob.values, dtype=np.float64)
    vq = QA.from_float(v)
    vf = _fr(v)
    lam_out = None
    # the set's builder side: exact bounds B >= max_p p.v per row, a kernel K
    # exactly inside the set, and (weighted L1) the multipliers behind B
    B, K, lam = amb.exact_bound_and_kernel(X, v, vq)
    if weighted:
        lam_out = _fr(lam).reshape(X.S, X.A)
    one_minus = 1 - X.gamma * X.sigma
    # upper side: u = v + k, k >= max(T u - u, 0) / (1 - gamma sigma)
    r = max(X.apply(B) - vf)
    k_up = ceil_dyadic(max(r, Fraction(0)) / one_minus)
    u = vf + k_up
    # lower side: w = v - k, k >= max(v - T_K v, 0) / (1 - gamma sigma)
    r2 = max(vf - X.apply(K.dot(vq)))
    k_dn = ceil_dyadic(max(r2, Fraction(0)) / one_minus)
    w = vf - k_dn
    upper = X.dot0(u)
    lower = X.dot0(w)
    exact = None
    method = "float-pi+inflate"
    iters = 0
    if thr is None:
        thr = upper
    if upper <= thr:
        verdict = "meets"
    elif lower > thr:
        verdict = "violates"
    else:
        vex, K, iters, backend, lam_ex = _exact_pi(X, K)
        if weighted:
            lam_out = np.empty(X.S * X.A, dtype=object)
            lam_out[:] = lam_ex
            lam_out = lam_out.reshape(X.S, X.A)
        exact = QA.from_fracs(vex).dot_vec(exact_initial(model.initial))
        u = np.empty(X.S, dtype=object)
        u[:] = vex
        w = u
        upper = lower = exact
        verdict = "meets" if exact <= thr else "violates"
        method = f"exact-pi/{backend}"
    cert = Certificate(
        model_digest=model.digest(),
        which=which,
        policy=_ro(np.array(pi, dtype=np.float64)),
        threshold=thr,
        threshold_source=source,
        verdict=verdict,
        lower=lower,
        upper=upper,
        exact=exact,
        u=_ro(np.array(u, dtype=object)),
        lam=None if lam_out is None else _ro(lam_out),
        kernel=_ro(K.fracs().reshape(X.S, X.A, X.S)),
        w=_ro(np.array(w, dtype=object)),
        method=method,
        iterations=int(iters),
        seal="0" * 64,
    )
    seal = _seal_text(cert._canonical())
    object.__setattr__(cert, "seal", seal)
    object.__setattr__(cert, "seconds", time.perf_counter() - t0)
    return cert


def _certify_sparse(model: RCMDP, pi: np.ndarray, which: str, thr: Fraction | None, source: str,
                    t0: float) -> Certificate:
    """:func:`certify` for a model with sparse transitions (rcmdp_lp._sparse_cert)."""
    from ._sparse_cert import certify_sparse

    ev = certify_sparse(model, pi, which=which, thr=thr, source=source)
    cert = Certificate(
        model_digest=model.digest(), which=which, policy=_ro(np.array(pi, dtype=np.float64)),
        threshold=ev["threshold"], threshold_source=source, verdict=ev["verdict"], lower=ev["lower"],
        upper=ev["upper"], exact=ev["exact"], u=_ro(np.array(ev["u"], dtype=object)), lam=None, kernel=None,
        w=_ro(np.array(ev["w"], dtype=object)), method=ev["method"], iterations=int(ev["iterations"]),
        seal="0" * 64, kernel_csr=ev["kernel_csr"])
    object.__setattr__(cert, "seal", _seal_text(cert._canonical()))
    object.__setattr__(cert, "seconds", time.perf_counter() - t0)
    return cert
