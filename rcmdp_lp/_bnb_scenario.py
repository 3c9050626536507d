"""A certified bracket of the RCMDP optimum over a scenario set: per-kernel bounds and branch and bound (docs/reference.md).

For a :class:`rcmdp_lp.ScenarioSet` (kernels ``P_1, ..., P_K``) the problem
is ``OPT = min_pi max_k v^pi_k(c)(p0)`` subject to ``max_k v^pi_k(d)(p0) <= d0``.
For a box ``B`` of policies (docs/reference.md), every kernel ``k`` and
every ``lam >= 0``,

``min_{pi in B, feasible} max_j v^pi_j(c) >= min_{pi in B} [v^pi_k(c) + lam (v^pi_k(d) - d0)]
= min_{pi in B} v^pi_k(c + lam d)(p0) - lam d0``,

a nominal MDP over the box (policy iteration over the box,
:func:`rcmdp_lp._mdp.box_pi`, deflated by its residual). The box's bound
is the best of these over ``k`` and ``lam`` (``lam`` by golden section: the
bound is concave in ``lam``); a box with ``min_{pi in B} v^pi_k(d)(p0) > d0``
for some ``k`` holds no feasible policy and is pruned. Upper ends come from
feasible policies of the boxes (the bound's minimiser when feasible, else a
bisection along the mixture with a feasible policy) and from the epigraph
solver at the root; the best is certified exactly at the end
(:func:`rcmdp_lp.certify`, constraint and cost). Branching splits the widest
occupancy-weighted state-action interval at its midpoint, in a state whose
actions differ (:func:`_distinct_states`). At the end every
leaf bound and every prune is re-derived in exact rational arithmetic with
the nominal checker of that kernel (:class:`rcmdp_lp._bnb_exact.ExactBoxChecker`
on the model with transitions ``P_k``). As boxes shrink to a feasible
policy the ``lam = 0`` bound tends to ``max_k v^pi_k(p0)``, so the bracket
closes in the limit; per box it costs ``K`` times the golden-section
evaluations of one nominal box MDP.
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
import math
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ._mdp import box_pi, full_box, occupancy
from ._model import RCMDP

__all__ = ["scenario_reference"]

_GOLDEN = 14  # golden-section steps per kernel and box
_EMPTY = 1e-12


@dataclass
class _Box:
    lo: np.ndarray
    hi: np.ndarray
    bound: float
    lam: float
    k: int
    v: np.ndarray  # the float values behind the bound (re-derived exactly at the end)
    pi: np.ndarray  # the bound's minimiser
    node: int = -1  # its node in the kept proof (rcmdp_lp._bnb_proof)


def _distinct_states(m: RCMDP) -> np.ndarray:
    """1.0 for each state whose actions are not all the same (costs, constraint costs and every kernel's rows), else 0.

    Splitting a state whose actions are all one (an absorbing state's, say) cannot move any bound, so the
    branching rule gives it no score; without this a 2-state instance took 3,071 boxes (30 s) to prove
    infeasibility that 11 boxes prove.
    """
    K = np.asarray(m.ambiguity.kernels)  # (n, S, A, S)
    same = (np.all(m.costs == m.costs[:, :1], axis=1) & np.all(m.constraint_costs == m.constraint_costs[:, :1], axis=1)
            & np.all(K == K[:, :, :1, :], axis=(0, 2, 3)))
    return np.where(same, 0.0, 1.0)


def _tighten(lo: np.ndarray, hi: np.ndarray) -> bool:
    """Shrink each state's interval to what the simplex allows; False when the box is empty.

    Relaxed outward by a few ulps, as :meth:`rcmdp_lp._bnb._Search.split` does: rounding must never cut a
    policy out of both children (the kept proof checks that the children cover their parent exactly,
    :mod:`rcmdp_lp._bnb_proof`).
    """
    slo, shi = lo.sum(axis=1, keepdims=True), hi.sum(axis=1, keepdims=True)
    if (slo > 1 + _EMPTY).any() or (shi < 1 - _EMPTY).any():
        return False
    sl = 4.0 * (lo.shape[1] + 2) * np.finfo(float).eps
    np.minimum(hi, np.minimum(1.0 - (slo - lo) + sl, 1.0), out=hi)
    np.maximum(lo, np.maximum(1.0 - (shi - hi) - sl, 0.0), out=lo)
    np.minimum(lo, hi, out=lo)
    return True


def kernel_model(model: RCMDP, k: int) -> RCMDP | None:
    """The nominal model of scenario ``k`` (its bounds are the per-kernel bounds above); None when the set
    has no kernel ``k``."""
    from .sets.l1 import L1Ball

    kernels = getattr(model.ambiguity, "kernels", None)
    if model.ambiguity.rectangularity != "none" or kernels is None or not 0 <= k < len(kernels):
        return None
    return model.replace(transitions=kernels[k], ambiguity=L1Ball(0.0))


class _Scenario:
    def __init__(self, model: RCMDP) -> None:
        self.m = model
        amb = model.ambiguity
        self.models = [kernel_model(model, k) for k in range(amb.K)]
        self.d0 = model.budget
        from ._reference import budget_margin, feasibility_tol

        self.ftol = feasibility_tol(model)
        self.margin = budget_margin(model)

    def values(self, pi: np.ndarray) -> tuple[float, float]:
        amb = self.m.ambiguity
        p0 = self.m.initial
        V, _ = amb.per_kernel_values(self.m, pi, self.m.costs)
        U, _ = amb.per_kernel_values(self.m, pi, self.m.constraint_costs)
        return float((V @ p0).max()), float((U @ p0).max())

    def bound_k(self, k: int, lo, hi, lam: float):
        mk = self.models[k]
        sol = box_pi(mk, mk.costs + lam * mk.constraint_costs, lo, hi, robust=False)
        return sol.lower(mk) - lam * self.d0, sol

    def infeasible(self, lo, hi) -> tuple[bool, int, np.ndarray | None]:
        for k, mk in enumerate(self.models):
            sol = box_pi(mk, mk.constraint_costs, lo, hi, robust=False)
            if sol.lower(mk) > self.d0 + self.ftol:
                return True, k, sol.values
        return False, -1, None

    def box(self, lo, hi, lam_max: float) -> _Box:
        best = None
        for k in range(len(self.models)):
            f0, s0 = self.bound_k(k, lo, hi, 0.0)
            cand = [(f0, 0.0, s0)]
            a, b = 0.0, lam_max
            gr = (math.sqrt(5.0) - 1.0) / 2.0
            x1, x2 = b - gr * (b - a), a + gr * (b - a)
            (f1, s1), (f2, s2) = self.bound_k(k, lo, hi, x1), self.bound_k(k, lo, hi, x2)
            cand += [(f1, x1, s1), (f2, x2, s2)]
            for _ in range(_GOLDEN):
                if f1 >= f2:
                    b, x2, f2 = x2, x1, f1
                    x1 = b - gr * (b - a)
                    f1, s1 = self.bound_k(k, lo, hi, x1)
                    cand.append((f1, x1, s1))
                else:
                    a, x1, f1 = x1, x2, f2
                    x2 = a + gr * (b - a)
                    f2, s2 = self.bound_k(k, lo, hi, x2)
                    cand.append((f2, x2, s2))
            f, lam, sol = max(cand, key=lambda t: t[0])
            if best is None or f > best.bound:
                best = _Box(lo, hi, float(f), float(lam), k, sol.values, sol.policy)
        return best


def scenario_reference(model: RCMDP, *, time_limit: float, tol: float | None, branch: bool = True,
                       progress: Callable[[Any], None] | None = None, candidates=(), epigraph: bool = True,
                       exact_lower: bool = True):
    """:func:`rcmdp_lp.reference_optimum` for a :class:`ScenarioSet` (module docstring). Validated by the caller."""
    from ._bnb import BnBProgress, Reference, _round_up, cost_cap, default_tol
    from ._bnb_exact import ExactBoxChecker, round_down
    from ._bnb_proof import ProofBuilder, infeasibility_proof
    from ._certify import certify

    t0 = time.perf_counter()
    m = model
    P = _Scenario(m)
    S, A = m.S, m.A
    lo, hi = full_box(S, A)
    inc = [math.inf, None, "none"]  # value, policy, source
    # the best policy on the budget itself (d0 - margin < uhat <= d0 + ftol, e.g. d0 = min uhat): a candidate whose
    # exact certificate decides at the end; it prunes like the incumbent (closed boxes keep their bounds)
    inc_b = [math.inf, None, "none"]

    def offer(pi: np.ndarray, source: str) -> None:
        v, u = P.values(pi)
        if u <= P.d0 - P.margin and v < inc[0]:
            inc[:] = [v, np.array(pi), source]
        elif P.d0 - P.margin < u <= P.d0 + P.ftol and v < inc_b[0]:  # a rounding above d0 too: certify decides
            inc_b[:] = [v, np.array(pi), source]

    # the smallest constraint found: each kernel's own minimiser is a candidate
    umins = [box_pi(mk, mk.constraint_costs, lo, hi, robust=False) for mk in P.models]
    pi_d = min((s.policy for s in umins), key=lambda p: P.values(p)[1])
    umin = P.values(pi_d)[1]
    bad, kbad, vbad = P.infeasible(lo, hi)

    def infeasible(cert, method: str, boxes_: int, lower_check: str, tol_: float, proof) -> Reference:
        """The "infeasible" result: the "violates" certificate of ``pi_d`` and the proof no policy meets d0."""
        return Reference(lower=math.inf, upper=math.inf, policy=cert.policy, gap=0.0, status="infeasible",
                         method=method, certificate=cert, cost_certificate=None, upper_float=math.inf,
                         lam=math.inf, lagrangian_lower=math.inf, min_constraint=umin, boxes=boxes_, open_boxes=0,
                         seconds=time.perf_counter() - t0, lower_check=lower_check, tol=tol_, lower_proof=proof)

    if bad:
        return infeasible(certify(m, pi_d, which="constraint"), "scenario-lagrangian", 0, "float",
                          default_tol(m) if tol is None else tol, infeasibility_proof(S, A, vbad, kbad))
    offer(pi_d, "root")
    for c in candidates:
        offer(c, "candidate")
    # a multiplier range: LB(lam) <= vhat(pi_d) + lam (u_d - d0) falls below LB(0) beyond it
    v_d = P.values(pi_d)[0]
    root0 = max(P.bound_k(k, lo, hi, 0.0)[0] for k in range(len(P.models)))
    slack = P.d0 - umin
    # in the multipliers' own unit (cost per unit of constraint): an absolute "+ 1" swamped the range when the
    # costs were small against the constraint's (a review: c x 2^-40 took 109 boxes against 21, and a looser
    # bracket), so that only the ratio of the units changed the search
    from ._reference import lam_unit

    unit = lam_unit(m, root0)
    lam_max = (v_d - root0) / slack * 1.5 + 1e-6 * unit if slack > 0 else 1e6 * unit
    root = P.box(lo, hi, lam_max)
    epi_status = "disabled"
    if epigraph:
        try:
            from ._epigraph import epigraph_solve

            e = epigraph_solve(m, time_limit=max(1.0, 0.2 * time_limit), certify=False)
            if e.feasible:
                offer(e.policy, "epigraph")
            epi_status = f"{e.status}, vhat {e.vhat:.10g}" if e.feasible else f"{e.status}, not feasible"
        except Exception as exc:  # noqa: BLE001 - an incumbent heuristic; the bracket does not depend on it
            epi_status = f"failed ({type(exc).__name__})"  # reported, as reference_optimum does

    def improve(b: _Box) -> None:
        offer(b.pi, "bnb")
        if inc[1] is not None:
            F = inc[1]
            if np.all(F >= b.lo - 1e-12) and np.all(F <= b.hi + 1e-12):
                lo_t, hi_t = 0.0, 1.0
                for _ in range(30):  # the largest t with (1 - t) F + t pi feasible
                    t = 0.5 * (lo_t + hi_t)
                    p = (1 - t) * F + t * b.pi
                    if P.values(p)[1] <= P.d0 - P.margin:
                        lo_t = t
                    else:
                        hi_t = t
                offer((1 - lo_t) * F + lo_t * b.pi, "bnb")

    improve(root)
    if tol is None:  # reference_optimum's default: relative to the root bracket (rcmdp_lp._bnb.default_tol)
        tol = default_tol(m, root.bound, min(inc[0], inc_b[0]))
    # the tree, kept as the proof of the lower end (rcmdp_lp._bnb_proof; Reference.check re-derives it)
    tree = ProofBuilder(S, A)
    if tree is not None:
        root.node = tree.node(lo, hi)
        tree.certificate(root.node, root.node, root.k, root.lam, root.v)
    counter = itertools.count()
    distinct = _distinct_states(m)  # states whose actions differ: the only ones worth a split
    heap: list[tuple[float, int, _Box]] = [(root.bound, next(counter), root)]
    leaves: list[_Box] = []  # closed boxes (their bounds count)
    pruned: list[tuple[np.ndarray, np.ndarray, int, np.ndarray, int]] = []
    boxes = 1
    status = "optimal"
    while heap:
        bnd, _, b = heap[0]
        if min(inc[0], inc_b[0]) - bnd <= tol:
            break
        if not branch:
            status = "incomplete"
            break
        if time.perf_counter() - t0 >= time_limit:
            status = "time_limit"
            break
        heapq.heappop(heap)
        Kw = m.ambiguity.kernels[b.k]
        occ = occupancy(m, Kw, b.pi)
        score = (occ * distinct)[:, None] * (b.hi - b.lo)
        s, a = np.unravel_index(int(np.argmax(score)), score.shape)
        if score[s, a] <= 1e-12:
            leaves.append(b)
            continue
        mid = 0.5 * (b.lo[s, a] + b.hi[s, a])
        if tree is not None:
            tree.set_split(b.node, int(s), int(a), float(mid))
        for side in (0, 1):
            clo, chi = b.lo.copy(), b.hi.copy()
            if side == 0:
                chi[s, a] = mid
            else:
                clo[s, a] = mid
            if not _tighten(clo[s:s + 1], chi[s:s + 1]):  # the split's state (the others are as the parent's)
                continue
            boxes += 1
            c = -1 if tree is None else tree.node(clo, chi, b.node, side)
            bad, kbad, vbad = P.infeasible(clo, chi)
            if bad:
                pruned.append((clo, chi, kbad, vbad, c))
                if tree is not None:
                    tree.certificate(c, c, kbad, math.nan, vbad, prune=True)
                continue
            child = P.box(clo, chi, lam_max)
            child.node = c
            if tree is not None:
                tree.certificate(c, c, child.k, child.lam, child.v)
            child.bound = max(child.bound, b.bound)  # a sub-box's bound is at least its parent's
            improve(child)
            if min(inc[0], inc_b[0]) - child.bound <= tol:
                leaves.append(child)
            else:
                heapq.heappush(heap, (child.bound, next(counter), child))
    open_boxes = [b for _, _, b in heap]
    active = open_boxes + leaves
    lower_f = min([b.bound for b in active], default=inc[0])
    lower_check = "float"
    root_exact = root.bound
    if exact_lower:
        # every leaf's bound (from its own data: a valid bound even where the float one was the parent's)
        # and every prune, in exact rational arithmetic, with the nominal checker of the bound's kernel
        checkers: dict[int, Any] = {}

        def chk(k: int):
            if k not in checkers:
                checkers[k] = ExactBoxChecker(P.models[k])
            return checkers[k]

        exact_bounds = []
        for clo, chi, k, v, c in pruned:
            if not chk(k).infeasible(clo, chi, v):  # not proven infeasible: its own bound counts instead
                b = P.box(clo, chi, lam_max)
                active.append(b)
                if tree is not None:
                    tree.certificate(c, c, b.k, b.lam, b.v)
        for b in active:
            e = chk(b.k).lagrangian_bound(b.lo, b.hi, b.lam, b.v)
            if e is not None:  # None: the box is empty in exact arithmetic
                exact_bounds.append(e)
        lower_f = round_down(min(exact_bounds)) if exact_bounds else inc[0]
        # the root's own bound, exact, is valid for every box: it is the proven lagrangian_lower, and the
        # lower end never falls below it (a leaf's bound from its own data can, by rounding)
        e_root = chk(root.k).lagrangian_bound(lo, hi, root.lam, root.v)
        root_exact = round_down(e_root) if e_root is not None else -math.inf
        lower_f = max(lower_f, root_exact)
        lower_check = "exact-bnb"
    cap = cost_cap(m)  # a bound above every policy's cost claims infeasibility: capped (rcmdp_lp._bnb.cost_cap)
    lower_f, root_exact = min(lower_f, cap), min(root_exact, cap)
    cert = ccert = None
    upper = math.inf
    pol = None
    # the strict incumbent and the one on the budget, best first; the first certified one is the upper end
    for val, cand, src in sorted((x for x in (inc, inc_b) if x[1] is not None), key=lambda x: x[0]):
        c1 = certify(m, cand, which="constraint")
        if c1.verdict == "meets":
            cert, ccert = c1, certify(m, c1.policy, which="cost")
            upper, pol, inc[:] = _round_up(ccert.upper), c1.policy, [val, cand, src]
            break
    if pol is None and exact_lower and not active and tree is not None:
        # every box of the tree was proven infeasible in exact arithmetic (the root's own prune did not hold):
        # no policy meets d0. The "infeasible" result carries the tree as its proof (Reference.check replays
        # it) and the "violates" certificate of the constraint's best candidate, as at the root
        c_d = certify(m, pi_d, which="constraint")
        if c_d.verdict == "violates" and umin > m.budget:  # as Reference.check requires of an infeasible result
            return dataclasses.replace(infeasible(c_d, "scenario-lagrangian+bnb", boxes, "exact-bnb", tol,
                                                  tree.build()), epigraph=epi_status)
    gap = upper - lower_f
    if pol is None:
        status = "no_feasible_policy"
    elif gap <= tol:
        status = "optimal"  # as reference_optimum: the certified bracket closed (also after the time ran out)
    elif status == "optimal":
        status = "incomplete"
    if progress is not None:
        progress(BnBProgress(lower=lower_f, upper=upper, gap=gap, boxes=boxes, open_boxes=len(open_boxes),
                             seconds=time.perf_counter() - t0))
    return Reference(
        lower=lower_f, upper=upper, policy=pol, gap=gap, status=status, method="scenario-lagrangian+bnb",
        certificate=cert, cost_certificate=ccert, upper_float=inc[0], lam=root.lam,
        lagrangian_lower=root_exact if lower_check != "float" else min(root.bound, cap),
        min_constraint=umin, boxes=boxes, open_boxes=len(open_boxes), seconds=time.perf_counter() - t0,
        upper_source=inc[2], epigraph=epi_status, lower_check=lower_check,
        lower_proof=tree.build(), tol=tol,
    )
