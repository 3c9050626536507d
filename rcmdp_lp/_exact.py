"""Exact rational helpers for the certificate BUILDER (docs/certificates.md).

Only the certificate builder uses this module (:mod:`rcmdp_lp._certify` and
the builder side of each set module in :mod:`rcmdp_lp.sets`); the verifier
(:mod:`rcmdp_lp._verify` and the sets' ``verify_*`` methods) has its own,
independently written, exact code.

Representation: a :class:`QA` is an array of rationals with ONE common
denominator, ``values = N / D`` with ``N`` a numpy object array of Python
ints and ``D`` a positive Python int. Floats are dyadic, so a float array
becomes ``N / 2**E`` exactly (``numpy.frexp`` splits every float into a
53-bit integer mantissa and an exponent); elementwise object-array
arithmetic then runs in numpy's C loops over Python big ints, which keeps
the exact work vectorised (no Python loop over rows or states).
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Any, Iterable, Sequence

import numpy as np

try:  # optional fast exact linear algebra
    import flint as _flint
except Exception:  # pragma: no cover - flint is installed in the project venv
    _flint = None

__all__ = ["QA", "RowQ", "solve", "ceil_dyadic", "HAVE_FLINT"]

HAVE_FLINT = _flint is not None


def _pow2(e: int) -> int:
    return 1 << e


def exact_initial(p0: Any) -> "QA":
    """``p0`` divided by its exact sum, as ``N / D`` (``D = sum N``): the initial distribution of the exact routes.

    The model accepts an initial distribution that sums to 1 only up to
    rounding (and leaves it untouched when it is within ``8 eps S``); taken
    literally, a sum of ``1 - 1e-12`` would understate every value by that
    fraction, which a certificate of a budget that close to the value would
    turn into a false proof. The nominal rows are normalised the same way.
    """
    q = QA.from_float(p0)
    return QA(q.N, int(sum(int(x) for x in q.N.reshape(-1))))


class QA:
    """Rational array ``N / D`` with a common denominator (builder only)."""

    __slots__ = ("N", "D")

    def __init__(self, N: np.ndarray, D: int) -> None:
        self.N = N
        self.D = int(D)

    # -- construction ------------------------------------------------------
    @staticmethod
    def from_float(x: Any) -> "QA":
        """Exact conversion of a float64 array (every float is ``m 2^e``)."""
        x = np.asarray(x, dtype=np.float64)
        m, e = np.frexp(x)
        M = (m * 9007199254740992.0).astype(np.int64)  # m * 2**53, exact
        k = 53 - e.astype(np.int64)  # x = M / 2**k
        nz = M != 0
        E = max(int(k[nz].max()), 0) if nz.any() else 0  # k < 0 for |x| >= 2**53: integers, D = 1
        shift = np.where(nz, E - k, 0)
        if (shift < 0).any():  # pragma: no cover - impossible: E >= k on nonzeros
            raise ArithmeticError("negative shift")
        N = np.left_shift(M.astype(object), shift.astype(object))
        return QA(np.asarray(N, dtype=object).reshape(x.shape), _pow2(E))

    @staticmethod
    def from_fracs(values: Iterable[Fraction], shape: Sequence[int] | None = None) -> "QA":
        vals = [Fraction(v) for v in values]
        dens = [v.denominator for v in vals]
        if _flint is not None and dens and max(d.bit_length() for d in dens) > 4096:
            Df = _flint.fmpz(1)
            for d in set(dens):
                Df = Df.lcm(_flint.fmpz(d))
            nums = [int(_flint.fmpz(v.numerator) * (Df // _flint.fmpz(v.denominator))) for v in vals]
            D = int(Df)
        else:
            D = math.lcm(*dens) if vals else 1
            nums = [v.numerator * (D // v.denominator) for v in vals]
        N = np.array(nums + [None], dtype=object)[:-1]
        if shape is not None:
            N = N.reshape(shape)
        return QA(N, D)

    @staticmethod
    def scalar(q: Fraction | float) -> "QA":
        q = Fraction(q)
        return QA(np.array(q.numerator, dtype=object), q.denominator)

    # -- arithmetic --------------------------------------------------------
    def _align(self, other: "QA") -> tuple[np.ndarray, np.ndarray, int]:
        if self.D == other.D:
            return self.N, other.N, self.D
        L = math.lcm(self.D, other.D)
        return self.N * (L // self.D), other.N * (L // other.D), L

    def __add__(self, other: "QA") -> "QA":
        a, b, L = self._align(other)
        return QA(a + b, L)

    def __sub__(self, other: "QA") -> "QA":
        a, b, L = self._align(other)
        return QA(a - b, L)

    def __mul__(self, other: "QA") -> "QA":
        return QA(self.N * other.N, self.D * other.D)

    def sum(self, axis: int) -> "QA":
        return QA(self.N.sum(axis=axis), self.D)

    def rowdot(self, v: "QA") -> "QA":
        """``self (R, S) @ v (S,)`` exactly."""
        return QA(self.N.dot(v.N), self.D * v.D)

    def reshape(self, *shape: int) -> "QA":
        return QA(self.N.reshape(*shape), self.D)

    def __getitem__(self, idx: Any) -> "QA":
        return QA(self.N[idx], self.D)

    def max(self) -> Fraction:
        return Fraction(int(self.N.max()), self.D)

    def fracs(self) -> np.ndarray:
        """Object array of reduced :class:`Fraction` entries."""
        D = self.D
        flat = [Fraction(int(n), D) for n in self.N.reshape(-1)]
        out = np.empty(len(flat), dtype=object)
        out[:] = flat
        return out.reshape(self.N.shape)

    def to_float(self) -> np.ndarray:
        return np.array([float(Fraction(int(n), self.D)) for n in self.N.reshape(-1)]).reshape(self.N.shape)

    def dot_vec(self, p: "QA") -> Fraction:
        """``p . self`` for two vectors, as a Fraction."""
        return Fraction(int(self.N.dot(p.N)), self.D * p.D)


def matvec(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Exact ``M @ v`` for integer object arrays (python-flint when ``v`` has huge entries)."""
    if _flint is not None and v.size and max(abs(int(x)).bit_length() for x in v) > 4096:
        R, S = M.shape
        C = _flint.fmpz_mat(R, S, [int(x) for x in M.reshape(-1)]) * _flint.fmpz_mat(S, 1, [int(x) for x in v])
        out = np.empty(R, dtype=object)
        out[:] = [int(C[i, 0]) for i in range(R)]
        return out
    return M.dot(v)


def _reduced(p: int, q: int) -> Fraction:
    """A Fraction from an already reduced pair (skips the gcd where Python allows it)."""
    try:
        return Fraction(p, q, _normalize=False)
    except TypeError:  # pragma: no cover - Python >= 3.12 dropped the keyword
        return Fraction(p, q)


def ceil_dyadic(q: Fraction, bits: int = 64) -> Fraction:
    """The smallest multiple of ``2**-m`` that is ``>= q``, with ``m`` giving ~``bits`` significant bits."""
    q = Fraction(q)
    if q <= 0:
        return Fraction(0)
    m = max(bits, bits - q.numerator.bit_length() + q.denominator.bit_length())
    return Fraction(-((-q.numerator * (1 << m)) // q.denominator), 1 << m)


# ---------------------------------------------------------------------------
# exact worst-case rows (docs/sets.md), against a fixed order of the values
# ---------------------------------------------------------------------------
# Convention for exactness: a float nominal row sums to 1 only within 1e-9,
# so its exact version is the row divided by its exact sum (the identity
# when the float row already sums to 1 exactly). Kernel rows therefore carry
# per-row denominators: a :class:`RowQ` holds integer rows ``N (R, S)`` and
# positive denominators ``D (R,)``, ``K[r] = N[r] / D[r]``.
class RowQ:
    """Rational rows with one denominator per row (builder only)."""

    __slots__ = ("N", "D")

    def __init__(self, N: np.ndarray, D: np.ndarray) -> None:
        self.N = N
        self.D = D

    def dot(self, v: QA) -> np.ndarray:
        """Row values ``K[r] . v`` as an object array of Fractions."""
        num = self.N.dot(v.N)
        return _fracs(num, self.D * v.D)

    def fracs(self) -> np.ndarray:
        R, S = self.N.shape
        out = np.empty((R, S), dtype=object)
        for r in range(R):  # one Fraction per entry; rows only set the denominator
            d = int(self.D[r])
            out[r] = [Fraction(int(n), d) for n in self.N[r]]
        return out

    def to_float(self) -> np.ndarray:
        return self.fracs().astype(np.float64)


def _fracs(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    out = np.empty(len(num), dtype=object)
    out[:] = [Fraction(int(n), int(d)) for n, d in zip(num, den)]
    return out


def _rank(order: np.ndarray) -> np.ndarray:
    rank = np.empty(order.size, dtype=np.intp)
    rank[order] = np.arange(order.size)
    return rank


# ---------------------------------------------------------------------------
# exact linear solve
# ---------------------------------------------------------------------------
def _solve_fraction(M: list[list[int]], b: list[int]) -> list[Fraction]:
    """Gauss-Jordan elimination on Fractions (pure Python fallback)."""
    n = len(b)
    A = [[Fraction(x) for x in row] + [Fraction(bb)] for row, bb in zip(M, b)]
    for col in range(n):
        piv = next((r for r in range(col, n) if A[r][col] != 0), None)
        if piv is None:
            raise ZeroDivisionError("singular system")
        A[col], A[piv] = A[piv], A[col]
        pr = A[col]
        inv = 1 / pr[col]
        pr[:] = [x * inv for x in pr]
        for r in range(n):
            if r != col:
                f = A[r][col]
                if f:
                    row = A[r]
                    A[r] = [x - f * y for x, y in zip(row, pr)]
    return [A[r][n] for r in range(n)]


def solve(M: np.ndarray, b: np.ndarray, *, backend: str = "auto") -> tuple[list[Fraction], str]:
    """Solve ``M x = b`` exactly for integer ``M (n, n)`` and ``b (n,)`` (object arrays).

    Uses python-flint's ``fmpq_mat.solve`` when available (``backend="auto"``
    or ``"flint"``), else Gauss-Jordan on :class:`Fraction` (``"fraction"``).
    Returns the solution and the backend used.
    """
    n = len(b)
    Ml = [[int(x) for x in row] for row in M]
    bl = [int(x) for x in b]
    if backend in ("auto", "flint") and _flint is not None:
        Mq = _flint.fmpq_mat(n, n, [x for row in Ml for x in row])
        bq = _flint.fmpq_mat(n, 1, bl)
        x = Mq.solve(bq)
        return [_reduced(int(x[i, 0].p), int(x[i, 0].q)) for i in range(n)], "flint"  # flint reduces
    if backend == "flint":
        raise RuntimeError("python-flint is not installed")
    return _solve_fraction(Ml, bl), "fraction"


# The set-specific exact rows moved to the set modules (rcmdp_lp.sets.l1,
# linf, weighted_l1); the old names still resolve here.
_MOVED = {"l1_rows": "l1", "linf_rows": "linf", "weighted_project": "weighted_l1", "weighted_dual": "weighted_l1",
          "weighted_exact_rows": "weighted_l1", "weighted_kink_rows": "weighted_l1", "_g_exact": "weighted_l1",
          "_wl1_primal_at": "weighted_l1"}


def __getattr__(name: str) -> Any:
    if name in _MOVED:
        import importlib

        return getattr(importlib.import_module(f"rcmdp_lp.sets.{_MOVED[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
