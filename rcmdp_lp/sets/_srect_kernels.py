"""Compiled (numba) kernel of the s-rectangular L1 worst case for a fixed policy (docs/sets.md).

At state ``s`` the adversary solves

``max sum_a pi_a p_a . v``  s.t.  ``p_a`` in the simplex, ``sum_a ||p_a - pbar_a||_1 <= r_s``.

Per action, ``g_a(eps) = max {p . v : ||p - pbar_a||_1 <= eps}`` is concave
and piecewise linear: spending ``eps`` of L1 budget moves ``eps / 2`` of mass
from the lowest-valued entries to the best entry ``i*`` (docs/sets.md, the
L1 greedy), so the segment of entry ``j`` has length ``2 pbar_aj`` and slope
``(v* - v_j) / 2``. The joint problem is a fractional knapsack over the
segments of all actions, weighted by ``pi_a``: take them in decreasing order
of ``pi_a (v*_a - v_j) / 2`` until the budget ``r_s`` is used. Within one
action the segments come in the order of the shared sort of ``v`` (lowest
first), so the kernel merges ``A`` sorted lists with one pointer per action
and stops when the budget is spent: the work beyond copying the rows is
proportional to the segments actually taken (times ``A`` for the scan of
the heads). States run in parallel (``prange``) in batches of at least
``rcmdp_lp.sets._kernels.PARALLEL_MIN_ENTRIES`` entries, serially below.

The second, independent implementation (a sort of all ``A * S`` segments per
state, in numpy) is :func:`rcmdp_lp.sets.srect_l1.srect_worst_numpy`.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ._kernels import _compile, _pick

__all__ = ["srect_worst", "state_deviation"]


@njit(cache=True, nogil=True)
def _advance(Ps, a, order, ptr, istar, vstar, v, support_only):  # pragma: no cover - compiled
    """Next position ``>= ptr`` in ``order`` holding a segment of action ``a`` (or ``S``: none)."""
    S = order.shape[0]
    k = ptr
    while k < S:
        j = order[k]
        if v[j] >= vstar:
            return S  # the rest has value v*: no gain
        if j != istar and Ps[a, j] > 0.0:
            return k
        k += 1
    return S


def _srect(P, v, order, rank, pi, rad, support_only, K, Kv, lam):  # pragma: no cover - compiled
    S, A, _ = P.shape
    for s in prange(S):
        Ps = P[s]
        istar = np.empty(A, dtype=np.int64)
        vstar = np.empty(A)
        ptr = np.empty(A, dtype=np.int64)
        head = np.zeros(A)  # gain of each action's next segment (0: none left)
        movable = 0.0  # L1 budget that moves every unit of mass with a gain
        for a in range(A):
            if support_only:
                k = S - 1
                while k > 0 and Ps[a, order[k]] <= 0.0:
                    k -= 1
                istar[a] = order[k]
            else:
                istar[a] = order[S - 1]
            vs = v[istar[a]]
            vstar[a] = vs
            dot = 0.0
            low = 0.0
            for j in range(S):
                x = Ps[a, j]
                K[s, a, j] = x
                dot += x * v[j]
                if v[j] < vs:
                    low += x
            Kv[s, a] = dot
            if pi[s, a] > 0.0:
                movable += 2.0 * low
                ptr[a] = _advance(Ps, a, order, 0, istar[a], vs, v, support_only)
                if ptr[a] < S:
                    head[a] = pi[s, a] * (vs - v[order[ptr[a]]])
            else:
                ptr[a] = S
        budget = rad[s]
        if budget >= movable:
            # the budget does not bind: every row with pi_a > 0 moves all mass of lower value to i*
            for a in range(A):
                if pi[s, a] > 0.0:
                    vs = vstar[a]
                    moved = 0.0
                    gain = 0.0
                    for j in range(S):
                        x = Ps[a, j]
                        if v[j] < vs and x > 0.0:
                            moved += x
                            gain += x * (vs - v[j])
                            K[s, a, j] = 0.0
                    K[s, a, istar[a]] += moved
                    Kv[s, a] += gain
            lam[s] = 0.0
            continue
        if budget > BISECT_SHARE * movable:
            lam[s] = _bisect_state(Ps, v, order, rank, pi[s], vstar, istar, budget, K[s], Kv[s])
            continue
        last = -1.0  # the multiplier once set (>= 0); -1: the budget ran out at a segment boundary
        while budget > 0.0:
            best = -1
            bslope = 0.0
            for a in range(A):
                if head[a] > bslope:
                    bslope = head[a]
                    best = a
            if best < 0:
                last = 0.0  # every segment with a gain is taken: the budget does not bind
                break
            a = best
            j = order[ptr[a]]
            seg = 2.0 * Ps[a, j]
            if budget >= seg:
                mass = Ps[a, j]
                K[s, a, j] = 0.0
                budget -= seg
                ptr[a] = _advance(Ps, a, order, ptr[a] + 1, istar[a], vstar[a], v, support_only)
                head[a] = pi[s, a] * (vstar[a] - v[order[ptr[a]]]) if ptr[a] < S else 0.0
            else:
                mass = 0.5 * budget
                K[s, a, j] = Ps[a, j] - mass
                budget = 0.0
                last = 0.5 * bslope  # the partly used segment's gain
            K[s, a, istar[a]] += mass
            Kv[s, a] += mass * (vstar[a] - v[j])
        if last < 0.0:
            # the budget ran out exactly at a segment boundary (or is 0): the largest gain left
            last = 0.0
            for a in range(A):
                if 0.5 * head[a] > last:
                    last = 0.5 * head[a]
        lam[s] = last


@njit(cache=True, nogil=True)
def _bisect_state(Ps, v, order, rank, pis, vstar, istar, budget, Ks, Kvs):  # pragma: no cover - compiled
    """The same knapsack for a large budget: bisection on the marginal gain instead of the merge.

    Per action, the positions ``k`` of the shared sort with ``v < v*_a``
    (decreasing gain ``pi_a (v*_a - v_order[k])``) and the cumulative
    lengths of their segments (zero for entries off the row's support); the
    budget used by "every segment whose gain exceeds t" is a sum of prefix
    lengths found by binary search, and bisection on ``t`` down to adjacent
    floats leaves only segments of gain exactly ``hi`` as the marginal ones.
    Work: one gather pass over the rows, about 60 ``A log S`` steps, and
    the segments taken (no scan of the ``A`` heads per segment). Returns the
    multiplier ``hi / 2``. ``Ks``/``Kvs`` hold the copied rows and their
    values on entry.
    """
    A, S = Ps.shape
    cum = np.empty((A, S + 1))
    n = np.zeros(A, dtype=np.int64)
    tmax = 0.0
    for a in range(A):
        cum[a, 0] = 0.0
        if pis[a] <= 0.0:
            continue
        vs = vstar[a]
        row = Ps[a]
        acc = 0.0
        k = 0
        while k < S:
            j = order[k]
            if v[j] >= vs:
                break
            acc += 2.0 * row[j]
            k += 1
            cum[a, k] = acc
        n[a] = k
        if k > 0:
            g0 = pis[a] * (vs - v[order[0]])
            if g0 > tmax:
                tmax = g0
    lo = 0.0
    hi = tmax
    while True:
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        used = 0.0
        for a in range(A):
            if n[a] > 0:
                used += cum[a, _count_above(v, order, pis[a], vstar[a], n[a], mid)]
        if used > budget:
            lo = mid
        else:
            hi = mid
    rest = budget
    for a in range(A):
        if n[a] == 0:
            continue
        k_hi = _count_above(v, order, pis[a], vstar[a], n[a], hi)
        moved = 0.0
        gsum = 0.0
        vs = vstar[a]
        row = Ps[a]
        out = Ks[a]
        for j in range(S):  # in storage order (the sorted positions below k_hi move): sequential access
            if rank[j] < k_hi:
                x = row[j]
                moved += x
                gsum += x * (vs - v[j])
                out[j] = 0.0
        rest -= cum[a, k_hi]
        Ks[a, istar[a]] += moved
        Kvs[a] += gsum
    # the marginal segments (gain exactly hi), in order, until the budget is used
    for a in range(A):
        if rest <= 0.0:
            break
        if n[a] == 0:
            continue
        k = _count_above(v, order, pis[a], vstar[a], n[a], hi)
        vs = vstar[a]
        while k < n[a] and pis[a] * (vs - v[order[k]]) >= hi and rest > 0.0:
            j = order[k]
            x = Ps[a, j]
            seg = 2.0 * x
            if x > 0.0:
                if rest >= seg:
                    mass = x
                    Ks[a, j] = 0.0
                    rest -= seg
                else:
                    mass = 0.5 * rest
                    Ks[a, j] = x - mass
                    rest = 0.0
                Ks[a, istar[a]] += mass
                Kvs[a] += mass * (vs - v[j])
            k += 1
    return 0.5 * hi


@njit(cache=True, nogil=True)
def _count_above(v, order, p, vs, m, t):  # pragma: no cover - compiled
    """Number of leading positions ``k < m`` of the sort with gain ``p (vs - v[order[k]]) > t`` (binary search)."""
    lo = 0
    hi = m
    while lo < hi:
        mid = (lo + hi) // 2
        if p * (vs - v[order[mid]]) > t:
            lo = mid + 1
        else:
            hi = mid
    return lo


def _state_dev(K, P, out):  # pragma: no cover - compiled
    """``out[s] = sum_a sum_j |K[s, a, j] - P[s, a, j]|`` (one pass, no temporaries)."""
    S, A, S2 = P.shape
    for s in prange(S):
        acc = 0.0
        for a in range(A):
            for j in range(S2):
                acc += abs(K[s, a, j] - P[s, a, j])
        out[s] = acc


#: States whose budget exceeds this share of what would move everything use the bisection
#: (:func:`_bisect_state`); smaller budgets take few segments and use the merge.
BISECT_SHARE = 0.05

# a serial and a parallel variant, and the lock of the parallel regions, shared with the other set kernels
_SRECT = _compile(_srect)
_DEV = _compile(_state_dev)


def state_deviation(K: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Each state's total L1 deviation ``sum_a ||K[s, a] - P[s, a]||_1`` ``(S,)`` (compiled)."""
    K = np.ascontiguousarray(K, dtype=np.float64)
    P = np.ascontiguousarray(P, dtype=np.float64)
    out = np.empty(P.shape[0])
    _pick(_DEV, P)(K, P, out)
    return out


def srect_worst(P: np.ndarray, v: np.ndarray, pi: np.ndarray, rad: np.ndarray,
                support_only: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(K, K @ v, lam)``: the joint worst case of every state for policy ``pi`` (compiled).

    ``P`` ``(S, A, S)`` nominal rows, ``v`` ``(S,)``, ``pi`` ``(S, A)``,
    ``rad`` ``(S,)`` per-state budgets. ``K`` ``(S, A, S)`` maximises
    ``sum_a pi(a|s) K[s, a] . v`` over the s-rectangular L1 set at every
    state, ``K @ v`` ``(S, A)``, and ``lam`` ``(S,)`` is the budget's
    multiplier (per unit of L1 budget, the gain of the first segment not
    taken in full; 0 where the budget does not bind). Unvalidated.
    """
    P = np.ascontiguousarray(P, dtype=np.float64)
    v = np.ascontiguousarray(v, dtype=np.float64)
    pi = np.ascontiguousarray(pi, dtype=np.float64)
    rad = np.ascontiguousarray(rad, dtype=np.float64)
    S, A, _ = P.shape
    order = np.argsort(v, kind="stable").astype(np.int64)
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    K = np.empty_like(P)
    Kv = np.empty((S, A))
    lam = np.empty(S)
    _pick(_SRECT, P)(P, v, order, rank, pi, rad, bool(support_only), K, Kv, lam)
    return K, Kv, lam
