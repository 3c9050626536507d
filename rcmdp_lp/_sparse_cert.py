"""Certificates of sparse models: the BUILDER side on CSR rows (docs/certificates.md, "Sparse models").

:func:`rcmdp_lp.certify` calls :func:`certify_sparse` for a model whose
transitions are stored sparse (``model.is_sparse``). The route is the dense
float-bracket route of :mod:`rcmdp_lp._certify`, with every exact step done
on the CSR rows (work and memory grow with ``nnz``, never with ``S^2 A``):

1. float adversary policy iteration (:func:`rcmdp_lp.robust_evaluate`,
   ``method="pi"``) gives values ``v``;
2. the exact greedy of the L1 ball against ``v`` on every CSR row (integer
   arithmetic, one common unit per row, vectorised over the nonzeros): a
   witness kernel ``K`` exactly inside the set whose row values ``K_r . v``
   are exactly ``max_{p in set_r} p . v`` (the greedy is exact);
3. ``u = v + k_up`` and ``w = v - k_dn`` with ``k`` the dyadic round-up of
   ``max(+-(T^pi v - v), 0) / (1 - gamma sigma)``, so ``T^pi u <= u`` and
   ``w <= T^pi_K w`` hold exactly;
4. when the bracket does not decide the threshold, exact rational adversary
   policy iteration runs on the dense view, for models up to
   :data:`EXACT_PI_MAX_STATES` states (the exact dense solve grows like
   ``S^3``; above it ``certify`` refuses with a clear error).

The witness is stored as rational CSR (:class:`RationalCSR`; the certificate
field ``evidence.kernel_csr``, docs/file_formats.md). The verifier
(:mod:`rcmdp_lp._verify` with :mod:`rcmdp_lp._sparse_verify`) re-derives all
of it independently; this module is never imported there.

Sets: :class:`rcmdp_lp.L1Ball` (``support_only`` or not). Other sets on a
sparse model are refused (``ValueError``) until their exact CSR rows exist.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from ._errors import RcmdpError
from ._exact import QA, RowQ, _reduced, ceil_dyadic, exact_initial

__all__ = ["RationalCSR", "EXACT_PI_MAX_STATES", "l1_exact_rows_csr", "certify_sparse", "sparse_supported"]

#: Largest ``S`` for which a sparse model's undecided bracket goes to exact
#: rational adversary policy iteration (on the dense view, python-flint
#: solves). Measured (validation/results/sparse_cert/exact.txt): 45 s at
#: S = 200, A = 4 on the loaded 2-core machine; the exact solve grows like
#: S^3 to S^4 (its denominators grow with S), so S = 10^3 would take hours.
EXACT_PI_MAX_STATES = 300

#: Float values of models with at most this many dense entries come from the dense view.
_DENSE_VIEW_MAX = 2**18

#: ``evidence.kernel_csr.encoding`` of the compact form: numerators and denominators as space-joined decimal strings.
JOINED = "joined"
_NOT_DECIMAL = re.compile(r"[^0-9 \-]")

def sparse_supported(amb: Any) -> bool:
    """True when certificates of a sparse model with this ambiguity set are built (and verified).

    The set declares it (``exact_csr``, with its ``exact_rows_csr`` and the
    verifier's hooks ``verify_row_values_csr`` / ``verify_outside_csr``,
    which :func:`rcmdp_lp.sets.register` requires).
    """
    return amb.rectangularity == "sa" and bool(amb.exact_csr) and not amb.needs_multipliers


def certifiable(model: Any) -> bool:
    """True when :func:`rcmdp_lp.certify` can certify policies of ``model`` (dense rows, or a set with sparse
    certificates: :func:`sparse_supported`)."""
    return not model.is_sparse or sparse_supported(model.ambiguity)


def require_certifiable(model: Any, what: str) -> None:
    """Raise the ``ValueError`` of :func:`_refuse` (naming ``what``) when ``model``'s policies cannot be certified."""
    if model.is_sparse:
        _refuse(model.ambiguity, what)


def _refuse(amb: Any, what: str) -> None:
    if not sparse_supported(amb):
        from .sets import registered

        names = " and ".join(c.__name__ for c in registered().values() if sparse_supported(c)) or "no set"
        raise ValueError(f"{what} on a model with sparse transitions supports {names} only (support_only or not), "
                         f"got {type(amb).__name__}; use model.to_dense() for this set")


@dataclass(frozen=True, eq=False)
class RationalCSR:
    """Rational rows in CSR form: row ``r`` has entries ``numer[k] / denom[r]`` at ``indices[k]``, ``indptr[r] <= k < indptr[r+1]``.

    Attributes
    ----------
    shape : tuple of int
        ``(S*A, S)``.
    indptr : ndarray of int64, shape (S*A + 1,)
    indices : ndarray of int64, shape (nnz,)
        Column indices, strictly increasing within each row.
    numer : ndarray of object (Python int), shape (nnz,)
        Integer numerators.
    denom : ndarray of object (Python int), shape (S*A,)
        One positive denominator per row.

    Examples
    --------
    >>> import numpy as np
    >>> K = RationalCSR((1, 3), np.array([0, 2]), np.array([0, 2]),
    ...                 np.array([1, 3], dtype=object), np.array([4], dtype=object))
    >>> K.row(0)
    {0: Fraction(1, 4), 2: Fraction(3, 4)}
    """

    shape: tuple[int, int]
    indptr: np.ndarray
    indices: np.ndarray
    numer: np.ndarray
    denom: np.ndarray

    @property
    def nnz(self) -> int:
        """Stored entries."""
        return int(self.indices.size)

    def row(self, r: int) -> dict[int, Fraction]:
        """Row ``r`` as ``{column: Fraction}``."""
        a, b = int(self.indptr[r]), int(self.indptr[r + 1])
        d = int(self.denom[r])
        return {int(j): Fraction(int(n), d) for j, n in zip(self.indices[a:b], self.numer[a:b])}

    def to_float(self) -> Any:
        """The rows rounded to floats, as a ``scipy.sparse.csr_array``."""
        from scipy import sparse

        rows = np.repeat(np.arange(self.shape[0]), np.diff(self.indptr))
        vals = np.array([_approx(int(n), int(d)) for n, d in zip(self.numer, self.denom[rows])], dtype=np.float64)
        return sparse.csr_array((vals, self.indices.copy(), self.indptr.copy()), shape=self.shape)

    def to_dense_fracs(self) -> np.ndarray:
        """Dense object array ``(S*A, S)`` of Fractions (small models only)."""
        R, S = self.shape
        out = np.full((R, S), Fraction(0), dtype=object)
        for r in range(R):
            for j, q in self.row(r).items():
                out[r, j] = q
        return out

    def to_json(self) -> dict[str, Any]:
        """The certificate node ``evidence.kernel_csr`` (docs/file_formats.md), computed once and cached.

        ``{"encoding": "joined", "shape", "indptr", "indices", "numer", "denom"}``:
        ``indptr`` and ``indices`` are lists of integers, ``numer`` (``nnz``
        integers) and ``denom`` (``S*A`` positive integers) are each ONE string
        of decimal integers separated by single spaces. Row ``r`` is
        ``numer[k] / denom[r]`` for ``indptr[r] <= k < indptr[r+1]``, each row
        reduced by the gcd of its denominator and numerators. The text is
        built once (the object is immutable); each call returns a fresh dict.
        """
        cached = self.__dict__.get("_json")
        if cached is None:
            numer, denom = self._reduced()
            cached = {"encoding": JOINED, "shape": [int(self.shape[0]), int(self.shape[1])],
                      "indptr": np.asarray(self.indptr, dtype=np.int64).tolist(),
                      "indices": np.asarray(self.indices, dtype=np.int64).tolist(),
                      "numer": _joined(numer), "denom": _joined(denom)}
            object.__setattr__(self, "_json", cached)
        return {**cached, "indptr": list(cached["indptr"]), "indices": list(cached["indices"])}  # callers may edit it

    def to_json_lists(self) -> dict[str, Any]:
        """The node in the first format (``numer`` and ``denom`` as lists of decimal strings, no ``encoding``).

        Certificates written before the joined encoding carry this form; the
        verifier still reads it (tests build such certificates with it).
        """
        numer, denom = self._reduced()
        return {"shape": [int(self.shape[0]), int(self.shape[1])],
                "indptr": np.asarray(self.indptr, dtype=np.int64).tolist(),
                "indices": np.asarray(self.indices, dtype=np.int64).tolist(),
                "numer": list(map(_dec, numer.tolist())), "denom": list(map(_dec, denom.tolist()))}

    def _reduced(self) -> tuple[np.ndarray, np.ndarray]:
        """Numerators and row denominators divided by each row's gcd."""
        R = self.shape[0]
        rows = np.repeat(np.arange(R), np.diff(self.indptr))
        nonempty = np.diff(self.indptr) > 0
        g = np.ones(R, dtype=object)
        if self.numer.size:
            g[nonempty] = np.gcd.reduceat(self.numer, self.indptr[:-1][nonempty])
        g = np.gcd(g, self.denom)
        g[np.asarray(g == 0, dtype=bool)] = 1
        return self.numer // g[rows], self.denom // g

    @classmethod
    def from_dense(cls, K: RowQ, S: int) -> "RationalCSR":
        """The nonzeros of dense exact rows ``K`` (``RowQ`` ``(R, S)``)."""
        N = K.N
        nz = np.asarray(N != 0, dtype=bool)
        indptr = np.concatenate([[0], np.cumsum(nz.sum(axis=1))]).astype(np.int64)
        r, c = np.nonzero(nz)
        return cls((N.shape[0], S), indptr, c.astype(np.int64), N[r, c], np.asarray(K.D, dtype=object).copy())


def _dec(n: int) -> str:
    """Decimal text of an int of any size (the certificate builder's writer)."""
    from ._certify import _dec as dec

    return dec(n)


def _joined(x: np.ndarray) -> str:
    """Space-joined decimal text of integers (``str`` in bulk; any size)."""
    vals = x.tolist()
    try:
        return " ".join(map(str, vals))
    except ValueError:  # an int beyond Python's str conversion limit: the chunked writer
        return " ".join(map(_dec, vals))


def _approx(p: int, q: int) -> float:
    return float(Fraction(p, q)) if p else 0.0


def _segsum(x: np.ndarray, indptr: np.ndarray) -> np.ndarray:
    """Row sums of CSR-ordered entries (every row non-empty)."""
    return np.add.reduceat(x, indptr[:-1]) if x.size else np.zeros(indptr.size - 1, dtype=object)


def l1_exact_rows_csr(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, S: int, v: np.ndarray,
                      psi: np.ndarray, support_only: bool) -> tuple[RationalCSR, np.ndarray]:
    """Exact L1 greedy rows on CSR nominal rows against float values ``v``, and their exact values.

    The exact nominal row is the float row divided by its exact sum. Row
    ``r`` moves ``eps = min(psi_r / 2, 1 - pbar[i*])`` to ``i*`` (the state of
    largest ``v``, the last of the stable ascending sort; with
    ``support_only``, the last of the row's support in that order) and takes
    it from the row's other entries in increasing order of ``v``, each down
    to 0 (docs/sets.md). All masses are integers in units of
    ``1 / (mass_r * 2 * psi.D)`` with ``mass_r`` the row's exact sum at the
    data's common dyadic scale.

    Parameters
    ----------
    indptr, indices, data : ndarray
        Canonical CSR arrays of the nominal rows ``(R, S)`` (sorted indices,
        no duplicates, every row non-empty).
    S : int
    v : ndarray, shape (S,)
        Float values (taken exactly).
    psi : ndarray, shape (R,)
        Float radii (taken exactly).
    support_only : bool

    Returns
    -------
    K : RationalCSR
        The worst-case rows, exactly inside their balls (zeros dropped).
    value_num : ndarray of object, shape (R,)
        ``K_r . v = value_num[r] / (K.denom[r] * vq.D)`` with ``vq = QA.from_float(v)``.

    Examples
    --------
    >>> import numpy as np
    >>> K, val = l1_exact_rows_csr(np.array([0, 2]), np.array([0, 1]), np.array([0.5, 0.5]), 3,
    ...                            np.array([0.0, 1.0, 2.0]), np.array([0.5]), False)
    >>> K.row(0)
    {0: Fraction(1, 4), 1: Fraction(1, 2), 2: Fraction(1, 4)}
    """
    indptr = np.asarray(indptr, dtype=np.int64)
    indices = np.asarray(indices, dtype=np.int64)
    R = indptr.size - 1
    counts = np.diff(indptr)
    if (counts <= 0).any():
        raise ValueError("`transitions` has an empty row; every row must be a distribution")
    rows = np.repeat(np.arange(R, dtype=np.int64), counts)
    NPd = QA.from_float(np.asarray(data, dtype=np.float64)).N
    mass = _segsum(NPd, indptr)
    pq = QA.from_float(np.asarray(psi, dtype=np.float64).reshape(-1))
    m = NPd * (2 * pq.D)
    tot = mass * (2 * pq.D)
    half = mass * pq.N
    order = np.argsort(v, kind="stable")
    rank = np.empty(S, dtype=np.int64)
    rank[order] = np.arange(S)
    perm = np.lexsort((rank[indices], rows))  # entries sorted within rows by increasing v
    col_s = indices[perm]
    m_s = m[perm]
    last = indptr[1:] - 1  # position (sorted) of each row's largest-v entry
    if support_only:
        star_pos = last
        istar = col_s[star_pos]
        has = np.ones(R, dtype=bool)
    else:
        istar = np.full(R, int(order[-1]), dtype=np.int64)
        has = col_s[last] == istar  # the largest v is the sort's last: in the row iff it is the row's last
        star_pos = last
    zero = np.zeros(R, dtype=object)
    pstar = np.where(has, m_s[star_pos], zero)
    eps = np.minimum(half, tot - pstar)
    G = m_s.copy()
    G[star_pos[has]] = 0
    C = np.cumsum(G)
    base = np.concatenate([np.zeros(1, dtype=object), C[indptr[1:-1] - 1]]) if R > 1 else np.zeros(1, dtype=object)
    C = C - base[rows]
    e = eps[rows]
    removed = np.minimum(C, e) - np.minimum(C - G, e)
    Ks = G - removed
    Ks[star_pos[has]] = pstar[has] + eps[has]
    # add the new i* entries of rows without it, put entries back in column order, drop zeros
    add = ~has
    all_rows = np.concatenate([rows, np.nonzero(add)[0]])
    all_cols = np.concatenate([col_s, istar[add]])
    all_vals = np.concatenate([Ks, eps[add].astype(object)])
    keep = np.asarray(all_vals != 0, dtype=bool)
    all_rows, all_cols, all_vals = all_rows[keep], all_cols[keep], all_vals[keep]
    o = np.lexsort((all_cols, all_rows))
    all_rows, all_cols, all_vals = all_rows[o], all_cols[o], all_vals[o]
    kptr = np.zeros(R + 1, dtype=np.int64)
    np.cumsum(np.bincount(all_rows, minlength=R), out=kptr[1:])
    K = RationalCSR((R, S), kptr, all_cols.astype(np.int64), all_vals, tot)
    vq = QA.from_float(np.asarray(v, dtype=np.float64))
    value = _segsum(all_vals * vq.N[all_cols], kptr)
    return K, value


def _row_values(K: RationalCSR, vq: QA) -> np.ndarray:
    """``K_r . v`` exactly, as numerators over ``K.denom[r] * vq.D``."""
    return _segsum(K.numer * vq.N[K.indices], K.indptr)


def _fr(x: np.ndarray) -> np.ndarray:
    out = np.empty(x.size, dtype=object)
    out[:] = [Fraction(t) for t in np.asarray(x, dtype=np.float64).reshape(-1).tolist()]
    return out.reshape(np.shape(x))


def _shifted(vq: QA, k: Fraction) -> np.ndarray:
    """``v + k`` as reduced Fractions, for dyadic ``v = vq.N / vq.D`` and ``k`` (vectorised, no per-entry gcd loop)."""
    kd = k.denominator
    if kd & (kd - 1):  # pragma: no cover - k comes from ceil_dyadic
        raise ArithmeticError("the inflation is not dyadic")
    D = max(vq.D, kd)  # both powers of two
    N = vq.N * (D // vq.D) + k.numerator * (D // kd)
    g = np.gcd(N, D)  # a power of two; N == 0 gives D, i.e. 0/1
    num, den = (N // g).tolist(), (D // g).tolist()
    out = np.empty(len(num), dtype=object)
    out[:] = [_reduced(p, q) for p, q in zip(num, den)]
    return out


def _residual_bounds(piq: QA, cq: QA, gamma: Fraction, num: np.ndarray, tot: np.ndarray, vq: QA,
                     S: int, A: int) -> tuple[Fraction, Fraction]:
    """``(r_up, r_dn)``: dyadic numbers ``>= max_s (T v - v)(s)`` and ``>= max_s (v - T v)(s)``, and ``>= 0``.

    ``(T v)(s) = sum_a pi (c + gamma num / (tot vq.D))``, in integers: state
    ``s`` is scaled by ``Q_s = piq.D cq.D gamma.den L_s vq.D`` with ``L_s =
    lcm_a tot(s, a)``; each state's residual ``R_s / Q_s`` is rounded up to a
    multiple of ``2**-m`` (the largest round-up bounds the exact maximum).
    """
    gn, gd = gamma.numerator, gamma.denominator
    T2 = tot.reshape(S, A)
    L = np.lcm.reduce(T2, axis=1) if A > 1 else T2[:, 0].copy()
    share = L[:, None] // T2
    Npi = piq.N.reshape(S, A)
    X = ((gd * vq.D) * L) * (Npi * cq.N.reshape(S, A)).sum(axis=1) \
        + (gn * cq.D) * (Npi * num.reshape(S, A) * share).sum(axis=1)
    Q = ((piq.D * cq.D * gd * vq.D) * L)
    R = X - vq.N * ((piq.D * cq.D * gd) * L)  # (T v - v)(s) = R_s / Q_s
    out = []
    for sign in (1, -1):
        Rs = R * sign
        pos = [(int(r), int(q)) for r, q in zip(Rs.tolist(), Q.tolist()) if r > 0]
        if not pos:
            out.append(Fraction(0))
            continue
        best = max(r / q for r, q in pos)  # float approximation (int true division: no overflow)
        m = max(64, 64 - math.frexp(best)[1]) if best > 0 else 1100
        ks = -((-(Rs * (1 << m))) // Q)  # ceil(R_s 2^m / Q_s), exactly
        out.append(Fraction(int(ks.max()), 1 << m))
    return out[0], out[1]


def certify_sparse(model: Any, pi: np.ndarray, *, which: str, thr: Fraction | None, source: str,
                   float_values: np.ndarray | None = None) -> dict[str, Any]:
    """The evidence of a sparse model's certificate (:func:`rcmdp_lp.certify` builds the object).

    Returns a dict with ``verdict``, ``lower``, ``upper``, ``exact``, ``u``,
    ``w``, ``kernel_csr`` (:class:`RationalCSR`), ``method``, ``iterations``
    and ``threshold``. ``float_values`` (tests) replaces step 1's float
    adversary policy iteration.
    """
    _refuse(model.ambiguity, "certify")
    S, A = model.S, model.A
    amb = model.ambiguity
    P = model.transitions
    psi = np.ascontiguousarray(amb.radius_for((S, A)), dtype=np.float64).reshape(-1)
    piq = QA.from_float(pi)
    sigma = Fraction(int(piq.N.sum(axis=1).max()), piq.D)  # max_s sum_a pi(a|s), exactly
    gamma = Fraction(model.gamma)
    if gamma * sigma >= 1:
        raise ValueError("`policy` rows sum to more than 1/gamma: no contraction, nothing to certify")
    if float_values is None:
        float_values = _float_robust_values(model, pi, which)
    v = np.asarray(float_values, dtype=np.float64)
    K, num = amb.exact_rows_csr(P.indptr, P.indices, P.data, S, v, psi)
    vq = QA.from_float(v)
    cq = QA.from_float(model.stage_costs(which))
    one_minus = 1 - gamma * sigma
    # the greedy is exact, so T^pi v = T^pi_K v: one residual serves both sides
    r_up, r_dn = _residual_bounds(piq, cq, gamma, num, K.denom, vq, S, A)
    k_up = ceil_dyadic(r_up / one_minus)  # T (v + k) = T v + gamma sigma_s k <= v + k
    k_dn = ceil_dyadic(r_dn / one_minus)
    u = _shifted(vq, k_up)
    w = _shifted(vq, -k_dn)
    p0 = exact_initial(model.initial)  # divided by its exact sum (mass 1), like the rows
    p0v = Fraction(int(p0.N.dot(vq.N)), p0.D * vq.D)
    upper = p0v + k_up
    lower = p0v - k_dn
    if thr is None:
        thr = upper
    out = dict(threshold=thr, lower=lower, upper=upper, exact=None, u=u, w=w, kernel_csr=K,
               method="float-pi+inflate", iterations=0)
    if upper <= thr:
        out["verdict"] = "meets"
    elif lower > thr:
        out["verdict"] = "violates"
    else:
        out.update(_exact_dense(model, pi, which, K, thr))
    return out


def _float_robust_values(model: Any, pi: np.ndarray, which: str) -> np.ndarray:
    """Step 1: float adversary policy iteration on the CSR rows (sparse solves), with the set's own worst
    rows (:func:`rcmdp_lp._adversary.best_response`), run until no row gains more than 64 ulps of the values.

    A small model (``S*A*S <= _DENSE_VIEW_MAX = 2**18``) is evaluated on its dense view, which is
    faster there (the float values only seed the exact repair).
    """
    from ._evaluate import robust_evaluate

    if model.S * model.A * model.S <= _DENSE_VIEW_MAX:
        return np.asarray(robust_evaluate(model.to_dense(), pi, which=which, method="pi").values)
    from ._adversary import best_response

    v, _, _ = best_response(model, pi, model.stage_costs(which), rtol=64 * np.finfo(float).eps)
    return np.asarray(v)


def _exact_dense(model: Any, pi: np.ndarray, which: str, K: RationalCSR, thr: Fraction) -> dict[str, Any]:
    """The exact tie-break on the dense view (``S <= EXACT_PI_MAX_STATES``)."""
    S, A = model.S, model.A
    if S > EXACT_PI_MAX_STATES:
        raise RcmdpError(
            f"certify: the float bracket of this sparse model does not decide the threshold, and the exact "
            f"tie-break (exact rational adversary policy iteration, dense S x S rational solves) is limited to "
            f"S <= {EXACT_PI_MAX_STATES:,} states (this model has S = {S:,}); pass a threshold away from the value "
            f"or certify a smaller model (docs/certificates.md, 'Sparse models')")
    from ._certify import _Exact, _exact_pi

    X = _Exact(model.to_dense(), pi, which)
    Kd = K.to_dense_fracs()
    D = np.empty(S * A, dtype=object)
    D[:] = [math.lcm(*[q.denominator for q in row]) for row in Kd]
    N = np.empty_like(Kd)
    for r in range(S * A):
        N[r] = [q.numerator * (D[r] // q.denominator) for q in Kd[r]]
    vex, Kx, iters, backend, _ = _exact_pi(X, RowQ(N, D))
    exact = QA.from_fracs(vex).dot_vec(exact_initial(model.initial))
    u = np.empty(S, dtype=object)
    u[:] = vex
    return dict(exact=exact, u=u, w=u, lower=exact, upper=exact, kernel_csr=RationalCSR.from_dense(Kx, S),
                verdict="meets" if exact <= thr else "violates", method=f"exact-pi/{backend}", iterations=int(iters))


def _int_list(x: Any, n: int | None, field: str) -> np.ndarray:
    if not isinstance(x, list) or (n is not None and len(x) != n):
        want = f"a list of {n:,} integers" if n is not None else "a list of integers"
        got = f"length {len(x):,}" if isinstance(x, list) else type(x).__name__
        raise ValueError(f"`{field}` must be {want}, got {got}")
    if any(type(t) is not int for t in x):
        raise ValueError(f"`{field}` must hold integers only")
    return np.array(x, dtype=np.int64) if x else np.zeros(0, dtype=np.int64)


def _split_joined(text: Any, field: str, most: int) -> list[str]:
    """The pieces of a space-joined decimal string (count bounded before splitting)."""
    if not isinstance(text, str):
        raise ValueError(f"`{field}` must be a string of space-separated decimal integers (encoding {JOINED!r}), "
                         f"got {type(text).__name__}")
    if not text:
        return []
    if text.count(" ") + 1 > most:
        raise ValueError(f"`{field}` must hold at most {most:,} integers")
    if _NOT_DECIMAL.search(text) is not None:
        raise ValueError(f"`{field}` must hold decimal integers (digits and '-') separated by single spaces")
    return text.split(" ")


def check_csr_structure(node: Any, S: int, A: int, field: str = "evidence.kernel_csr") -> tuple[np.ndarray, np.ndarray, list, list]:
    """Sizes and structure of a stored rational CSR kernel, checked before any arithmetic.

    ``shape == [S*A, S]``; ``indptr`` has ``S*A + 1`` non-decreasing entries
    from 0 to ``nnz``; ``indices`` and ``numer`` have ``nnz <= S*A*S``
    entries, column indices in ``[0, S)`` strictly increasing within each
    row; ``denom`` has ``S*A`` entries. Both encodings are read: the first
    (``numer`` and ``denom`` lists of decimal strings) and ``"encoding":
    "joined"`` (each one space-joined string). Returns ``(indptr, indices,
    numer, denom)`` (the numbers still text, as lists).
    """
    keys = {"shape", "indptr", "indices", "numer", "denom"}
    joined = isinstance(node, dict) and "encoding" in node
    if joined:
        keys = keys | {"encoding"}
    if not isinstance(node, dict) or set(node) != keys:
        got = sorted(node) if isinstance(node, dict) else type(node).__name__
        raise ValueError(f"`{field}` must be an object with keys {', '.join(sorted(keys))}; got {got}")
    if joined and node["encoding"] != JOINED:
        raise ValueError(f"`{field}.encoding` must be {JOINED!r} (or absent), got {node['encoding']!r:.40}")
    R = S * A
    if node["shape"] != [R, S]:
        raise ValueError(f"`{field}.shape` must be [{R}, {S}], got {node['shape']!r:.60}")
    numer, denom = node["numer"], node["denom"]
    if joined:
        numer = _split_joined(numer, f"{field}.numer", R * S)
        denom = _split_joined(denom, f"{field}.denom", R)
    if not isinstance(numer, list) or len(numer) > R * S:
        raise ValueError(f"`{field}.numer` must be a list of at most {R * S:,} integers")
    if not isinstance(denom, list) or len(denom) != R:
        raise ValueError(f"`{field}.denom` must be a list of {R:,} positive integers")
    indptr = _int_list(node["indptr"], R + 1, f"{field}.indptr")
    indices = _int_list(node["indices"], len(numer), f"{field}.indices")
    if indptr[0] != 0 or (np.diff(indptr) < 0).any() or indptr[-1] != len(numer):
        raise ValueError(f"`{field}.indptr` must rise from 0 to len(numer) = {len(numer):,}")
    if indices.size and (indices.min() < 0 or indices.max() >= S):
        raise ValueError(f"`{field}.indices` must lie in [0, {S})")
    rows = np.repeat(np.arange(R), np.diff(indptr))
    if indices.size > 1:
        same = rows[1:] == rows[:-1]
        if (indices[1:][same] <= indices[:-1][same]).any():
            raise ValueError(f"`{field}.indices` must be strictly increasing within each row")
    return indptr, indices, numer, denom


def parse_kernel_csr(node: Any, S: int, A: int) -> RationalCSR:
    """:class:`RationalCSR` from a certificate's ``evidence.kernel_csr`` (structure checked first)."""
    from ._certify import _int

    indptr, indices, numer, denom = check_csr_structure(node, S, A)

    def ints(xs: list, field: str, positive: bool) -> np.ndarray:
        out = np.empty(len(xs), dtype=object)
        try:  # fast path; on any bad entry the loop below names it
            if not all(type(t) is str for t in xs):
                raise TypeError
            out[:] = [_int(t) for t in xs]
            if not positive or not (out <= 0).any():
                return out
        except (ValueError, TypeError):
            pass
        for i, t in enumerate(xs):
            try:
                if not isinstance(t, str):
                    raise TypeError
                out[i] = _int(t)
            except (ValueError, TypeError):
                raise ValueError(f"`{field}[{i}]` must be a decimal integer string, got {t!r:.40}") from None
            if positive and out[i] <= 0:
                raise ValueError(f"`{field}[{i}]` must be positive, got {t!r:.40}")
        return out  # pragma: no cover - the fast path returns valid input

    N = ints(numer, "evidence.kernel_csr.numer", False)
    D = ints(denom, "evidence.kernel_csr.denom", True)
    return RationalCSR((S * A, S), indptr, indices, N, D)
