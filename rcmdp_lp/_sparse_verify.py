"""The independent verifier's exact checks on CSR rows (docs/certificates.md, "Sparse models").

Used only by :mod:`rcmdp_lp._verify` for models with sparse transitions;
written separately from the builder (:mod:`rcmdp_lp._sparse_cert`) and
sharing no code with it: it uses the verifier's own rational parsing and
size guards (:mod:`rcmdp_lp._verify`). Representation: integer object
arrays of the CSR entries with one positive denominator per row (kernel) or
one common denominator (model data, values).

Checks provided:

- :func:`read_kernel`: the stored ``evidence.kernel_csr`` (structure and
  sizes first, then the rationals);
- :func:`l1_values`: the exact ``max_{p in set_r} p . u`` of every L1 ball
  around a sparse nominal row (the greedy of docs/sets.md, with the exact
  order of ``u``), :meth:`rcmdp_lp.L1Ball.verify_row_values_csr`;
- :func:`kernel_l1_excess`: the exact L1 distance of every witness row to its
  exact nominal row, over the union of the two supports,
  :meth:`rcmdp_lp.L1Ball.verify_outside_csr`;
- :func:`kernel_values`: ``K_r . w`` exactly.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["checks_sparse", "sparse_kinds", "read_kernel", "l1_values", "kernel_l1_excess", "kernel_values",
           "off_support"]


def checks_sparse(amb: Any) -> bool:
    """True when this verifier checks certificates of sparse models with the set ``amb``: an s,a-rectangular
    set without multipliers that declares exact sparse rows (``exact_csr``; :func:`rcmdp_lp.sets.register`
    refuses one without its verifier hooks ``verify_row_values_csr`` and ``verify_outside_csr``, which this
    module's L1 checks implement for :class:`rcmdp_lp.L1Ball`)."""
    return amb.rectangularity == "sa" and bool(amb.exact_csr) and not amb.needs_multipliers


def sparse_kinds() -> tuple[str, ...]:
    """The registered set kinds whose sparse certificates are checked (:func:`checks_sparse`)."""
    from .sets import registered

    return tuple(k for k, c in registered().items() if checks_sparse(c))


def _v():
    from . import _verify  # the verifier's helpers (imported late: _verify imports this module)

    return _verify


def _row_of(indptr: np.ndarray) -> np.ndarray:
    return np.repeat(np.arange(indptr.size - 1, dtype=np.int64), np.diff(indptr))


def _rowsum(x: np.ndarray, indptr: np.ndarray) -> np.ndarray:
    """Per-row sums of entries in CSR order (empty rows give 0)."""
    R = indptr.size - 1
    out = np.zeros(R, dtype=object)
    nonempty = np.diff(indptr) > 0
    if x.size:
        out[nonempty] = np.add.reduceat(x, indptr[:-1][nonempty])
    return out


#: ``evidence.kernel_csr.encoding`` of the compact form (numerators and denominators space-joined).
_JOINED = "joined"


def read_kernel(node: Any, S: int, A: int, nnz_limit: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(indptr, indices, NK, DK)`` of a stored CSR witness: row ``r`` is ``NK[k] / DK[r]`` at ``indices[k]``.

    Two encodings (docs/file_formats.md): the first, ``{"shape": [S*A, S],
    "indptr", "indices", "numer", "denom"}`` with ``numer`` and ``denom``
    lists of decimal strings, and ``"encoding": "joined"``, where ``numer``
    and ``denom`` are each one string of decimal integers separated by single
    spaces. Refused (the verifier's ``_Malformed``) before any arithmetic: a
    node with other keys or another encoding, more than ``nnz_limit`` entries
    (counted before the text is split), an ``indptr`` that does not rise from
    0 to ``nnz``, column indices outside ``[0, S)`` or not strictly
    increasing within a row, a character other than a digit, ``-`` or a
    single separating space in a joined string, a number with more digits
    than the model allows, a denominator that is not positive.
    """
    V = _v()
    R = S * A
    keys = ["denom", "indices", "indptr", "numer", "shape"]
    joined = isinstance(node, dict) and "encoding" in node
    if joined:
        keys = ["denom", "encoding", "indices", "indptr", "numer", "shape"]
    if not isinstance(node, dict) or sorted(node) != keys:
        raise V._Malformed("`evidence.kernel_csr` must be an object with keys shape, indptr, indices, numer, denom "
                           "(and optionally encoding)")
    if joined and node["encoding"] != _JOINED:
        raise V._Malformed(f"`evidence.kernel_csr.encoding` must be {_JOINED!r}, got {node['encoding']!r:.40}")
    if node["shape"] != [R, S]:
        raise V._Malformed(f"`evidence.kernel_csr.shape` must be [{R}, {S}]")
    ptr, idx, num, den = node["indptr"], node["indices"], node["numer"], node["denom"]
    if joined:
        if not (isinstance(ptr, list) and isinstance(idx, list) and isinstance(num, str) and isinstance(den, str)):
            raise V._Malformed("`evidence.kernel_csr` (encoding 'joined'): indptr and indices must be lists, numer "
                               "and denom strings")
        n_num = num.count(" ") + 1 if num else 0
        n_den = den.count(" ") + 1 if den else 0
    else:
        if not all(isinstance(x, list) for x in (ptr, idx, num, den)):
            raise V._Malformed("`evidence.kernel_csr` fields must be lists")
        n_num, n_den = len(num), len(den)
    if n_num > nnz_limit:
        raise V._TooLarge(f"`evidence.kernel_csr` has {n_num:,} entries; a witness for this model has at most "
                          f"{nnz_limit:,} (refused before any arithmetic)")
    if len(ptr) != R + 1 or len(idx) != n_num or n_den != R:
        raise V._Malformed(f"`evidence.kernel_csr` needs {R + 1} indptr entries, {R} denominators and as many "
                           "indices as numerators")
    if any(type(t) is not int for t in ptr) or any(type(t) is not int for t in idx):
        raise V._Malformed("`evidence.kernel_csr.indptr` and `.indices` must hold integers")
    if any(not -1 <= t <= n_num for t in ptr) or any(not -1 <= t <= S for t in idx):  # before int64 (2**70)
        raise V._Malformed(f"`evidence.kernel_csr.indptr` must lie in [0, {n_num}] and `.indices` in [0, {S})")
    indptr = np.array(ptr, dtype=np.int64)
    indices = np.array(idx, dtype=np.int64) if idx else np.zeros(0, dtype=np.int64)
    if indptr[0] != 0 or indptr[-1] != n_num or (indptr[1:] < indptr[:-1]).any():
        raise V._Malformed("`evidence.kernel_csr.indptr` must rise from 0 to the number of entries")
    if indices.size and (int(indices.min()) < 0 or int(indices.max()) >= S):
        raise V._Malformed(f"`evidence.kernel_csr.indices` must lie in [0, {S})")
    rows = _row_of(indptr)
    same = rows[1:] == rows[:-1]
    if (indices[1:][same] <= indices[:-1][same]).any():
        raise V._Malformed("`evidence.kernel_csr.indices` must be strictly increasing within each row")
    if joined:
        NK = _read_joined(num, n_num, "evidence.kernel_csr.numer", V)
        DK = _read_joined(den, n_den, "evidence.kernel_csr.denom", V)
    else:
        NK = _read_ints(num, "evidence.kernel_csr.numer", V)
        DK = _read_ints(den, "evidence.kernel_csr.denom", V)
    if (DK <= 0).any():
        raise V._Malformed("`evidence.kernel_csr.denom` must hold positive integers")
    return indptr, indices, NK, DK


def _read_joined(text: str, n: int, name: str, V: Any) -> np.ndarray:
    """``n`` decimal integers from one string, separated by single spaces (characters and digits checked first)."""
    out = np.empty(n, dtype=object)
    if n == 0:
        return out
    if not text.isascii() or text.encode("ascii").translate(None, b"0123456789 -"):
        raise V._Malformed(f"`{name}` must hold decimal integers separated by single spaces")
    toks = text.split(" ")
    lim = V._DIGITS[0]
    if max(map(len, toks)) > lim + 1:
        raise V._TooLarge(f"`{name}` has a number with more than {lim:,} digits, more than a certificate for this "
                          "model needs (refused before any arithmetic)")
    try:  # the characters are digits and "-": int() refuses "", "-", "1-2" and "--1"
        out[:] = list(map(int, toks))
    except ValueError:
        try:  # more than Python's default 4300 digits: the chunked parser
            out[:] = [V._big(t) for t in toks]
        except ValueError:
            raise V._Malformed(f"`{name}` must hold decimal integers separated by single spaces") from None
    return out


def _read_ints(xs: list, name: str, V: Any) -> np.ndarray:
    """Decimal integer strings, at most the verifier's digit limit (checked before converting)."""
    lim = V._DIGITS[0]
    out = np.empty(len(xs), dtype=object)
    if any(type(t) is not str for t in xs):
        raise V._Malformed(f"`{name}` entries must be decimal integer strings")
    if any(len(t) > lim + 1 for t in xs):
        raise V._TooLarge(f"`{name}` has a number with more than {lim:,} digits, more than a certificate for this "
                          "model needs (refused before any arithmetic)")
    if not all(t.isdecimal() or (t[:1] == "-" and t[1:].isdecimal()) for t in xs):
        raise V._Malformed(f"`{name}` entries must be decimal integer strings")
    try:
        out[:] = [int(t) for t in xs]
    except ValueError:  # more than Python's default 4300 digits: the chunked parser
        out[:] = [V._big(t) for t in xs]
    return out


def l1_values(indptr: np.ndarray, indices: np.ndarray, NP: np.ndarray, Npsi: np.ndarray, Dpsi: int,
              Nu: np.ndarray, support_only: bool) -> tuple[np.ndarray, np.ndarray]:
    """Exact ``max {p . u : ||p - pbar_r||_1 <= psi_r, p in simplex}`` per CSR row, as ``num / (one * Du)``.

    ``NP`` are integer numerators of the nominal entries (the exact row is
    ``NP / sum(NP)`` over the row), ``Npsi / Dpsi`` the radii per row, ``Nu``
    the values' numerators over their common ``Du``. Returns ``(num, one)``.
    """
    R = indptr.size - 1
    rows = _row_of(indptr)
    S = Nu.size
    pos = np.empty(S, dtype=np.int64)
    pos[np.argsort(Nu, kind="stable")] = np.arange(S)  # exact: Python int comparisons
    keep = np.asarray(NP != 0, dtype=bool)  # a stored zero is not support
    rows, cols, m0 = rows[keep], indices[keep], NP[keep]
    mass = np.zeros(R, dtype=object)
    ptr = np.zeros(R + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=R), out=ptr[1:])
    mass = _rowsum(m0, ptr)
    srt = np.lexsort((pos[cols], rows))
    rows, cols, m = rows[srt], cols[srt], m0[srt] * (2 * Dpsi)
    one = mass * (2 * Dpsi)
    half = mass * Npsi
    top = ptr[1:] - 1  # each row's entry of largest u
    if support_only:
        star = cols[top]
        inrow = np.ones(R, dtype=bool)
    else:
        star = np.full(R, int(np.argmax(pos)), dtype=np.int64)
        inrow = cols[top] == star
    mstar = np.where(inrow, m[top], np.zeros(R, dtype=object))
    eps = np.minimum(half, one - mstar)
    rest = m.copy()
    rest[top[inrow]] = 0
    run = np.cumsum(rest)
    start = ptr[:-1]
    offset = np.where(start > 0, run[np.maximum(start - 1, 0)], np.zeros(R, dtype=object))
    cum = run - offset[rows]
    cut = np.minimum(cum, eps[rows])
    prev = np.minimum(cum - rest, eps[rows])
    kept = rest - (cut - prev)
    num = _rowsum(kept * Nu[cols], ptr) + (mstar + eps) * Nu[star]  # i* keeps its own mass and gains eps
    return num, one


def kernel_l1_excess(Pptr: np.ndarray, Pidx: np.ndarray, NP: np.ndarray, Kptr: np.ndarray, Kidx: np.ndarray,
                     NK: np.ndarray, DK: np.ndarray, Npsi: np.ndarray, Dpsi: int) -> np.ndarray:
    """Boolean per row: ``||K_r - pbar_r||_1 > psi_r`` exactly, over the union of the supports."""
    R = Pptr.size - 1
    S = 1 + int(max(Pidx.max(initial=0), Kidx.max(initial=0)))
    mass = _rowsum(NP, Pptr)
    pr, kr = _row_of(Pptr), _row_of(Kptr)
    key = np.concatenate([pr * S + Pidx, kr * S + Kidx])
    val = np.concatenate([-(NP * DK[pr]), NK * mass[kr]])  # unit 1 / (DK_r mass_r)
    o = np.argsort(key, kind="stable")
    key, val = key[o], val[o]
    first = np.ones(key.size, dtype=bool)
    first[1:] = key[1:] != key[:-1]
    starts = np.nonzero(first)[0]
    diff = np.add.reduceat(val, starts)
    diff = np.where(np.asarray(diff < 0, dtype=bool), -diff, diff)
    urow = key[starts] // S
    ptr = np.zeros(R + 1, dtype=np.int64)
    np.cumsum(np.bincount(urow, minlength=R), out=ptr[1:])
    size = _rowsum(diff, ptr)
    return np.asarray(size * Dpsi > Npsi * (DK * mass), dtype=bool)


def off_support(Pptr: np.ndarray, Pidx: np.ndarray, NP: np.ndarray, Kptr: np.ndarray, Kidx: np.ndarray,
                NK: np.ndarray) -> np.ndarray:
    """Boolean per row: the witness row puts positive mass where the nominal row is 0."""
    R = Pptr.size - 1
    S = 1 + int(max(Pidx.max(initial=0), Kidx.max(initial=0)))
    on = np.asarray(NP != 0, dtype=bool)
    pkeys = np.sort(_row_of(Pptr)[on] * S + Pidx[on])
    kr = _row_of(Kptr)
    pos = np.asarray(NK != 0, dtype=bool)
    kkeys = kr * S + Kidx
    hit = np.searchsorted(pkeys, kkeys)
    found = (hit < pkeys.size) & (pkeys[np.minimum(hit, max(pkeys.size - 1, 0))] == kkeys) if pkeys.size else \
        np.zeros(kkeys.size, dtype=bool)
    bad = pos & ~found
    out = np.zeros(R, dtype=bool)
    out[kr[bad]] = True
    return out


def kernel_values(Kptr: np.ndarray, Kidx: np.ndarray, NK: np.ndarray, Nw: np.ndarray) -> np.ndarray:
    """``K_r . w`` per row as numerators over ``DK[r] * Dw``."""
    return _rowsum(NK * Nw[Kidx], Kptr)
