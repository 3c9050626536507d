"""Compiled (numba) kernels for the exact greedy worst cases of docs/sets.md.

The numpy versions (``rcmdp_lp.sets.l1``, ``linf``, ``weighted_l1``) walk blocks of sorted columns with
fancy indexing; each gathered entry is a cache miss and each block costs
several numpy calls, which left them 20-75x slower than one ``nominal @ v``
on 10,000 rows of 1,000 states (``validation/bench_core.py``). These kernels
do the same greedy row by row in one fused pass: copy the row, walk the
shared sort of ``v`` while the row is in cache, stop when the budget is used
up. Rows run in parallel (``prange``). The numpy versions stay as the
independent second implementation the tests compare against.
"""

from __future__ import annotations

import os
import threading
import types

import numpy as np
from numba import njit, prange

__all__ = ["l1_rows", "l1_rows_checked", "l1_values_checked", "l1_values", "l1_rows_into", "linf_rows", "weighted_l1_rows", "l1_kernel_violation", "parallel_ok", "matvec", "matvec_abs", "csr_rows_ok"]


@njit(cache=True, nogil=True, fastmath={"reassoc"})
def _row_stats(row, v, S):  # pragma: no cover - compiled
    """Sum, minus the number of negative entries, and ``row . v`` of ``row``: one read-only vectorised pass.

    Only re-association is allowed (no 'no-NaN' assumption): a NaN or an
    infinity still reaches the sum, which is what the input check reads.
    """
    acc = 0.0
    neg = 0.0
    dot = 0.0
    for j in range(S):
        x = row[j]
        acc += x
        neg += 1.0 if x < 0.0 else 0.0
        dot += x * v[j]
    return acc, -neg, dot


@njit(cache=True, nogil=True, fastmath={"reassoc"})
def _copy_stats(row, o, v, S):  # pragma: no cover - compiled
    """:func:`_row_stats` that also copies ``row`` into ``o`` in the same pass (rows that keep most entries)."""
    acc = 0.0
    neg = 0.0
    dot = 0.0
    for j in range(S):
        x = row[j]
        o[j] = x
        acc += x
        neg += 1.0 if x < 0.0 else 0.0
        dot += x * v[j]
    return acc, -neg, dot


def _l1_fused(P, v, order, psi, support_only, out, val, sums, mins, stats, rows):  # pragma: no cover - compiled
    """The L1 greedy of docs/sets.md fused with the input check and the value (every entry of ``out`` written).

    One pass per row copies it into ``out`` while taking its sum and
    minimum (the caller raises on bad rows afterwards) and ``pbar . v``;
    then the walk from the lowest values, which updates the value by what
    moves. When more than half of the other mass moves, the row is cleared
    and the walk runs down from the highest values over the mass that stays,
    so a walk never visits more than about half of a row's mass. A row whose
    ball holds the whole simplex (``psi / 2 >= 1 - pbar[i*]``, always so for
    ``psi >= 2``) gets the unit vector at ``i*``; without ``stats`` (rows
    the caller validated) and without ``support_only`` (``i*`` known before
    the row is read) such a row is not read beyond ``pbar[i*]``. ``rows``
    (int64) restricts the pass to those rows (``out``, ``val``, ``sums`` and
    ``mins`` are written there only); ``None`` means every row.

    The copy is made in the statistics pass even for rows that are then
    cleared: a read-only statistics pass with the copy only where needed
    (one fewer write per cleared row) measured 5-15% slower on 10,000 rows
    of 1,000 states at every radius, the two compiled kernels timed against
    each other in one process (the branch costs more than the write saves;
    README, "Dense paths, no slowdown").
    """
    R, S = P.shape
    # rows is None: every row (numba compiles this case on its own and prunes the indirection)
    if rows is None:
        n = R
    else:
        n = rows.shape[0]
    for k_ in prange(n):
        if rows is None:
            r = np.int64(k_)
        else:
            r = np.int64(rows[k_])
        row = P[r]
        o = out[r]
        if not support_only:
            h0 = 0.5 * psi[r]
            p0 = row[order[S - 1]]
            if not stats and h0 >= 1.0 - p0:
                # validated rows (no statistics wanted) whose ball holds the whole simplex: the unit
                # vector at i*, the row not read beyond p[i*]
                for j in range(S):
                    o[j] = 0.0
                o[order[S - 1]] = 1.0
                val[r] = v[order[S - 1]]
                continue
        acc, mn, dot = _copy_stats(row, o, v, S)
        sums[r] = acc
        mins[r] = mn
        k = S - 1
        if support_only:
            while k > 0 and row[order[k]] <= 0.0:
                k -= 1
        istar = order[k]
        pstar = row[istar]
        half = 0.5 * psi[r]
        if half >= 1.0 - pstar:
            for j in range(S):
                o[j] = 0.0
            o[istar] = 1.0
            val[r] = v[istar]
            continue
        eps = half if half > 0.0 else 0.0
        rest = 1.0 - pstar  # mass of the other entries
        if eps > 0.5 * rest:
            # Most of the other mass moves: clear the row and walk down from the
            # highest values instead, restoring the rest - eps that stays.
            keep = rest - eps
            for j in range(S):
                o[j] = 0.0
            acc = 0.0
            k = S - 1
            while keep > 0.0 and k >= 0:
                j = order[k]
                if j != istar:
                    x = row[j]
                    if x > 0.0:
                        if x <= keep:
                            o[j] = x
                            keep -= x
                            acc += x * v[j]
                        else:
                            o[j] = keep
                            acc += keep * v[j]
                            keep = 0.0
                k -= 1
            o[istar] = 1.0 - (rest - eps - keep)
            val[r] = acc + o[istar] * v[istar]
            continue
        remaining = eps
        k = 0
        while remaining > 0.0 and k < S:
            j = order[k]
            if j != istar:
                x = o[j]
                if x > 0.0:
                    if x <= remaining:
                        remaining -= x
                        o[j] = 0.0
                        dot -= x * v[j]
                    else:
                        o[j] = x - remaining
                        dot -= remaining * v[j]
                        remaining = 0.0
            k += 1
        o[istar] = pstar + (eps - remaining)
        val[r] = dot + (eps - remaining) * v[istar]


def _l1_values_fused(P, v, order, psi, support_only, stats, val, sums, mins):  # pragma: no cover - compiled
    """:func:`_l1_fused` without writing the rows: the worst-case values ``max_p p . v`` and the row statistics.

    The same walks as :func:`_l1_fused` (from the lowest values, updating
    ``pbar . v`` by what moves; or, when more than half of the other mass
    moves, down from the highest values over the mass that stays), with the
    same arithmetic. One read of each row for the statistics and
    ``pbar . v``, then the walk while the row is in cache; nothing of the
    row's size is written. Without ``stats`` (rows validated by the caller)
    ``sums`` and ``mins`` are not written, and a row whose ball holds the
    whole simplex (``psi / 2 >= 1 - pbar[i*]``, always so for ``psi >= 2``)
    is not read beyond ``pbar[i*]``: its value is ``v[i*]``.
    """
    R, S = P.shape
    for r in prange(R):
        row = P[r]
        dot = 0.0
        if stats:
            acc, mn, dot = _row_stats(row, v, S)
            sums[r] = acc
            mins[r] = mn
        k = S - 1
        if support_only:
            while k > 0 and row[order[k]] <= 0.0:
                k -= 1
        istar = order[k]
        pstar = row[istar]
        half = 0.5 * psi[r]
        if half >= 1.0 - pstar:
            val[r] = v[istar]
            continue
        if not stats:
            acc, mn, dot = _row_stats(row, v, S)  # the vectorised pass (the statistics are not needed)
        eps = half if half > 0.0 else 0.0
        rest = 1.0 - pstar
        if eps > 0.5 * rest:
            # most of the other mass moves: walk down from the highest values over the mass that stays
            # (the kernel's arithmetic for such rows)
            keep = rest - eps
            acc = 0.0
            k = S - 1
            while keep > 0.0 and k >= 0:
                j = order[k]
                if j != istar:
                    x = row[j]
                    if x > 0.0:
                        if x <= keep:
                            keep -= x
                            acc += x * v[j]
                        else:
                            acc += keep * v[j]
                            keep = 0.0
                k -= 1
            val[r] = acc + (1.0 - (rest - eps - keep)) * v[istar]
            continue
        remaining = eps
        k = 0
        while remaining > 0.0 and k < S:
            j = order[k]
            if j != istar:
                x = row[j]
                if x > 0.0:
                    if x <= remaining:
                        remaining -= x
                        dot -= x * v[j]
                    else:
                        dot -= remaining * v[j]
                        remaining = 0.0
            k += 1
        val[r] = dot + (eps - remaining) * v[istar]


def _linf(P, order, psi, support_only, out):  # pragma: no cover - compiled
    R, S = P.shape
    for r in prange(R):
        row = P[r]
        o = out[r]
        rad = psi[r]
        rest = 1.0
        for j in range(S):
            lo = row[j] - rad
            if lo < 0.0:
                lo = 0.0
            o[j] = lo
            rest -= lo
        k = S - 1
        while rest > 0.0 and k >= 0:
            j = order[k]
            x = row[j]
            hi = x + rad
            if hi > 1.0:
                hi = 1.0
            if support_only and x <= 0.0:
                hi = 0.0
            cap = hi - o[j]
            if cap > 0.0:
                add = cap if cap < rest else rest
                o[j] += add
                rest -= add
            k -= 1


@njit(cache=True, nogil=True)
def _wl1_side(row, v, w, lam, support_only, S):  # pragma: no cover - compiled
    """Receiver j(lam), and budget B(lam) of emptying every strict donor into j."""
    j = -1
    best = -np.inf
    for i in range(S):
        if support_only and row[i] <= 0.0:
            continue
        f = v[i] - lam * w[i]
        if f > best or (f == best and w[i] < w[j]):
            best = f
            j = i
    B = 0.0
    for i in range(S):
        if i != j and row[i] > 0.0 and v[i] + lam * w[i] < best:
            B += row[i] * (w[i] + w[j])
    return j, best, B


@njit(cache=True, nogil=True)
def _wl1_fill(row, v, w, lam, j, best, theta, o, S):  # pragma: no cover - compiled
    """Add ``theta`` times the move of p(lam) - pbar into ``o``."""
    moved = 0.0
    for i in range(S):
        if i != j and row[i] > 0.0 and v[i] + lam * w[i] < best:
            o[i] -= theta * row[i]
            moved += row[i]
    o[j] += theta * moved


@njit(cache=True, nogil=True)
def _wl1_exact(row, v, w, j, lo, hi, rad, o, S):  # pragma: no cover - compiled
    """Exact kink for a fixed receiver ``j`` on ``[lo, hi]``; fills ``o``; returns lam* or -1.

    Donor ``i`` is emptied for ``lam < t_i = (v_j - v_i) / (w_i + w_j)`` at
    cost ``c_i = pbar_i (w_i + w_j)``. Walking the thresholds from the
    largest, the kink is the first ``t`` where the cumulative cost exceeds
    the radius; the solution mixes the donor sets just left (``t_i >= t``)
    and right (``t_i > t``) of it to use the radius exactly.
    """
    t = np.empty(S)
    c = np.empty(S)
    ids = np.empty(S, dtype=np.int64)
    n = 0
    for i in range(S):
        if i != j and row[i] > 0.0 and v[i] < v[j]:
            t[n] = (v[j] - v[i]) / (w[i] + w[j])
            c[n] = row[i] * (w[i] + w[j])
            ids[n] = i
            n += 1
    if n == 0:
        return -1.0
    idx = np.argsort(-t[:n])
    acc = 0.0
    k = 0
    while k < n:
        tk = t[idx[k]]
        right = acc
        m = k
        while m < n and t[idx[m]] == tk:
            acc += c[idx[m]]
            m += 1
        if acc > rad:
            if tk < lo or tk > hi:
                return -1.0
            theta = (rad - right) / (acc - right)
            moved = 0.0
            for q in range(k):
                i = ids[idx[q]]
                o[i] -= row[i]
                moved += row[i]
            for q in range(k, m):
                i = ids[idx[q]]
                o[i] -= theta * row[i]
                moved += theta * row[i]
            o[j] += moved
            return tk
        k = m
    return -1.0


def _wl1(P, v, W, psi, support_only, out, val, lam_out):  # pragma: no cover - compiled
    R, S = P.shape
    for r in prange(R):
        row = P[r]
        w = W[r]
        o = out[r]
        for i in range(S):
            o[i] = row[i]
        rad = psi[r]
        lam_out[r] = 0.0
        if rad > 0.0:
            j0, b0, B0 = _wl1_side(row, v, w, 0.0, support_only, S)
            if B0 <= rad:
                # the budget does not bind: everything below max v moves to j0
                _wl1_fill(row, v, w, 0.0, j0, b0, 1.0, o, S)
            else:
                vmin = np.inf
                vmax = -np.inf
                wmin = np.inf
                for i in range(S):
                    vmin = min(vmin, v[i])
                    vmax = max(vmax, v[i])
                    wmin = min(wmin, w[i])
                lo = 0.0
                hi = (vmax - vmin) / (2.0 * wmin) + 1.0
                jl = j0
                jh = _wl1_side(row, v, w, hi, support_only, S)[0]
                finished = False
                tried = False
                for _ in range(200):
                    if jl == jh and not tried:
                        # one receiver on the whole bracket: B is a step function of
                        # the donor thresholds, so the kink is found exactly
                        tried = True
                        lam = _wl1_exact(row, v, w, jl, lo, hi, rad, o, S)
                        if lam >= 0.0:
                            lam_out[r] = lam
                            finished = True
                            break
                    mid = 0.5 * (lo + hi)
                    if mid <= lo or mid >= hi:
                        break
                    jm, bm, Bm = _wl1_side(row, v, w, mid, support_only, S)
                    if Bm > rad:
                        lo = mid
                        jl = jm
                    else:
                        hi = mid
                        jh = jm
                if not finished:
                    jl, bl, Bl = _wl1_side(row, v, w, lo, support_only, S)
                    jh, bh, Bh = _wl1_side(row, v, w, hi, support_only, S)
                    theta = (rad - Bh) / (Bl - Bh) if Bl > Bh else 0.0
                    theta = min(max(theta, 0.0), 1.0)
                    _wl1_fill(row, v, w, lo, jl, bl, theta, o, S)
                    _wl1_fill(row, v, w, hi, jh, bh, 1.0 - theta, o, S)
                    lam_out[r] = hi
        acc = 0.0
        for i in range(S):
            if o[i] < 0.0:
                o[i] = 0.0
            acc += o[i] * v[i]
        val[r] = acc


#: Batches with at least this many entries run their rows in parallel threads;
#: smaller ones run serially (a parallel region costs more than it saves there,
#: and much more on a loaded machine).
PARALLEL_MIN_ENTRIES = 1 << 17


def _compile(fn, **options):
    """A serial and a parallel compiled variant of ``fn``.

    The parallel one is compiled from a copy with its own qualified name:
    numba's on-disk cache is keyed by the function's name, so two variants
    of one function would otherwise load each other's machine code.
    """
    par = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__ + "_parallel", fn.__defaults__, fn.__closure__)
    par.__qualname__ = fn.__qualname__ + "_parallel"
    return njit(cache=True, nogil=True, **options)(fn), njit(parallel=True, cache=True, nogil=True, **options)(par)


_L1_FUSED = _compile(_l1_fused)
_L1_VALUES_FUSED = _compile(_l1_values_fused)
_LINF = _compile(_linf)
_WL1 = _compile(_wl1)


# numba's default (workqueue) threading layer must not run two parallel
# regions at once: calls from several Python threads take turns here.
_PARALLEL_LOCK = threading.Lock()


def _locked(fn):
    def call(*args):
        with _PARALLEL_LOCK:
            return fn(*args)

    return call


#: The parallel variant also needs an idle core: with the 1-minute load average at or above the number of
#: usable cores minus this margin, the serial variant runs. A parallel region on a machine whose cores are
#: all busy waits for descheduled threads: 8-15 ms instead of 0.4-0.8 ms serially for the L1 greedy on
#: 1,000 rows of 200 states at load 3.5 on 2 cores (validation/bench_scale.py, part (a)); the rows are
#: independent, so both variants give the same bits.
PARALLEL_IDLE_MARGIN = 0.5

try:
    _NCPU = len(os.sched_getaffinity(0))
except (AttributeError, OSError):  # pragma: no cover - not Linux
    _NCPU = os.cpu_count() or 1


#: Batches with at least this many entries run in parallel whatever the load: the wait for descheduled
#: threads is then small against the work, and on a saturated machine two threads get two time slices
#: (the L1 greedy on 10,000 rows of 1,000 states at load 16 on 2 cores: 92 ms parallel, 134 ms serial).
PARALLEL_ALWAYS_ENTRIES = 1 << 22


def parallel_ok(n_entries: int, min_entries: int = PARALLEL_MIN_ENTRIES) -> bool:
    """Whether a batch of ``n_entries`` entries runs the parallel variant: large enough, and a core idle (or huge)."""
    if n_entries < min_entries or _NCPU < 2:
        return False
    if n_entries >= max(min_entries, PARALLEL_ALWAYS_ENTRIES):
        return True
    try:
        load = os.getloadavg()[0]
    except OSError:  # pragma: no cover - no load average: trust the size alone
        return True
    return load < _NCPU - PARALLEL_IDLE_MARGIN


def _pick(pair, X, min_entries: int = PARALLEL_MIN_ENTRIES):
    return _locked(pair[1]) if parallel_ok(X.size, min_entries) else pair[0]


def weighted_l1_rows(
    P: np.ndarray, v: np.ndarray, psi: np.ndarray, W: np.ndarray, support_only: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Compiled exact weighted-L1 worst case: ``(p, p @ v, lam)`` for the rows of ``P``.

    Solves ``min_{lam >= 0} g(lam)``, the 1-D dual of docs/sets.md with
    ``alpha`` eliminated, ``g(lam) = pbar.v + psi lam + sum_i pbar_i
    max(0, alpha(lam) - v_i - lam w_i)``, ``alpha(lam) = max_j (v_j - lam
    w_j)``. ``g`` is convex and piecewise linear with slope ``psi - B(lam)``,
    where ``B(lam)`` is the weighted distance of the Lagrangian maximiser
    ``p(lam)``: every strict donor (``v_i + lam w_i < alpha``) emptied into
    the receiver ``j(lam) = argmax_j v_j - lam w_j``. Bisection on ``lam``
    keeps ``B(lo) > psi >= B(hi)``; as soon as one receiver serves the whole
    bracket, ``B`` is a step function of the donor thresholds and the kink
    is found exactly (``_wl1_exact``). Otherwise (the kink is a change of
    receiver) bisection runs down to adjacent floats ``lo < hi``, and
    ``p(lo)`` and ``p(hi)`` move every coordinate in the same
    direction, so the distance of their mixture is linear in the weight, and
    the mixture at distance exactly ``psi`` satisfies complementary slackness
    with ``lam*``: it is optimal. ``lam`` is ``hi`` (0 when the budget does
    not bind), a valid dual multiplier for certificates.
    """
    # The maximiser does not change under a positive scaling of v (lam scales
    # with it): work with max |v| = 1 so that no bracket end overflows.
    s = float(np.max(np.abs(v))) if v.size else 0.0
    s = s if s > 0 else 1.0
    out = np.empty_like(P)
    val = np.empty(P.shape[0])
    lam = np.empty(P.shape[0])
    # a weighted row costs tens of passes (bisection): parallel pays off sooner
    _pick(_WL1, P, PARALLEL_MIN_ENTRIES // 16)(P, v / s, np.ascontiguousarray(W), psi, bool(support_only), out, val, lam)
    return out, out @ v, lam * s


def l1_rows_checked(
    P: np.ndarray, v: np.ndarray, psi: np.ndarray, support_only: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`l1_rows` fused with the row statistics of the input check.

    Returns ``(p, p @ v, row_sums, row_flags)``, where a row's flag is
    negative iff it has a negative entry; the caller must check them
    (``rcmdp_lp._validation.check_stochastic_stats``) and discard ``p`` if
    they fail.
    """
    R = P.shape[0]
    out = np.empty_like(P)  # the kernel writes every entry (np.zeros measured 15-25% slower here: 10,000 x 1,000)
    val, sums, mins = np.empty(R), np.empty(R), np.empty(R)
    _pick(_L1_FUSED, P)(P, v, np.argsort(v, kind="stable"), psi, bool(support_only), out, val, sums, mins, True,
                        None)
    return out, val, sums, mins


def l1_values_checked(
    P: np.ndarray, v: np.ndarray, psi: np.ndarray, support_only: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The worst-case values of :func:`l1_rows_checked` without the rows: ``(p @ v, row_sums, row_flags)``.

    One read of ``P`` ``(R, S)`` and no output of its size (the robust
    Bellman operator's need); the caller checks the statistics as for
    :func:`l1_rows_checked`.
    """
    R = P.shape[0]
    val, sums, mins = np.empty(R), np.empty(R), np.empty(R)
    _pick(_L1_VALUES_FUSED, P)(P, v, np.argsort(v, kind="stable"), psi, bool(support_only), True, val, sums, mins)
    return val, sums, mins


def l1_values(P: np.ndarray, v: np.ndarray, psi: np.ndarray, support_only: bool = False) -> np.ndarray:
    """:func:`l1_values_checked` for rows the caller has validated: the values only.

    A row whose ball holds the whole simplex is not read beyond its entry
    at ``i* = argmax v`` (the value is ``v[i*]``); the other rows are read
    once, as in :func:`l1_values_checked`.
    """
    R = P.shape[0]
    val = np.empty(R)
    _pick(_L1_VALUES_FUSED, P)(P, v, np.argsort(v, kind="stable"), psi, bool(support_only), False, val, val, val)
    return val


def l1_rows(P: np.ndarray, v: np.ndarray, psi: np.ndarray, support_only: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Compiled L1 greedy: ``(p, p @ v)`` for the validated rows of ``P`` ``(R, S)`` (C-contiguous float64).

    :func:`l1_rows_checked` without the statistics: a row whose ball holds
    the whole simplex is not read beyond ``p[i*]`` (its answer is the unit
    vector at ``i*``); the others get the same pass and walk.
    """
    R = P.shape[0]
    out = np.empty_like(P)
    val = np.empty(R)
    _pick(_L1_FUSED, P)(P, v, np.argsort(v, kind="stable"), psi, bool(support_only), out, val, val, val, False,
                        None)
    return out, val


def l1_rows_into(P: np.ndarray, v: np.ndarray, psi: np.ndarray, support_only: bool, rows: np.ndarray,
                 out: np.ndarray) -> None:
    """:func:`l1_rows` for the validated rows ``rows`` of ``P`` only, written into ``out[rows]`` in place.

    ``out`` ``(R, S)`` C-contiguous float64 (adversary policy iteration's
    kernel); the other rows of ``out`` are not touched. No array of the
    batch's size is allocated.
    """
    rows = np.ascontiguousarray(rows, dtype=np.int64)
    if rows.size == 0:
        return
    val = np.empty(P.shape[0])
    _pick(_L1_FUSED, out, PARALLEL_MIN_ENTRIES * P.shape[0] // max(rows.size, 1))(
        P, v, np.argsort(v, kind="stable"), psi, bool(support_only), out, val, val, val, False, rows)


def linf_rows(P: np.ndarray, v: np.ndarray, psi: np.ndarray, support_only: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Compiled L-infinity greedy: ``(p, p @ v)`` for the rows of ``P`` ``(R, S)``."""
    out = np.empty_like(P)
    _pick(_LINF, P)(P, np.argsort(v, kind="stable"), psi, bool(support_only), out)
    return out, out @ v


# ---------------------------------------------------------------------------
# kernel checks after robust evaluation (one pass, no temporaries of the kernel's size)
# ---------------------------------------------------------------------------
def _l1_dist(K, P, out):  # pragma: no cover - compiled
    R, S = K.shape
    for r in prange(R):
        acc = 0.0
        for j in range(S):
            acc += abs(K[r, j] - P[r, j])
        out[r] = acc


def _off_support(K, P, out):  # pragma: no cover - compiled
    R, S = K.shape
    for r in prange(R):
        m = 0.0
        for j in range(S):
            if P[r, j] == 0.0:
                x = abs(K[r, j])
                if x > m:
                    m = x
        out[r] = m


def _l1_check(K, P, psi, support_only, out):  # pragma: no cover - compiled
    """Per row: ``max(-min K, |sum K - 1|, ||K - P||_1 - psi, max |K| off the support of P)`` (one pass)."""
    R, S = K.shape
    for r in prange(R):
        mn = 0.0
        tot = 0.0
        dist = 0.0
        off = 0.0
        for j in range(S):
            x = K[r, j]
            y = P[r, j]
            if x < mn:
                mn = x
            tot += x
            dist += abs(x - y)
            if support_only and y == 0.0 and abs(x) > off:
                off = abs(x)
        w = -mn
        d = abs(tot - 1.0)
        if d > w:
            w = d
        d = dist - psi[r]
        if d > w:
            w = d
        if off > w:
            w = off
        if tot != tot or dist != dist:  # a NaN (or infinities) in K: reported, not lost in the comparisons
            w = np.nan
        out[r] = w


def _matvec(X, v, out):  # pragma: no cover - compiled
    R, S = X.shape
    for r in prange(R):
        acc = 0.0
        for j in range(S):
            acc += X[r, j] * v[j]
        out[r] = acc


def _matvec_abs(X, v, out, mag):  # pragma: no cover - compiled
    R, S = X.shape
    for r in prange(R):
        acc = 0.0
        am = 0.0
        for j in range(S):
            x = X[r, j]
            acc += x * v[j]
            am += x * abs(v[j])
        out[r] = acc
        mag[r] = am


_L1_DIST = _compile(_l1_dist)
_L1_CHECK = _compile(_l1_check)
_MATVEC = _compile(_matvec, fastmath={"reassoc"})  # re-association only: the sum vectorises
_MATVEC_ABS = _compile(_matvec_abs, fastmath={"reassoc"})
_OFF_SUPPORT = _compile(_off_support)


def l1_distances(K: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``sum_j |K[r, j] - P[r, j]|`` per row of the C-contiguous float64 ``(R, S)`` arrays (compiled)."""
    out = np.empty(K.shape[0])
    _pick(_L1_DIST, K)(K, P, out)
    return out


def off_support_max(K: np.ndarray, P: np.ndarray) -> float:
    """``max |K[r, j]|`` over the entries with ``P[r, j] == 0`` (0 if none), compiled."""
    out = np.empty(K.shape[0])
    _pick(_OFF_SUPPORT, K)(K, P, out)
    return float(out.max()) if out.size else 0.0


def l1_kernel_violation(K: np.ndarray, P: np.ndarray, psi: np.ndarray, support_only: bool = False) -> float:
    """Largest violation of the L1 set by the rows of ``K`` ``(R, S)`` (nominal ``P``, radii ``psi`` ``(R,)``), compiled.

    ``max`` over rows of ``-min K``, ``|sum K - 1|``, ``||K - P||_1 - psi`` and,
    with ``support_only``, ``max |K|`` where ``P == 0``; 0 when every row is
    in the set exactly. One pass over ``K`` and ``P`` (no temporaries).
    """
    out = np.empty(K.shape[0])
    _pick(_L1_CHECK, K)(K, P, np.ascontiguousarray(psi, dtype=np.float64), bool(support_only), out)
    return max(float(out.max()), 0.0) if out.size else 0.0


def matvec(X: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``X @ v`` for a C-contiguous float64 ``(R, S)`` ``X``, compiled; threads only when a core is idle.

    Memory-bound: one serial pass runs at the speed of the memory bus,
    while a threaded BLAS ``gemv`` on a machine whose cores are busy waits
    for its descheduled threads (0.3 ms -> 16 ms per product of 1,000 x
    1,000 at load 3.8 on 2 cores; :func:`parallel_ok`). Rounding differs
    from BLAS only by the order of the additions.
    """
    out = np.empty(X.shape[0])
    _pick(_MATVEC, X)(X, np.ascontiguousarray(v, dtype=np.float64), out)
    return out


def matvec_abs(X: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(X @ v, X @ |v|)`` for a C-contiguous float64 ``(R, S)`` ``X`` in one compiled pass over ``X``.

    For a non-negative ``X`` (kernel rows) the second is each row's rounding scale: the float error of
    ``X[r] @ v`` is at most a small multiple of ``eps * (X[r] @ |v|)``, whatever the values of the states
    the row does not reach (the adversary's improvement threshold, :func:`rcmdp_lp._adversary.gain_threshold`).
    """
    out = np.empty(X.shape[0])
    mag = np.empty(X.shape[0])
    _pick(_MATVEC_ABS, X)(X, np.ascontiguousarray(v, dtype=np.float64), out, mag)
    return out, mag


@njit(cache=True, nogil=True)
def _csr_check(indptr, indices, data, S, sums):  # pragma: no cover - compiled
    """One pass over CSR arrays: 0 if canonical (indices strictly increasing in [0, S)), finite, > 0; else 1.

    ``sums`` receives the row sums (meaningful only when 0 is returned).
    """
    R = indptr.shape[0] - 1
    if indptr[0] != 0 or indptr[R] > data.shape[0] or indptr[R] > indices.shape[0]:
        return 1
    for r in range(R):
        a = indptr[r]
        b = indptr[r + 1]
        if b < a:
            return 1
        acc = 0.0
        last = -1
        for k in range(a, b):
            j = indices[k]
            x = data[k]
            if j <= last or j >= S or not (x > 0.0) or not (x < np.inf):
                return 1
            last = j
            acc += x
        sums[r] = acc
    return 0


def csr_rows_ok(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, S: int) -> np.ndarray | None:
    """Row sums of a CSR matrix that is canonical, finite and strictly positive (compiled, one pass), else ``None``."""
    sums = np.empty(indptr.shape[0] - 1)
    return sums if _csr_check(indptr, indices, data, int(S), sums) == 0 else None
