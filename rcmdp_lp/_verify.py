"""Independent exact verifier of worst-case certificates (docs/certificates.md).

Written separately from the builder (:mod:`rcmdp_lp._certify`,
:mod:`rcmdp_lp._exact`): besides the model and the set definitions (whose
verifier-side methods, ``verify_*``, are the only ones it calls) it imports
only input checks, limits and two definitions it shares with the builder: the
model's row normalisation and the canonical exact-simplex form of a policy
(the latter re-checked here independently, entry by entry). It re-derives every claim of a certificate from the model in exact
rational arithmetic. It reads the certificate's JSON text (a
:class:`~rcmdp_lp.Certificate` is serialised first), so nothing the builder
computed in memory is trusted.

Exact representation used here: an array of rationals is a pair
``(N, D)``, a numpy object array of Python ints and one positive common
denominator. Model floats become rationals by ``float.as_integer_ratio``
(exact, never rounded); the row operations then run as object-array
arithmetic in numpy's C loops, which keeps ``S = 200, A = 10`` fast.
"""

from __future__ import annotations

import hashlib
import json
import math
import threading
import time
from dataclasses import dataclass, field
from fractions import Fraction
from types import SimpleNamespace
from typing import Any

import numpy as np

from ._limits import (MAX_FILE_BYTES, certificate_count_error, check_max_bytes, kernel_entries_of, model_bits,
                      rational_digit_limit, unique_keys)
from ._model import RCMDP
from ._validation import as_float_array, check_stochastic, exact_simplex_rows, normalize_rows
from . import _sparse_verify as _sv

try:  # optional: GMP-backed big integers for the exact route's huge rationals
    import flint as _fl
except Exception:  # pragma: no cover - python-flint is installed in the project venv
    _fl = None

_BIG = 4096  # bits: above this, big-int work goes to python-flint when it is available

__all__ = ["VerifyReport", "verify", "verify_report", "policy_sha256"]

_SCHEMA = "rcmdp-certificate"
_VERSION = 1
#: Every field a certificate may hold, top level and evidence (the verifier's own list, docs/file_formats.md).
_FIELDS = frozenset({"schema", "version", "model_digest", "which", "S", "A", "policy", "threshold",
                     "threshold_source", "verdict", "lower", "upper", "exact", "evidence", "method", "iterations",
                     "seal"})
_EVIDENCE_FIELDS = frozenset({"u", "lam", "kernel", "w", "per_kernel_u", "witness", "kernel_sha256", "kernel_csr"})
_TAG = b"rcmdp-certificate-seal-v1\n"
_MAX_LISTED = 3


@dataclass(frozen=True)
class VerifyReport:
    """Outcome of :func:`verify_report`: is the certificate valid, and does it prove the budget is met?

    Two separate questions (docs/certificates.md):

    - ``valid`` (``ok``): every claim of the certificate holds exactly for
      this model; the certificate may prove anything (a violation, a bound
      for another threshold, a cost bracket);
    - ``proves_budget``: ``valid`` AND the certificate proves ``uhat(p0) <= d0``
      for this model's own budget (``which == "constraint"``, verdict
      "meets", threshold exactly the model's ``d0``). This is the deploy gate:
      ``rcmdp verify`` exits 0 only when it holds.

    Attributes
    ----------
    ok : bool
        True when every claim of the certificate holds exactly (alias ``valid``).
    failures : list of str
        One line per failed check (empty when ``ok``).
    seconds : float
        Wall-clock time of the verification.
    method : str
        ``"exact-rational"``.
    proves_budget : bool
        ``ok`` and the certificate proves ``uhat(p0) <= d0`` for the model's budget.
    statement : str
        One line saying what the certificate proves (or that it proves nothing).
    verdict, which, threshold_source : str or None
        As stored in the certificate (None when it could not be read).
    threshold, lower, upper : str or None
        Exact ``"p/q"`` text as stored in the certificate.
    d0 : str
        The model's budget as exact ``"p/q"``.
    model_digest : str
        :meth:`RCMDP.digest` of the model verified against.
    policy_sha256 : str or None
        :func:`policy_sha256` of the certified policy (the canonical rows the
        certificate stores).
    """

    ok: bool
    failures: list[str] = field(default_factory=list)
    seconds: float = 0.0
    method: str = "exact-rational"
    proves_budget: bool = False
    statement: str = ""
    verdict: str | None = None
    which: str | None = None
    threshold: str | None = None
    threshold_source: str | None = None
    lower: str | None = None
    upper: str | None = None
    d0: str = ""
    model_digest: str = ""
    policy_sha256: str | None = None

    @property
    def valid(self) -> bool:
        """Every claim holds exactly (the same as ``ok``)."""
        return self.ok

    def __bool__(self) -> bool:
        return self.ok

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (what ``rcmdp verify --json`` prints)."""
        return {"valid": self.ok, "proves_budget": self.proves_budget, "statement": self.statement,
                "verdict": self.verdict, "which": self.which, "threshold": self.threshold,
                "threshold_source": self.threshold_source, "lower": self.lower, "upper": self.upper,
                "d0": self.d0, "model_digest": self.model_digest, "policy_sha256": self.policy_sha256,
                "failures": list(self.failures), "seconds": self.seconds, "method": self.method}


def policy_sha256(policy: Any) -> str:
    """SHA-256 (hex) of a policy's float64 bytes, little-endian, C order.

    For the digest of the policy a certificate speaks of, pass its
    ``Certificate.policy`` (the canonical rows); a raw policy is hashed as
    given (rows are not normalised). ``policy`` must be a finite 2-d array
    ``(S, A)``; the digest covers its bytes, not its shape (compare ``S``
    and ``A`` beside it, as :class:`VerifyReport` does).

    Examples
    --------
    >>> from rcmdp_lp import policy_sha256
    >>> len(policy_sha256([[0.5, 0.5]]))
    64
    """
    a = np.ascontiguousarray(as_float_array(policy, "policy", ndim=2), dtype="<f8")
    return hashlib.sha256(a.tobytes()).hexdigest()


class _Malformed(Exception):
    pass


class _TooLarge(_Malformed):
    """A number, or the common denominator of an array, exceeds what the model can produce."""


# ---------------------------------------------------------------------------
# exact conversion helpers (independent of the builder's)
# ---------------------------------------------------------------------------
def _lcm_guard(dens: Any, what: str) -> None:
    """Refuse a common denominator larger than a genuine certificate can need, without computing a bigger one.

    The lcm of the distinct denominators has at most the sum of their sizes
    in bits: when that sum is within the limit nothing is computed. Otherwise
    the lcm is accumulated (largest first, python-flint for big numbers) and
    refused as soon as it passes the limit, so no intermediate ever exceeds
    twice the limit. A genuine exact-route certificate needs this: its values
    have many distinct denominators, all divisors of one determinant, whose
    sizes sum to far more than their lcm (about 720,000 against 470,000 bits
    at S = 200).
    """
    distinct = set(dens)
    bits = sum(q.bit_length() for q in distinct)
    limit = int(_DIGITS[0] * 3.33) + 64
    if bits <= limit:
        return
    big = _fl is not None
    L = _fl.fmpz(1) if big else 1
    for q in sorted(distinct, key=lambda x: -x.bit_length()):
        if big:
            L = L.lcm(_fl.fmpz(q))
            size = int(L.bit_length()) if hasattr(L, "bit_length") else int(L).bit_length()
        else:  # pragma: no cover - python-flint is a dependency
            L = math.lcm(L, q)
            size = L.bit_length()
        if size > limit:
            raise _TooLarge(f"{what} has denominators whose common multiple needs more than {limit:,} bits, more "
                            f"than a certificate for this model needs (refused before any further arithmetic)")


def _from_pairs(pairs: list[tuple[int, int]], shape: tuple[int, ...], what: str | None = None) -> tuple[np.ndarray, int]:
    dens = [q for _, q in pairs]
    if what is not None:  # certificate data (untrusted); model floats have power-of-two denominators
        _lcm_guard(dens, what)
    N = np.empty(len(pairs), dtype=object)
    if _fl is not None and dens and max(q.bit_length() for q in dens) > _BIG:
        Df = _fl.fmpz(1)
        for q in set(dens):
            Df = Df.lcm(_fl.fmpz(q))
        N[:] = [int(_fl.fmpz(p) * (Df // _fl.fmpz(q))) for p, q in pairs]
        return N.reshape(shape), int(Df)
    D = math.lcm(*dens) if dens else 1
    N[:] = [p * (D // q) for p, q in pairs]
    return N.reshape(shape), D


def _matvec(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Exact ``M @ v`` for integer object arrays (python-flint for huge ``v``)."""
    if _fl is not None and v.size and max(abs(int(x)).bit_length() for x in v) > _BIG:
        R, S = M.shape
        C = _fl.fmpz_mat(R, S, [int(x) for x in M.reshape(-1)]) * _fl.fmpz_mat(S, 1, [int(x) for x in v])
        out = np.empty(R, dtype=object)
        out[:] = [int(C[i, 0]) for i in range(R)]
        return out
    return M.dot(v)


def _floats(x: np.ndarray) -> tuple[np.ndarray, int]:
    """Model floats as exact integers ``N`` over one power of two ``D`` (vectorised; no rounding).

    Every finite float is ``M 2**-k`` with an integer mantissa ``|M| < 2**53``
    (``numpy.frexp``); trailing zero bits of ``M`` are removed so that ``D =
    2**max(0, max k)`` is the least common denominator, the same ``(N, D)`` as
    ``float.as_integer_ratio`` followed by the lcm of the denominators.
    """
    x = np.asarray(x, dtype=np.float64)
    flat = x.reshape(-1)
    if not np.isfinite(flat).all():
        raise _Malformed("model data must be finite")
    m, e = np.frexp(flat)
    M = np.ldexp(m, 53).astype(np.int64)  # exact: |m| < 1 has at most 53 significant bits
    k = 53 - e.astype(np.int64)  # flat = M / 2**k
    nz = M != 0
    low = np.where(nz, M & -M, 1)  # lowest set bit of M (a power of two up to 2**52: exact in float)
    tz = np.log2(low.astype(np.float64)).astype(np.int64)
    M = M >> tz
    k = np.where(nz, k - tz, 0)
    K = max(int(k.max(initial=0)), 0)
    N = np.left_shift(M.astype(object), (K - k).astype(object))  # K - k >= 0
    return np.asarray(N, dtype=object).reshape(x.shape), 1 << K


def _rationals(node: Any, shape: tuple[int, ...], name: str) -> tuple[np.ndarray, int]:
    flat: list[Any] = []

    def walk(n: Any, depth: int) -> None:
        if not isinstance(n, list) or len(n) != shape[depth]:
            raise _Malformed(f"`{name}` must be nested lists of shape {shape}")
        if depth == len(shape) - 1:
            flat.extend(n)
        else:
            for m in n:
                walk(m, depth + 1)

    walk(node, 0)
    return _from_pairs([_pq(s, name) for s in flat], shape, f"`{name}`")


def _rational_rows(node: Any, shape: tuple[int, int, int], name: str) -> tuple[np.ndarray, np.ndarray]:
    """Kernel entries as integer rows ``N (S*A, S)`` over per-row denominators ``D (S*A,)``."""
    S, A, S2 = shape
    if not isinstance(node, list) or len(node) != S:
        raise _Malformed(f"`{name}` must be nested lists of shape {shape}")
    N = np.empty((S * A, S2), dtype=object)
    D = np.empty(S * A, dtype=object)
    r = 0
    for block in node:
        if not isinstance(block, list) or len(block) != A:
            raise _Malformed(f"`{name}` must be nested lists of shape {shape}")
        for row in block:
            if not isinstance(row, list) or len(row) != S2:
                raise _Malformed(f"`{name}` must be nested lists of shape {shape}")
            pairs = [_pq(x, name) for x in row]
            _lcm_guard([q for _, q in pairs], f"a row of `{name}`")
            L = math.lcm(*[q for _, q in pairs])
            N[r] = [p * (L // q) for p, q in pairs]
            D[r] = L
            r += 1
    return N, D


def _big(text: str) -> int:
    """``int(text)`` without Python's 4300-digit conversion limit (parsed in pieces)."""
    if len(text) <= 4000:
        return int(text)
    if _fl is not None:
        body = text[1:] if text[:1] in "+-" else text
        if not body.isdigit():
            raise ValueError(text[:20])
        v = int(_fl.fmpz(body))
        return -v if text.startswith("-") else v
    neg = text.startswith("-")
    body = text.lstrip("+-") if text[:1] in "+-" else text
    if len(text) - len(body) > 1 or not body.isdigit():
        raise ValueError(text[:20])
    value = 0
    step = 10**4000
    head = len(body) % 4000 or 4000
    value = int(body[:head])
    for i in range(head, len(body), 4000):
        value = value * step + int(body[i:i + 4000])
    return -value if neg else value


class _DigitLimit:
    """Per-number digit limit of the verification in progress (set from the model; per thread)."""

    def __init__(self) -> None:
        self._local = threading.local()

    def __getitem__(self, _: int) -> int:
        return getattr(self._local, "value", 10**9)

    def __setitem__(self, _: int, value: int) -> None:
        self._local.value = value


_DIGITS = _DigitLimit()


def _pq(s: Any, name: str) -> tuple[int, int]:
    if not isinstance(s, str):
        raise _Malformed(f"`{name}` entries must be 'p/q' strings, got {type(s).__name__}")
    if len(s) > 2 * _DIGITS[0] + 2:
        a, _, b = s.partition("/")
        raise _TooLarge(f"`{name}` has a number with {max(len(a), len(b)):,} digits; a certificate for this model "
                        f"needs at most {_DIGITS[0]:,} (refused before any arithmetic)")
    a, sep, b = s.partition("/")
    if len(a) > _DIGITS[0] + 1 or len(b) > _DIGITS[0]:
        raise _TooLarge(f"`{name}` has a number with {max(len(a), len(b)):,} digits; a certificate for this model "
                        f"needs at most {_DIGITS[0]:,} (refused before any arithmetic)")
    # the grammar of docs/file_formats.md, strictly: int() would also take "+3", " 3 " and "1_000"
    if not ((a.isdigit() or (a[:1] == "-" and a[1:].isdigit())) and (not sep or b.isdigit())) or not s.isascii():
        raise _Malformed(f"`{name}` has a malformed rational {s!r:.40} (expected 'p/q', decimal digits, an "
                         f"optional leading '-')")
    try:
        p, q = _big(a), (_big(b) if sep else 1)
    except ValueError:
        raise _Malformed(f"`{name}` has a malformed rational {s!r:.40}") from None
    if q <= 0:
        raise _Malformed(f"`{name}` has a non-positive denominator in {s!r:.40}")
    return p, q


def _differ(a: "_Q", b: "_Q") -> str:
    """``a - b`` for a message: a float, or its power of two when a float would show 0 or overflow."""
    n, dn = a.p * b.q - b.p * a.q, a.q * b.q
    e = n.bit_length() - dn.bit_length()
    return f"{n / dn:.3g}" if -1000 < e < 1000 else f"{'-' if n < 0 else ''}about 2^{e}"


class _Q:
    """An exact rational ``p/q`` (q > 0) compared by cross-multiplication: no gcd of big numbers is ever taken."""

    __slots__ = ("p", "q")

    def __init__(self, p: int, q: int) -> None:
        self.p, self.q = int(p), int(q)

    @classmethod
    def of_float(cls, x: float) -> "_Q":
        return cls(*float(x).as_integer_ratio())

    def _cmp(self, o: "_Q") -> int:
        a, b = self.p * o.q, o.p * self.q
        return (a > b) - (a < b)

    def __eq__(self, o: object) -> bool:
        return isinstance(o, _Q) and self._cmp(o) == 0

    def __le__(self, o: "_Q") -> bool:
        return self._cmp(o) <= 0

    def __lt__(self, o: "_Q") -> bool:
        return self._cmp(o) < 0

    def __gt__(self, o: "_Q") -> bool:
        return self._cmp(o) > 0

    __hash__ = None  # type: ignore[assignment]

    def __float__(self) -> float:
        return _approx(self.p, self.q)

    def text(self) -> str:
        g = math.gcd(self.p, self.q) if max(self.p.bit_length(), self.q.bit_length()) <= _BIG else 1
        return f"{_dec(self.p // g)}/{_dec(self.q // g)}"


def _dec_outward(x: _Q, up: bool, digits: int = 12) -> str:
    """``x`` to ``digits`` significant decimal digits, rounded down (``up=False``) or up: a printed lower bound
    is never above the exact one, an upper bound never below (integer arithmetic, any size; ``%g``-like text).

    >>> _dec_outward(_Q(9, 16), False), _dec_outward(_Q(1, 3), True), _dec_outward(_Q(-1, 3), False)
    ('0.5625', '0.333333333334', '-0.333333333334')
    """
    p, q = x.p, x.q
    if p == 0:
        return "0"
    neg, a = p < 0, abs(p)

    def at_least(k: int) -> bool:  # a / q >= 10^k
        return a >= q * 10 ** k if k >= 0 else a * 10 ** (-k) >= q

    k = int(math.floor((a.bit_length() - q.bit_length()) * 0.30102999566398))
    while not at_least(k):
        k -= 1
    while at_least(k + 1):
        k += 1  # now 10^k <= a / q < 10^(k+1)
    sh = digits - 1 - k
    num, den = (a * 10 ** sh, q) if sh >= 0 else (a, q * 10 ** (-sh))
    m, r = divmod(num, den)
    if r and (up != neg):  # the magnitude rounds up: up for a positive value, down (more negative) for a negative one
        m += 1
    if m == 10 ** digits:
        m, k = 10 ** (digits - 1), k + 1
    d = str(m)  # digits digits
    if -5 <= k < digits:
        if k >= 0:
            txt = d[: k + 1] + ("." + d[k + 1:] if d[k + 1:].strip("0") else "")
        else:
            txt = "0." + "0" * (-k - 1) + d
        txt = txt.rstrip("0").rstrip(".") if "." in txt else txt
    else:
        mant = d[0] + ("." + d[1:].rstrip("0") if d[1:].strip("0") else "")
        txt = f"{mant}e{k:+03d}"
    return ("-" if neg else "") + txt


def _approx(p: int, q: int) -> float:
    """``p / q`` rounded to a float (linear in the sizes; +-inf beyond the float range)."""
    if p == 0:
        return 0.0
    e = p.bit_length() - q.bit_length()
    shift = 64 - e  # keep about 64 significant bits in the quotient
    num = abs(p) << shift if shift >= 0 else abs(p) >> -shift if -shift < abs(p).bit_length() else 0
    try:
        v = math.ldexp(float(num // q), -shift)
    except OverflowError:
        v = math.inf
    return -v if p < 0 else v


def _dec(n: int) -> str:
    if abs(n).bit_length() <= 13000:
        return str(n)
    if _fl is not None:
        return str(_fl.fmpz(n))
    return hex(n)  # pragma: no cover - python-flint is a dependency


def _frac(s: Any, name: str) -> _Q:
    return _Q(*_pq(s, name))


def _states(mask: np.ndarray) -> str:
    idx = np.nonzero(mask)[0]
    shown = ", ".join(str(int(i)) for i in idx[:_MAX_LISTED])
    return shown + (f" and {idx.size - _MAX_LISTED} more" if idx.size > _MAX_LISTED else "")


def _seal(d: dict[str, Any]) -> str:
    content = {k: v for k, v in d.items() if k != "seal"}
    blob = json.dumps(content, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(_TAG + blob).hexdigest()


# The inner maximisation is re-derived by each set's VERIFIER side
# (``AmbiguitySet.verify_row_values`` and ``verify_sizes``, in the set's
# module under rcmdp_lp/sets/, written independently of its builder side).
#
# Exactness convention (shared with the builder through the definition of
# the sets, not through code): a float nominal row sums to 1 only within
# 1e-9, so the exact nominal row is the float row divided by its exact sum.
# Integer numerators NP of the rows at any common scale give it as
# NP[r] / sum(NP[r]). The sets return per-row numerators and denominators
# of the row values.
# ---------------------------------------------------------------------------
def _lower_bad(num, drow, dglob, Nw, Npi, Dpi, Nc, Dc, gn, gd, S, A) -> list[bool]:
    """States where ``w_s > sum_a pi (c + gamma (K w)(s, a))`` (rows ``K w = num / (drow dglob)``)."""
    dr = drow.reshape(S, A)
    L = np.lcm.reduce(dr, axis=1) if A > 1 else dr[:, 0].copy()
    share = L[:, None] // dr
    small_c = (Npi * Nc * gd * L[:, None]).sum(axis=1)
    T = small_c * dglob + ((Npi * (gn * Dc) * share) * num.reshape(S, A)).sum(axis=1)  # over Dpi Dc gd dglob L_s
    w_scaled = Nw * ((Dpi * Dc * gd) * L)  # w over dglob: K rows' dglob is Dw
    return np.asarray(w_scaled > T, dtype=bool).tolist()


# ---------------------------------------------------------------------------
def verify(model: RCMDP, certificate: Any, *, policy: Any = None, max_bytes: int | None = None) -> bool:
    """True when every claim of ``certificate`` holds exactly for ``model`` (and ``policy``).

    This answers "is it valid"; whether a valid certificate proves the
    budget ``d0`` is met is ``verify_report(...).proves_budget`` (the deploy
    gate of ``rcmdp verify``). See :func:`verify_report` for the checks.

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import RCMDP, L1Ball, certify, verify
    >>> P = np.array([[[0.5, 0.5]], [[0.5, 0.5]]])
    >>> m = RCMDP(transitions=P, costs=[[0.0], [0.0]], constraint_costs=[0.0, 1.0],
    ...           budget=1.0, gamma=0.5, initial=[1.0, 0.0], ambiguity=L1Ball(0.25))
    >>> verify(m, certify(m, [[1.0], [1.0]])), verify(m.replace(budget=2.0), certify(m, [[1.0], [1.0]]))
    (True, False)
    """
    return verify_report(model, certificate, policy=policy, max_bytes=max_bytes).ok


def verify_report(model: RCMDP, certificate: Any, *, policy: Any = None, max_bytes: int | None = None) -> VerifyReport:
    """Re-derive every claim of a certificate from the model, exactly.

    Checks (docs/certificates.md), each one a line in ``failures`` when it fails:

    - format: schema, version, field types and shapes; the model's digest
      (a certificate for another model fails here) and the seal (the
      SHA-256 of the canonical content, so an edited certificate fails);
    - the policy: finite, non-negative, every row summing to exactly 1 as a
      rational (what :func:`rcmdp_lp.certify` stores; a row summing to
      ``1 - 1e-9`` is not a distribution and fails);
    - the threshold: equal to ``d0`` when its source is ``"budget"``, to the
      upper bound when it is ``"upper"``;
    - upper side: ``T^pi u <= u`` in every state, where the inner maximum is
      recomputed by the exact greedy (L1, L-infinity) or bounded by the
      weighted-L1 dual ``g(lam)`` with the certificate's ``lam >= 0``; and
      ``upper == p0 . u``;
    - lower side: every kernel row is exactly on the simplex (sum 1, entries
      ``>= 0``), within its radius and (``support_only``) on the support;
      ``w <= T^pi_K w`` in every state; and ``lower == p0 . w``;
    - the claims: ``lower <= upper``; "meets" needs ``upper <= threshold``,
      "violates" needs ``lower > threshold``; an exact value needs
      ``lower == exact == upper``.
    - a :class:`ScenarioSet` model: instead of the two sides above, the
      set's own exact checks (``verify_evidence``): ``T_k u_k <= u_k`` for
      every kernel, ``upper == max_k p0 . u_k``, the kernel is exactly
      scenario ``witness``, ``w <= T_witness w`` (docs/certificates.md).

    Parameters
    ----------
    model : RCMDP
    certificate : Certificate or str
        A certificate object (anything with ``to_json()``) or its JSON text.
    policy : array_like, shape (S, A), optional
        The policy the caller means (rows on the simplex within 1e-9). A
        certificate speaks of the policy it holds; given ``policy``, the
        check also fails unless that policy, brought to the canonical form
        that :func:`rcmdp_lp.certify` stores, is this one bit for bit
        ("policy mismatch").
    max_bytes : int, optional
        Largest certificate text accepted (default 256 MiB). Independently,
        each number may have at most as many digits as a genuine certificate
        for this model can need (:func:`rcmdp_lp._limits.rational_digit_limit`;
        for a sparse model above the exact route's size, the float route's,
        which does not grow with ``S``), and oversized input is refused before
        any arithmetic. Evidence fields that the model's set does not read
        must be null or absent.

    Returns
    -------
    VerifyReport
        ``ok`` / ``valid`` (every claim holds) and ``proves_budget`` (it also
        proves ``uhat(p0) <= d0`` for this model's budget), with a one-line
        ``statement`` of what is proven.

    Raises
    ------
    MemoryError
        Out of memory: no verdict (not "invalid": a genuine certificate
        could meet it too). Anything else that cannot be read fails closed.

    References
    ----------
    docs/certificates.md.

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import RCMDP, L1Ball, certify, verify_report
    >>> P = np.array([[[0.5, 0.5]], [[0.5, 0.5]]])
    >>> m = RCMDP(transitions=P, costs=[[0.0], [0.0]], constraint_costs=[0.0, 1.0],
    ...           budget=1.0, gamma=0.5, initial=[1.0, 0.0], ambiguity=L1Ball(0.25))
    >>> verify_report(m.replace(gamma=0.25), certify(m, [[1.0], [1.0]])).failures[0][:30]
    'model digest mismatch: the cer'
    """
    if not isinstance(model, RCMDP):
        raise ValueError(f"`model` must be an RCMDP, got {type(model).__name__}")
    limit = MAX_FILE_BYTES if max_bytes is None else check_max_bytes(max_bytes)
    if isinstance(certificate, (str, bytes)):
        text = certificate
    elif callable(getattr(certificate, "to_json", None)):
        text = certificate.to_json()
    else:
        raise ValueError(f"`certificate` must be a Certificate or its JSON text, got {type(certificate).__name__}")
    expected = None
    canon_error = None
    if policy is not None:
        expected = as_float_array(policy, "policy")
        if expected.shape != (model.S, model.A):
            raise ValueError(f"`policy` must have shape ({model.S}, {model.A}), got shape {expected.shape}")
        given = normalize_rows(check_stochastic(expected, "policy"))
        expected = exact_simplex_rows(given)  # the canonical form: a definition shared with the builder
        # checked here on its own terms, independently of how exact_simplex_rows computes it: every entry
        # within (A + 2) 2^-53 of the given row divided by its float sum (docs/certificates.md)
        near = np.abs(expected - given / given.sum(axis=1, keepdims=True))
        if not (near <= (model.A + 2) * 2.0 ** -53).all():  # fails closed, below
            canon_error = (f"policy canonicalisation: the exact-simplex form of the given policy is not within "
                           f"(A + 2) 2^-53 of its rows (largest difference {float(near.max()):.3g})")
    t0 = time.perf_counter()
    fails: list[str] = []
    info: dict[str, Any] = {}
    d0 = _Q.of_float(model.budget)
    if len(text) > limit:
        fails.append(f"malformed certificate: {len(text):,} bytes, more than the limit of {limit:,}")
    elif (why := certificate_count_error(text, model.S, model.A, model.ambiguity.verify_value_rows(),
                                         kernel_entries=kernel_entries_of(model))):
        fails.append(f"malformed certificate: {why}")  # refused before parsing (json.loads could cost gigabytes)
    else:
        _DIGITS[0] = _digit_limit(model)
        try:
            _check(model, text, fails, expected, info)
        except _Malformed as exc:
            fails.append(f"malformed certificate: {exc}")
        except MemoryError:  # no verdict, not "invalid": a genuine certificate could meet it (CLI: exit 3)
            raise
        except Exception as exc:  # noqa: BLE001 - a verifier fails closed on anything it cannot read
            fails.append(f"malformed certificate: {type(exc).__name__}: {exc}")
    if canon_error is not None:
        fails.append(canon_error)
    ok = not fails
    thr, which, verdict = info.get("thr"), info.get("which"), info.get("verdict")
    proves = bool(ok and which == "constraint" and verdict == "meets" and thr is not None and thr == d0)
    statement = _statement(ok, proves, info, d0, len(fails))
    return VerifyReport(
        ok=ok, failures=fails, seconds=time.perf_counter() - t0, proves_budget=proves, statement=statement,
        verdict=verdict, which=which, threshold=None if thr is None else thr.text(),
        threshold_source=info.get("source"), lower=None if "lower" not in info else info["lower"].text(),
        upper=None if "upper" not in info else info["upper"].text(), d0=d0.text(), model_digest=model.digest(),
        policy_sha256=info.get("policy_sha256"),
    )


def _digit_limit(model: RCMDP) -> int:
    """Most decimal digits a number of a genuine certificate of ``model`` can have.

    The exact route's values grow with ``S`` (Hadamard's bound, :func:`rcmdp_lp._limits.rational_digit_limit`).
    A sparse model above ``EXACT_PI_MAX_STATES`` states has float-route certificates only (the builder refuses
    the exact route there): floats, a dyadic shift and the exact greedy rows, whose sizes do not grow with
    ``S`` (38 digits measured at ``S = 2000``), so the limit is the one of an 8-state model of the same data,
    about 6,000 digits. Without it, one hostile value with a 2-megabit denominator, inside the
    ``S``-proportional limit, put every value of ``u`` over that denominator (gigabytes at ``S = 1000``).
    """
    from ._sparse_cert import EXACT_PI_MAX_STATES

    states = 0 if model.is_sparse and model.S > EXACT_PI_MAX_STATES else model.S
    return rational_digit_limit(states, model.A, model_bits(model))


def _statement(ok: bool, proves: bool, info: dict[str, Any], d0: _Q, nfail: int) -> str:
    """One line: what a certificate proves."""
    if not ok:
        return f"proves nothing: the certificate is invalid ({nfail} failure(s))"
    sym = "uhat(p0)" if info["which"] == "constraint" else "vhat(p0)"
    thr = info["thr"]
    # outward rounding, as certify prints it: the printed bracket is still a true one
    bracket = f"{_dec_outward(info['lower'], False)} <= {sym} <= {_dec_outward(info['upper'], True)}"
    # a threshold is printed rounded the way that keeps the sentence true: up after "<=", down after ">"; the
    # model's own budget is a float and is named by its shortest repr (3.2, not 3.20000000001)
    if proves:
        return f"proves {sym} <= d0 = {float(d0)!r}, the model's budget ({bracket})"
    if info["which"] == "cost":
        if info.get("source") != "upper":  # a threshold given: what the cost certificate decides about it
            rel = (f"{sym} > {_dec_outward(thr, False)}" if info["verdict"] == "violates"
                   else f"{sym} <= {_dec_outward(thr, True)}")
            return f"proves {rel} = t ({bracket}); it says nothing about the budget d0"
        return f"proves the cost bracket {bracket}; it says nothing about the budget d0"
    if info["verdict"] == "violates":
        if thr == d0:
            return f"proves {sym} > {float(d0)!r} = d0, the model's budget: the budget is VIOLATED ({bracket})"
        return f"proves {sym} > {_dec_outward(thr, False)} = t, which is not the model's budget ({bracket})"
    return (f"proves {sym} <= t = {_dec_outward(thr, True)}, which is not the model's budget d0 = "
            f"{float(d0)!r} ({bracket})")


def _check(model: RCMDP, text: str | bytes, fails: list[str], expected: np.ndarray | None, info: dict[str, Any]) -> None:
    try:
        d = json.loads(text, object_pairs_hook=unique_keys)
    except json.JSONDecodeError as exc:
        raise _Malformed(f"not valid JSON ({exc})") from None
    except ValueError as exc:  # a repeated key
        raise _Malformed(f"not valid JSON ({exc})") from None
    if not isinstance(d, dict):
        raise _Malformed("the JSON is not an object")
    if d.get("schema") != _SCHEMA or type(d.get("version")) is not int or d.get("version") != _VERSION:
        raise _Malformed(f"schema/version must be {_SCHEMA!r}/{_VERSION}, got {d.get('schema')!r:.60}/{d.get('version')!r:.60}")
    extra = sorted(set(d) - _FIELDS)
    if extra:  # the verifier's own list: a field nothing checks could still mislead a reader of the file
        raise _Malformed(f"unknown certificate field(s) {[k[:60] for k in extra[:10]]}")
    S, A = model.S, model.A
    if d.get("S") != S or d.get("A") != A:
        raise _Malformed(f"certificate is for S={d.get('S')!r:.40}, A={d.get('A')!r:.40}, the model has S={S}, A={A}")
    digest = model.digest()
    if d.get("model_digest") != digest:
        fails.append(
            f"model digest mismatch: the certificate is for model {str(d.get('model_digest'))[:16]}..., "
            f"this model is {digest[:16]}..."
        )
    if d.get("seal") != _seal(d):
        fails.append("seal mismatch: the certificate content was changed after it was built")
    iters = d.get("iterations")
    if type(iters) is not int or iters < 0:  # what Certificate.from_json requires: a field a reader sees
        raise _Malformed(f"`iterations` must be a non-negative integer, got {iters!r:.60}")
    method = d.get("method")
    if not isinstance(method, str) or len(method) > 200:  # a description, but one a reader sees: short text
        raise _Malformed(f"`method` must be a string of at most 200 characters, got {method!r:.60}")
    which = d.get("which")
    if which not in ("cost", "constraint"):
        raise _Malformed(f"`which` must be 'cost' or 'constraint', got {which!r:.60}")
    verdict = d.get("verdict")
    if verdict not in ("meets", "violates"):
        raise _Malformed(f"`verdict` must be 'meets' or 'violates', got {verdict!r:.60}")
    ev = d.get("evidence")
    if not isinstance(ev, dict):
        raise _Malformed("`evidence` must be an object")
    if set(ev) - _EVIDENCE_FIELDS:
        raise _Malformed(f"unknown `evidence` field(s) {[k[:60] for k in sorted(set(ev) - _EVIDENCE_FIELDS)[:10]]}")
    pol = d.get("policy")
    if not isinstance(pol, list) or len(pol) != S or any(not isinstance(r, list) or len(r) != A for r in pol):
        raise _Malformed(f"`policy` must be {S} x {A}")
    try:
        pif = np.array([[float.fromhex(x) for x in r] for r in pol], dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise _Malformed("`policy` entries must be finite float.hex strings") from None
    if not np.isfinite(pif).all():
        raise _Malformed("`policy` entries must be finite")
    info["policy_sha256"] = policy_sha256(pif)
    if expected is not None and not np.array_equal(pif, expected):
        s_, a_ = (int(x) for x in np.argwhere(pif != expected)[0])
        fails.append(f"policy mismatch: the certificate is for another policy (first difference at [{s_}, {a_}]: "
                     f"{float(pif[s_, a_])!r} in the certificate, {float(expected[s_, a_])!r} given)")
    thr = _frac(d.get("threshold"), "threshold")
    lower = _frac(d.get("lower"), "lower")
    upper = _frac(d.get("upper"), "upper")
    exact = None if d.get("exact") is None else _frac(d.get("exact"), "exact")
    info.update(which=which, verdict=verdict, thr=thr, lower=lower, upper=upper, source=d.get("threshold_source"))
    Nu, Du = _rationals(ev.get("u"), (S,), "evidence.u")
    Nw, Dw = _rationals(ev.get("w"), (S,), "evidence.w")
    amb = model.ambiguity
    sparse = model.is_sparse  # CSR rows: rcmdp_lp._sparse_verify
    if sparse:
        if not _sv.checks_sparse(amb):
            raise _Malformed(f"certificates of sparse models are checked for the sets with exact sparse rows "
                             f"(kinds {', '.join(_sv.sparse_kinds())}), the model has {type(amb).__name__}")
        if ev.get("kernel_csr") is None:
            raise _Malformed("`evidence.kernel_csr` is required for a model with sparse transitions")
    elif ev.get("kernel_csr") is not None:
        raise _Malformed("`evidence.kernel_csr` is for models with sparse transitions; this model is dense")
    if sparse or (amb.rectangularity == "none" and ev.get("kernel") is None):
        NK = DK = None  # sparse: the CSR witness (below); "none": the set reads the witness kernel itself
    else:
        NK, DK = _rational_rows(ev.get("kernel"), (S, A, S), "evidence.kernel")
    if amb.rectangularity not in ("sa", "none") and not amb.has_joint_worst_case():
        # "none" sets check their own evidence (verify_evidence); "s" sets need the joint per-state worst case
        raise _Malformed(f"certificates of this format are for s,a-rectangular sets, the model's "
                         f"{type(amb).__name__} is {amb.rectangularity!r}")
    weighted = amb.needs_multipliers
    # evidence that nothing below reads must be null or absent: a field nothing checks could mislead a reader,
    # and it would be parsed (memory) for nothing. Sets that check their own evidence ("none") read theirs.
    unread = ((() if weighted else ("lam",)) + (("kernel",) if sparse else ())
              + (("per_kernel_u", "witness", "kernel_sha256") if amb.rectangularity != "none" else ()))
    junk = [k for k in unread if ev.get(k) is not None]
    if junk:
        raise _Malformed(f"`evidence` field(s) {junk} must be null or absent for this model ({type(amb).__name__}, "
                         f"{'sparse' if sparse else 'dense'} transitions): nothing checks them")
    lam_raw = ev.get("lam")
    if weighted and lam_raw is None:
        raise _Malformed(f"`evidence.lam` is required for a {type(amb).__name__} model")

    # ---- model data, exactly ----------------------------------------------
    if not sparse:
        NP, _ = _floats(model.transitions.reshape(S * A, S))
        mass = NP.sum(axis=1)
    Npsi, Dpsi = _floats(np.ascontiguousarray(model.radius).reshape(-1))
    gam = Fraction(model.gamma)
    N0, D0 = _floats(model.initial)
    D0 = int(sum(int(x) for x in N0))  # p0 divided by its exact sum, like the rows (docs/certificates.md)
    src = d.get("threshold_source")

    # ---- policy: a distribution in every state, exactly --------------------
    Npi, Dpi = _floats(pif)
    if (pif < 0).any():
        fails.append("policy: entries must be >= 0")
    off_rows = np.asarray(Npi.sum(axis=1) != Dpi, dtype=bool)
    if off_rows.any():
        fails.append(f"policy: {int(off_rows.sum())} row(s) do not sum to exactly 1 (first state "
                     f"{int(np.argmax(off_rows))}); certify stores rows normalised onto the exact simplex")

    # ---- threshold ----------------------------------------------------------
    if src == "budget":
        if which != "constraint":
            fails.append("threshold: source 'budget' is only valid for which='constraint'")
        if thr != _Q.of_float(model.budget):
            fails.append(f"threshold {float(thr)!r} is not the model's budget d0 = {model.budget!r}")
    elif src == "upper":
        if thr != upper:
            fails.append("threshold: source 'upper' but threshold != upper")
    elif src != "given":
        raise _Malformed(f"`threshold_source` must be 'budget', 'given' or 'upper', got {src!r:.60}")

    Nc, Dc = _floats(model.stage_costs(which))
    gn, gd = gam.numerator, gam.denominator
    if amb.rectangularity == "none":  # the set's verifier side checks its evidence (ScenarioSet: per kernel)
        amb.verify_evidence(model, ev, SimpleNamespace(
            Npi=Npi, Dpi=Dpi, Nc=Nc, Dc=Dc, gn=gn, gd=gd, N0=N0, D0=D0, Nu=Nu, Du=Du, Nw=Nw, Dw=Dw, NK=NK, DK=DK,
            upper=upper, lower=lower), fails)
        _claims(verdict, thr, lower, upper, exact, fails)
        return

    def bellman(num: np.ndarray, drow: np.ndarray, dglob: int, Nt: np.ndarray, Dt: int) -> list[bool]:
        """States where ``sum_a pi (c + gamma B) > t`` for rows ``B = num / (drow * dglob)``, ``t = Nt / Dt``.

        Integer arithmetic only: state s is scaled by ``L_s = lcm_a drow(s, a)``
        (small: the denominators of the rows), so no gcd of big numbers is taken.
        """
        dr = drow.reshape(S, A)
        L = np.lcm.reduce(dr, axis=1) if A > 1 else dr[:, 0].copy()
        share = L[:, None] // dr  # L_s / drow(s, a)
        # T_s * (Dpi Dc gd L_s dglob) = dglob * sum_a Npi Nc gd L_s + sum_a (Npi gn Dc share) num
        # (small factors are multiplied first: one big product per row and per state)
        small_c = (Npi * Nc * gd * L[:, None]).sum(axis=1)
        big = ((Npi * (gn * Dc) * share) * num.reshape(S, A)).sum(axis=1)
        if dglob % Dt == 0:  # t's denominator divides the rows' (u against its own rows): cancelled, so that
            # every product is a big number times a small one; a hostile u with one huge denominator made each
            # state two big-by-big products (minutes at S = 300, gigabytes at S = 1000)
            lhs = small_c * dglob + big
            rhs = Nt * ((Dpi * Dc * gd * (dglob // Dt)) * L)
        else:
            lhs = (small_c * dglob + big) * Dt
            rhs = Nt * ((Dpi * Dc * gd * dglob) * L)
        return np.asarray(lhs > rhs, dtype=bool).tolist()

    def listed(bad: list[bool]) -> str:
        return _states(np.array(bad, dtype=bool))

    if sparse:
        _sparse_sides(model, ev, bellman, listed, Npsi, Dpsi, Nu, Du, Nw, Dw, N0, D0, upper, lower,
                      Npi, Dpi, Nc, Dc, gn, gd, fails)
        _claims(verdict, thr, lower, upper, exact, fails)
        return

    # ---- upper side: T^pi u <= u ------------------------------------------
    lam = None
    if weighted:
        Nl, Dl = _rationals(lam_raw, (S, A), "evidence.lam")
        Nl = Nl.reshape(-1)
        if (Nl < 0).any():
            fails.append(f"lam: multipliers must be >= 0 (negative in {int((Nl < 0).sum())} rows)")
        lam = (Nl, Dl)
    # the set's verifier side: exact upper bounds on max_p p.u per row
    num, drow, dglob = amb.verify_policy_row_values(NP, Npsi, Dpsi, Nu, Du, lam, Npi, Dpi, S, A)
    bad = bellman(num, drow, dglob, Nu, Du)
    if any(bad):
        fails.append(f"upper side: T^pi u <= u fails in {sum(bad)} state(s): {listed(bad)}")
    pu = _Q(int(N0.dot(Nu)), D0 * Du)
    if pu != upper:
        fails.append(f"upper side: stored upper {float(upper)!r} is not p0 . u = {float(pu)!r} "
                     f"(by {_differ(upper, pu)})")

    # ---- lower side: K in the set, w <= T^pi_K w ---------------------------
    if (NK < 0).any():
        fails.append(f"kernel: negative entries in {int((NK < 0).any(axis=1).sum())} row(s)")
    off = np.asarray(NK.sum(axis=1) != DK, dtype=bool)
    if off.any():
        fails.append(f"kernel: {int(off.sum())} row(s) do not sum to exactly 1 (first row {int(np.argmax(off))})")
    dev = NK * mass[:, None] - NP * DK[:, None]  # K - pbar, unit 1 / (DK * mass) per row
    dev = np.where(np.asarray(dev < 0, dtype=bool), -dev, dev)
    size, scale = amb.verify_sizes(dev, DK * mass, S, A)  # the set's exact norm of K - pbar (verifier side)
    out = np.asarray(size * Dpsi > Npsi * scale, dtype=bool)
    if out.any():
        fails.append(f"kernel: {int(out.sum())} row(s) lie outside their {amb.kind} ball (first row {int(np.argmax(out))})")
    if amb.support_only:
        leak = (np.asarray(NP == 0, dtype=bool) & np.asarray(NK != 0, dtype=bool)).any(axis=1)
        if leak.any():
            fails.append(f"kernel: {int(leak.sum())} row(s) put mass off the nominal support")
    # w <= T_K w  <=>  -T_K w <= -w : reuse the comparison with negated data
    bad = _lower_bad(_matvec(NK, Nw), DK, Dw, Nw, Npi, Dpi, Nc, Dc, gn, gd, S, A)
    if any(bad):
        fails.append(f"lower side: w <= T^pi_K w fails in {sum(bad)} state(s): {listed(bad)}")
    pw = _Q(int(N0.dot(Nw)), D0 * Dw)
    if pw != lower:
        fails.append(f"lower side: stored lower {float(lower)!r} is not p0 . w = {float(pw)!r} "
                     f"(by {_differ(lower, pw)})")

    _claims(verdict, thr, lower, upper, exact, fails)


def _sparse_sides(model, ev, bellman, listed, Npsi, Dpsi, Nu, Du, Nw, Dw, N0, D0, upper, lower,
                  Npi, Dpi, Nc, Dc, gn, gd, fails) -> None:
    """Both sides of a sparse model's certificate on CSR rows (docs/certificates.md, "Sparse models")."""
    S, A = model.S, model.A
    amb = model.ambiguity
    P = model.transitions
    Pptr = np.asarray(P.indptr, dtype=np.int64)
    Pidx = np.asarray(P.indices, dtype=np.int64)
    NP, _ = _floats(np.asarray(P.data))
    Npsi = Npsi.reshape(-1)
    if Npsi.size != S * A:
        Npsi = np.broadcast_to(Npsi, (S * A,)).copy()
    # ---- upper side: T^pi u <= u, the inner maximum by the exact greedy on CSR rows
    num, drow, dglob = amb.verify_row_values_csr(Pptr, Pidx, NP, Npsi, Dpsi, Nu, Du, S, A)
    bad = bellman(num, drow, dglob, Nu, Du)
    if any(bad):
        fails.append(f"upper side: T^pi u <= u fails in {sum(bad)} state(s): {listed(bad)}")
    pu = _Q(int(N0.dot(Nu)), D0 * Du)
    if pu != upper:
        fails.append(f"upper side: stored upper {float(upper)!r} is not p0 . u = {float(pu)!r} "
                     f"(by {_differ(upper, pu)})")
    # ---- lower side: every witness row exactly in its ball, w <= T^pi_K w
    Kptr, Kidx, NK, DK = _sv.read_kernel(ev.get("kernel_csr"), S, A, kernel_entries_of(model))
    if (NK < 0).any():
        fails.append(f"kernel: negative entries in {len(set(np.repeat(np.arange(S * A), np.diff(Kptr))[np.asarray(NK < 0, dtype=bool)].tolist()))} row(s)")
    sums = _sv._rowsum(NK, Kptr)
    off = np.asarray(sums != DK, dtype=bool)
    if off.any():
        fails.append(f"kernel: {int(off.sum())} row(s) do not sum to exactly 1 (first row {int(np.argmax(off))})")
    out = np.asarray(amb.verify_outside_csr(Pptr, Pidx, NP, Kptr, Kidx, NK, DK, Npsi, Dpsi, S, A), dtype=bool)
    if out.any():
        fails.append(f"kernel: {int(out.sum())} row(s) lie outside their {amb.kind} ball (first row {int(np.argmax(out))})")
    if amb.support_only:
        leak = _sv.off_support(Pptr, Pidx, NP, Kptr, Kidx, NK)
        if leak.any():
            fails.append(f"kernel: {int(leak.sum())} row(s) put mass off the nominal support")
    bad = _lower_bad(_sv.kernel_values(Kptr, Kidx, NK, Nw), DK, Dw, Nw, Npi, Dpi, Nc, Dc, gn, gd, S, A)
    if any(bad):
        fails.append(f"lower side: w <= T^pi_K w fails in {sum(bad)} state(s): {listed(bad)}")
    pw = _Q(int(N0.dot(Nw)), D0 * Dw)
    if pw != lower:
        fails.append(f"lower side: stored lower {float(lower)!r} is not p0 . w = {float(pw)!r} "
                     f"(by {_differ(lower, pw)})")


def _claims(verdict: str, thr: _Q, lower: _Q, upper: _Q, exact: _Q | None, fails: list[str]) -> None:
    """The claims: ``lower <= upper``, the verdict against the threshold, an exact value inside the bracket."""
    if lower > upper:
        fails.append("bracket: lower > upper")
    if verdict == "meets" and not upper <= thr:
        fails.append(f"verdict 'meets' needs upper <= threshold, but {float(upper)!r} > {float(thr)!r}")
    if verdict == "violates" and not lower > thr:
        fails.append(f"verdict 'violates' needs lower > threshold, but {float(lower)!r} <= {float(thr)!r}")
    if exact is not None and not (lower == exact and exact == upper):
        fails.append("exact value: lower == exact == upper does not hold")
