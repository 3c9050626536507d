"""The proof of a branch-and-bound lower end: the search tree, kept with the result and re-checked exactly.

A lower end raised by branch and bound above the root (any ``Reference.lower_check``), and a scenario
set's root bound, rest on the search tree: boxes of policies that cover the policy space, each with a
certificate of a lower bound on the RCMDP's objective over the feasible policies in it, or of holding no
feasible policy. :class:`LowerProof` keeps that tree; :func:`verify_lower_proof` re-derives the bound from
it alone, in exact rational arithmetic (python-flint), so that :meth:`rcmdp_lp.Reference.check` can re-prove
the lower end without trusting the search:

1. **the cover**: node 0 is the box of all policies (``lo = 0``, ``hi = 1``); every other node's parent
   comes before it; an internal node's split ``(s, a, mid)`` has the two sides ``pi_sa <= mid`` (side 0)
   and ``pi_sa >= mid`` (side 1), which together hold every policy of the parent. For each side the child
   box must contain every policy of the parent's box on that side, ``B_parent ∩ simplex ∩ side``: at the
   split state, ``lo_child <= max(L_b, 1 - sum_{c != b} H_c)`` and ``hi_child >= min(H_b, 1 - sum_{c != b}
   L_c)`` for every action ``b``, with ``L``, ``H`` the parent's bounds and the side's cut (valid bounds of
   ``pi_sb`` on the simplex, computed exactly); at every other state the child's box is at least the
   parent's. A side without a child must be empty: ``sum_b L_b > 1`` or ``sum_b H_b < 1`` exactly;
2. **the bounds**: a certificate ``(lam >= 0, v)`` bounds the box of the node it names, which must be the
   node itself or one of its ancestors (so that its box holds every policy the node stands for); its
   exact bound is :meth:`rcmdp_lp._bnb_exact.ExactBoxChecker.lagrangian_bound` (the deflated value of the
   box-restricted robust MDP at ``v`` for ``c + lam d``, minus ``lam d0``), with the model's own set
   (``kernel = -1``) or, for a scenario set, the nominal model of one kernel (``kernel = k``). A node's
   bound is the larger of its parent's and its own certificate's;
3. **the prunes**: a node marked pruned holds no feasible policy when
   :meth:`~rcmdp_lp._bnb_exact.ExactBoxChecker.infeasible` proves ``min_{pi in B} uhat^pi(p0) > d0`` at its
   values; one that is not re-proven counts with its parent's bound.

The tree is replayed best first from the root (a frontier that covers the policy space, whose smallest
bound is proven at every moment), optionally only until a target is reached; without one it runs to the
leaves and gives the smallest bound over them, rounded down to a float. An ``"infeasible"`` result keeps a
one-box proof, the box of all policies pruned by the ``uhat``-minimiser's values
(:func:`infeasibility_proof`, :func:`infeasibility_holds`). Sparse models hold the root box only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterator

import numpy as np

__all__ = ["LowerProof", "ProofBuilder", "verify_lower_proof", "proof_items", "root_bound",
           "infeasibility_proof", "infeasibility_holds"]


@dataclass(frozen=True, eq=False)
class LowerProof:
    """The search tree behind a branch-and-bound lower end (docs/reference.md, "The lower end is proven").

    Attributes
    ----------
    lo, hi : ndarray, shape (N, S, A)
        The box of every node; node 0 is the root (the box of all policies).
    parent : ndarray of int, shape (N,)
        The parent's index (``-1`` for the root; otherwise smaller than the node's own).
    side : ndarray of int, shape (N,)
        0 when the node holds the parent's policies with ``pi_sa <= mid``, 1 for ``pi_sa >= mid``
        (``-1`` for the root).
    split : ndarray, shape (N, 3)
        ``(s, a, mid)`` of an internal node's split; NaN for the others.
    cert : ndarray of int, shape (N,)
        Index of the node's certificate (``-1``: none, the node counts with its parent's bound).
    pruned : ndarray of bool, shape (N,)
        The node is claimed to hold no feasible policy; its certificate is then a prune certificate.
    cert_node : ndarray of int, shape (M,)
        The node whose box each certificate is about (the node using it, or one of its ancestors).
    cert_kernel : ndarray of int, shape (M,)
        ``-1``: the model's own ambiguity set; ``k >= 0``: the nominal model of scenario ``k``.
    cert_lam : ndarray, shape (M,)
        The multiplier (``>= 0``; NaN for a prune certificate; a McCormick certificate's is 0, its
        ``cert_values`` row unused, and it cannot prune).
    cert_values : ndarray, shape (M, S)
        The float values the exact bound is derived from.
    cert_mc : ndarray of int, shape (M,), optional
        For a McCormick certificate (``cert_kernel == -2``,
        :mod:`rcmdp_lp._bnb_mccormick`), its row of ``mc_data``; ``-1`` for the others. None: no McCormick
        certificates (files written before they existed).
    mc_data : ndarray, shape (Q, mc_dim(S, A)), optional
        The McCormick certificates' data (:func:`rcmdp_lp._bnb_mccormick.mc_dim`).
    """

    lo: np.ndarray
    hi: np.ndarray
    parent: np.ndarray
    side: np.ndarray
    split: np.ndarray
    cert: np.ndarray
    pruned: np.ndarray
    cert_node: np.ndarray
    cert_kernel: np.ndarray
    cert_lam: np.ndarray
    cert_values: np.ndarray
    cert_mc: np.ndarray | None = None
    mc_data: np.ndarray | None = None

    @property
    def nodes(self) -> int:
        return int(self.parent.shape[0])

    def __repr__(self) -> str:
        return f"LowerProof(nodes={self.nodes}, certificates={int(self.cert_node.shape[0])})"


class ProofBuilder:
    """Collects a search tree into a :class:`LowerProof` (internal; the search routes call it)."""

    def __init__(self, S: int, A: int) -> None:
        self.S, self.A = S, A
        self.lo: list[np.ndarray] = []
        self.hi: list[np.ndarray] = []
        self.parent: list[int] = []
        self.side: list[int] = []
        self.split: list[tuple[float, float, float]] = []
        self.cert: list[int] = []
        self.pruned: list[bool] = []
        self.cert_node: list[int] = []
        self.cert_kernel: list[int] = []
        self.cert_lam: list[float] = []
        self.cert_values: list[np.ndarray] = []
        self.cert_mc: list[int] = []
        self.mc_data: list[np.ndarray] = []
        self._keys: dict[Any, int] = {}

    def node(self, lo: np.ndarray, hi: np.ndarray, parent: int = -1, side: int = -1) -> int:
        self.lo.append(np.asarray(lo, dtype=np.float64))
        self.hi.append(np.asarray(hi, dtype=np.float64))
        self.parent.append(int(parent))
        self.side.append(int(side))
        self.split.append((math.nan, math.nan, math.nan))
        self.cert.append(-1)
        self.pruned.append(False)
        return len(self.parent) - 1

    def set_split(self, i: int, s: int, a: int, mid: float) -> None:
        self.split[i] = (float(s), float(a), float(mid))

    def certificate(self, i: int, box_node: int, kernel: int, lam: float, values: np.ndarray, key: Any = None,
                    prune: bool = False) -> None:
        """Node ``i`` is bounded (or, with ``prune``, proven infeasible) by ``(lam, values)`` on ``box_node``'s box."""
        key = (key, prune) if key is not None else None
        j = self._keys.get(key) if key is not None else None
        if j is None:
            j = len(self.cert_node)
            self.cert_node.append(int(box_node))
            self.cert_kernel.append(int(kernel))
            self.cert_lam.append(math.nan if prune else float(lam))
            self.cert_values.append(np.asarray(values, dtype=np.float64))
            self.cert_mc.append(-1)
            if key is not None:
                self._keys[key] = j
        self.cert[i] = j
        self.pruned[i] = bool(prune)

    def mc_certificate(self, i: int, box_node: int, data: np.ndarray, key: Any = None) -> None:
        """Node ``i`` is bounded by the McCormick certificate ``data`` on ``box_node``'s box."""
        from ._bnb_mccormick import MC_KERNEL

        key = ("mc", key) if key is not None else None
        j = self._keys.get(key) if key is not None else None
        if j is None:
            j = len(self.cert_node)
            self.cert_node.append(int(box_node))
            self.cert_kernel.append(MC_KERNEL)
            self.cert_lam.append(0.0)
            self.cert_values.append(np.zeros(self.S))
            self.cert_mc.append(len(self.mc_data))
            self.mc_data.append(np.asarray(data, dtype=np.float64))
            if key is not None:
                self._keys[key] = j
        self.cert[i] = j
        self.pruned[i] = False

    def build(self) -> LowerProof:
        S, A = self.S, self.A
        n = len(self.parent)
        return LowerProof(
            lo=np.array(self.lo, dtype=np.float64).reshape(n, S, A),
            hi=np.array(self.hi, dtype=np.float64).reshape(n, S, A),
            parent=np.array(self.parent, dtype=np.int64), side=np.array(self.side, dtype=np.int64),
            split=np.array(self.split, dtype=np.float64).reshape(n, 3), cert=np.array(self.cert, dtype=np.int64),
            pruned=np.array(self.pruned, dtype=bool), cert_node=np.array(self.cert_node, dtype=np.int64),
            cert_kernel=np.array(self.cert_kernel, dtype=np.int64),
            cert_lam=np.array(self.cert_lam, dtype=np.float64),
            cert_values=np.array(self.cert_values, dtype=np.float64).reshape(len(self.cert_node), S),
            cert_mc=np.array(self.cert_mc, dtype=np.int64),
            mc_data=(np.array(self.mc_data, dtype=np.float64) if self.mc_data else
                     np.zeros((0, _mc_dim(S, A)))),
        )


def _mc_dim(S: int, A: int) -> int:
    from ._bnb_mccormick import mc_dim

    return mc_dim(S, A)


def _fq(x: float):
    from ._bnb_exact import _fmpq

    return _fmpq(*float(x).as_integer_ratio())


def _side_holds(plo: np.ndarray, phi: np.ndarray, a: int, mid: float, side: int,
                clo: np.ndarray | None, chi: np.ndarray | None) -> bool:
    """Exact: the child's row ``(clo, chi)`` holds every simplex point of the parent's row on the side.

    ``clo is None``: the side must be empty.
    """
    A = plo.shape[0]
    L = [_fq(x) for x in plo.tolist()]
    H = [_fq(x) for x in phi.tolist()]
    m = _fq(mid)
    if side == 0:
        H[a] = min(H[a], m)
    else:
        L[a] = max(L[a], m)
    sL, sH = sum(L, _fq(0.0)), sum(H, _fq(0.0))
    empty = sL > 1 or sH < 1 or any(L[b] > H[b] for b in range(A))
    if clo is None:
        return bool(empty)
    if empty:
        return True  # nothing to hold
    for b in range(A):
        lb = max(L[b], 1 - (sH - H[b]))  # pi_b >= L_b and pi_b = 1 - sum_{c != b} pi_c >= 1 - sum_{c != b} H_c
        ub = min(H[b], 1 - (sL - L[b]))
        if _fq(clo[b]) > lb or _fq(chi[b]) < ub:
            return False
    return True


def verify_lower_proof(model: Any, proof: LowerProof, checkers: Any, target: float | None = None,
                       deadline: float | None = None, start_worker: Any = None) -> float:
    """Re-derive the lower end of ``proof`` for ``model`` exactly; ``-inf`` when the proof is not valid.

    ``checkers(k)`` returns the :class:`rcmdp_lp._bnb_exact.ExactBoxChecker` of certificate kernel ``k``
    (``-1``: the model's own set). The tree is replayed best first from the root: a *frontier* of nodes
    that covers the policy space, whose smallest bound is a proven lower end at every moment. The node
    with the smallest bound is replaced by its children once its split is checked (step 1 of the module
    docstring), each child bounded by the larger of its parent's bound and its own certificate's, a
    pruned child dropped when its prune is re-proven. With a ``target`` the replay stops as soon as the
    frontier's minimum reaches it (only the part of the tree that the claim needs is checked); without
    one, or when the leaves are reached first, it runs to the leaves. Returns the frontier's minimum
    rounded down to a float (``inf`` when every box is proven infeasible). Past ``deadline`` (a
    :func:`time.perf_counter` time) the replay stops and proves nothing (``-inf``): a tree's size is not
    bounded by its file's (a million identical boxes compress to a few hundred kB).

    ``start_worker``: called once the tree's shape, the root's certificate and the root's split are checked,
    it returns a :class:`rcmdp_lp._bnb_prefetch.Prefetch` (a second process running the same code) or None;
    the tree's certificates are fed to it as the replay goes (:func:`proof_items`, at most
    :data:`PREFETCH_QUEUE` waiting), and a value it has is taken instead of computed here, after the same
    validity checks. Its caller closes it.
    """
    try:
        return _verify(model, proof, checkers, target, deadline, start_worker)
    except (TypeError, ValueError, IndexError, AttributeError, OverflowError, ZeroDivisionError):
        return -math.inf  # a proof that cannot be read proves nothing


def _well_typed(p: LowerProof) -> bool:
    """Real floats and integers only: a complex or object array would be cast on use (the imaginary part
    dropped), so the object checked would not be the object held."""
    try:
        floats = [p.lo, p.hi, p.split, p.cert_lam, p.cert_values] + ([p.mc_data] if p.mc_data is not None else [])
        ints = [p.parent, p.side, p.cert, p.cert_node, p.cert_kernel] + ([p.cert_mc] if p.cert_mc is not None else [])
        return (all(isinstance(x, np.ndarray) and x.dtype.kind == "f" for x in floats)
                and all(isinstance(x, np.ndarray) and x.dtype.kind in "iu" for x in ints)
                and isinstance(p.pruned, np.ndarray) and p.pruned.dtype.kind in "biu")
    except AttributeError:
        return False


def proof_items(proof: LowerProof) -> Iterator[tuple[int, int, tuple]]:
    """The proof's certificates of the model's own set and McCormick ones as
    :class:`rcmdp_lp._bnb_prefetch.Prefetch` items ``(key, kind, payload)``, deepest node first (the replay
    starts at the root, so the two meet about halfway): key ``j`` for certificate ``j``'s bound, ``M + j``
    for its prune (``M`` certificates). Every payload is a function of the certificate ``j`` alone (its own
    box ``cert_node[j]``), exactly what the replay computes for it, whichever node uses it. Anything
    malformed is left to the replay."""
    from ._bnb_exact import MC
    from ._bnb_mccormick import MC_KERNEL
    from ._bnb_prefetch import BOUND, PRUNE

    p = proof
    if not _well_typed(p):
        return  # the replay refuses it
    m_c = int(p.cert_node.shape[0])
    seen: set[int] = set()
    for i in range(p.nodes - 1, -1, -1):
        j = int(p.cert[i])
        if not 0 <= j < m_c or j in seen:
            continue
        seen.add(j)
        k, box = int(p.cert_kernel[j]), int(p.cert_node[j])
        if not 0 <= box < p.nodes:
            continue
        if bool(p.pruned[i]):
            if k == -1:
                yield m_c + j, PRUNE, (p.lo[box], p.hi[box], p.cert_values[j])
        elif k == -1:
            yield j, BOUND, (p.lo[box], p.hi[box], float(p.cert_lam[j]), p.cert_values[j])
        elif k == MC_KERNEL and p.cert_mc is not None and p.mc_data is not None:
            q = int(p.cert_mc[j])
            if 0 <= q < p.mc_data.shape[0]:
                yield j, BOUND, (p.lo[box], p.hi[box], MC, p.mc_data[q])


#: At most this many of a proof's certificates wait in the second process's queue (:func:`_verify` tops it
#: up as the replay goes): a hostile tree's millions of nodes never sit in memory twice.
PREFETCH_QUEUE = 1024


def _verify(model: Any, proof: LowerProof, checkers: Any, target: float | None, deadline: float | None,
            start_worker: Any = None) -> float:
    import heapq
    import time

    from ._bnb_exact import round_down
    from ._bnb_mccormick import MC_KERNEL

    S, A = model.S, model.A
    p = proof
    try:
        n = p.nodes
        m_c = int(p.cert_node.shape[0])
        shapes_ok = (p.lo.shape == p.hi.shape == (n, S, A) and p.parent.shape == p.side.shape == p.cert.shape
                     == p.pruned.shape == (n,) and p.split.shape == (n, 3) and p.cert_kernel.shape == (m_c,)
                     and p.cert_lam.shape == (m_c,) and p.cert_values.shape == (m_c, S))
    except (AttributeError, TypeError):
        return -math.inf
    if n < 1 or not shapes_ok:
        return -math.inf
    if not _well_typed(p):
        return -math.inf
    if p.cert_mc is not None or p.mc_data is not None:
        if (p.cert_mc is None or p.mc_data is None or p.cert_mc.shape != (m_c,)
                or p.mc_data.ndim != 2 or p.mc_data.shape[1] != _mc_dim(S, A)):
            return -math.inf
        if np.any((np.asarray(p.cert_kernel) == MC_KERNEL) != (np.asarray(p.cert_mc) >= 0)):
            return -math.inf  # a McCormick row exactly for the McCormick certificates
    if not (np.all(np.isfinite(p.lo)) and np.all(np.isfinite(p.hi)) and np.all(np.isfinite(p.cert_values))):
        return -math.inf
    # the tree's shape: node 0 the box of all policies, parents first, one child per side at most
    if p.parent[0] != -1 or not (np.all(p.lo[0] == 0.0) and np.all(p.hi[0] == 1.0)):
        return -math.inf

    def late() -> bool:
        return deadline is not None and time.perf_counter() > deadline

    # the children of each node, at most one per side (vectorised: a file may declare millions of nodes)
    idx = np.arange(1, n)
    par_a = np.asarray(p.parent[1:])
    side_a = np.asarray(p.side[1:])
    if par_a.dtype.kind not in "iu" or side_a.dtype.kind not in "iu":
        return -math.inf
    if not (np.all((par_a >= 0) & (par_a < idx)) and np.all((side_a == 0) | (side_a == 1))):
        return -math.inf
    child = np.full((n, 2), -1, dtype=np.int64)
    child[par_a, side_a] = idx
    if int(np.count_nonzero(child >= 0)) != n - 1:  # two children on one side of a split
        return -math.inf
    split_nodes = np.nonzero(np.any(child >= 0, axis=1))[0]
    if np.any(np.asarray(p.pruned)[split_nodes]):  # a pruned box is not split
        return -math.inf
    if late():
        return -math.inf

    def split_holds(par: int) -> bool:
        """Step 1: the children of ``par`` cover its policies on both sides of its split (exact)."""
        s_f, a_f, mid = p.split[par]
        if not (math.isfinite(s_f) and math.isfinite(a_f) and math.isfinite(mid)):
            return False
        s, a = int(s_f), int(a_f)
        if s != s_f or a != a_f or not (0 <= s < S and 0 <= a < A):
            return False
        other = np.ones(S, dtype=bool)
        other[s] = False
        for sd in (0, 1):
            c = int(child[par, sd])
            if c < 0:
                if not _side_holds(p.lo[par][s], p.hi[par][s], a, mid, sd, None, None):
                    return False
                continue
            # every other state: the child's box at least the parent's
            if np.any(p.lo[c][other] > p.lo[par][other]) or np.any(p.hi[c][other] < p.hi[par][other]):
                return False
            if not _side_holds(p.lo[par][s], p.hi[par][s], a, mid, sd, p.lo[c][s], p.hi[c][s]):
                return False
        return True

    # entry and exit times of a depth-first walk: ``anc`` is an ancestor of ``i`` (or ``i`` itself) exactly
    # when its interval holds ``i``'s, an O(1) test (walking up the parents costs the depth, quadratic on a
    # deep tree)
    t_in = np.zeros(n, dtype=np.int64)
    t_out = np.zeros(n, dtype=np.int64)
    clock, stack = 0, [(0, False)]
    while stack:
        if not clock & 0xFFFF and late():
            return -math.inf  # out of time: not proven (the walk is O(nodes), a file may declare millions)
        node, done = stack.pop()
        if done:
            t_out[node] = clock
            clock += 1
            continue
        t_in[node] = clock
        clock += 1
        stack.append((node, True))
        stack.extend((int(c), False) for c in child[node] if c >= 0)

    def ancestor_or_self(anc: int, i: int) -> bool:
        return bool(t_in[anc] <= t_in[i] and t_out[i] <= t_out[anc])

    exact: dict[Any, Any] = {}
    pre: Any = None  # the second process, once the root's certificate holds (start_worker)
    items: Any = iter(())

    def wait_left() -> float:
        """How long Prefetch.get may wait for the item the worker is computing: never past the deadline."""
        return 10.0 if deadline is None else max(0.0, min(10.0, deadline - time.perf_counter()))

    def top_up() -> None:
        while pre is not None and pre.queued() < PREFETCH_QUEUE:
            item = next(items, None)
            if item is None:
                return
            pre.submit(*item)

    def own_bound(i: int) -> float | None:
        """Step 2: the node's own certificate's exact bound (-inf without one); None when it is not valid."""
        j = int(p.cert[i])
        if j < 0:
            return -math.inf
        if j >= m_c:
            return None
        box, k, lam = int(p.cert_node[j]), int(p.cert_kernel[j]), float(p.cert_lam[j])
        chk = checkers(k)
        if chk is None or not 0 <= box < n or not ancestor_or_self(box, i) or not (math.isfinite(lam) and lam >= 0):
            return None
        q = -1
        if k == MC_KERNEL:  # a McCormick certificate: its data row, re-derived by its own checker
            q = int(p.cert_mc[j]) if p.cert_mc is not None else -1
            if p.mc_data is None or not 0 <= q < p.mc_data.shape[0]:
                return None
        if j not in exact and pre is not None and k in (-1, MC_KERNEL):  # every check above holds
            top_up()
            v = pre.get(j, wait_left())  # the same function of the same certificate, from the second process
            if v is not None:
                exact[j] = v
        if j not in exact:
            if k == MC_KERNEL:
                e = chk.bound(p.lo[box], p.hi[box], p.mc_data[q])
            else:
                e = chk.lagrangian_bound(p.lo[box], p.hi[box], lam, p.cert_values[j])
            exact[j] = math.inf if e is None else round_down(e)  # None: the box holds no policy
        return exact[j]

    def prune_holds(i: int) -> bool | None:
        """Step 3: the prune of node ``i`` re-proven; None when its certificate is not a valid prune."""
        j = int(p.cert[i])
        if not 0 <= j < m_c:
            return None
        box, k = int(p.cert_node[j]), int(p.cert_kernel[j])
        chk = checkers(k)
        if chk is None or box != i or not math.isnan(p.cert_lam[j]):
            return None
        key = ("prune", j)
        if key not in exact and pre is not None and k == -1:
            top_up()
            v = pre.get(m_c + j, wait_left())
            if v is not None:
                exact[key] = bool(v)
        if key not in exact:
            exact[key] = bool(chk.infeasible(p.lo[box], p.hi[box], p.cert_values[j]))
        return exact[key]

    if p.pruned[0]:
        return -math.inf
    b0 = own_bound(0)
    if b0 is None:
        return -math.inf
    if start_worker is not None and split_holds(0):  # the tree is well formed and its root holds: help is worth it
        pre = start_worker()
        items = proof_items(p)
        top_up()
    frontier: list[tuple[float, int]] = [(b0, 0)]
    reached = math.inf  # the smallest bound among the leaves reached
    while frontier and (target is None or frontier[0][0] < target):
        if deadline is not None and time.perf_counter() > deadline:
            return -math.inf  # out of time: not proven
        b, i = heapq.heappop(frontier)
        if child[i, 0] < 0 and child[i, 1] < 0:
            reached = min(reached, b)
            if target is not None and reached < target:
                return reached  # a leaf below the claim: the claim is not proven
            continue
        if not split_holds(i):
            return -math.inf
        for c in sorted(int(x) for x in child[i] if x >= 0):
            if p.pruned[c]:
                held = prune_holds(c)
                if held is None:
                    return -math.inf
                if held:
                    continue
                heapq.heappush(frontier, (b, c))  # not re-proven: the parent's bound covers it
                continue
            own = own_bound(c)
            if own is None:
                return -math.inf
            heapq.heappush(frontier, (max(b, own), c))
    return min(reached, frontier[0][0]) if frontier else reached


def root_bound(model: Any, proof: LowerProof, checkers: Any) -> float:
    """The exact bound of the root's certificate, rounded down (``-inf`` if it has none or it is not valid).

    For scenario sets this is the root certificate that ``Reference.lagrangian_lower`` reports.
    """
    from ._bnb_exact import round_down

    try:
        j = int(proof.cert[0])
        if proof.parent[0] != -1 or proof.pruned[0] or not 0 <= j < proof.cert_node.shape[0]:
            return -math.inf
        box, k, lam = int(proof.cert_node[j]), int(proof.cert_kernel[j]), float(proof.cert_lam[j])
        v = proof.cert_values[j]
        lo, hi = proof.lo[0], proof.hi[0]
    except (AttributeError, TypeError, IndexError):
        return -math.inf
    try:
        chk = checkers(k)
        if (chk is None or box != 0 or not (math.isfinite(lam) and lam >= 0) or v.shape != (model.S,)
                or not np.all(np.isfinite(v)) or lo.shape != (model.S, model.A)
                or not (np.all(lo == 0.0) and np.all(hi == 1.0))):
            return -math.inf
        e = chk.lagrangian_bound(lo, hi, lam, v)
        return math.inf if e is None else round_down(e)
    except (TypeError, ValueError, IndexError, AttributeError, OverflowError, ZeroDivisionError):
        return -math.inf  # values that cannot be re-derived prove nothing


def infeasibility_proof(S: int, A: int, values: np.ndarray, kernel: int = -1) -> LowerProof:
    """The proof of an ``"infeasible"`` status: one node, the box of all policies, pruned by ``values``.

    ``values`` are the float constraint values of the ``uhat``-minimiser (for a scenario set, of kernel
    ``kernel``'s nominal model); :func:`infeasibility_holds` re-proves ``min_pi uhat^pi(p0) > d0`` from them.
    """
    B = ProofBuilder(S, A)
    r = B.node(np.zeros((S, A)), np.ones((S, A)))
    B.certificate(r, r, kernel, math.nan, values, prune=True)
    return B.build()


def infeasibility_holds(model: Any, proof: Any, checkers: Any) -> bool:
    """Exact: ``proof``'s root is the box of all policies and its prune holds, so no policy meets ``d0``."""
    try:
        if not isinstance(proof, LowerProof) or proof.parent.shape[0] < 1 or not bool(proof.pruned[0]):
            return False
        lo, hi = proof.lo[0], proof.hi[0]
        j = int(proof.cert[0])
        if lo.shape != (model.S, model.A) or not (np.all(lo == 0.0) and np.all(hi == 1.0)):
            return False
        if not 0 <= j < proof.cert_node.shape[0] or int(proof.cert_node[j]) != 0 or not math.isnan(proof.cert_lam[j]):
            return False
        v = proof.cert_values[j]
        if v.shape != (model.S,) or not np.all(np.isfinite(v)):
            return False
        chk = checkers(int(proof.cert_kernel[j]))
        return chk is not None and bool(chk.infeasible(lo, hi, v))
    except (TypeError, ValueError, IndexError, AttributeError, OverflowError, ZeroDivisionError):
        return False
