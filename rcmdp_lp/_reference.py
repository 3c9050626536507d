"""Reference optima: nominal MDP, nominal CMDP, robust MDP and Lagrangian lower bounds (issue 4).

* :func:`solve_mdp`: the nominal optimum by Howard's policy iteration.
* :func:`solve_cmdp`: the nominal constrained optimum by the Lagrangian dual
  and policy iteration (``rcmdp_lp._cmdp_pi``), or by the occupancy-measure
  LP (cvxpy + Clarabel; sparse models ``rcmdp_lp._sparse_cmdp``).
* :func:`solve_robust_mdp`: ``min_pi vhat^pi`` by robust policy iteration
  (s,a-rectangular sets: a deterministic optimal policy exists).
* :func:`lagrangian_bound` and :func:`best_lagrangian_bound`: the
  shared-adversary lower bound of docs/reference.md on the RCMDP optimum.

The certified bracket of the RCMDP itself is :func:`rcmdp_lp.reference_optimum`
(module ``_bnb``).
"""

from __future__ import annotations

import math
import time
from fractions import Fraction
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import sparse

from ._errors import ConvergenceError, SolverError
from ._evaluate import residual_floor
from ._mdp import policy_values
from ._lp import solve_lp
from ._mdp import BoxSolution, box_pi, full_box, lagrange_costs, robust_values
from ._model import RCMDP, WHICH
from ._validation import as_float_array, check_choice

__all__ = [
    "MDPSolution",
    "CMDPSolution",
    "RobustMDPSolution",
    "LagrangianBound",
    "solve_mdp",
    "solve_cmdp",
    "solve_robust_mdp",
    "lagrangian_bound",
    "best_lagrangian_bound",
]


#: The routes of :func:`solve_cmdp`.
CMDP_METHODS = ("auto", "lp", "pi")


def _check_model(model: Any) -> RCMDP:
    if not isinstance(model, RCMDP):
        raise ValueError(f"`model` must be an RCMDP, got {type(model).__name__}")
    return model


def _try_certify(model: RCMDP, policy: np.ndarray, which: str) -> Any:
    """``rcmdp_lp.certify(model, policy, which=which)``, or None if the module is not available."""
    try:
        from ._certify import certify
    except ImportError:
        return None
    return certify(model, policy, which=which)


# ---------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class MDPSolution:
    """Optimum of the nominal MDP for one stage cost.

    Attributes
    ----------
    value : float
        ``p0 . values``.
    values : ndarray, shape (S,)
        Optimal values ``v*`` (exact linear solve of the final policy).
    policy : ndarray, shape (S, A)
        A deterministic optimal policy (one-hot rows; first action on ties).
    status : str
        ``"optimal"``.
    method : str
        ``"howard-pi"``.
    which : str
        ``"cost"`` or ``"constraint"``.
    residual : float
        Bellman optimality residual ``||min_a [c + gamma P v] - v||_inf``.
    iterations : int
        Policy improvements.
    stage_scale : float
        ``max_s |c_pi(s)|``, the largest stage cost the policy pays
        (:func:`paid_scale`; ``max|c|`` if that is 0): the scale :meth:`ok`
        measures the residual against (1.0 for a solution built by hand).
    """

    value: float
    values: np.ndarray
    policy: np.ndarray
    status: str
    method: str
    which: str
    residual: float
    iterations: int
    stage_scale: float = 1.0

    def ok(self, tol: float = 1e-8) -> bool:
        """True when the status is optimal and the optimality residual is at most ``tol * stage_scale``.

        The residual bounds the values' error by ``residual / (1 - gamma)``, so
        the test is relative to the values' scale ``max|c| / (1 - gamma)``
        too; costs in other units pass or fail alike.
        """
        return self.status == "optimal" and self.residual <= tol * self.stage_scale


@dataclass(frozen=True)
class CMDPSolution:
    """Optimum of the nominal CMDP ``min c.x`` over occupancy measures with ``d.x <= d0``.

    Attributes
    ----------
    value : float
        The LP optimum ``c . x`` (``math.inf`` when infeasible).
    values : ndarray, shape (S,)
        Nominal cost values of ``policy`` (exact linear solve); all ``inf``
        when infeasible.
    policy : ndarray, shape (S, A)
        Randomised optimal policy ``pi(a|s) = x(s,a) / sum_b x(s,b)``. The
        LP route: states with (numerically) zero occupancy, ``sum_a x(s,a) <=
        1e-10 * sum x``, get the uniform distribution (any choice there leaves
        the value unchanged: the state is never reached from ``p0``), and
        probabilities ``<= 1e-9`` (interior-point noise) are set to 0 and the
        row renormalised; ``values`` are those of this cleaned policy. The
        Lagrangian route: the two deterministic policies' rows where they
        agree, bit for bit, and the ratio itself where they differ (states
        neither reaches keep the first one's action). When infeasible, the
        policy of the constraint-minimising occupancy.
    occupancy : ndarray, shape (S, A)
        The discounted occupancy measure ``x`` (sums to ``1/(1-gamma)``).
    multiplier : float
        Lagrange multiplier ``mu >= 0`` of the budget row (its dual value, in
        the units of the data; the Lagrangian route's ``lam``); ``nan`` when
        infeasible.
    status : str
        ``"optimal"`` or ``"infeasible"``.
    method : str
        ``"lagrangian-pi"`` (the Lagrangian dual by policy iteration),
        ``"occupancy-lp/clarabel"``, ``"occupancy-lp/highs"`` when Clarabel
        did not reach "optimal" and HiGHS solved the LP, or
        ``"occupancy-lp/highs-sparse"`` (a sparse model's LP).
    constraint_value : float
        ``d . x``: the nominal discounted constraint cost of the occupancy.
    min_constraint : float or None
        When infeasible, ``min d . x`` over the flow polytope (the smallest
        achievable constraint value, ``> d0``); else None.
    flow_residual : float
        ``||M x - p0||_inf`` of the returned occupancy.
    seconds : float
        Wall-clock time.
    policy_value : float
        ``p0 . values``: the exact nominal cost value of ``policy``
        (``inf`` when infeasible).
    policy_constraint : float
        The exact nominal constraint value of ``policy`` (linear solve).
    lower : float
        The Lagrangian lower bound at the multiplier,
        ``min_pi' v^pi'(c + mu d)(p0) - mu d0 <= value`` (weak duality),
        computed by Howard's policy iteration with a deflated (safe) value
        and its float rounding subtracted, independently of the route that
        produced the result; ``policy_value - lower`` bounds the
        suboptimality of ``policy``. ``nan`` when infeasible.
    cost_scale, constraint_scale : float
        ``max_s |c_pi(s)| / (1 - gamma)`` and ``max(max_s |d_pi(s)| / (1 -
        gamma), |d0|)`` for the returned policy (:func:`paid_scales`): the
        scales :meth:`ok` measures its tolerances against.
    """

    value: float
    values: np.ndarray
    policy: np.ndarray
    occupancy: np.ndarray
    multiplier: float
    status: str
    method: str
    constraint_value: float
    min_constraint: float | None
    flow_residual: float
    seconds: float
    policy_value: float = math.nan
    policy_constraint: float = math.nan
    lower: float = math.nan
    cost_scale: float = 0.0
    constraint_scale: float = 0.0
    budget: float = math.nan

    def gap(self) -> float:
        """``policy_value - lower``: a bound on how far ``policy`` is from optimal (``nan`` if infeasible)."""
        return float(self.policy_value - self.lower)

    def ok(self, tol: float = 1e-7) -> bool:
        """True for a verified optimum: every check below holds, relative to the data's scale.

        * the status is ``"optimal"`` and ``flow_residual <= tol`` (``p0`` is
          a distribution: this one has no unit);
        * ``policy`` attains the LP value: ``|policy_value - value| <=
          tol * cost_scale``;
        * ``policy`` is optimal: ``|policy_value - lower| <= tol *
          cost_scale`` (the Lagrangian bound is computed without the route
          that produced the result, and its float rounding is subtracted:
          where floats cannot resolve the optimum, the check fails rather
          than passes; a policy far below the bound gained it from breaking
          the budget within its tolerance, which a huge multiplier turns
          into a large gain, and fails too);
        * ``policy`` meets the budget: ``policy_constraint - d0 <= tol *
          constraint_scale``.
        """
        if self.status != "optimal":
            return False
        cs, ds = self.cost_scale, self.constraint_scale
        return bool(
            self.flow_residual <= tol
            and abs(self.policy_value - self.value) <= tol * cs
            and -tol * cs <= self.gap() <= tol * cs
            and self.policy_constraint - self.budget <= tol * ds
        )


@dataclass(frozen=True)
class RobustMDPSolution:
    """Optimum of the robust MDP ``min_pi vhat^pi`` for one stage cost.

    Attributes
    ----------
    value : float
        ``p0 . values``: the worst-case value of ``policy`` (float).
    values : ndarray, shape (S,)
        Robust values of ``policy`` (adversary policy iteration).
    policy : ndarray, shape (S, A)
        A deterministic robust-optimal policy.
    status : str
        ``"optimal"``.
    method : str
        ``"robust-pi"`` (robust policy iteration, exact adversary PI inside).
    which : str
        ``"cost"`` or ``"constraint"``.
    residual : float
        Robust Bellman **optimality** residual
        ``||min_a [c + gamma max_p p.v] - v||_inf`` (optimality evidence).
    lower : float
        ``p0 . (v - max(v - T v, 0)/(1-gamma))``: a lower bound on the
        optimum (deflation, docs/certificates.md), valid up to float rounding of
        ``T v``. ``value - lower`` bounds the suboptimality of ``policy``.
    kernel : ndarray, shape (S, A, S)
        The adversary's kernel for ``values``: ``values = v^policy_kernel``
        (one linear solve), worst against them up to adversary policy
        iteration's improvement threshold (docs/evaluation.md).
    iterations : int
        Policy improvements.
    certificate : Certificate or None
        ``rcmdp_lp.certify(model, policy, which=which)``: an exact bracket on
        ``vhat^policy(p0)``. None if not requested or the certificate module
        is not installed.
    seconds : float
    cost_scale : float
        ``max_s |c_pi(s)| / (1 - gamma)`` for the returned policy
        (:func:`paid_scale`): the scale :meth:`ok` measures the gap against
        (1.0 for a solution built by hand).
    """

    value: float
    values: np.ndarray
    policy: np.ndarray
    status: str
    method: str
    which: str
    residual: float
    lower: float
    kernel: np.ndarray
    iterations: int
    certificate: Any
    seconds: float
    cost_scale: float = 1.0

    def ok(self, tol: float = 1e-7) -> bool:
        """True when optimal, the gap bound ``value - lower`` is at most ``tol * cost_scale``, and, with a
        certificate, ``value`` is within ``tol * cost_scale`` of its exact bracket.

        The certificate is the independent route (exact arithmetic on the returned policy): the gap bound is
        computed from the same float iteration as ``value``, and an iteration that stops short (an
        unreachable state with costs of ``1e11`` made the adversary ignore gains of 0.3) is wrong in both
        together: ``value`` 8.39 with ``lower`` 8.39, for a policy whose exact worst case is 10.
        """
        if self.status != "optimal" or not self.value - self.lower <= tol * self.cost_scale:
            return False
        cert = self.certificate
        if cert is None:
            return True
        slack = tol * self.cost_scale
        return float(cert.lower) - slack <= self.value <= float(cert.upper) + slack


@dataclass(frozen=True)
class LagrangianBound:
    """The shared-adversary Lagrangian lower bound ``LB(lam)`` of docs/reference.md.

    ``LB(lam) = min_pi max_K v^pi_K(c + lam d)(p0) - lam d0 <= vhat^pi(p0)``
    for every policy ``pi`` with ``uhat^pi(p0) <= d0``.

    Attributes
    ----------
    value : float
        The bound at ``p0``, made safe against the float optimality residual
        and against rounding: ``p0 . values`` minus a rounding allowance
        ``16 (S + 10) eps (1 + gamma)/(1 - gamma) (max|v| + lam |d0|)``
        (negligible unless ``lam`` is huge).
    values : ndarray, shape (S,)
        Per-state bound ``w - lam d0`` with ``w = v - max(v - T v, 0)/(1-gamma)``
        a lower bound on the robust optimum of ``c + lam d`` (deflation).
    lam : float
        The multiplier (the maximiser found, for :func:`best_lagrangian_bound`).
    policy : ndarray, shape (S, A)
        A deterministic minimiser of the Lagrangian robust MDP at ``lam``.
    cost_value, constraint_value : float
        ``v^pi_K(c)(p0)`` and ``v^pi_K(d)(p0)`` of ``policy`` under the shared
        worst-case kernel ``K`` (not each one's own worst case);
        ``constraint_value - d0`` is the slope of the active piece of ``LB``.
    status : str
        ``"optimal"``; ``"infeasible"`` for :func:`best_lagrangian_bound` when
        even ``min_pi uhat^pi(p0) > d0`` (then ``value = inf``, ``lam = inf``
        and ``policy`` minimises ``uhat``).
    method : str
        ``"robust-pi"`` or ``"grid+golden"``.
    residual : float
        Robust Bellman optimality residual at ``lam``.
    evaluations : int
        Robust MDPs solved.
    lam_max : float
        Upper end of the searched interval (``lam`` for :func:`lagrangian_bound`).
    trace : tuple of (lam, bound) pairs
        Every evaluation, in order.
    """

    value: float
    values: np.ndarray
    lam: float
    policy: np.ndarray
    cost_value: float
    constraint_value: float
    status: str
    method: str
    residual: float
    evaluations: int
    lam_max: float
    trace: tuple = field(default=())


# ---------------------------------------------------------------------------
# 1. nominal MDP
# ---------------------------------------------------------------------------
def solve_mdp(model: RCMDP, *, which: str = "cost") -> MDPSolution:
    """Nominal optimum ``min_pi v^pi(p0)`` by exact (Howard) policy iteration.

    Evaluate the current deterministic policy exactly (``(I - gamma P^pi) v =
    c^pi``, LU), switch each state to ``argmin_a c(s,a) + gamma P[s,a] . v``
    where that improves by more than a relative ``1e-11``, repeat. Finite
    and exact up to the linear solves; the tests cross-check it against the
    primal LP ``max sum v s.t. v <= c + gamma P v`` (HiGHS).

    Parameters
    ----------
    model : RCMDP
        Its nominal transitions; the ambiguity set is ignored.
    which : {"cost", "constraint"}
        The stage cost to minimise.

    Returns
    -------
    MDPSolution

    References
    ----------
    Howard (1960); Puterman (1994), Section 6.4; docs/conventions.md.

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import RCMDP, solve_mdp
    >>> P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.0, 1.0]]])
    >>> m = RCMDP(transitions=P, costs=[[1.0, 2.0], [0.0, 0.5]], constraint_costs=[0.0, 1.0],
    ...           budget=5.0, gamma=0.9, initial=[1.0, 0.0])
    >>> r = solve_mdp(m)
    >>> r.policy.argmax(axis=1).tolist(), round(r.value, 6)
    ([1, 1], 6.829268)
    """
    model = _check_model(model)
    check_choice(which, "which", WHICH)
    c = model.stage_costs(which)
    lo, hi = full_box(model.S, model.A)
    sol = box_pi(model, c, lo, hi, robust=False)
    return MDPSolution(
        value=sol.value(model), values=sol.values, policy=sol.policy, status="optimal",
        method="howard-pi", which=which, residual=sol.residual, iterations=sol.iterations,
        stage_scale=paid_scale(model, sol.policy, c),
    )


# ---------------------------------------------------------------------------
# 2. nominal CMDP
# ---------------------------------------------------------------------------
def _flow_matrix(model: RCMDP) -> sparse.csr_matrix:
    """``M (S, S*A)`` with ``(M x)[s'] = sum_a x[s',a] - gamma sum_{s,a} P[s,a,s'] x[s,a]``."""
    S, A = model.S, model.A
    E = sparse.kron(sparse.identity(S, format="csr"), np.ones((1, A)), format="csr")
    Pf = sparse.csr_matrix(model.transitions.reshape(S * A, S))
    return (E - model.gamma * Pf.T).tocsr()


def _policy_from_occupancy(x: np.ndarray) -> np.ndarray:
    """``x / sum_a x`` with interior-point noise removed (see :class:`CMDPSolution`)."""
    occ = x.sum(axis=1)
    zero = occ <= 1e-10 * max(occ.sum(), 1e-300)
    pi = np.where(zero[:, None], 1.0 / x.shape[1], x / np.where(zero, 1.0, occ)[:, None])
    pi = np.where(pi <= 1e-9, 0.0, pi)
    return pi / pi.sum(axis=1, keepdims=True)


def _clarabel(prob, what: str, accept: tuple[str, ...] = ("optimal",)) -> tuple[str, str]:
    """Clarabel, then HiGHS (:func:`rcmdp_lp._lp.solve_lp`): ``(status, solver)``; raises SolverError."""
    return solve_lp(prob, what, accept)


def _mid_half(a: np.ndarray) -> tuple[float, float]:
    lo, hi = (float(a.min()), float(a.max())) if a.size else (0.0, 0.0)
    return 0.5 * (lo + hi), 0.5 * (hi - lo)


def _lp_units(model: RCMDP) -> tuple:
    """The occupancy LP's scaled units, shared by the dense and the sparse route (docs/reference.md).

    ``(cf, df, d0, c_mid, c_half, d_mid, d_half, cost_scale, constraint_scale, cs, rhs)``: flat costs,
    their midpoints and half-ranges, the value scales, the scaled cost ``cs`` in ``[-1, 1]`` and the
    flow right-hand side ``(1 - gamma) p0``.
    """
    g = model.gamma
    cf = model.costs.reshape(-1)
    df = model.constraint_costs.reshape(-1)
    d0 = float(model.budget)
    c_mid, c_half = _mid_half(cf)
    d_mid, d_half = _mid_half(df)
    cost_scale = float(np.max(np.abs(cf))) / (1.0 - g)
    constraint_scale = max(float(np.max(np.abs(df))) / (1.0 - g), abs(d0))
    cs = (cf - c_mid) / c_half if c_half > 0 else np.zeros_like(cf)
    rhs = (1.0 - g) * model.initial
    return cf, df, d0, c_mid, c_half, d_mid, d_half, cost_scale, constraint_scale, cs, rhs


def paid_scale(model: RCMDP, pi: np.ndarray, x: np.ndarray, kernel: Any = None) -> float:
    """``max_{s in R} |x_pi(s)|``, ``x_pi(s) = sum_a pi(s, a) x(s, a)``: the stage cost ``pi`` pays where it goes.

    ``R`` the states ``pi`` reaches from ``p0`` under ``kernel`` (default the nominal rows;
    :func:`rcmdp_lp._evaluate.reached_states`). ``max |x|`` over every pair when that is 0. Not ``max |x|``
    over every pair, nor over every state: one unused action of cost ``1e11`` (a "big M" that forbids it),
    or an unreachable state with such costs, made ``ok()``'s tolerance ``1e-7 * 1e12``, and it passed a
    constrained value of 0.85 for an optimum of 8.13, and a policy 2.6 times over its budget (internal).
    """
    top = _paid_top(model, pi, x, kernel)
    return top if top > 0 else (float(np.max(np.abs(x))) if x.size else 0.0)


def _paid_top(model: RCMDP, pi: np.ndarray, x: np.ndarray, kernel: Any = None) -> float:
    """``max_{s in R} |x_pi(s)|`` of :func:`paid_scale`, 0 when ``pi`` pays nothing where it goes (internal)."""
    from ._evaluate import reached_states

    K = model.transitions if kernel is None else kernel
    xp = np.sum(pi * x, axis=1)[reached_states(K, pi, model.initial)]
    return float(np.max(np.abs(xp))) if xp.size else 0.0


def paid_scales(model: RCMDP, pi: np.ndarray) -> tuple[float, float]:
    """``(cost_scale, constraint_scale)`` of a CMDP solution ``pi``: ``paid_scale / (1 - gamma)`` of ``c`` and of
    ``d``, the latter at least ``|d0|`` (internal)."""
    g = model.gamma
    return (paid_scale(model, pi, model.costs) / (1.0 - g),
            max(paid_scale(model, pi, model.constraint_costs) / (1.0 - g), abs(float(model.budget))))


#: Scaled units (data in [-1, 1]): how far below the budget the smallest
#: achievable constraint value must be before a failed LP is retried at the
#: boundary instead of being reported infeasible.
_BOUNDARY_TOL = 1e-9


def _lagrangian_lower(model: RCMDP, mu: float) -> float:
    """``min_pi v^pi(c + mu d)(p0) - mu d0`` from below, rounding included (docs/reference.md, "Nominal CMDP").

    Howard's policy iteration on ``L = c + mu (d - d_mid)`` (``d`` shifted by its midpoint, which is exact for
    a near-constant ``d`` and keeps ``mu d`` from swamping ``c``), in units where ``L`` is in ``[-1, 1]``,
    deflated by its Bellman residual; the constant ``mu (d_mid / (1 - gamma) - d0)`` in exact arithmetic.
    The float rounding of ``L``, of the residual's ``T v`` (``(S + A + 8) eps`` of the costs' and the
    values' size, divided by ``1 - gamma``, as in :func:`rcmdp_lp._evaluate.error_bound`), of the sums, and
    of the float rows against the model's exact meaning (each row divided by its exact sum, as certificates
    read it, so that ``v(k) = k / (1 - gamma)`` for a constant ``k`` and the shifts are exact) is subtracted,
    so the result is a lower bound also where floats cannot resolve the optimum (long horizons, huge
    multipliers); there it is loose, and :meth:`CMDPSolution.ok` fails.
    """
    if not math.isfinite(mu):
        # constraint costs near the float range's bottom (d x 2^-1030) put the multiplier above it
        raise SolverError(f"the Lagrange multiplier is not a finite float ({mu!r}): the constraint costs are too "
                          "small against the costs for float arithmetic (rescale the constraint costs and d0)")
    g = model.gamma
    d = model.constraint_costs
    d_mid = _mid_half(d)[0]
    dd = d - d_mid
    const = float(Fraction(mu) * (Fraction(d_mid) / (1 - Fraction(g)) - Fraction(model.budget)))
    cmag = float(np.max(np.abs(model.costs))) + mu * float(np.max(np.abs(dd)))  # before c + mu dd's rounding
    _, low = howard_lower(model, model.costs + mu * dd, cmag=cmag)
    return low + const - 4 * np.finfo(float).eps * abs(const)


def howard_lower(model: RCMDP, cost: np.ndarray, *, start: np.ndarray | None = None,
                 cmag: float | None = None) -> tuple[np.ndarray, float]:
    """A deterministic optimal policy of the nominal MDP for ``cost`` and ``min_pi v^pi(cost)(p0)`` from below.

    Howard's policy iteration (``box_pi`` over all policies) in units where ``cost`` is in ``[-1, 1]``, from
    ``start`` (a deterministic policy; default the greedy one), deflated by its Bellman residual and lowered by
    :func:`deflation_rounding` (``cmag``: the costs' size before their own rounding, default ``max|cost|``).
    Shared by the CMDP's Lagrangian bound and its Lagrangian route (``rcmdp_lp._cmdp_pi``).
    """
    g = model.gamma
    mid, half = _mid_half(cost)
    if half == 0.0:  # every policy is optimal: the first action
        policy = np.zeros(cost.shape)
        policy[:, 0] = 1.0
        val, vmag = mid / (1.0 - g), abs(mid) / (1.0 - g)
    else:
        lo, hi = full_box(model.S, model.A)
        sol = box_pi(model, (cost - mid) / half, lo, hi, robust=False, policy=start)
        policy = sol.policy
        val = half * sol.lower(model) + mid / (1.0 - g)
        vmag = half * float(np.max(np.abs(sol.lower_values))) + abs(mid) / (1.0 - g)
    cm = (float(np.max(np.abs(cost))) if cmag is None else cmag) + abs(mid)
    return policy, val - deflation_rounding(model, cm, vmag) - 4 * np.finfo(float).eps * abs(val)


def deflation_rounding(model: RCMDP, cmag: float, vmag: float) -> float:
    """The float rounding of a deflated policy-iteration bound ``v - max(v - T v, 0) / (1 - gamma)`` (nominal rows).

    ``cmag`` bounds the stage costs' size (with any shift), ``vmag`` the values'. ``T v`` is a sum over at most
    ``S`` next states, computed on costs that were shifted and scaled (three more roundings):
    :func:`rcmdp_lp._evaluate.residual_floor` with ``S + 3`` terms, divided by ``1 - gamma`` as the deflation
    divides it.
    The bound is about the model's exact meaning, each row divided by its exact sum (as certificates read it,
    ``rcmdp_lp._exact``), where ``v(k) = k / (1 - gamma)`` for a constant ``k`` holds exactly; the float rows'
    sums are off 1 by up to ``delta``, which moves the values by up to ``vmag delta / (1 - gamma)``.
    """
    eps = np.finfo(float).eps
    rows = model.rows_csr() if model.is_sparse else model.transitions.reshape(-1, model.S)
    delta = float(np.max(np.abs(np.asarray(rows.sum(axis=1)).reshape(-1) - 1.0))) + (model.S + 1) * eps
    return (residual_floor(model.S + 3, model.A, cmag, vmag) + vmag * delta) / (1.0 - model.gamma)


def solve_cmdp(model: RCMDP, *, method: str = "auto") -> CMDPSolution:
    """Nominal CMDP optimum: the Lagrangian dual by policy iteration, or the occupancy-measure LP.

    .. math::

        \\min_{x \\ge 0} \\; c \\cdot x \\quad \\text{s.t.} \\quad
        \\sum_a x(s',a) - \\gamma \\sum_{s,a} P(s'|s,a) x(s,a) = p_0(s') \\;\\forall s',
        \\qquad d \\cdot x \\le d_0.

    ``method="pi"`` (module ``rcmdp_lp._cmdp_pi``): with one budget row the
    optimum mixes the occupancies of two deterministic policies that are
    optimal for one multiplier ``lam``. Howard's policy iteration on ``c +
    lam d`` finds them, with ``lam`` moved by cutting planes on the concave,
    piecewise linear dual function; ``x = theta x_a + (1 - theta) x_b`` is
    put exactly on the budget. The policy is randomised where the two
    differ, and nowhere else; states the mixture never reaches keep ``a``'s
    action. Nothing is rounded away from it, which matters at long horizons
    (at ``gamma = 1 - 2^-30`` a probability of ``1e-10`` moves the values by
    a third). An infeasibility it reports is proven by the deflated lower
    bound of ``min_pi d``.

    ``method="lp"``: the LP in units where the answer does not depend on the
    data's: in ``y = (1 - gamma) x`` (a distribution over state-action
    pairs), with ``c`` and ``d`` shifted by their midpoints and scaled to
    ``[-1, 1]`` (a constant added to ``c`` or ``d`` adds the same constant
    to ``c.y``, since ``y`` sums to 1; the budget moves with ``d``). Value,
    constraint value and multiplier are mapped back to the data's units. If
    Clarabel does not reach "optimal", HiGHS solves the same LP (sparse
    models: HiGHS). Its policy is ``pi(a|s) = x(s,a) / sum_b x(s,b)``
    (randomised in at most one state generically); zero-occupancy states
    get the uniform distribution and probabilities ``<= 1e-9`` are cleaned
    away (see :class:`CMDPSolution`). From ``gamma`` of about ``1 - 1e-7``
    on, the flow equations' right-hand side ``(1 - gamma) p0`` is the size
    of the solvers' tolerances: the policy misses its value (``ok()`` is
    False), and at ``1 - 2^-30`` the solvers report the LP unbounded.

    ``method="auto"`` (default): the Lagrangian route, and the LP when its
    result does not re-check (``ok()`` False, and not a proven
    infeasibility) or it does not settle its multiplier; then the result of
    the two that re-checks, or the one with the smaller gap. Either way the
    result carries its own check, computed without the route that made it:
    the exact values of the policy and the Lagrangian lower bound at the
    multiplier (a separate Howard's policy iteration with the Bellman
    residual subtracted), so :meth:`CMDPSolution.ok` verifies optimality, not
    only feasibility. Measured (docs/reference.md, "Nominal CMDP"): the
    Lagrangian route was 1.7-71 times faster than the LP on 8 of the 10
    instances of ``validation/bench_cmdp.py`` (3-5 times slower on dense
    models with few next states per row), and the only one to re-check on
    a 10^4-state gridworld and at ``gamma = 1 - 1e-7``.

    An infeasible budget is not an error. In the LP, when it is not solved to
    optimality, a second LP gives ``min d.x`` over the flow polytope; if it
    exceeds ``d0`` the status is ``"infeasible"`` and ``min_constraint``
    holds it; if it is within ``1e-9`` (relative to the range of ``d``) of
    the budget, the first LP is solved again with the budget at that
    minimum (a budget on the boundary of what is achievable).

    Parameters
    ----------
    model : RCMDP
        Nominal transitions, costs, constraint costs, budget, ``p0``; the
        ambiguity set is ignored.
    method : {"auto", "pi", "lp"}, default "auto"
        The route (above). ``CMDPSolution.method`` says which one produced
        the result: ``"lagrangian-pi"``, ``"occupancy-lp/clarabel"``,
        ``"occupancy-lp/highs"`` or ``"occupancy-lp/highs-sparse"``.

    Returns
    -------
    CMDPSolution

    Raises
    ------
    SolverError
        ``"lp"``: neither Clarabel nor HiGHS solved an LP that has a
        solution; ``"auto"``: that, and the Lagrangian route did not settle.
    ConvergenceError
        ``"pi"``: the multiplier did not settle in 500 cutting-plane steps.

    References
    ----------
    Altman (1999), Constrained Markov Decision Processes, Ch. 3 and 12;
    Beutler and Ross (1985), "Optimal policies for controlled Markov chains
    with a constraint"; docs/reference.md (at radius 0 the Lagrangian bound
    is tight: LP duality).

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import RCMDP, solve_cmdp
    >>> P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.0, 1.0]]])
    >>> m = RCMDP(transitions=P, costs=[[1.0, 2.0], [0.0, 0.5]], constraint_costs=[0.0, 1.0],
    ...           budget=5.0, gamma=0.9, initial=[1.0, 0.0])
    >>> r = solve_cmdp(m)
    >>> r.status, round(r.value, 6), round(r.constraint_value, 6), round(r.multiplier, 6), r.ok()
    ('optimal', 7.579365, 5.0, 0.198413, True)
    >>> r.policy.round(4).tolist()
    [[0.9841, 0.0159], [0.0, 1.0]]
    """
    model = _check_model(model)
    check_choice(method, "method", CMDP_METHODS)
    from ._cmdp_pi import solve_cmdp_pi

    if method == "pi":
        return solve_cmdp_pi(model)
    if method == "lp":
        return _solve_cmdp_lp(model)
    # auto: the Lagrangian route first (faster on most models, and it re-checks at horizons where the LP does
    # not); the LP when its result does not re-check or it did not settle. An infeasibility it reports is proven
    # (a deflated bound, rounding included).
    try:
        alt = solve_cmdp_pi(model)
    except (ConvergenceError, SolverError) as exc:
        alt, failure = None, exc
    if alt is not None and (alt.ok() or alt.status == "infeasible"):
        return alt
    try:
        lp = _solve_cmdp_lp(model)
    except SolverError as exc:
        if alt is None:
            raise SolverError(f"{exc}; the Lagrangian route (method='pi') did not settle either: {failure}") from None
        return alt
    if alt is None or lp.ok():
        return lp
    if lp.status == "optimal" and (alt.status != "optimal" or abs(lp.gap()) < abs(alt.gap())):
        return lp
    return alt


def _solve_cmdp_lp(model: RCMDP) -> CMDPSolution:
    """The occupancy LP of :func:`solve_cmdp` (dense: cvxpy, Clarabel then HiGHS; sparse: HiGHS)."""
    if model.is_sparse:  # CSR rows, HiGHS (rcmdp_lp._sparse_cmdp)
        from ._sparse_cmdp import solve_cmdp_sparse

        return solve_cmdp_sparse(model)
    import cvxpy as cp  # imported here: it costs about a second and most callers never need it

    t0 = time.perf_counter()
    S, A, g = model.S, model.A, model.gamma
    M = _flow_matrix(model)
    cf, df, d0, c_mid, c_half, d_mid, d_half, cost_scale, constraint_scale, cs, rhs = _lp_units(model)
    what = f"the occupancy LP (S={S}, A={A})"

    def flow_lp(obj: np.ndarray, budget_row: float | None, label: str):
        y = cp.Variable(S * A, nonneg=True)
        cons = [M @ y == rhs]
        if budget_row is not None:
            cons.append(((df - d_mid) / d_half) @ y <= budget_row)
        prob = cp.Problem(cp.Minimize(obj @ y), cons)
        status, solver = _clarabel(prob, label, accept=("optimal", "infeasible", "infeasible_inaccurate"))
        return prob, y, cons, status, solver

    # the budget in scaled units; the ball [-1, 1] of d'.y is covered at |b| >= 1
    if d_half > 0:
        b = float(np.clip(((1.0 - g) * d0 - d_mid) / d_half, -2.0, 2.0))
        feasible_const = None
    else:  # constant d: d.x = d_mid / (1 - gamma) for every occupancy
        b = None
        feasible_const = d_mid <= (1.0 - g) * d0 + 1e-12 * max(abs(d_mid), (1.0 - g) * abs(d0))
    if feasible_const is not False:
        prob, y, cons, status, solver = flow_lp(cs, b, what)
        if status != cp.OPTIMAL and b is not None:
            # infeasible, or inaccurate at the boundary: decide with the always-feasible LP min d'.y
            prob2, y2, _, st2, solver2 = flow_lp((df - d_mid) / d_half, None, "the constraint-minimising occupancy LP")
            if st2 != cp.OPTIMAL:
                raise SolverError(f"{solver2} returned status {st2!r} on the constraint-minimising occupancy LP, expected 'optimal'")
            dmin = float(prob2.value)
            if dmin <= b + _BOUNDARY_TOL:
                b = max(b, dmin)
                prob, y, cons, status, solver = flow_lp(cs, b, what + " at the achievable boundary")
                if status != cp.OPTIMAL:
                    raise SolverError(
                        f"{solver} returned status {status!r} on {what} although min d.x <= d0 (scaled "
                        f"{dmin:.3g} <= {b:.3g}), expected 'optimal'"
                    )
            else:
                status = "infeasible"
                prob, y, solver = prob2, y2, solver2
        if status == cp.OPTIMAL:
            yv = np.clip(np.asarray(y.value, dtype=np.float64), 0.0, None)
            xv = (yv / (1.0 - g)).reshape(S, A)
            pi = _policy_from_occupancy(xv)
            v = policy_values(model.transitions, model.costs, pi, g)
            vd = policy_values(model.transitions, model.constraint_costs, pi, g)
            paid = paid_scales(model, pi)
            mu = 0.0
            if b is not None and c_half > 0:
                mu = float(max(float(cons[1].dual_value), 0.0)) * c_half / d_half
            value = (c_mid + c_half * float(cs @ yv)) / (1.0 - g) if c_half > 0 else c_mid / (1.0 - g)
            cval = (d_mid + d_half * float(((df - d_mid) / d_half) @ yv)) / (1.0 - g) if d_half > 0 else d_mid / (1.0 - g)
            return CMDPSolution(
                value=float(value), values=v, policy=pi, occupancy=xv, multiplier=mu, status="optimal",
                method=f"occupancy-lp/{solver.lower()}", constraint_value=float(cval), min_constraint=None,
                flow_residual=float(np.max(np.abs(M @ xv.reshape(-1) - model.initial))),
                seconds=time.perf_counter() - t0, policy_value=float(model.initial @ v),
                policy_constraint=float(model.initial @ vd), lower=float(_lagrangian_lower(model, mu)),
                cost_scale=paid[0], constraint_scale=paid[1], budget=d0,
            )
        if status != "infeasible" or b is None:
            # a constant d has no budget row: the LP is the flow polytope, which is never empty, so "infeasible"
            # is the solver's numerical failure (seen at gamma = 1 - 1e-9), not a verdict
            raise SolverError(f"{solver} returned status {status!r} on {what}, expected 'optimal' (its constraints "
                              "always have a solution; near gamma = 1 use method='pi')")
        yv = np.clip(np.asarray(y.value, dtype=np.float64), 0.0, None)
    else:
        prob2, y2, _, st2, solver = flow_lp(np.zeros(S * A), None, "the flow polytope")
        if st2 != cp.OPTIMAL:
            raise SolverError(f"{solver} returned status {st2!r} on the flow polytope, expected 'optimal'")
        yv = np.clip(np.asarray(y2.value, dtype=np.float64), 0.0, None)
    xv = (yv / (1.0 - g)).reshape(S, A)
    pi = _policy_from_occupancy(xv)
    vd = policy_values(model.transitions, model.constraint_costs, pi, g)
    if d_half > 0:
        dmin_value = (d_mid + d_half * float(((df - d_mid) / d_half) @ yv)) / (1.0 - g)
    else:
        dmin_value = d_mid / (1.0 - g)
    return CMDPSolution(
        value=math.inf, values=np.full(S, math.inf), policy=pi, occupancy=xv,
        multiplier=math.nan, status="infeasible", method=f"occupancy-lp/{solver.lower()}",
        constraint_value=float(dmin_value), min_constraint=float(dmin_value),
        flow_residual=float(np.max(np.abs(M @ xv.reshape(-1) - model.initial))),
        seconds=time.perf_counter() - t0, policy_value=math.inf, policy_constraint=float(model.initial @ vd),
        lower=math.nan, cost_scale=cost_scale, constraint_scale=constraint_scale, budget=d0,
    )


# ---------------------------------------------------------------------------
# 3. robust MDP
# ---------------------------------------------------------------------------
def solve_robust_mdp(model: RCMDP, *, which: str = "cost", certified: bool = True) -> RobustMDPSolution:
    """Robust optimum ``min_pi max_{K in P} v^pi_K(p0)`` by robust policy iteration.

    Evaluate the current deterministic policy robustly and exactly (adversary
    policy iteration, docs/evaluation.md), switch each state to
    ``argmin_a c(s,a) + gamma max_{p in P_sa} p . v`` where that improves by
    more than a relative ``1e-11``, repeat. With an s,a-rectangular set the
    robust Bellman optimality operator
    ``(T v)(s) = min_a [c(s,a) + gamma max_p p.v]`` is a monotone
    contraction whose fixed point is attained by a deterministic policy; the
    iteration visits deterministic policies with decreasing robust values,
    so it terminates (Iyengar 2005). Optimality evidence: the residual
    ``||T v - v||_inf`` and the lower bound ``lower`` (deflation). With an
    s-rectangular set (:class:`rcmdp_lp.SRectL1Ball`) the improvement step
    solves the per-state min-max exactly by an LP and the optimal policy may
    be randomised (docs/sets.md, "s-rectangular L1").

    Parameters
    ----------
    model : RCMDP
    which : {"cost", "constraint"}
        ``"constraint"`` gives ``min_pi uhat^pi(p0)`` (is the budget
        achievable at all?).
    certified : bool, default True
        Attach ``rcmdp_lp.certify(model, policy, which=which)`` (exact
        rational bracket of the policy's worst-case value). The return type
        is the same either way (``certificate=None`` when False).

    Returns
    -------
    RobustMDPSolution

    References
    ----------
    Iyengar (2005), "Robust dynamic programming"; Nilim and El Ghaoui (2005);
    docs/evaluation.md and docs/certificates.md; the paper, Section 2.

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import RCMDP, L1Ball, solve_robust_mdp
    >>> P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.0, 1.0]]])
    >>> m = RCMDP(transitions=P, costs=[[1.0, 2.0], [0.0, 0.5]], constraint_costs=[0.0, 1.0],
    ...           budget=5.0, gamma=0.9, initial=[1.0, 0.0], ambiguity=L1Ball(0.2))
    >>> r = solve_robust_mdp(m, certified=False)
    >>> r.policy.argmax(axis=1).tolist(), round(r.value, 6), r.ok()
    ([1, 1], 8.47561, True)
    """
    model = _check_model(model)
    check_choice(which, "which", WHICH)
    if model.ambiguity.rectangularity == "none":
        raise ValueError("solve_robust_mdp needs a rectangular ambiguity set (robust policy iteration), got a "
                         f"{type(model.ambiguity).__name__}: over a scenario set the robust optimum is not a "
                         "fixed point; use rcmdp_pg.train (docs/sets.md, 'Scenario sets')")
    if not isinstance(certified, (bool, np.bool_)):
        raise ValueError(f"`certified` must be a bool, got {certified!r}")
    t0 = time.perf_counter()
    lo, hi = full_box(model.S, model.A)
    c = model.stage_costs(which)
    sol = box_pi(model, c, lo, hi, worst_kernel=False)
    cert = _try_certify(model, sol.policy, which) if certified else None
    return RobustMDPSolution(
        value=sol.value(model), values=sol.values, policy=sol.policy, status="optimal", method="robust-pi",
        which=which, residual=sol.residual, lower=sol.lower(model), kernel=sol.kernel,
        iterations=sol.iterations, certificate=cert, seconds=time.perf_counter() - t0,
        cost_scale=paid_scale(model, sol.policy, c, sol.kernel) / (1.0 - model.gamma),
    )


# ---------------------------------------------------------------------------
# 4. Lagrangian bounds
# ---------------------------------------------------------------------------
def _check_sparse_set(model: RCMDP, who: str) -> None:
    """Sparse models: the set must have worst cases on CSR rows (docs/sparse.md); it raises otherwise."""
    if model.is_sparse:
        model.ambiguity.check_sparse(who)


def _check_lam(lam: Any, name: str = "lam") -> float:
    x = float(as_float_array(lam, name, shape=(), nonnegative=True))
    return x


@dataclass
class _LagEval:
    lam: float
    sol: BoxSolution
    bound: float


class _Lagrangian:
    """Cached evaluations of ``LB_B(lam)`` on one box ``B`` (internal; docs/reference.md).

    Warm-starts each solve from the evaluated ``lam`` nearest to the new one.
    """

    def __init__(self, model: RCMDP, lo: np.ndarray, hi: np.ndarray, warm: tuple | None = None):
        self.model, self.lo, self.hi = model, lo, hi
        self.evals: list[_LagEval] = []
        self.warm = warm  # (policy inside the box, kernel)

    def __call__(self, lam: float) -> float:
        m = self.model
        for e in self.evals:
            if e.lam == lam:
                return e.bound
        if self.evals:
            near = min(self.evals, key=lambda e: abs(e.lam - lam)).sol
            pi0, K0 = near.policy, near.kernel
        elif self.warm is not None:
            pi0, K0 = self.warm
        else:
            pi0, K0 = None, None
        sol = box_pi(m, lagrange_costs(m, lam), self.lo, self.hi, policy=pi0, kernel=K0)
        bound = float(sol.lower(m) - lam * m.budget - rounding_allowance(m, sol.values, lam))
        self.evals.append(_LagEval(lam, sol, bound))
        return bound

    def best(self) -> _LagEval:
        return max(self.evals, key=lambda e: e.bound)

    def golden(self, a: float, b: float, iters: int, xtol: float) -> None:
        """Golden-section refinement on ``[a, b]`` (LB need not be unimodal: the best point seen is kept)."""
        gr = (math.sqrt(5.0) - 1.0) / 2.0
        x1, x2 = b - gr * (b - a), a + gr * (b - a)
        f1, f2 = self(x1), self(x2)
        for _ in range(iters):
            if b - a <= xtol:
                break
            if f1 >= f2:
                b, x2, f2 = x2, x1, f1
                x1 = b - gr * (b - a)
                f1 = self(x1)
            else:
                a, x1, f1 = x1, x2, f2
                x2 = a + gr * (b - a)
                f2 = self(x2)

    def grid_search(self, lam_max: float, n_grid: int, refine: int, xtol: float) -> _LagEval:
        """Grid on ``[0, lam_max]`` (0, a linear and a geometric part), then golden section around the best."""
        n_lin = max(n_grid // 2, 2)
        n_geo = max(n_grid - n_lin, 1)
        lams = np.unique(np.concatenate([np.linspace(0.0, lam_max, n_lin), lam_max * np.geomspace(1e-4, 1.0, n_geo)]))
        for lam in lams:
            self(float(lam))
        i = int(np.argmax([self(float(l)) for l in lams]))
        a = float(lams[max(i - 1, 0)])
        b = float(lams[min(i + 1, lams.size - 1)])
        if b > a and refine > 0:
            self.golden(a, b, refine, xtol)
        return self.best()

    def local_search(self, lam0: float, lam_max: float, n_expand: int, refine: int) -> _LagEval:
        """Evaluate ``0`` and ``lam0``; from the better one, step in the direction of the active slope
        while the bound improves (doubling steps), then golden section on the last bracket."""
        m = self.model
        f_zero = self(0.0)
        f_lam = self(lam0)
        if f_zero > f_lam:
            lam0, f0 = 0.0, f_zero
        else:
            f0 = f_lam
        e0 = next(e for e in self.evals if e.lam == lam0)
        K, pi = e0.sol.kernel, e0.sol.policy
        slope = float(m.initial @ policy_values(K, m.constraint_costs, pi, m.gamma)) - m.budget
        step = max(0.5 * lam0, 1e-3 * lam_max)  # lam_max > 0: floored at 1e-6 lam_unit
        direction = 1.0 if slope > 0 else -1.0
        prev, cur, fcur = lam0, lam0, f0
        a, b = lam0, lam0
        for _ in range(n_expand):
            nxt = min(max(cur + direction * step, 0.0), lam_max)
            if nxt == cur:
                break
            fn = self(nxt)
            if fn <= fcur:
                a, b = sorted((prev, nxt))
                break
            prev, cur, fcur = cur, nxt, fn
            a, b = sorted((prev, cur))
            step *= 2.0
        if b > a and refine > 0:
            self.golden(a, b, refine, 1e-12 * lam_max)
        return self.best()


def _as_bound(model: RCMDP, e: _LagEval, *, method: str, evaluations: int, lam_max: float, trace: tuple,
              status: str = "optimal") -> LagrangianBound:
    sol = e.sol
    K, pi, g = sol.kernel, sol.policy, model.gamma
    vc = policy_values(K, model.costs, pi, g)
    vd = policy_values(K, model.constraint_costs, pi, g)
    return LagrangianBound(
        value=e.bound, values=sol.lower_values - e.lam * model.budget, lam=e.lam, policy=pi,
        cost_value=float(model.initial @ vc), constraint_value=float(model.initial @ vd), status=status,
        method=method, residual=sol.residual, evaluations=evaluations, lam_max=lam_max, trace=trace,
    )


def lagrangian_bound(model: RCMDP, lam: float) -> LagrangianBound:
    """The shared-adversary Lagrangian lower bound ``LB(lam)`` on the RCMDP optimum (docs/reference.md).

    For every ``lam >= 0`` and every policy ``pi`` with ``uhat^pi(p0) <= d0``:
    ``vhat^pi(p0) >= max_K [v^pi_K(c) + lam (v^pi_K(d) - d0)] >= LB(lam)``, with

    ``LB(lam) = min_pi max_K v^pi_K(c + lam d)(p0) - lam d0``,

    a robust MDP with one shared adversary and cost ``c + lam d``, solved by
    robust policy iteration (deterministic minimiser). The reported value
    subtracts the optimality residual (``values`` in
    :class:`LagrangianBound`), so it is a bound up to float rounding.
    Sparse models: policy iteration on the CSR rows, same deflation and
    allowance (docs/reference.md, "Sparse models").

    Parameters
    ----------
    model : RCMDP
    lam : float
        The multiplier, ``>= 0``.

    Returns
    -------
    LagrangianBound

    References
    ----------
    docs/reference.md; the paper, Section 3 (its Lagrangian).

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import RCMDP, L1Ball, lagrangian_bound
    >>> P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.0, 1.0]]])
    >>> m = RCMDP(transitions=P, costs=[[1.0, 2.0], [0.0, 0.5]], constraint_costs=[0.0, 1.0],
    ...           budget=5.0, gamma=0.9, initial=[1.0, 0.0], ambiguity=L1Ball(0.2))
    >>> round(lagrangian_bound(m, 0.0).value, 6), round(lagrangian_bound(m, 1.0).value, 6)
    (8.47561, 5.0)
    """
    model = _check_model(model)
    _check_sparse_set(model, "lagrangian_bound")
    lam = _check_lam(lam)
    lo, hi = full_box(model.S, model.A)
    L = _Lagrangian(model, lo, hi)
    L(lam)
    e = L.evals[0]
    return _as_bound(model, e, method="robust-pi", evaluations=1, lam_max=lam, trace=((lam, e.bound),))


def rounding_allowance(model: RCMDP, values: np.ndarray, lam: float) -> float:
    """Float-rounding allowance subtracted from every Lagrangian bound (internal).

    ``LB(lam)`` is a difference of numbers of size ``|v| + lam |d0|``; for
    large ``lam`` (a budget near ``min uhat``) the cancellation loses about
    ``cond * eps`` of that size, with ``cond <= (1 + gamma)/(1 - gamma)`` the
    condition number of ``I - gamma P``. The allowance is
    ``16 (S + 10) eps cond (max|v| + lam |d0|)``: 1.4e-11 at ``S = 10``,
    ``gamma = 0.9`` and values of order 10 (about 6e-9 on the study's
    inventory), so it only matters where the bound would otherwise be noise.
    """
    g = model.gamma
    scale = float(np.max(np.abs(values))) + lam * abs(model.budget)
    return 16.0 * (model.S + 10) * np.finfo(float).eps * (1.0 + g) / (1.0 - g) * scale


def constraint_scale(model: RCMDP, sols: tuple = ()) -> float:
    """The scale of the constraint's values, ``s_d = |d0| + max|d| / (1 - gamma)`` (internal).

    Every ``uhat^pi(p0)`` lies in ``[-max|d|, max|d|] / (1 - gamma)``, so float
    margins on the budget are taken relative to ``s_d``: the same problem in
    other units (``d`` and ``d0`` scaled together) gets the same answer. Zero
    only when ``d = 0`` and ``d0 = 0``, where every comparison is exact.

    ``sols`` (box solutions of the model, e.g. the minimisers of ``uhat`` and of ``vhat``): where ``s_d`` is
    more than ``1e3`` times the local scale ``|d0| + max_sol paid_scale(d) / (1 - gamma)`` (the constraint
    costs those policies pay where they go, :func:`paid_scale`), the local one. One unused pair of constraint
    cost ``1e11`` (a "big M") made ``s_d`` ``1e12``: an infeasible budget (``min uhat = 10 > d0 = 9``) passed
    the feasibility test by a slack of 100 and was searched to the time limit, the incumbents had to lie
    1,000 below the budget, and the multipliers' cap fell below the optimum's. Where no pair is that far out
    (every packaged domain) this is ``s_d`` itself.
    """
    d0 = abs(float(model.budget))
    full = d0 + float(np.max(np.abs(model.constraint_costs))) / (1.0 - model.gamma)
    return _unless_far_out(model, full, sols, model.constraint_costs, d0)


def _unless_far_out(model: RCMDP, full: float, sols: tuple, x: np.ndarray, base: float = 0.0) -> float:
    """``full``, or ``local = base + max_sol max_{s in R} |x_pi(s)| / (1 - gamma)`` (what the box solutions
    ``sols`` pay of the cost ``x`` where they go, :func:`_paid_top`) when ``full`` exceeds it more than ``1e3``
    times (the rule of :func:`rcmdp_lp._firstorder.model_scale`): a scale from every pair, unless an outlier
    sets it. ``full`` itself without ``sols`` (internal)."""
    from ._firstorder import _FORBIDDEN_RATIO

    if not sols:
        return full
    local = base + max(_paid_top(model, s.policy, x, s.kernel) for s in sols) / (1.0 - model.gamma)
    return local if local > 0 and full > _FORBIDDEN_RATIO * local else full


def feasibility_tol(model: RCMDP, sols: tuple = ()) -> float:
    """Float slack ``1e-10 s_d`` before ``min uhat > d0`` counts as proven (internal; :func:`constraint_scale`).

    The deflated lower bounds are exact only up to float rounding of the
    Bellman operator; a budget equal to ``min_pi uhat^pi(p0)`` must not be
    declared infeasible by one unit in the last place. ``sols`` as for :func:`constraint_scale`.
    """
    return 1e-10 * constraint_scale(model, sols)


def lam_unit(model: RCMDP, v0: float, sols: tuple = ()) -> float:
    """The multipliers' unit, ``(|v0| + max|c| / (1 - gamma)) / s_d`` (cost per unit of constraint; internal).

    The floor and the cap of :func:`default_lam_max` are multiples of it, so that the same model in other
    units of either cost searches the same multipliers (a floor of ``1e-6 (1 + |v0|)`` was 1000 times the
    useful range with costs of order 1e-9). ``s_d = 0`` (no constraint at all) counts as 1. With ``sols``
    both scales come from :func:`constraint_scale`'s rule (the costs those policies pay, where a pair far
    out would set the scale over every pair).
    """
    s_d = constraint_scale(model, sols)
    full = _unless_far_out(model, float(np.max(np.abs(model.costs))) / (1.0 - model.gamma), sols, model.costs)
    cost = abs(float(v0)) + full
    return (cost if cost > 0 else 1.0) / (s_d if s_d > 0 else 1.0)


def budget_margin(model: RCMDP, sols: tuple = ()) -> float:
    """Float margin ``1e-9 s_d`` below ``d0`` for incumbents, so that their certificates succeed (internal;
    ``sols`` as for :func:`constraint_scale`)."""
    return 1e-9 * constraint_scale(model, sols)


def default_lam_max(model: RCMDP, lo: np.ndarray | None = None, hi: np.ndarray | None = None) -> tuple[float, BoxSolution, BoxSolution]:
    """A multiplier beyond which ``LB(lam) < LB(0)`` (internal).

    With ``pi_d`` minimising ``uhat`` (value ``u_d < d0``) and ``v_0 = LB(0)``:
    ``LB(lam) <= vhat^{pi_d} + lam (u_d - d0) < v_0`` for
    ``lam > (vhat^{pi_d} - v_0) / (d0 - u_d)``. Returns ``(lam_max, sol_d, sol_0)``;
    ``lam_max = inf`` when ``min uhat >= d0``. Floored at ``1e-6`` and capped at ``1e8`` times
    :func:`lam_unit`.
    """
    if lo is None:
        lo, hi = full_box(model.S, model.A)
    sol_d = box_pi(model, model.constraint_costs, lo, hi)
    sol_0 = box_pi(model, model.costs, lo, hi)
    u_d = sol_d.value(model)
    v0 = sol_0.lower(model)
    slack = model.budget - u_d
    if slack <= 0:
        return math.inf, sol_d, sol_0
    vc_d, _ = robust_values(model, model.costs, sol_d.policy, sol_d.kernel)
    unit = lam_unit(model, v0, (sol_d, sol_0))
    lam_max = (float(model.initial @ vc_d) - v0) / slack
    return float(min(max(1.05 * lam_max, 1e-6 * unit), 1e8 * unit)), sol_d, sol_0


def best_lagrangian_bound(
    model: RCMDP,
    *,
    lam_max: float | None = None,
    grid: int = 25,
    refine: int = 40,
    xtol: float = 1e-10,
) -> LagrangianBound:
    """The best shared-adversary Lagrangian bound ``max_{lam >= 0} LB(lam)`` (docs/reference.md).

    ``LB`` need not be concave in ``lam`` (a minimum over policies of convex
    functions of ``lam``), so the search is global-then-local: ``LB`` on a
    grid over ``[0, lam_max]`` (``grid // 2`` equispaced points plus a
    geometric part ``lam_max * geomspace(1e-4, 1)``, and 0), then golden
    section on the interval between the best grid point's neighbours. Every
    evaluated ``lam`` gives a valid bound, and the best one is returned, so a
    non-unimodal ``LB`` can only make the bound weaker, never wrong.

    Default ``lam_max``: with ``pi_d`` the ``uhat``-minimiser (``u_d < d0``),
    ``LB(lam) <= vhat^{pi_d} + lam (u_d - d0)`` falls below ``LB(0)`` once
    ``lam > (vhat^{pi_d} - LB(0)) / (d0 - u_d)``; 1.05 times that (floored at
    ``1e-6`` and capped at ``1e8`` times the multipliers' unit
    ``(|LB(0)| + max|c| / (1 - gamma)) / s_d``, so the same in any units). If ``min_pi uhat^pi(p0) > d0 + 1e-10 s_d``
    (with the deflated lower bound) the RCMDP is infeasible and ``LB -> inf``: the
    result has status ``"infeasible"``, ``value = lam = inf``.

    Parameters
    ----------
    model : RCMDP
    lam_max : float, optional
        Upper end of the search interval (``> 0``).
    grid : int, default 25
        Number of grid points (>= 3).
    refine : int, default 40
        Golden-section iterations.
    xtol : float, default 1e-10
        Golden-section interval tolerance, relative to ``lam_max`` (the multipliers' own scale).

    Returns
    -------
    LagrangianBound
        ``method = "grid+golden"``; ``trace`` holds every ``(lam, LB(lam))``.

    References
    ----------
    docs/reference.md; Kitamura et al. (ICLR 2025) on the duality gap.

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import RCMDP, L1Ball, best_lagrangian_bound
    >>> P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.0, 1.0]]])
    >>> m = RCMDP(transitions=P, costs=[[1.0, 2.0], [0.0, 0.5]], constraint_costs=[0.0, 1.0],
    ...           budget=5.0, gamma=0.9, initial=[1.0, 0.0], ambiguity=L1Ball(0.2))
    >>> b = best_lagrangian_bound(m)
    >>> round(b.lam, 4), round(b.value, 4)
    (0.1984, 9.0079)
    """
    model = _check_model(model)
    _check_sparse_set(model, "best_lagrangian_bound")
    if not isinstance(grid, (int, np.integer)) or grid < 3:
        raise ValueError(f"`grid` must be an integer >= 3, got {grid!r}")
    if not isinstance(refine, (int, np.integer)) or refine < 0:
        raise ValueError(f"`refine` must be an integer >= 0, got {refine!r}")
    xtol = float(as_float_array(xtol, "xtol", shape=(), positive=True))
    if lam_max is not None:
        lam_max = float(as_float_array(lam_max, "lam_max", shape=(), positive=True))
    lo, hi = full_box(model.S, model.A)
    auto, sol_d, sol_0 = default_lam_max(model, lo, hi)
    if sol_d.lower(model) > model.budget + feasibility_tol(model, (sol_d, sol_0)):
        sol = sol_d
        return LagrangianBound(
            value=math.inf, values=np.full(model.S, math.inf), lam=math.inf, policy=sol.policy,
            cost_value=math.nan, constraint_value=sol.value(model), status="infeasible", method="grid+golden",
            residual=sol.residual, evaluations=2, lam_max=math.inf, trace=(),
        )
    if lam_max is None:
        lmax = auto if math.isfinite(auto) else 1e8 * lam_unit(model, sol_0.value(model), (sol_d, sol_0))
    else:
        lmax = lam_max
    L = _Lagrangian(model, lo, hi, warm=(sol_0.policy, sol_0.kernel))
    best = L.grid_search(lmax, int(grid), int(refine), xtol * lmax)
    trace = tuple((e.lam, e.bound) for e in L.evals)
    return _as_bound(model, best, method="grid+golden", evaluations=len(L.evals) + 2, lam_max=lmax, trace=trace)
