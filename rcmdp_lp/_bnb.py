"""A certified optimal bracket for the RCMDP: Lagrangian bounds and branch and bound (docs/reference.md).

The RCMDP ``min_pi vhat^pi(p0)`` s.t. ``uhat^pi(p0) <= d0`` has no
finite-dimensional convex reformulation in general (strong duality can fail,
docs/reference.md). :func:`reference_optimum` returns a bracket
``lower <= OPT <= upper``:

* ``upper`` is the **certified** worst-case cost of a policy that is
  **certified** to meet the budget (``rcmdp_lp.certify`` on the constraint
  and on the cost: exact rational arithmetic);
* ``lower`` is the best shared-adversary Lagrangian bound, raised by branch
  and bound over boxes of policies, and re-derived in exact rational
  arithmetic at the end (:mod:`rcmdp_lp._bnb_exact`).

Branch and bound
----------------
A box ``B = prod_s {pi_s in simplex : lo_s <= pi_s <= hi_s}``. For each
box (best first, by its lower bound):

1. **Prune** if ``min_{pi in B} uhat^pi(p0) > d0 + 1e-10 s_d`` (box
   policy iteration on the constraint cost, deflated to a lower bound).
2. **Lower bound** ``max_lam [min_{pi in B} max_K v^pi_K(c + lam d) - lam d0]``:
   a local search in ``lam`` started at the parent's multiplier (the root
   does a grid and golden section); ``lam = 0`` is always evaluated. A
   child's bound is at least its parent's (a smaller box), and every
   ``lam`` gives a valid bound.
3. **Upper bound** from policies in the box: the Lagrangian minimiser if it
   is feasible; otherwise regula falsi (Illinois) along the mixtures
   ``(1 - t) pi_F + t pi_lam`` between a feasible policy ``pi_F`` and the
   Lagrangian minimiser ``pi_lam``, for the largest ``t`` whose ``uhat`` is
   at most ``d0 - 1e-9 s_d``. At the root also a state-by-state
   search (:meth:`_Search.state_search`). The feasible policy found is the
   box's *feasible reference* ``F``.
4. **Close** the box if its lower bound is within ``tol / 2`` of the
   incumbent; otherwise **split** one state-action interval.

Branching (``branching="disagreement"``, the default). In a small box the
best multiplier is usually ``lam = 0``: the bound is ``min_{pi in B} vhat``,
attained by an infeasible policy ``pi_0`` (else the box would close). The
bound rises only when ``pi_0`` is cut off from the feasible policies, so the
split separates ``pi_0`` from ``F``: at the state with the largest
occupancy-weighted disagreement ``occ_0(s) (|(F - pi_0)_s . Qc(s)| +
lam_root |(F - pi_0)_s . Qd(s)|)`` (first-order changes of the two values by
the performance-difference lemma; ``lam_root`` is the root's multiplier, the
exchange rate between the two), at the action with the largest
``|F_sa - pi0_sa|``, halfway between the two (clamped to the inner 96% of
the interval). Duplicate actions (same rows and costs) get no score, since
the disagreement is weighted by Q-values, not by width. When ``F`` and
``pi_0`` agree the rule falls back to ``branching="width"``: the pair with
the largest ``occupancy(s) * width(s, a) * (range_a Qc(s) + lam range_a
Qd(s))``, split at its midpoint. Both children are tightened (``hi_sa <= 1
- sum_{b != a} lo_sb`` and vice versa, relaxed by a few ulps so that the
children cover the parent exactly). On the small test instances this needs
about a third of the boxes of the width rule (19 against 59 and 53).

Incumbents. The search's own policies (step 3) are joined, once the bracket
has not closed within ``min(3 s, 5% of time_limit)``, by the epigraph
solver :func:`rcmdp_lp._epigraph.epigraph_solve` (guarded: a failure is
recorded in ``Reference.epigraph`` and ignored) and by sequential linear
programming from the best incumbent (:meth:`_Search.polish`), repeated
whenever the incumbent improves (at most 15% of the time). Every candidate
is certified at the end.

The limit. The shared-adversary bound is loose when the objective's and
the constraint's worst cases differ: on the study's inventory (S = 20) the
Lagrangian minimiser's shared-kernel value is about 3 below what its two
separate worst cases give, and a box must be narrow (about 0.01 in the few
states where the optimum randomises) before the ``lam = 0`` bound takes
over; boxes of width 0.1 around the optimum still have the root's bound.
Branching on the shared bound therefore raises the inventory's lower end
only slowly. Separate kernels (``mccormick``): once the heuristics have run,
if the shared adversary loses more than half the root's gap at the
incumbent, every box that does not close is also bounded by the two-kernel
McCormick LP of :mod:`rcmdp_lp._bnb_mccormick` (the incumbent's two worst
kernels; warm-started from the parent's basis; proven by its dual formula,
re-derived exactly), and split on that LP's most violated coupling. That is
what reaches the inventory's boxes narrow in every reached state, where the
separate kernels are tight (docs/reference.md, "Separate kernels in the
search").

s-rectangular sets (``SRectL1Ball``). The box-restricted robust MDP is
solved by the set's own ``box_pi`` (per-state min-max LPs, randomised
where needed), so the search is the same. Its exact lower end cannot
re-derive "worst rows, then the best policy": the adversary's per-state
choice depends on the policy's weights. It fixes, per leaf, one kernel
exactly inside the set (the adversary's max-min choice for the box, from
the min-max LP's dual), which bounds the operator from below whatever the
LP's accuracy (``AmbiguitySet.exact_box_row_values``; docs/reference.md,
"s-rectangular sets").

The global lower bound is the smallest bound among open and closed boxes
(infeasible boxes contribute nothing). At the end every leaf bound and
every prune is re-derived exactly when that is projected to fit in
``exact_time`` (``lower_check = "exact-bnb"``). Otherwise the search tree is
replayed best first on exact bounds (:func:`_exact_lower`): a frontier of
boxes that covers the policy space, whose smallest exact bound is proven at
every moment, is refined from the root towards the leaves. Reaching every
leaf re-derives every leaf bound and every prune (``lower_check =
"exact-bnb"``); when ``exact_time`` runs out first the frontier's minimum is
returned (``"exact-partial"``, proven, at least the exact root bound).
After 5 s of search a second process (:mod:`rcmdp_lp._bnb_prefetch`,
``exact_worker``) re-derives the tree's certificates as they are made, on
the other core, and the pass takes the values it has.
"""

from __future__ import annotations

import heapq
import itertools
import math
import sys
import time
import warnings
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from ._mdp import policy_values
from ._mdp import BoxSolution, box_pi, full_box, greedy_fill, occupancy, robust_values, worst
from ._evaluate import check_policy
from ._model import RCMDP
from ._bnb_proof import infeasibility_proof
from ._bnb_exact import MC
from ._errors import SolverError
from ._bnb_mccormick import mccormick_box, reference_kernels
from ._bnb_mccormick import supported as mc_supported
from ._bnb_prefetch import BOUND as PF_BOUND
from ._bnb_prefetch import PRUNE as PF_PRUNE
from ._bnb_prefetch import ExactWorkerWarning, Prefetch
from ._bnb_prefetch import can_start as prefetch_can_start
from ._bnb_prefetch import spare_core
from ._reference import _check_model, _Lagrangian, budget_margin, default_lam_max, feasibility_tol, lam_unit
from ._validation import as_float_array, check_choice

__all__ = ["Reference", "BnBProgress", "reference_optimum"]

#: Branching rules of :func:`reference_optimum` (module docstring, step 4).
BRANCHING = ("disagreement", "width")

#: The default relative gap of :func:`reference_optimum` (:func:`default_tol`).
DEFAULT_RTOL = 1e-5


def default_tol(model: RCMDP, *values: float, sols: tuple = ()) -> float:
    """``reference_optimum``'s default absolute gap: ``DEFAULT_RTOL max(|values|, 1e-3 V_c)`` (internal).

    ``values`` are the root bracket's ends (the non-finite ones are ignored) and ``V_c = (max c - min c) /
    (1 - gamma)`` (:func:`rcmdp_lp._firstorder._data_scale`), whose thousandth is the floor when the optimum
    is near 0. Every term scales with the costs, so the same model in other units stops at the same point
    (an absolute default of 1e-4 closed every box at the root with costs of order 1e-9). ``sols``: as for
    :func:`rcmdp_lp._firstorder.value_floor` (blind to a cheap action a huge constraint cost forbids).
    """
    from ._firstorder import value_floor

    scale = value_floor(model, sols=sols)
    for v in values:
        if math.isfinite(v):
            scale = max(scale, abs(float(v)))
    return max(DEFAULT_RTOL * scale, math.ulp(0.0))  # positive (Reference.check), also for subnormal costs


@dataclass(frozen=True)
class BnBProgress:
    """A progress report of :func:`reference_optimum` (passed to its ``progress`` callback).

    Attributes
    ----------
    lower, upper, gap : float
        Current bracket (``upper`` is the best float-feasible value so far,
        ``inf`` before one is found; certification happens at the end).
    boxes : int
        Boxes processed.
    open_boxes : int
        Boxes waiting.
    seconds : float
        Elapsed wall-clock time.
    """

    lower: float
    upper: float
    gap: float
    boxes: int
    open_boxes: int
    seconds: float


@dataclass(frozen=True)
class Reference:
    """A certified bracket ``lower <= OPT <= upper`` of the RCMDP optimum.

    ``OPT = min { vhat^pi(p0) : uhat^pi(p0) <= d0 }``.

    Attributes
    ----------
    lower : float
        Lower bound: the best Lagrangian bound, raised by the branch and
        bound (docs/reference.md). How it was checked is ``lower_check``:
        ``"exact-bnb"`` and ``"exact-root"`` are proven (exact rational
        re-evaluation, rounded down to a float); ``"float"`` is a float bound
        (each robust MDP solve deflated by its residual, minus a rounding
        allowance). ``inf`` when infeasible.
    upper : float
        ``cost_certificate.upper`` rounded up to a float: a proven upper
        bound on ``vhat^policy(p0)``, hence on ``OPT``, because
        ``certificate`` proves ``uhat^policy(p0) <= d0``. Without the
        certificate module, the float robust value (status ``*_uncertified``).
        ``inf`` if no feasible policy was found or when infeasible.
    policy : ndarray, shape (S, A), or None
        The policy attaining ``upper`` (None if none was found). When
        infeasible, the ``uhat``-minimising policy.
    gap : float
        ``upper - lower`` (0 when infeasible: both are ``inf``).
    status : str
        ``"optimal"`` (``gap <= tol``), ``"time_limit"`` (the time ran out
        first), ``"incomplete"`` (``branch=False``, or the boxes ran out
        with a gap above ``tol``, e.g. from the certificate's rounding),
        ``"infeasible"`` (``min_pi uhat^pi(p0) > d0 + 1e-10 s_d``, with ``s_d = |d0| + max|d| / (1 - gamma)``,
        float robust policy iteration deflated by its residual), or
        ``"no_feasible_policy"`` (feasibility could not be established).
        ``"optimal_uncertified"``, ``"time_limit_uncertified"`` or
        ``"incomplete_uncertified"`` when the policy could not be certified
        (no certificate module, or a sparse model whose set has no sparse
        certificates).
    method : str
        ``"lagrangian"`` (the root bracket closed), ``"lagrangian+bnb"``, or
        ``"lagrangian+mccormick+bnb"`` when boxes were bounded by the
        McCormick LP too (``mccormick``); for scenario sets
        ``"scenario-lagrangian+bnb"``, or ``"scenario-lagrangian"`` for a
        budget proven infeasible at the root; ``"robust-pi"`` for an
        infeasible budget proven by robust policy iteration on the
        constraint (row-wise and s-rectangular sets).
    certificate : Certificate or None
        ``certify(model, policy, which="constraint")`` (verdict ``"meets"``;
        when infeasible, the ``"violates"`` certificate of the
        ``uhat``-minimiser).
    cost_certificate : Certificate or None
        ``certify(model, policy, which="cost")``.
    upper_float : float
        The float robust cost of ``policy``.
    lam : float
        The root's best multiplier.
    lagrangian_lower : float
        The root's best Lagrangian bound (before branching); exact like
        ``lower`` when ``lower_check`` is exact.
    min_constraint : float
        Rectangular sets: ``min_pi uhat^pi(p0)`` (robust policy iteration,
        float). Scenario sets (not rectangular, where that minimum is a hard
        problem): the smallest ``uhat(p0)`` among the kernels' own
        constraint minimisers, an *upper estimate* of ``min_pi uhat^pi(p0)``.
        An ``"infeasible"`` status is proven either way (``min_constraint >
        d0`` alone is not the proof).
    boxes : int
        Boxes processed (1 = the root only).
    open_boxes : int
        Boxes left open when the search stopped.
    seconds : float
        Wall-clock time.
    upper_source : str
        Where the certified policy came from: ``"root"`` (the root's mixture
        search), ``"bnb"`` (a box), ``"epigraph"``, ``"polish"`` (sequential
        linear programming from an incumbent), ``"candidate"`` (the
        caller's), ``"repair"`` (the largest strictly feasible mixture of
        the certified policy with a better candidate whose certificate
        refuted it, on the budget within rounding), ``"none"``.
    epigraph : str
        The epigraph solver's outcome: ``"disabled"``, ``"not run"`` (the
        bracket closed first), its status and objective, or
        ``"failed (<exception>)"``.
    lower_check : str
        ``"exact-bnb"``: every leaf bound and every prune re-derived exactly;
        ``"exact-partial"``: the exact pass ran out of ``exact_time`` part-way
        and ``lower`` is the smallest exact bound over a cover of the search
        tree (proven, between the exact root bound and the float lower end);
        ``"exact-root"``: only the root box's bound (nothing was branched, the
        float lower end did not rise above the root's, or the time ran out
        before the root box was replaced); ``"float"``: not
        re-derived (``exact_lower=False`` or no certificate module).
    root_values : ndarray, shape (S,), or None
        The root's certificate: the float solution of the box-restricted
        robust MDP at ``lam`` from which ``lagrangian_lower`` is derived
        (:meth:`check` re-derives it). None for scenario sets.
    lower_proof : LowerProof or None
        The search tree behind a lower end raised above the root (and, for
        scenario sets, always: its root is the root's certificate): every box
        with its certificate, the splits that make the boxes cover the policy
        space, the prunes (:mod:`rcmdp_lp._bnb_proof`). :meth:`check`
        re-derives the lower end from it alone. None when the lower end is
        the root's bound of a row-wise or s-rectangular set (``root_values``
        proves it). For ``"infeasible"``: one box, all policies, pruned by the
        ``uhat``-minimiser's values (the proof that no policy meets ``d0``).
    tol : float
        The ``tol`` of the search (``status`` is ``"optimal"`` exactly when
        ``gap <= tol``). :meth:`check` needs it (NaN, the default of a
        hand-made result, fails).

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import RCMDP, L1Ball, reference_optimum
    >>> P = np.array([[[0.6, 0.4], [0.1, 0.9]], [[0.5, 0.5], [0.2, 0.8]]])
    >>> m = RCMDP(transitions=P, costs=[[1.0, 0.2], [0.5, 0.1]], constraint_costs=[[0.0, 1.0], [0.0, 1.0]],
    ...           budget=4.0, gamma=0.8, initial=[1.0, 0.0], ambiguity=L1Ball(0.2))
    >>> ref = reference_optimum(m, time_limit=20)
    >>> ref.status, ref.lower <= ref.upper, ref.check(m)
    ('optimal', True, True)
    """

    lower: float
    upper: float
    policy: np.ndarray | None
    gap: float
    status: str
    method: str
    certificate: Any
    cost_certificate: Any
    upper_float: float
    lam: float
    lagrangian_lower: float
    min_constraint: float
    boxes: int
    open_boxes: int
    seconds: float
    upper_source: str = "none"
    epigraph: str = "off"
    lower_check: str = "float"
    root_values: np.ndarray | None = field(default=None, repr=False)
    lower_proof: Any = field(default=None, repr=False)
    tol: float = math.nan

    def contains(self, value: float, tol: float = 0.0) -> bool:
        """True when ``lower - tol <= value <= upper + tol``."""
        return self.lower - tol <= value <= self.upper + tol

    def check(self, model: RCMDP, *, tree: bool = True, time_limit: float | None = None,
              exact_worker: bool | None = None) -> bool:
        """Re-check the bracket's proofs against ``model``, independently of the search.

        True when every claim below holds (each an exact check):

        - **upper end** (a feasible policy was found): ``certificate`` is valid
          for ``model`` and ``policy`` (:func:`rcmdp_lp.verify`, policy bit for
          bit) and proves the model's own budget, ``uhat^policy(p0) <= d0``;
          ``cost_certificate`` is valid for the same policy, and ``upper`` is
          its upper bound rounded up to a float (the same float, bit for bit);
          without a policy, ``upper`` is ``inf``;
        - **lower end**: ``lower_check`` is one of the documented values and
          ``lower >= lagrangian_lower``, with equality for ``"exact-root"``.
          For row-wise and s-rectangular sets the root's certificate
          (``root_values``) must be kept: the root's bound is re-derived from
          it in exact arithmetic and must equal ``lagrangian_lower`` when the
          lower end is exact, and be at least it for ``"float"`` (the float
          bound of the same values, less its rounding allowance). A lower end
          above the root (any ``lower_check``) rests on the search tree, and
          for scenario sets the root's certificate is the tree's root (its exact
          bound must equal ``lagrangian_lower``, or be at least it for
          ``"float"``): with ``tree=True`` (default) ``lower_proof`` must be kept and
          re-derive at least ``lower`` on its own (the boxes cover the policy
          space, every certificate and prune re-derived exactly, best first
          until ``lower`` is reached; :mod:`rcmdp_lp._bnb_proof`; this costs
          about as much as the search's exact pass). ``tree=False`` skips only
          that replay: a lower end above the root is then not re-proven (only
          ``lower <= upper`` and ``lower <= max c / (1 - gamma)`` are checked
          above the root: no policy costs more, and a larger lower end would
          claim infeasibility, which only the ``"infeasible"`` status proves),
          while the root's certificate, also a scenario set's (the tree's
          root), is re-derived either way;
        - **the status**: one of the documented values, ``tol`` finite and
          positive, ``"optimal"`` exactly when ``gap <= tol``,
          ``"no_feasible_policy"`` only without a policy (``upper = inf``).
          ``tol`` is the search's own: a result with a large ``tol`` is
          "optimal" by its own measure, so read ``gap`` for what is proven;
        - **the bracket**: ``lower <= upper`` and ``gap == upper - lower``
          (both ``inf`` and ``gap == 0`` when infeasible, where ``certificate``
          must be a valid ``"violates"`` certificate of ``policy`` about the
          model's own ``d0``, and ``lower_proof`` must re-prove
          ``min_pi uhat^pi(p0) > d0`` exactly: one box, with ``tree`` or
          without, or, with ``tree=True`` only, a tree whose every leaf is a
          proven prune, replayed in full).

        ``model`` may be given in the other form (sparse or dense transitions) than the one the result
        was computed for: the check then runs on that form (:func:`matching_form`) when its rows are the
        same floats, bit for bit. ``time_limit`` (seconds, default none) bounds the tree's replay: past it
        the lower end above the root counts as not proven (False), since a tree's size is not bounded by
        its file's. ``exact_worker`` as in :func:`reference_optimum`: a tree of
        :data:`PREFETCH_MIN_CERTIFICATES` or more certificates is re-derived with
        the help of a second process (the same code, refused otherwise), on a
        machine where this process may use two or more cores (None), always
        (True) or never (False). The verdict is proven either way and is
        normally the same (with a ``time_limit``, the replay may finish with
        the worker where it would not without it).

        False for the ``*_uncertified`` statuses: nothing was proven. A result whose fields cannot be
        re-derived at all (a policy that is not one, values beyond the floats' range, an empty box) gives
        False too, never an exception: a result read from a file may be anything
        (:func:`rcmdp_lp.load_reference`). A numerical backend that fails on a box
        (:class:`rcmdp_lp.SolverError`, e.g. the s-rectangular row LP) is no verdict and is raised.
        """
        if not isinstance(model, RCMDP):
            raise ValueError(f"`model` must be an RCMDP, got {type(model).__name__}")
        if time_limit is not None:
            time_limit = float(as_float_array(time_limit, "time_limit", shape=(), positive=True))
        if exact_worker is not None and not isinstance(exact_worker, (bool, np.bool_)):
            raise ValueError(f"`exact_worker` must be a bool or None, got {exact_worker!r}")
        deadline = None if time_limit is None else time.perf_counter() + time_limit
        for form in model_forms(model, self):
            try:
                if self._check(form, bool(tree), deadline, None if exact_worker is None else bool(exact_worker)):
                    return True
            except (ValueError, TypeError, IndexError, AttributeError, OverflowError, ZeroDivisionError):
                # fields that cannot be re-derived prove nothing (a file may hold anything); a backend's failure
                # (RcmdpError) is no verdict and propagates (rcmdp check-reference: exit 3)
                continue
        return False

    def _check(self, model: RCMDP, tree: bool, deadline: float | None, exact_worker: bool | None = None) -> bool:
        from ._verify import verify, verify_report

        if self.status.endswith("_uncertified"):
            return False
        if self.status not in _STATUSES:
            return False
        if not (isinstance(self.tol, float) and math.isfinite(self.tol) and self.tol > 0):
            return False
        if self.status == "infeasible":
            # the "violates" certificate of the uhat-minimiser, about the model's own d0, and the proof that
            # no policy meets d0 (the minimiser's values bound min_pi uhat above d0, exactly)
            c = self.certificate
            if not (self.lower == self.upper == math.inf and self.gap == 0.0 and c is not None
                    and c.which == "constraint" and c.verdict == "violates"):
                return False
            # the other fields as the search writes them: no multiplier, no root bound, min uhat above d0
            if not (self.lam == self.lagrangian_lower == math.inf and self.min_constraint > float(model.budget)):
                return False
            rep = verify_report(model, c, policy=self.policy)
            if not (rep.ok and rep.threshold is not None and Fraction(rep.threshold) == Fraction(model.budget)):
                return False
            # one box: checked also with tree=False (a "violates" certificate says only that one policy breaks d0)
            from ._bnb_proof import LowerProof, infeasibility_holds

            checkers = _proof_checkers(model)
            if infeasibility_holds(model, self.lower_proof, checkers):
                return True
            # or a tree whose every leaf is proven infeasible (a scenario search whose root prune did not hold),
            # replayed to the leaves; with tree=False (the fast check) it is not replayed and proves nothing
            return (tree and isinstance(self.lower_proof, LowerProof) and self.lower_proof.nodes > 1
                    and _replay(model, self.lower_proof, checkers, None, deadline, exact_worker) == math.inf)
        if self.status == "no_feasible_policy" and (self.policy is not None or self.upper != math.inf):
            return False  # a certified feasible policy contradicts the status
        if self.policy is not None:
            c, cc = self.certificate, self.cost_certificate
            if c is None or cc is None or c.which != "constraint" or cc.which != "cost":
                return False
            if not verify_report(model, c, policy=self.policy).proves_budget:
                return False
            if not verify(model, cc, policy=self.policy) or self.upper != _round_up(Fraction(cc.upper)):
                return False
        elif self.upper != math.inf:
            return False
        if self.lower_check not in _LOWER_CHECKS or not self.lower >= self.lagrangian_lower:
            return False
        if self.lower_check == "exact-root" and self.lower != self.lagrangian_lower:
            return False
        if self.status in ("optimal", "time_limit", "incomplete") and (self.status == "optimal") != (self.gap <= self.tol):
            return False
        # no policy has a robust cost above max c / (1 - gamma): a larger lower end claims infeasibility,
        # which only the "infeasible" status proves
        if math.isnan(self.lower) or self.lower == math.inf:
            return False
        cap = cost_cap(model)
        if math.isfinite(self.lower) and self.lower > cap:
            return False
        if model.ambiguity.rectangularity != "none":  # scenario sets: the root certificate is the kept tree's root
            if (not isinstance(self.root_values, np.ndarray) or self.root_values.dtype.kind != "f"
                    or not math.isfinite(self.lam) or self.lam < 0):
                return False  # real floats only: a complex array would be cast on use
            from ._bnb_exact import ExactBoxChecker, exact_root_bound_csr, round_down

            v = np.asarray(self.root_values, dtype=np.float64)
            if v.shape != (model.S,) or not np.all(np.isfinite(v)):
                return False
            if model.is_sparse:
                exact = round_down(exact_root_bound_csr(model, self.lam, v))
            else:
                b = ExactBoxChecker(model).lagrangian_bound(*full_box(model.S, model.A), self.lam, v)
                exact = -math.inf if b is None else round_down(b)
            exact = min(exact, cap)  # as the search reports it (cost_cap)
            if self.lower_check == "float" and not exact >= self.lagrangian_lower:
                return False
            if self.lower_check != "float" and exact != self.lagrangian_lower:
                return False
        if not bool(self.lower <= self.upper and self.gap == self.upper - self.lower):
            return False
        # the lower end above the root rests on the search tree; for scenario sets the root's own certificate
        # is the tree's root, re-derived also with tree=False (one certificate)
        scenario = model.ambiguity.rectangularity == "none"
        if scenario or (tree and self.lower > self.lagrangian_lower):
            from ._bnb_proof import LowerProof, root_bound

            if not isinstance(self.lower_proof, LowerProof):
                return False
            checkers = _proof_checkers(model)
            if scenario:
                r = min(root_bound(model, self.lower_proof, checkers), cap)  # as the search reports it
                if not (r >= self.lagrangian_lower if self.lower_check == "float" else r == self.lagrangian_lower):
                    return False
                if self.lam != float(self.lower_proof.cert_lam[int(self.lower_proof.cert[0])]):
                    return False  # lam reports the root certificate's multiplier
            if tree and self.lower > self.lagrangian_lower:
                if not _replay(model, self.lower_proof, checkers, self.lower, deadline, exact_worker) >= self.lower:
                    return False
        return True


#: A kept tree of at least this many certificates is re-derived by :meth:`Reference.check` with a second
#: process's help (``exact_worker=None``): starting one costs about a second and 150 MB.
PREFETCH_MIN_CERTIFICATES = 200


def _replay(model: RCMDP, proof: Any, checkers: Any, target: float | None, deadline: float | None,
            exact_worker: bool | None) -> float:
    """:func:`rcmdp_lp._bnb_proof.verify_lower_proof`, with the second process when it may help."""
    from ._bnb_proof import LowerProof, verify_lower_proof

    want = (exact_worker is not False and prefetch_can_start() and isinstance(proof, LowerProof)
            and not model.is_sparse and model.ambiguity.rectangularity != "none"
            and (exact_worker is True or (int(proof.cert_node.shape[0]) >= PREFETCH_MIN_CERTIFICATES
                                          and spare_core())))
    held: list[Any] = []
    why: list[str] = []

    def start() -> Any:
        """The second process, started once the replay has checked the tree's shape and its root."""
        try:
            held.append(Prefetch(model))
        except Exception as exc:  # noqa: BLE001 - the replay does all the work
            why.append(f"did not start ({type(exc).__name__}: {exc})")
            return None
        return held[0]

    try:
        verdict = verify_lower_proof(model, proof, checkers, target, deadline, start if want else None)
    finally:
        if held:
            held[0].close()
            if held[0].failed is not None:
                why.append(f"did not help ({held[0].failed})")
    if why:  # after the verdict: a warning turned into an error (python -W error) never replaces it
        _warn_worker(f"the check's second process {why[0]}; the replay did the work itself", 4)
    return verdict


def _warn_worker(message: str, stacklevel: int) -> None:
    """An :class:`ExactWorkerWarning`, never an exception: under ``-W error`` it is dropped, since the result it
    is about stands without the worker."""
    try:
        warnings.warn(message, ExactWorkerWarning, stacklevel=stacklevel + 1)
    except ExactWorkerWarning:
        pass


def _same_rows(a: RCMDP, b: RCMDP) -> bool:
    """The two models' nominal rows are the same floats (canonical CSR arrays, bit for bit)."""
    x, y = a.rows_csr(), b.rows_csr()
    return (x.shape == y.shape and np.array_equal(x.indptr, y.indptr) and np.array_equal(x.indices, y.indices)
            and np.array_equal(x.data.view(np.uint64), y.data.view(np.uint64)))


def _other_form(model: RCMDP) -> RCMDP | None:
    """``model`` with the other kind of transitions, when its rows come out the same floats; else None.

    The conversion re-validates the rows, and a row's sum is taken in another order in each form, so a
    row at the edge of the normalisation rule could be divided by its sum in one form and not in the
    other: such a model has no exact other form. The dense form is built only up to ``S * A * S = 10^7``.
    """
    try:
        if not model.is_sparse:
            other = model.to_sparse()
        elif model.S * model.A * model.S <= 10**7:
            other = model.to_dense()
        else:
            return None
    except (ValueError, MemoryError):
        return None
    return other if _same_rows(model, other) else None


def _cert_digests(reference: Any) -> set[str]:
    """The model digests the certificates of ``reference`` name."""
    return {getattr(getattr(reference, k, None), "model_digest", None)
            for k in ("certificate", "cost_certificate")} - {None}


def matching_form(model: RCMDP, reference: Any) -> RCMDP:
    """``model`` in the form (dense or sparse transitions) its certificates in ``reference`` were made for.

    The two forms of one model have different digests, and a certificate names one. When the
    certificates name the other form's digest and that form holds the same floats (:func:`_other_form`),
    that form is returned; otherwise ``model`` itself.
    """
    digests = _cert_digests(reference)
    if not digests or model.digest() in digests:
        return model
    other = _other_form(model)
    return other if other is not None and other.digest() in digests else model


def model_forms(model: RCMDP, reference: Any) -> Iterator[RCMDP]:
    """The forms of ``model`` a check of ``reference`` may run on, lazily: the one its certificates name,
    or, without certificates (nothing names a form), ``model`` and then its exact other form."""
    if _cert_digests(reference):
        yield matching_form(model, reference)
        return
    yield model
    other = _other_form(model)
    if other is not None:
        yield other


_LOWER_CHECKS = ("exact-bnb", "exact-partial", "exact-root", "float")
#: The statuses of a certified result (``*_uncertified`` ones never check).
_STATUSES = ("optimal", "time_limit", "incomplete", "infeasible", "no_feasible_policy")
#: The statuses of a result whose policy could not be certified (a set without certificates): those with a policy.
UNCERTIFIED_STATUSES = tuple(s + "_uncertified" for s in ("optimal", "time_limit", "incomplete"))


class _SparseRootChecker:
    """The exact checker of a sparse model's proofs: the box of all policies only (sparse models do not branch).

    ``lagrangian_bound`` is :func:`rcmdp_lp._bnb_exact.exact_root_bound_csr`; ``infeasible`` the same bound
    with the constraint cost as the cost at ``lam = 0`` (a lower bound on ``min_pi uhat^pi(p0)``), above
    ``d0``. Another box raises ValueError (the proof is then not valid).
    """

    def __init__(self, model: RCMDP) -> None:
        from ._sparse_cert import sparse_supported

        if not sparse_supported(model.ambiguity):
            raise ValueError("no exact sparse rows for this set")
        self.m = model

    @staticmethod
    def _full(lo: np.ndarray, hi: np.ndarray) -> None:
        if not (np.all(np.asarray(lo) == 0.0) and np.all(np.asarray(hi) == 1.0)):
            raise ValueError("a sparse model's proof holds the box of all policies only")

    def lagrangian_bound(self, lo: np.ndarray, hi: np.ndarray, lam: float, v: np.ndarray) -> Fraction:
        from ._bnb_exact import exact_root_bound_csr

        self._full(lo, hi)
        return exact_root_bound_csr(self.m, lam, v)

    def infeasible(self, lo: np.ndarray, hi: np.ndarray, v_d: np.ndarray) -> bool:
        from ._bnb_exact import exact_root_bound_csr

        self._full(lo, hi)
        md = self.m.replace(costs=self.m.constraint_costs)
        return exact_root_bound_csr(md, 0.0, v_d) > Fraction(self.m.budget)


def _proof_checkers(model: RCMDP) -> Callable[[int], Any]:
    """The exact checkers of a kept proof's certificates: ``-1`` the model's own set, ``k >= 0`` the nominal
    model of scenario ``k`` (:mod:`rcmdp_lp._bnb_scenario`), ``-2`` the McCormick certificates."""
    from ._bnb_exact import ExactBoxChecker
    from ._bnb_mccormick import MC_KERNEL, ExactMcCormick
    from ._bnb_mccormick import supported as mc_supported

    cache: dict[int, Any] = {}

    def get(k: int) -> Any:
        if k not in cache:
            if k == MC_KERNEL:  # McCormick certificates (rcmdp_lp._bnb_mccormick): dense, row-wise sets only
                cache[k] = ExactMcCormick(model) if mc_supported(model) else None
            elif k == -1 and model.is_sparse:
                cache[k] = _SparseRootChecker(model)
            elif k == -1:
                cache[k] = ExactBoxChecker(model) if model.ambiguity.rectangularity != "none" else None
            else:
                from ._bnb_scenario import kernel_model

                mk = kernel_model(model, k)
                cache[k] = None if mk is None else ExactBoxChecker(mk)
        return cache[k]

    return get


def _round_up(F: Fraction) -> float:
    """The smallest float ``>= F`` (``inf`` above the floats' range, minus the largest float below it)."""
    try:
        f = float(F)
    except OverflowError:
        return math.inf if F > 0 else -sys.float_info.max
    return f if Fraction(f) >= F else math.nextafter(f, math.inf)


def cost_cap(model: RCMDP) -> float:
    """The largest float ``<= max c / (1 - gamma)`` (exact): no valid lower end of a feasible problem lies above it.

    A Lagrangian bound above it claims that no policy meets ``d0`` (``LB(lam) -> inf`` as ``lam`` grows when
    ``min_pi uhat > d0``), which only the ``"infeasible"`` status proves. When the budget lies within the
    infeasibility test's float slack below ``min_pi uhat`` (``d0`` a rounding below it), the search's bound
    can pass it: the lower end (and ``lagrangian_lower``) are then capped here, still a valid bound, and
    :meth:`Reference.check` caps the re-derived root bound the same way.
    """
    from ._bnb_exact import round_down

    cmax = Fraction(float(np.max(np.asarray(model.costs, dtype=np.float64))))  # a float: exact
    return round_down(cmax / (1 - Fraction(model.gamma)))


def _warm(m: RCMDP, sol: BoxSolution) -> tuple:
    """A box solution's warm start for a child box: ``(q, kernel, values)``, compact where it can be.

    Row-wise (``"sa"``) sets on dense rows: the solution's kernel is the worst
    case against its values, bit for bit (``box_pi``), so only the values are
    kept (S floats instead of S A S) and :func:`_warm_kernel` rebuilds the
    kernel when the child is bounded. Open boxes held two kernels each
    before, most of the search's memory (about 1 GB at 45,000 open boxes on
    the study's Garnet). Other sets keep the kernel.
    """
    if m.ambiguity.rectangularity == "sa" and not m.is_sparse:
        return sol.q, None, sol.values
    return sol.q, sol.kernel, None


def _warm_kernel(m: RCMDP, w: tuple) -> np.ndarray:
    q, K, v = w
    return K if K is not None else worst(m, v)


@dataclass
class _Node:
    lo: np.ndarray
    hi: np.ndarray
    lb: float
    lam: float
    warm_lag: tuple  # _warm(...) of the parent's Lagrangian minimiser
    warm_d: tuple    # _warm(...) of the parent's uhat-minimiser
    cert: tuple = ()  # (lo, hi, lam, values) of the box whose Lagrangian bound is ``lb`` (itself or an ancestor)
    rec: "_Rec | None" = None  # this box in the search tree (kept for the exact pass)
    mc_basis: Any = None  # the parent's McCormick LP basis (a warm start)


class _Rec:
    """One box of the search tree, as the exact pass needs it (internal; :func:`_exact_lower`).

    ``lb`` and ``cert`` as in :class:`_Node` (after the box was bounded:
    its own bound if better than its parent's); ``kids`` the records of its
    children once it was split (None for a leaf); ``prune`` the ``(lo, hi,
    uhat values)`` of a box pruned as infeasible; ``lo``, ``hi`` the box
    itself, ``side`` which side of its parent's split it holds and ``cut``
    the ``(s, a, mid)`` of its own split (for the kept proof,
    :mod:`rcmdp_lp._bnb_proof`).
    """

    __slots__ = ("lb", "cert", "kids", "prune", "lo", "hi", "side", "cut")

    def __init__(self, lb: float, cert: tuple, lo: np.ndarray, hi: np.ndarray, side: int = -1) -> None:
        self.lb = lb
        self.cert = cert
        self.kids: list[_Rec] | None = None
        self.prune: tuple | None = None
        self.lo, self.hi, self.side = lo, hi, side
        self.cut: tuple | None = None


def child_boxes(lo: np.ndarray, hi: np.ndarray, s: int, a: int, mid: float
                ) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """The two children ``(lo, hi, side)`` of the cut ``pi_sa <= mid`` / ``pi_sa >= mid`` (empty ones dropped).

    State ``s`` is tightened (``hi_b <= 1 - sum_{c != b} lo_c`` and ``lo_b >= 1 - sum_{c != b} hi_c``),
    relaxed by a few ulps so that rounding never cuts a policy out of both children: the exact
    re-evaluation of the lower end relies on the leaves covering the policy space exactly.
    """
    A = lo.shape[1]
    out = []
    for side in (0, 1):
        clo, chi = lo.copy(), hi.copy()
        if side == 0:
            chi[s, a] = mid
        else:
            clo[s, a] = mid
        ls, hs = clo[s].sum(), chi[s].sum()
        if ls > 1.0 + 1e-12 or hs < 1.0 - 1e-12:
            continue
        sl = 4.0 * (A + 2) * np.finfo(float).eps
        chi[s] = np.minimum(chi[s], np.minimum(1.0 - (ls - clo[s]) + sl, 1.0))
        clo[s] = np.maximum(clo[s], np.maximum(1.0 - (hs - chi[s]) - sl, 0.0))
        clo[s] = np.minimum(clo[s], chi[s])
        out.append((clo, chi, side))
    return out


class _Search:
    """State of one :func:`reference_optimum` run (internal)."""

    MAX_CANDIDATES = 8

    def __init__(self, model: RCMDP, tol: float, branching: str = "disagreement"):
        self.m = model
        self.tol = tol
        self.margin = budget_margin(model)
        self.cands: list[tuple[float, np.ndarray, str]] = []  # (float vhat, policy, source), sorted
        self.source = "root"  # where add() calls come from: "root", "bnb", "polish", "epigraph", "candidate"
        self.statewise = True  # state_search at the root only
        self.branching = branching
        self.lam_ref = 0.0  # the root's best multiplier (set after the root)
        self.box_feasible: np.ndarray | None = None  # feasible reference policy of the box just bounded
        self.mc_kern: Any = None  # the McCormick bound's kernels once it is on (rcmdp_lp._bnb_mccormick)
        self.mc_split: tuple[int, int, float] | None = None  # the McCormick LP's cut for the box just bounded
        self.mc_basis: Any = None  # and its final basis (the children's warm start)
        self.mc_boxes = 0  # boxes bounded by it, and those where it gained (MC_GAIN)
        self.mc_better = 0

    @property
    def incumbent(self) -> float:
        return self.cands[0][0] if self.cands else math.inf

    def uhat(self, pi: np.ndarray, K: np.ndarray | None) -> tuple[float, np.ndarray]:
        u, K = robust_values(self.m, self.m.constraint_costs, pi, K)
        return float(self.m.initial @ u), K

    def add(self, pi: np.ndarray, K: np.ndarray | None, source: str | None = None) -> None:
        v, _ = robust_values(self.m, self.m.costs, pi, K)
        val = float(self.m.initial @ v)
        if len(self.cands) >= self.MAX_CANDIDATES and val >= self.cands[-1][0]:
            return
        if any(v0 == val and np.array_equal(p0, pi) for v0, p0, _ in self.cands):
            return
        self.cands.append((val, np.array(pi), source or self.source))
        self.cands.sort(key=lambda t: t[0])
        del self.cands[self.MAX_CANDIDATES:]

    def upper_search(self, L: _Lagrangian, sol_d: BoxSolution) -> None:
        """Step 3 of the module docstring: a feasible policy of the box near the budget boundary."""
        m, d0, margin = self.m, self.m.budget, self.margin
        best = L.best()
        piI, KI = best.sol.policy, best.sol.kernel
        uI, KdI = self.uhat(piI, KI)
        self.box_feasible = None
        if uI <= d0 - margin:
            self.add(piI, KI)
            self.box_feasible = piI
            return
        if uI <= d0:  # on the budget in float (d0 = its uhat): a candidate its certificate decides; a strictly
            self.add(piI, KI)  # feasible mixture is still searched for below
        F = None
        for e in sorted((e for e in L.evals if e.lam > best.lam), key=lambda e: e.lam)[:3]:
            u, Kd = self.uhat(e.sol.policy, e.sol.kernel)
            if u <= d0 - margin:
                F, uF, KF = e.sol.policy, u, Kd
                break
        if F is None:
            uF = sol_d.value(m)
            self.box_feasible = sol_d.policy
            if uF > d0 - margin:
                return
            F, KF = sol_d.policy, sol_d.kernel
        self.add(F, KF)
        self.box_feasible = F
        pi, K = self.falsi(F, uF, KF, piI, uI)
        if pi is not None:
            self.add(pi, K)
            self.box_feasible = pi
        if self.statewise:
            self.state_search(F, uF, KF, piI)

    def falsi(self, F: np.ndarray, uF: float, KF: np.ndarray, I: np.ndarray, uI: float
              ) -> tuple[np.ndarray | None, np.ndarray]:
        """Illinois regula falsi on ``g(t) = uhat((1-t) F + t I) - (d0 - margin)``, ``g(0) <= 0 < g(1)``.

        Returns the mixture at the largest feasible ``t`` found (None if only ``t = 0``) and its kernel.
        """
        target = self.m.budget - self.margin
        tF, gF, tI, gI = 0.0, uF - target, 1.0, uI - target
        K = KF
        side = 0
        for _ in range(40):
            if tI - tF <= 1e-12 or -gF <= self.margin:
                break
            t = tF - gF * (tI - tF) / (gI - gF)
            w = tI - tF
            t = min(max(t, tF + 1e-3 * w), tI - 1e-3 * w)
            u, Kt = self.uhat((1.0 - t) * F + t * I, K)
            gt = u - target
            if gt <= 0:
                tF, gF, K = t, gt, Kt
                if side == -1:
                    gI *= 0.5
                side = -1
            else:
                tI, gI = t, gt
                if side == 1:
                    gF *= 0.5
                side = 1
        if tF <= 0:
            return None, K
        return (1.0 - tF) * F + tF * I, K

    def state_search(self, F: np.ndarray, uF: float, KF: np.ndarray, I: np.ndarray) -> None:
        """Root only: move the feasible ``F`` towards ``I`` one state at a time (fractional knapsack).

        The states where ``F`` and ``I`` differ are ordered by the estimated
        constraint increase per unit of cost decrease, ``dQd / -dQc`` of the
        row change under ``F``'s robust Q-functions; each state is switched
        fully to ``I`` while the budget allows, the first one that does not
        fit is mixed by regula falsi, and later ones are still tried whole.
        """
        m, g = self.m, self.m.gamma
        target = m.budget - self.margin
        diff = np.nonzero(np.any(np.abs(F - I) > 1e-12, axis=1))[0]
        if diff.size < 2:
            return
        vc, Kc = robust_values(m, m.costs, F, None)
        vd, Kd = robust_values(m, m.constraint_costs, F, KF)
        dQc = ((I - F) * (m.costs + g * (Kc @ vc))).sum(axis=1)
        dQd = ((I - F) * (m.constraint_costs + g * (Kd @ vd))).sum(axis=1)
        cand = diff[dQc[diff] < 0]
        ratio = dQd[cand] / -dQc[cand]
        cur, ucur, K = F.copy(), uF, KF
        mixed = False
        for s in cand[np.argsort(ratio, kind="stable")]:
            nxt = cur.copy()
            nxt[s] = I[s]
            u, Kn = self.uhat(nxt, K)
            if u <= target:
                cur, ucur, K = nxt, u, Kn
                self.add(cur, K)
            elif not mixed:
                mixed = True
                pi, Km = self.falsi(cur, ucur, K, nxt, u)
                if pi is not None:
                    cur, K = pi, Km
                    ucur, _ = self.uhat(cur, K)
                    self.add(cur, K)

    def disagreement_cut(self, pi: np.ndarray, occ: np.ndarray, Qc: np.ndarray, Qd: np.ndarray,
                         lo: np.ndarray, hi: np.ndarray) -> tuple[int, int, float] | None:
        """The split that separates the bound's minimiser ``pi`` from the box's feasible policy (step 4).

        Score of a state ``s``: ``occ(s) (|dQc(s)| + lam_ref |dQd(s)|)`` with
        ``dQ(s) = (F_s - pi_s) . Q(s)``, the first-order change of the two
        values when ``pi`` adopts the feasible ``F`` at ``s`` (performance
        difference lemma); ``lam_ref`` is the root's multiplier. At the best
        state the pair ``(s, a)`` with the largest ``|F_sa - pi_sa|`` is cut
        halfway between the two (clamped into the inner 96% of the interval),
        so ``pi`` leaves the child that keeps ``F``. None when the two agree
        (to first order), or there is no feasible reference.
        """
        F = self.box_feasible
        if F is None:
            return None
        D = F - pi
        width = hi - lo
        D = np.where(width > 1e-12, D, 0.0)
        dc = np.abs((D * Qc).sum(axis=1))
        dd = np.abs((D * Qd).sum(axis=1))
        score = occ * (dc + self.lam_ref * dd)
        # "agree to first order": relative to the Q-values' own scale (no absolute floor: the same model in
        # other units must branch the same way)
        scale = 1e-12 * (float(np.max(np.abs(Qc))) + self.lam_ref * float(np.max(np.abs(Qd)))) * occ.sum()
        s = int(np.argmax(score))
        if not score[s] > scale:
            return None
        a = int(np.argmax(np.abs(D[s])))
        w = width[s, a]
        mid = 0.5 * (pi[s, a] + F[s, a])
        mid = min(max(mid, lo[s, a] + 0.02 * w), hi[s, a] - 0.02 * w)
        return s, a, float(mid)

    def polish(self, pi: np.ndarray, deadline: float, max_iter: int = 200) -> np.ndarray:
        """Sequential linear programming from a float-feasible ``pi`` (the search's local primal heuristic).

        Each step linearises both robust values at ``pi`` with each term's
        own worst-case kernel (Danskin; performance-difference form
        ``d vhat = sum_s occ_c(s) (pi' - pi)_s . Qc(s)``, likewise ``uhat``),
        solves the LP ``min d vhat`` s.t. ``uhat + d uhat <= d0 - margin``,
        rows on the simplex, ``||pi'_s - pi_s||_1 <= r`` (HiGHS), and accepts
        the step if the exact robust re-evaluation is feasible and cheaper
        (the trust radius ``r`` grows by 1.5), else halves ``r``. Every
        accepted policy joins the candidates (certified at the end like all
        others). Returns the last accepted policy.
        """
        from scipy import sparse
        from scipy.optimize import linprog

        m, g = self.m, self.m.gamma
        S, A = m.S, m.A
        n = S * A
        target = m.budget - self.margin
        vc, Kc = robust_values(m, m.costs, pi, None)
        vd, Kd = robust_values(m, m.constraint_costs, pi, None)
        V, U = float(m.initial @ vc), float(m.initial @ vd)
        if U > target:
            return pi
        vscale = float(np.max(np.abs(m.costs))) / (1.0 - g)  # improvements are judged on the costs' own scale
        I = sparse.identity(n, format="csr")
        rows = sparse.kron(sparse.identity(S), np.ones((1, A)), format="csr")
        Aeq = sparse.hstack([rows, sparse.csr_matrix((S, n))], format="csr")
        box = sparse.vstack([sparse.hstack([I, -I]), sparse.hstack([-I, -I]),
                             sparse.hstack([sparse.csr_matrix((S, n)), rows])], format="csr")
        rad = 0.5
        for _ in range(max_iter):
            if time.perf_counter() >= deadline or rad < 1e-7:
                break
            oc = np.maximum(occupancy(m, Kc, pi), 0.0)
            od = np.maximum(occupancy(m, Kd, pi), 0.0)
            gc = (oc[:, None] * (m.costs + g * (Kc @ vc))).ravel()
            gd = (od[:, None] * (m.constraint_costs + g * (Kd @ vd))).ravel()
            scale = float(np.max(np.abs(gc))) or 1.0
            Aub = sparse.vstack([sparse.csr_matrix(np.concatenate([gd, np.zeros(n)])[None]), box], format="csr")
            x0 = pi.ravel()
            bub = np.concatenate([[target - U + gd @ x0], x0, -x0, np.full(S, rad)])
            res = linprog(np.concatenate([gc / scale, np.zeros(n)]), A_ub=Aub, b_ub=bub, A_eq=Aeq,
                          b_eq=np.ones(S), bounds=(0.0, 1.0), method="highs")
            if res.status != 0:
                rad *= 0.5
                continue
            new = np.clip(res.x[:n].reshape(S, A), 0.0, None)
            new /= new.sum(axis=1, keepdims=True)
            vc2, Kc2 = robust_values(m, m.costs, new, Kc)
            vd2, Kd2 = robust_values(m, m.constraint_costs, new, Kd)
            V2, U2 = float(m.initial @ vc2), float(m.initial @ vd2)
            if U2 <= target and V2 < V - 1e-13 * (abs(V) + vscale):
                pi, V, U, vc, vd, Kc, Kd = new, V2, U2, vc2, vd2, Kc2, Kd2
                self.add(pi, Kc, "polish")
                rad = min(1.5 * rad, 2.0)
            else:
                rad *= 0.5
        return pi

    def split(self, L: _Lagrangian, lo: np.ndarray, hi: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, int]]:
        """Step 4 of the module docstring: two child boxes ``(lo, hi, side)`` (empty ones dropped).

        Side 0 holds the policies with ``pi_sa <= mid``, side 1 those with ``pi_sa >= mid``; the cut
        ``(s, a, mid)`` is left in ``self.last_cut`` (for the kept proof).
        """
        m = self.m
        e = L.best()
        K, pi, g = e.sol.kernel, e.sol.policy, m.gamma
        occ = np.maximum(occupancy(m, K, pi), 0.0)
        vc = policy_values(K, m.costs, pi, g)
        vd = policy_values(K, m.constraint_costs, pi, g)
        Qc = m.costs + g * (K @ vc)
        Qd = m.constraint_costs + g * (K @ vd)
        width = hi - lo
        cut = None
        if self.mc_split is not None:  # the box's McCormick LP: its most violated coupling (docs/reference.md)
            cut = self.mc_split
        elif self.branching == "disagreement":
            e0 = next((x for x in L.evals if x.lam == 0.0), e)
            K0, pi0 = e0.sol.kernel, e0.sol.policy
            occ0 = np.maximum(occupancy(m, K0, pi0), 0.0)
            vc0 = policy_values(K0, m.costs, pi0, g)
            vd0, Kd0 = robust_values(m, m.constraint_costs, pi0, K0)
            Qc0 = m.costs + g * (K0 @ vc0)
            Qd0 = m.constraint_costs + g * (Kd0 @ vd0)
            cut = self.disagreement_cut(pi0, occ0, Qc0, Qd0, lo, hi)
        if cut is not None:
            s, a, mid = cut
        else:
            spread = np.ptp(Qc, axis=1) + e.lam * np.ptp(Qd, axis=1)
            tie = 1e-12 * spread.max() if spread.max() > 0 else 1.0  # all spreads 0: occupancy and width decide
            score = (occ + 1e-9 * occ.sum())[:, None] * width * (spread + tie)[:, None]
            score = np.where(width > 1e-12, score, -1.0)
            s, a = np.unravel_index(int(np.argmax(score)), score.shape)
            if score[s, a] < 0:
                return []
            mid = 0.5 * (lo[s, a] + hi[s, a])
        self.last_cut = (int(s), int(a), float(mid))
        return child_boxes(lo, hi, int(s), int(a), float(mid))


#: The McCormick switch's thresholds (docs/reference.md, "Separate kernels in the search"): a box's McCormick
#: bound counts as a gain when it exceeds the shared bound by ``MC_GAIN`` of the box's gap to the incumbent;
#: after ``MC_PROBE`` boxes with fewer than ``MC_KEEP`` of them gains, the bound is switched off again.
MC_GAIN, MC_PROBE, MC_KEEP = 0.05, 200, 0.15



def _mccormick_switch(m: RCMDP, pi: np.ndarray, lam: float, root_lb: float, lower: float, incumbent: float,
                      force: bool) -> tuple[Any, float]:
    """Whether the search bounds its boxes by the McCormick LP too, and with which kernels.

    The shared adversary's loss at the incumbent ``pi``, ``vhat + lam (uhat - d0) - (max_K v_K(c + lam d) -
    lam d0)`` at the root's multiplier, is what no shared bound can recover near ``pi`` unless the box is
    narrow in every reached state (docs/reference.md, "Where the lower end loses"). On (or ``force``) when
    that loss exceeds half the root's gap and the search so far (lower end ``lower``) has closed less than
    a quarter of it: machine replacement's loss is the whole root gap, but narrowing its 10 states is cheap
    and its lower end is 96% of the way up within 0.5 s, where the McCormick bound and its split rule slow
    it down. The kernels are ``pi``'s own worst cases (:func:`rcmdp_lp._bnb_mccormick.reference_kernels`).
    Returns ``(kernels or None, loss)``.
    """
    from ._mdp import lagrange_costs

    vc, _ = robust_values(m, m.costs, pi, None)
    vd, _ = robust_values(m, m.constraint_costs, pi, None)
    vl, _ = robust_values(m, lagrange_costs(m, lam), pi, None)
    p0 = m.initial
    loss = float(p0 @ vc + lam * (p0 @ vd) - p0 @ vl)
    gap = incumbent - root_lb
    if not (force or (loss > 0.5 * gap and lower - root_lb < 0.25 * gap)):
        return None, loss
    return reference_kernels(m, pi), loss


def _epigraph_incumbent(search: _Search, m: RCMDP, lower: float, seconds: float) -> str:
    """Run :func:`rcmdp_lp._epigraph.epigraph_solve` for ``seconds`` and add its policy as an incumbent.

    Guarded: any failure of the solver leaves the search as it was (the
    status string says what happened; it is reported in ``Reference.epigraph``).
    """
    try:
        from ._epigraph import epigraph_solve
    except ImportError:
        return "unavailable"
    try:
        sol = epigraph_solve(m, b_lo=lower, time_limit=seconds, rng=0, certify=False)
        pi = np.asarray(sol.policy, dtype=np.float64)
        u, K = search.uhat(pi, None)
    except Exception as exc:  # noqa: BLE001 - a heuristic: never let it break the bracket
        return f"failed ({type(exc).__name__})"
    if not u <= search.m.budget - search.margin:
        return f"{sol.status}, not float-feasible"
    search.add(pi, None, "epigraph")
    return f"{sol.status}, vhat {sol.vhat:.10g}"


def _tree_proof(m: RCMDP, root: _Rec) -> Any:
    """The search tree as a :class:`rcmdp_lp._bnb_proof.LowerProof` (parents before children); None if a
    certificate names a box that is not on the tree (it cannot then be re-checked)."""
    from ._bnb_proof import ProofBuilder

    B = ProofBuilder(m.S, m.A)
    box_of: dict[int, int] = {}  # id(box lo array) -> node
    queue = [(root, -1)]
    head = 0
    while head < len(queue):
        rec, par = queue[head]
        head += 1
        i = B.node(rec.lo, rec.hi, par, rec.side)
        box_of[id(rec.lo)] = i
        if rec.prune is not None:
            B.certificate(i, i, -1, math.nan, rec.prune[2], prune=True)
        elif rec.cert:
            j = box_of.get(id(rec.cert[0]))
            if j is None:
                return None
            if rec.cert[2] is MC:
                B.mc_certificate(i, j, rec.cert[3], key=id(rec.cert[3]))
            else:
                B.certificate(i, j, -1, rec.cert[2], rec.cert[3], key=id(rec.cert[3]))
        if rec.kids is not None and rec.cut is not None:
            B.set_split(i, *rec.cut)
            queue.extend((kid, i) for kid in rec.kids)
    return B.build()


#: Seconds of search after which the exact pass's second process starts (``exact_worker=None``): shorter
#: searches end before it would pay for its start (about a second on the other core).
PREFETCH_AFTER = 5.0

#: What the last exact pass did (a diagnostic, for the tests): ``checks`` computed in this process,
#: ``from_worker`` taken from the second process. Each pass binds a new dict (passes in other threads count
#: in their own).
_last_exact_pass: dict[str, Any] = {}

#: Cap on the exact checks of :func:`_exact_lower` (None: only ``exact_time`` limits them); tests set it to
#: stop the pass part-way deterministically.
_EXACT_MAX_CHECKS: int | None = None


def _exact_lower(m: RCMDP, lower: float, root_lb: float, root: _Rec, seconds: float,
                 pre: Prefetch | None = None) -> tuple[float, float, str]:
    """Re-derive the lower end in exact rational arithmetic (module ``rcmdp_lp._bnb_exact``), any time.

    When re-deriving every leaf and every prune (the tree's internal boxes
    skipped) is projected to fit in ``seconds``, that is done first
    (``"exact-bnb"``, at about half the cost of the replay); if the projection
    fails on the way, the replay below takes over, reusing what was checked.

    The search tree is replayed best first on *exact* bounds. The frontier
    starts at the root and always covers the policy space (a box's children
    cover it exactly), so the smallest exact bound on the frontier is a
    proven lower end at every moment. The box with the smallest exact bound
    is replaced by its children; a child's exact bound is the larger of its
    parent's (valid: the parent's box holds it) and its own certificate's
    (computed once per certificate: children inherit their parent's when
    their own bound was not better). A pruned child is re-proven
    infeasible and leaves the frontier; if that fails it keeps its parent's
    bound (still valid). The replay stops when every leaf is reached
    (``"exact-bnb"``: the same bound as re-deriving every leaf and every
    prune) or ``seconds`` run out (``"exact-partial"``: the frontier's
    minimum, between the exact root bound and the float lower end). With
    nothing branched, no float gain over the root, or no time to replace the
    root, ``"exact-root"``.

    ``pre``: the second process that has been re-deriving the tree's certificates while the search ran
    (:mod:`rcmdp_lp._bnb_prefetch`); a value it has is taken from it (the same function of the same
    data), one it has not is computed here, so the result is what it would be without it, only sooner.

    Returns ``(lower, exact root bound, lower_check)``.
    """
    from ._bnb_exact import ExactCertificates

    t_end = time.perf_counter() + seconds
    X = ExactCertificates(m)
    cache: dict[int, float] = {}
    checks = 0
    # a new dict per pass (not cleared in place): a pass running in another thread keeps counting in its own
    global _last_exact_pass
    stats: dict[str, Any] = {"checks": 0, "from_worker": 0}
    _last_exact_pass = stats

    def wait_left() -> float:
        """How long the worker's item in flight may be waited for: never past the exact pass's time."""
        return max(0.0, min(10.0, t_end - time.perf_counter()))

    def exact(cert: tuple) -> float:
        nonlocal checks
        key = id(cert[3])
        if key not in cache and pre is not None and (v := pre.get(key, wait_left())) is not None:
            cache[key] = v
            stats["from_worker"] += 1
        if key not in cache:
            checks += 1
            stats["checks"] += 1
            cache[key] = X.bound(cert)
        return cache[key]

    proven: dict[int, bool] = {}

    def prune_holds(rec: _Rec) -> bool:
        nonlocal checks
        if id(rec) not in proven and pre is not None and (v := pre.get(id(rec), wait_left())) is not None:
            proven[id(rec)] = bool(v)
            stats["from_worker"] += 1
        if id(rec) not in proven:
            checks += 1
            stats["checks"] += 1
            proven[id(rec)] = X.prune(rec.prune)
        return proven[id(rec)]

    root_f = exact(root.cert)
    if root_f == math.inf:  # the full box is never empty; stay on the safe side (also for boxes that share its cert)
        root_f = cache[id(root.cert[3])] = -math.inf
    if lower <= root_lb or root.kids is None:
        return root_f, root_f, "exact-root"
    # 1. the leaves alone (about half the work of the replay) when that is projected to fit
    leaf_certs: dict[int, tuple] = {}
    prunes: list[_Rec] = []
    todo = list(root.kids)
    while todo:
        x = todo.pop()
        if x.prune is not None:
            prunes.append(x)
        elif x.kids is None:
            leaf_certs.setdefault(id(x.cert[3]), x.cert)
        else:
            todo.extend(x.kids)
    n = len(prunes) + len(leaf_certs)
    if _EXACT_MAX_CHECKS is None or n <= _EXACT_MAX_CHECKS - checks:
        t1, done, complete = time.perf_counter(), 0, True
        work = itertools.chain((("prune", x) for x in prunes), (("leaf", c) for c in leaf_certs.values()))
        for kind, item in work:
            now = time.perf_counter()
            if now > t_end or (done >= 8 and (now - t1) / done * (n - done) > t_end - now):
                complete = False  # projected past the budget: the replay below, reusing what was checked
                break
            if kind == "prune":
                if not prune_holds(item):
                    complete = False  # not re-proven: the replay gives that box its parent's bound
                    break
            else:
                exact(item)
            done += 1
        if complete:
            best = min((cache[key] for key in leaf_certs), default=math.inf)
            return max(best, root_f), root_f, "exact-bnb"
    # 2. the any-time replay
    counter = itertools.count()
    frontier: list[tuple[float, int, _Rec]] = [(root_f, next(counter), root)]
    reached = math.inf  # smallest exact bound among the leaves reached
    while frontier:
        if time.perf_counter() > t_end or (_EXACT_MAX_CHECKS is not None and checks >= _EXACT_MAX_CHECKS):
            break
        e, _, rec = heapq.heappop(frontier)
        if rec.kids is None:
            reached = min(reached, e)
            continue
        for kid in rec.kids:
            if kid.prune is not None:
                if not prune_holds(kid):
                    reached = min(reached, e)  # not re-proven: the parent's bound covers it
                continue
            heapq.heappush(frontier, (max(e, exact(kid.cert)), next(counter), kid))
    if frontier:
        if frontier[0][2] is root:  # out of time before the root was replaced: its bound alone
            return root_f, root_f, "exact-root"
        return max(min(reached, frontier[0][0]), root_f), root_f, "exact-partial"
    return max(reached, root_f), root_f, "exact-bnb"


def reference_optimum(
    model: RCMDP,
    *,
    time_limit: float = 60.0,
    tol: float | None = None,
    branch: bool | None = None,
    progress: Callable[[BnBProgress], None] | None = None,
    progress_every: float = 0.5,
    candidates: Sequence[Any] | None = None,
    branching: str = "disagreement",
    epigraph: bool = True,
    epigraph_time: float | None = None,
    polish: bool = True,
    exact_lower: bool = True,
    exact_time: float | None = None,
    mccormick: bool | None = None,
    exact_worker: bool | None = None,
) -> Reference:
    """A certified bracket ``[lower, upper]`` on the RCMDP optimum and a certified-feasible policy.

    ``OPT = min_pi vhat^pi(p0)`` subject to ``uhat^pi(p0) <= d0``. The
    algorithm (module docstring of ``rcmdp_lp._bnb``): detect an infeasible
    budget (``min_pi uhat^pi(p0) > d0`` by robust policy iteration on the
    constraint cost, deflated); the best Lagrangian bound (grid + golden
    section over ``lam``); feasible policies near the budget boundary by
    regula falsi along policy mixtures; then branch and bound over boxes
    of policies until ``upper - lower <= tol`` or the time limit, joined by
    the epigraph solver and sequential linear programming when the bracket
    does not close quickly. The best float candidates are then certified
    exactly (constraint and cost) by ``rcmdp_lp.certify``, and the lower end
    is re-derived in exact rational arithmetic.

    Parameters
    ----------
    model : RCMDP
    time_limit : float, default 60
        Wall-clock seconds for the search. The root (infeasibility check,
        Lagrangian grid search, mixture search) always completes; the
        heuristics in progress, the exact pass over the lower end
        (``exact_time``) and the final certification may overrun the limit,
        and so does compiling the numba kernels on their first use after
        installing (about 20 s, once: later runs load them from numba's cache).
    tol : float, optional
        Absolute gap at which the bracket counts as closed. Default
        (None): ``DEFAULT_RTOL = 1e-5`` relative, resolved once after the
        root as ``1e-5 max(|LB_root|, |v_inc|, 1e-3 V_c)`` with ``LB_root``
        the root's Lagrangian bound, ``v_inc`` the root's best feasible
        value (when there is one) and ``V_c = (max c - min c) / (1 - gamma)``
        the largest difference between two policies' costs, so that the same
        model in other units stops at the same point
        (:func:`default_tol`). The resolved value is ``Reference.tol``.
    branch : bool, optional
        False: stop after the root (Lagrangian bound and the mixture search).
        Sparse models (CSR rows) do not branch: the root bracket, with the
        epigraph solver as its upper end and the root bound re-derived
        exactly on the CSR rows (docs/reference.md, "Sparse models"). The
        default (None) is True for dense transitions and False for sparse
        ones; ``branch=True`` on a sparse model is an error.
    progress : callable, optional
        Called with a :class:`BnBProgress` about every ``progress_every``
        seconds during the branch and bound, and once at the end.
    progress_every : float, default 0.5
    candidates : sequence of array_like (S, A), optional
        Policies known to the caller, e.g. the output of a solver being
        regression-checked. Each one that is feasible in floats joins the
        incumbents from the start (it prunes boxes) and is certified like
        the policies the search finds, so ``upper`` is never worse than the
        best certified-feasible candidate.
    branching : {"disagreement", "width"}, default "disagreement"
        The split rule (module docstring of ``rcmdp_lp._bnb``):
        separate the bound's ``lam = 0`` minimiser from the box's feasible
        policy, or the older width-times-spread rule.
    epigraph : bool, default True
        Once the bracket has not closed within ``min(3, 0.05 time_limit)``
        seconds, run :func:`rcmdp_lp._epigraph.epigraph_solve` (guarded) and
        add its policy to the incumbents.
    epigraph_time : float, optional
        Seconds for the epigraph solver (default ``0.2 * time_limit``).
    polish : bool, default True
        Sequential linear programming from the best incumbent, again
        whenever it improves (at most ``0.15 * time_limit`` in total).
    exact_lower : bool, default True
        Re-derive the lower end in exact rational arithmetic at the end
        (``Reference.lower_check``).
    exact_time : float, optional
        Seconds for that pass (default ``max(10, 0.25 * time_limit)``). When
        re-deriving the leaves is projected not to fit, the pass is an
        any-time replay of the search tree: when the time runs out
        it returns the best bound proven so far (``"exact-partial"``), never
        less than the exact root bound. It costs a few ms per box of the tree
        at ``S = 20`` (more with ``S * A``), and the search keeps its tree
        in memory for it (about a third more memory than the search alone).
    mccormick : bool or None, default None
        Bound the boxes by the two-kernel McCormick LP too (separate
        kernels for the cost and the constraint, :mod:`rcmdp_lp._bnb_mccormick`),
        from the heuristics step on, and branch on its most violated coupling.
        None: when the shared adversary loses more than half the root's gap
        at the incumbent (docs/reference.md, "Separate kernels in the
        search"), and off again after 200 boxes when fewer than 15% of them
        gained from it; True: from the heuristics step on, never switched off
        (it needs a float-feasible incumbent by then, and a bracket still
        open); False: never. Dense models with row-wise sets only (elsewhere
        it stays off). Each such box costs one LP (at ``S = 20, A = 20``
        about 0.02 s warm-started from its parent's basis, 0.1-0.18 s from
        scratch).
    exact_worker : bool or None, default None
        Re-derive the tree's certificates exactly in a second process while
        the search runs (:mod:`rcmdp_lp._bnb_prefetch`), so that the exact
        pass after it finds most of its work done. None: when this process
        may run on two or more cores and the search has run for
        :data:`PREFETCH_AFTER` seconds (5); True: from the first box, whatever
        the cores; False: never (for example when many searches run in
        parallel). The worker runs this process's code or is refused (a
        digest of every loaded module is compared), and one that does not
        help is reported by an ``ExactWorkerWarning``. It changes how soon
        the exact pass ends, and so how much of the tree it finishes in
        ``exact_time``, never the proof of what it finishes. No effect
        where no tree is kept (sparse models, ``exact_lower=False``).

    Returns
    -------
    Reference

    References
    ----------
    docs/reference.md and docs/certificates.md; the paper, Section 3 (the
    RCMDP problem); Kitamura et al., ICLR 2025 (the epigraph form).

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import RCMDP, L1Ball, reference_optimum
    >>> P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.0, 1.0]]])
    >>> m = RCMDP(transitions=P, costs=[[1.0, 2.0], [0.0, 0.5]], constraint_costs=[0.0, 1.0],
    ...           budget=5.0, gamma=0.9, initial=[1.0, 0.0])
    >>> r = reference_optimum(m, time_limit=10, tol=1e-6)
    >>> r.status, r.certificate.verdict, round(r.lower, 6), round(r.upper, 6)
    ('optimal', 'meets', 7.579365, 7.579365)

    At radius 0 this is the nominal CMDP (:func:`rcmdp_lp.solve_cmdp` gives
    7.579365). With ``ambiguity=L1Ball(0.2)`` the bracket closes to 1e-3 in
    a few hundred boxes (about 9.8222). s-rectangular sets
    (``SRectL1Ball``) work the same way, with a proven lower end
    (docs/reference.md, "s-rectangular sets").
    """
    t0 = time.perf_counter()
    m = _check_model(model)
    time_limit = float(as_float_array(time_limit, "time_limit", shape=(), positive=True))
    if tol is not None:
        tol = float(as_float_array(tol, "tol", shape=(), positive=True))
    progress_every = float(as_float_array(progress_every, "progress_every", shape=(), positive=True))
    if branch is None:
        branch = not m.is_sparse
    for name, flag in (("branch", branch), ("epigraph", epigraph), ("polish", polish), ("exact_lower", exact_lower)):
        if not isinstance(flag, (bool, np.bool_)):
            raise ValueError(f"`{name}` must be a bool, got {flag!r}")
    if mccormick is not None and not isinstance(mccormick, (bool, np.bool_)):
        raise ValueError(f"`mccormick` must be a bool or None, got {mccormick!r}")
    if mccormick is not None:
        mccormick = bool(mccormick)
    if exact_worker is not None and not isinstance(exact_worker, (bool, np.bool_)):
        raise ValueError(f"`exact_worker` must be a bool or None, got {exact_worker!r}")
    if exact_worker is not None:
        exact_worker = bool(exact_worker)
    if epigraph_time is not None:
        epigraph_time = float(as_float_array(epigraph_time, "epigraph_time", shape=(), positive=True))
    if exact_time is not None:
        exact_time = float(as_float_array(exact_time, "exact_time", shape=(), positive=True))
    check_choice(branching, "branching", BRANCHING)
    if progress is not None and not callable(progress):
        raise ValueError(f"`progress` must be callable or None, got {type(progress).__name__}")
    cand_policies = []
    if candidates is not None:
        if isinstance(candidates, np.ndarray) and candidates.ndim == 2:
            raise ValueError("`candidates` must be a sequence of (S, A) policies, got one (S, A) array: wrap it in a list")
        cand_policies = [check_policy(c, m, f"candidates[{i}]") for i, c in enumerate(candidates)]
    if m.is_sparse:  # CSR rows: the root bracket only (docs/reference.md, "Sparse models")
        m.ambiguity.check_sparse("reference_optimum")
        if branch:
            raise ValueError("`branch` must be False for a model with sparse transitions: reference_optimum "
                             "computes the root bracket there (the best Lagrangian bound, re-derived exactly, and "
                             "certified incumbents from the mixture search and the epigraph solver; "
                             "docs/reference.md, 'Sparse models'), got branch=True")
    if m.ambiguity.rectangularity == "none":  # a scenario set: per-kernel bounds (rcmdp_lp._bnb_scenario)
        from ._bnb_scenario import scenario_reference

        return scenario_reference(m, time_limit=time_limit, tol=tol, branch=bool(branch), progress=progress,
                                  candidates=cand_policies, epigraph=bool(epigraph), exact_lower=bool(exact_lower))
    try:
        from ._certify import certify
    except ImportError:
        certify = None
    from ._sparse_cert import certifiable

    if not certifiable(m):  # sparse rows of a set without sparse certificates: the *_uncertified statuses
        certify = None

    S, A = m.S, m.A
    d0 = m.budget
    lo, hi = full_box(S, A)
    lam_max, sol_d, sol_0 = default_lam_max(m, lo, hi)
    umin = sol_d.value(m)
    ftol = feasibility_tol(m, (sol_d, sol_0))
    if sol_d.lower(m) > d0 + ftol:
        cert = certify(m, sol_d.policy, which="constraint") if certify is not None else None
        return Reference(
            lower=math.inf, upper=math.inf, policy=sol_d.policy, gap=0.0, status="infeasible", method="robust-pi",
            certificate=cert, cost_certificate=None, upper_float=math.inf, lam=math.inf,
            lagrangian_lower=math.inf, min_constraint=umin, boxes=0, open_boxes=0,
            seconds=time.perf_counter() - t0, tol=default_tol(m) if tol is None else tol,
            lower_proof=infeasibility_proof(S, A, sol_d.values),
        )
    if not math.isfinite(lam_max):
        lam_max = 1e8 * lam_unit(m, sol_0.value(m), (sol_d, sol_0))
    search = _Search(m, tol, branching)
    search.margin = budget_margin(m, (sol_d, sol_0))  # blind to a pair far out (constraint_scale)
    search.statewise = not m.is_sparse  # the state-by-state search costs up to S robust evaluations
    for pi_c in cand_policies:
        if search.uhat(pi_c, None)[0] <= d0 + ftol:  # on the budget within float rounding: its certificate decides
            search.add(pi_c, None, "candidate")

    # the search tree, kept only for the exact pass over the lower end (_exact_lower)
    # (and as the proof a result keeps: Reference.lower_proof, also for a float lower end)
    keep_tree = certify is not None and not m.is_sparse

    def process(lo_: np.ndarray, hi_: np.ndarray, node: _Node | None
                ) -> tuple[float, tuple, _Lagrangian | None, BoxSolution | None]:
        """Bound one box: returns (lb or inf if pruned, its certificate, Lagrangian evals, uhat-minimiser)."""
        if node is None:
            sd = sol_d
            L = _Lagrangian(m, lo_, hi_, warm=(sol_0.policy, sol_0.kernel))
            L.grid_search(lam_max, 25, 40, 1e-10 * lam_max)  # relative to the multipliers' own range
        else:
            qd, Kd = node.warm_d[0], _warm_kernel(m, node.warm_d)
            sd = box_pi(m, m.constraint_costs, lo_, hi_, policy=greedy_fill(qd, lo_, hi_), kernel=Kd)
            if sd.lower(m) > d0 + ftol:
                if node.rec is not None:
                    node.rec.prune = (lo_, hi_, sd.values)
                return math.inf, (), None, None
            ql, Kl = node.warm_lag[0], _warm_kernel(m, node.warm_lag)
            L = _Lagrangian(m, lo_, hi_, warm=(greedy_fill(ql, lo_, hi_), Kl))
            L.local_search(node.lam, lam_max, 4, 6)
        e = L.best()
        lb, cert = e.bound, (lo_, hi_, e.lam, e.sol.values)
        search.mc_split = search.mc_basis = None
        if node is not None and search.mc_kern is not None and lb < search.incumbent - 0.5 * tol:
            b = mccormick_box(m, lo_, hi_, search.mc_kern, node.mc_basis)  # separate kernels (_bnb_mccormick)
            search.mc_boxes += 1
            search.mc_split, search.mc_basis = b.split, b.basis  # the split rule follows the LP's solution
            if b.bound - lb > MC_GAIN * (search.incumbent - lb):  # a real gain (for the switch-off rule)
                search.mc_better += 1
            if b.bound > lb:
                lb, cert = b.bound, (lo_, hi_, MC, b.data)
            if mccormick is not True and search.mc_boxes >= MC_PROBE and search.mc_better < MC_KEEP * search.mc_boxes:
                search.mc_kern = None  # it rarely gains: the shared bound and its split rule alone (the LP costs)
        if node is not None and node.lb > lb:
            lb, cert = node.lb, node.cert
        search.upper_search(L, sd)
        return lb, cert, L, sd

    root_lb, root_cert, L0, sd0 = process(lo, hi, None)
    if umin <= d0 + ftol:
        # the constraint's minimiser, also when it meets d0 only without the search's float margin (d0 = min
        # uhat, as choose_budget gives for a budget that does not bind) or its float uhat is a rounding above
        # d0: its exact certificate decides at the end
        search.add(sol_d.policy, None, "root")
    if tol is None:  # relative to the root bracket's size (and the data's), once: the same steps in any units
        tol = default_tol(m, root_lb, search.incumbent, sols=(sol_d,))
        search.tol = tol
    search.statewise = False
    search.mc_loss = math.nan
    root_best = L0.best()
    search.lam_ref = root_best.lam
    epi_status = "not run" if epigraph else "disabled"
    heuristic_after = min(3.0, 0.05 * time_limit)
    heuristics_done = False
    polish_spent = 0.0
    polish_budget = 0.15 * time_limit
    polished_at = math.inf

    def polish_best() -> None:
        nonlocal polish_spent, polished_at
        if not polish or not search.cands or search.incumbent >= polished_at:
            return
        if root_lb >= search.incumbent - 0.5 * tol or polish_spent >= polish_budget:
            return
        t_p = time.perf_counter()
        polished_at = search.incumbent
        search.polish(search.cands[0][1], t_p + min(polish_budget - polish_spent, 0.1 * time_limit))
        polished_at = search.incumbent
        polish_spent += time.perf_counter() - t_p

    search.source = "bnb"

    def heuristics() -> None:
        """The epigraph solver, then SLP from the best incumbent (once the bracket has not closed quickly)."""
        nonlocal heuristics_done, epi_status
        heuristics_done = True
        if epigraph:
            epi_status = _epigraph_incumbent(search, m, root_lb, epigraph_time if epigraph_time is not None
                                             else 0.2 * time_limit)
        polish_best()
        search.source = "bnb"
        if mccormick is not False and search.cands and mc_supported(m):
            search.mc_kern, search.mc_loss = _mccormick_switch(m, search.cands[0][1], root_best.lam, root_lb,
                                                               global_lower(), search.incumbent, mccormick is True)
    heap: list[tuple[float, int, _Node]] = []
    counter = itertools.count()
    closed_min = math.inf
    boxes = 1

    def close(lb: float, cert: tuple, rec: _Rec | None) -> None:
        nonlocal closed_min
        closed_min = min(closed_min, lb)
        if rec is not None:
            rec.lb, rec.cert = lb, cert

    def push_children(L: _Lagrangian, sd: BoxSolution, lo_: np.ndarray, hi_: np.ndarray, lb: float, cert: tuple,
                      rec: _Rec | None) -> None:
        kids = search.split(L, lo_, hi_)
        if not kids:  # a point box: its bound is exact
            close(lb, cert, rec)
            return
        e = L.best()
        w_lag, w_d = _warm(m, e.sol), _warm(m, sd)  # shared by the children
        if rec is not None:
            rec.lb, rec.cert, rec.kids, rec.cut = lb, cert, [], search.last_cut
        for clo, chi, side in kids:
            crec = None
            if rec is not None:
                crec = _Rec(lb, cert, clo, chi, side)
                rec.kids.append(crec)
            node = _Node(clo, chi, lb, e.lam, w_lag, w_d, cert, crec, search.mc_basis)
            heapq.heappush(heap, (lb, next(counter), node))

    def global_lower() -> float:
        return min(heap[0][0] if heap else math.inf, closed_min)

    if m.is_sparse and epigraph and root_lb < search.incumbent - 0.5 * tol:
        # sparse models: no branching, so the epigraph solver is the root's upper end (no SLP polish)
        search.source = "epigraph"
        epi_status = _epigraph_incumbent(search, m, root_lb, epigraph_time if epigraph_time is not None
                                         else 0.5 * time_limit)
        search.source = "bnb"
    root_rec = _Rec(root_lb, root_cert, lo, hi)
    if root_lb >= search.incumbent - 0.5 * tol or not branch:
        close(root_lb, root_cert, root_rec)
    else:
        push_children(L0, sd0, lo, hi, root_lb, root_cert, root_rec if keep_tree else None)
    pre: list[Any] = []  # the exact pass's second process (rcmdp_lp._bnb_prefetch), once started
    no_worker: list[str] = []  # why it could not start
    # "auto": only with a core to spare, and not inside a worker of the caller's own process pool
    # (a frozen application has no interpreter to start: no worker, as documented)
    use_worker = (exact_worker is not False and keep_tree and exact_lower and _EXACT_MAX_CHECKS is None
                  and prefetch_can_start() and (exact_worker is True or spare_core()))

    def feed(rec: _Rec) -> None:
        """Give the record's certificate (or prune) to the worker (each once)."""
        if rec.prune is not None:
            pre[0].submit(id(rec), PF_PRUNE, rec.prune)
        elif rec.cert:
            pre[0].submit(id(rec.cert[3]), PF_BOUND, rec.cert)

    def start_worker() -> None:
        nonlocal use_worker
        use_worker = False
        try:
            pre.append(Prefetch(m))
        except Exception as exc:  # noqa: BLE001 - no second process: the exact pass does all the work, as before
            no_worker.append(f"{type(exc).__name__}: {exc}")
            return
        queue = [root_rec]  # the tree so far, breadth first: about the order it was made in
        for rec in queue:
            feed(rec)
            if rec.kids:
                queue.extend(rec.kids)

    try:
        last_report = time.perf_counter()
        timed_out = False
        while heap:
            if search.incumbent - global_lower() <= 0.5 * tol:
                break
            if time.perf_counter() - t0 >= time_limit:
                timed_out = True
                break
            lb0, _, node = heapq.heappop(heap)
            if lb0 >= search.incumbent - 0.5 * tol:
                close(lb0, node.cert, None)  # its record keeps the bound it was pushed with
                continue
            lb, cert, L, sd = process(node.lo, node.hi, node)
            boxes += 1
            if not heuristics_done and time.perf_counter() - t0 >= heuristic_after:
                heuristics()
            elif heuristics_done and search.incumbent < polished_at:
                polish_best()
            if L is not None:
                if lb >= search.incumbent - 0.5 * tol:
                    close(lb, cert, node.rec)
                else:
                    push_children(L, sd, node.lo, node.hi, lb, cert, node.rec)
            if use_worker and time.perf_counter() - t0 >= (0.0 if exact_worker is True else PREFETCH_AFTER):
                start_worker()
            if pre and node.rec is not None:
                feed(node.rec)
            if progress is not None and time.perf_counter() - last_report >= progress_every:
                last_report = time.perf_counter()
                gl = global_lower()
                progress(BnBProgress(gl, search.incumbent, search.incumbent - gl, boxes, len(heap), last_report - t0))
        lower = max(global_lower(), root_lb) if (heap or math.isfinite(closed_min)) else root_lb
        if not math.isfinite(lower):  # every box pruned as infeasible after the root
            lower = root_lb
        lower_check = "float"
        lower_proof = None
        if m.is_sparse:
            from ._sparse_cert import sparse_supported

            if certify is not None and exact_lower and sparse_supported(m.ambiguity):
                from ._bnb_exact import exact_root_bound_csr, round_down

                lower = root_lb = round_down(exact_root_bound_csr(m, root_cert[2], root_cert[3]))
                lower_check = "exact-root"
        elif keep_tree and exact_lower:
            lower, root_lb, lower_check = _exact_lower(
                m, lower, root_lb, root_rec, exact_time if exact_time is not None else max(10.0, 0.25 * time_limit),
                pre=pre[0] if pre else None)
            if lower_check in ("exact-bnb", "exact-partial"):
                lower_proof = _tree_proof(m, root_rec)
                if lower_proof is None:  # not expected: then the lower end is only what check() can re-prove
                    lower, lower_check = root_lb, "exact-root"
        elif keep_tree and lower > root_lb:  # a float lower end raised by the search: the tree is its proof too
            lower_proof = _tree_proof(m, root_rec)
            if lower_proof is None:
                lower = root_lb
    finally:
        if pre:
            pre[0].close()
    why_not = pre[0].failed if pre else (no_worker[0] if no_worker else None)
    if pre or no_worker:
        _last_exact_pass["worker"] = "used" if why_not is None else f"failed: {why_not}"
    if why_not is not None:  # the result is as without it, only later: say why it did not help
        _warn_worker(f"the exact pass's second process did not help ({why_not}); the exact pass did the work "
                     "itself", 2)

    # certification of the best float candidates
    policy = None
    cert = ccert = None
    upper = upper_float = math.inf
    uncertified = certify is None
    source = None
    failed: list[tuple[float, np.ndarray]] = []  # better float candidates whose constraint certificate failed
    for val, pi, src in search.cands:
        if certify is None:
            policy, upper, upper_float, source = pi, val, val, src
            break
        c1 = certify(m, pi, which="constraint")
        if c1.verdict != "meets":
            failed.append((val, pi))
            continue
        c2 = certify(m, pi, which="cost")
        policy, cert, ccert, upper_float, source = pi, c1, c2, val, src
        upper = _round_up(Fraction(c2.upper))
        break
    if certify is not None and failed and upper - lower > tol:
        # The best candidates were on the budget (within float rounding) and their exact certificates refuted
        # them, e.g. a mixture exactly at d0 = min uhat + t (u_hi - u_lo): the search stopped on their float
        # values before a strictly feasible mixture beside them became the incumbent. Repair: the largest
        # mixture (1 - t) F + t pi_b with F the certified (or the uhat-minimising) policy and uhat at most
        # d0 - margin, then its certificates (docs/reference.md, "The search", step 5).
        base = policy if policy is not None else sol_d.policy
        target = m.budget - search.margin
        u_base, K_base = search.uhat(base, None)
        for val, pi_b in failed[:3] if u_base <= target else ():
            u_b = search.uhat(pi_b, None)[0]
            if u_b <= target:  # strictly feasible in floats yet refuted: no mixture to move along
                continue
            rep = search.falsi(base, u_base, K_base, pi_b, u_b)[0]  # the mixtures' regula falsi (step 2)
            if rep is None:
                continue
            c1 = certify(m, rep, which="constraint")
            if c1.verdict != "meets":
                continue
            c2 = certify(m, rep, which="cost")
            up = _round_up(Fraction(c2.upper))
            if up < upper:
                policy, cert, ccert, upper, source = rep, c1, c2, up, "repair"
                upper_float = float(m.initial @ robust_values(m, m.costs, rep, None)[0])
                break
    cap = cost_cap(m)  # a bound above every policy's cost claims infeasibility: capped (cost_cap)
    lower, root_lb = min(lower, cap), min(root_lb, cap)
    gap = upper - lower
    if policy is not None and not uncertified and lower_check.startswith("exact") and lower > upper:
        # both ends proven, so one of the proofs is wrong: claim nothing
        raise SolverError(f"internal inconsistency: the proven lower end {lower!r} is above the certified upper "
                          f"end {upper!r} ({lower_check}); nothing is claimed (please report this)")
    if policy is None:
        status = "no_feasible_policy"
    elif gap <= tol:
        status = "optimal"
    else:
        status = "time_limit" if timed_out else "incomplete"
    if uncertified and policy is not None:
        status += "_uncertified"  # one of UNCERTIFIED_STATUSES
    seconds = time.perf_counter() - t0
    if progress is not None:
        progress(BnBProgress(lower, upper, gap, boxes, len(heap), seconds))
    return Reference(
        lower=lower, upper=upper, policy=policy, gap=gap, status=status,
        method="lagrangian" if boxes == 1 else ("lagrangian+mccormick+bnb" if search.mc_boxes else "lagrangian+bnb"),
        certificate=cert, cost_certificate=ccert,
        upper_float=upper_float, lam=root_best.lam, lagrangian_lower=root_lb, min_constraint=umin,
        boxes=boxes, open_boxes=len(heap), seconds=seconds, upper_source=source or "none", epigraph=epi_status,
        lower_check=lower_check, root_values=np.array(root_cert[3]), lower_proof=lower_proof, tol=tol,
    )
