"""A first-order optimality test for RCMDP policies in policy space (docs/optimality.md).

:func:`check_optimality` asks of a policy ``pi`` of the RCMDP

``min_pi vhat^pi(p0)  subject to  uhat^pi(p0) <= d0``

(costs minimised, the adversary maximises; ``vhat`` and ``uhat`` are the
robust values under their own worst-case kernels) the questions a reviewer
would ask, and keeps apart what is *proven* from what is *tested in floats*:

1. **feasibility** (proof): ``rcmdp_lp.certify(model, pi)`` decides
   ``uhat^pi(p0) <= d0`` exactly;
2. **stationarity** (local test, floats): first-order conditions on the
   policy simplex itself (not on softmax logits, whose gradient vanishes at
   every near-deterministic policy). With ``K_c``, ``K_d`` the worst-case
   kernels of the two terms, ``d_K`` the discounted occupancy from ``p0`` and
   ``A_K = Q_K - V`` the advantages, the one-sided directional derivative of
   ``vhat`` at ``pi`` in the direction ``E = pi' - pi`` (``pi'`` any policy)
   is ``g_c . E = sum_s d_Kc(s) sum_a pi'(s, a) A_Kc(s, a)`` (Danskin, at the
   worst kernel found), and likewise ``g_u . E`` for ``uhat``. For a
   feasible policy with relative slack ``sigma = (d0 - uhat) / V_u >= 0`` the
   linear program

   ``decrease = -min_{pi'} g_c . (pi' - pi) / V_c  s.t.  g_u . (pi' - pi) / V_u <= sigma,  pi' in simplex``

   is the largest first-order decrease of ``vhat`` (relative to the value
   scale ``V_c``) that the linearised constraint allows; it is 0 exactly at
   a KKT point. Only states with positive occupancy carry weight. For an
   infeasible policy the Fritz John form ``min t s.t. g_c . E / V_c <= t,
   g_u . E / V_u <= t`` asks for a direction lowering both terms;
3. **complementary slackness**: by LP duality ``decrease = min_{mu >= 0}
   [mu sigma + FW(mu)]`` with ``FW(mu)`` the Frank-Wolfe gap of the
   Lagrangian ``g_c / V_c + mu g_u / V_u``: the optimal dual ``mu`` (the KKT
   multiplier, constraint inactive => 0 at a stationary point) splits the
   decrease into a complementary-slackness residual ``mu sigma`` and a
   Lagrangian-stationarity residual, both reported;
4. **gap** (proof relative to the bracket): with a reference bracket
   ``[lo, hi]`` of the optimum, ``relative_gap(U, lo, scale=1e-3 V_c)`` with ``U``
   the certified upper bound of ``vhat^pi(p0)``;
5. **certified improvement** (proof): steps along the improving direction
   (and towards the reference's policy) are certified; a certified-feasible
   step whose certified cost is below the certified lower bound of
   ``vhat^pi(p0)`` proves that ``pi`` is not optimal.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from rcmdp_lp import RCMDP
from rcmdp_lp._evaluate import check_policy, robust_evaluate
from rcmdp_lp._mdp import occupancy, robust_values
from rcmdp_lp._firstorder import _stat_lp, _value_scale, first_order  # noqa: F401 (_stat_lp: tests)
from rcmdp_lp._validation import as_float_array

__all__ = ["OptimalityReport", "Improvement", "check_optimality", "reference_bounds", "relative_gap"]

#: Steps tried along an improving direction: 1, 1/2, ..., 2**-(_STEPS - 1).
_STEPS = 40
#: At most this many candidate steps are certified per segment (each costs up to two exact certificates).
_MAX_CERTIFIED = 3
#: The relative gap's denominator ``max(|lower|, GAP_FLOOR V_c)``: near a lower end of 0 (a rounding error
#: such as -8e-10 for an optimum of 0) ``|lower|`` no longer measures the answer's size.
_GAP_FLOOR = 1e-3


def _certify(model: RCMDP, policy: np.ndarray, which: str):
    from rcmdp_lp._certify import certify

    return certify(model, policy, which=which)


def reference_bounds(reference: Any) -> tuple[float, float, np.ndarray | None]:
    """``(lower, upper, policy)`` of a reference: a ``rcmdp_lp.Reference``, a ``(lo, hi)`` pair or a number.

    A number ``x`` is the bracket ``[x, x]``; a pair must have ``lo <= hi``
    and a finite ``lo``; ``policy`` is the reference's policy when it has one.

    Examples
    --------
    >>> from rcmdp_pg._optimality import reference_bounds
    >>> reference_bounds((1.0, 2.0))
    (1.0, 2.0, None)
    """
    if isinstance(reference, (bool, np.bool_)):
        raise ValueError(f"`reference` must be a Reference, a (lower, upper) pair or a number, got {reference!r}")
    if isinstance(reference, (int, float, np.integer, np.floating)):
        try:
            x = float(reference)
        except OverflowError:  # an int beyond the float range
            raise ValueError(f"`reference` must be finite, got an integer of {len(str(reference))} digits") from None
        if not np.isfinite(x):
            raise ValueError(f"`reference` must be finite, got {x!r}")
        return x, x, None
    if isinstance(reference, (tuple, list)):
        if len(reference) != 2:
            raise ValueError(f"`reference` as a pair must be (lower, upper), got length {len(reference)}")
        try:
            lo, up = float(reference[0]), float(reference[1])
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f"`reference` as a pair must hold two numbers, got {reference!r:.80}") from None
        policy = None
    elif not isinstance(reference, (str, bytes)) and hasattr(reference, "lower"):
        try:
            lo = float(reference.lower)
            up = float(getattr(reference, "upper", np.inf))
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f"`reference.lower` must be a number, got {reference.lower!r}") from None
        policy = getattr(reference, "policy", None)
        if not (math.isfinite(up) and policy is not None):
            policy = None  # an infeasible or policy-less reference has no feasible policy to offer
    else:
        raise ValueError(
            "`reference` must be a reference_optimum result (with .lower/.upper), a (lower, upper) pair or a number, "
            f"got {type(reference).__name__}"
        )
    if not np.isfinite(lo):
        raise ValueError(f"`reference.lower` must be finite (an infeasible reference has none), got {lo!r}")
    if np.isnan(up) or up < lo:
        raise ValueError(f"`reference` must have lower <= upper, got ({lo!r}, {up!r})")
    return lo, up, (None if policy is None else np.asarray(policy, dtype=np.float64))


def _check_reference_model(reference: Any, model: RCMDP) -> None:
    """``ValueError`` when ``reference`` carries a certificate of another model (its ``model_digest``)."""
    digests = {getattr(getattr(reference, name, None), "model_digest", None)
               for name in ("certificate", "cost_certificate")} - {None}
    if not digests:
        return
    # the same model in the other form (dense <-> sparse digests differ), when its rows are the same floats
    from rcmdp_lp._bnb import matching_form

    if not digests <= {matching_form(model, reference).digest()}:
        raise ValueError(
            f"`reference` was computed for another model: its certificate's model digest {sorted(digests)[0][:12]}... "
            f"is not `model`'s ({model.digest()[:12]}...)"
        )


def _check_reference_consistent(ref_lower: float, vhat_upper: float, feasible: bool) -> None:
    """``ValueError`` when a certified-feasible policy's certified ``vhat`` upper bound is below the reference's
    lower end: that lower end is then refuted (a bracket of another model, or a wrong one), and a gap to it
    would read as a policy better than the optimum."""
    if feasible and vhat_upper < ref_lower:
        raise ValueError(
            f"`reference` is inconsistent with this model: its lower end {ref_lower:.10g} is above the certified "
            f"worst-case cost {vhat_upper:.10g} of a policy certified to meet d0 (a bracket of another model?)"
        )



def _distinct(a: float, b: float, digits: int = 6) -> tuple[str, str]:
    """``a`` and ``b`` printed with ``digits`` significant digits, or more until they differ (at most 17).

    A message "3 > 3" or "1% > 1%" is true but unreadable: the two sides get the precision that tells them
    apart.
    """
    for k in range(digits, 18):
        sa, sb = f"{a:.{k}g}", f"{b:.{k}g}"
        if sa != sb or a == b:
            return sa, sb
    return sa, sb


def relative_gap(value: float, reference: float, *, scale: float = 0.0) -> float:
    """Relative gap ``(value - reference) / max(|reference|, scale)`` (costs are minimised).

    The denominator is ``|reference|`` so that the gap has the sign of
    ``value - reference`` also for negative costs (a reward problem entered
    as negative costs: reference -100, value -99 gives +1 percent, i.e.
    worse). ``scale >= 0`` is a floor for it: near a reference of 0 (a
    certified lower end such as -8e-10 for an optimum of 0) ``|reference|``
    no longer measures the answer's size, and :func:`rcmdp_pg.check_optimality`
    passes ``1e-3`` of its value scale. When the denominator is 0 the
    absolute difference is returned.

    Examples
    --------
    >>> from rcmdp_pg import relative_gap
    >>> relative_gap(-99.0, -100.0), relative_gap(10.5, 10.0)
    (0.01, 0.05)
    >>> relative_gap(3e-8, -8e-10, scale=0.01) < 1e-5
    True
    """
    value = float(as_float_array(value, "value", shape=()))
    reference = float(as_float_array(reference, "reference", shape=()))
    scale = float(as_float_array(scale, "scale", shape=(), nonnegative=True))
    den = max(abs(reference), scale)
    if den == 0.0:
        return value - reference
    return (value - reference) / den


@dataclass(frozen=True, eq=False)
class Improvement:
    """A certified better feasible policy: a proof that the tested policy is not optimal.

    Attributes
    ----------
    policy : ndarray, shape (S, A)
        ``pi + step (target - pi)``.
    step : float
        The step along the segment.
    towards : str
        ``"direction"`` (the Frank-Wolfe target of the stationarity LP),
        ``"reference"`` (the reference's policy) or ``"policy towards[i]"``.
    vhat_upper : float
        Certified upper bound of ``vhat(p0)`` of ``policy`` (rounded up).
    tested_lower : float
        Certified lower bound of ``vhat(p0)`` of the tested policy (rounded down);
        ``vhat_upper < tested_lower`` is the proof.
    certificate, cost_certificate : Certificate
        ``certify(model, policy)`` ("meets") and ``certify(model, policy, which="cost")``.
    """

    policy: np.ndarray
    step: float
    towards: str
    vhat_upper: float
    tested_lower: float
    certificate: Any
    cost_certificate: Any

    @property
    def decrease(self) -> float:
        """Certified decrease ``tested_lower - vhat_upper`` (> 0)."""
        return self.tested_lower - self.vhat_upper


@dataclass(frozen=True, eq=False)
class OptimalityReport:
    """What :func:`check_optimality` established about a policy.

    Proofs (exact arithmetic) and local tests (floats) are kept apart:
    ``feasible``, ``improvement`` and ``gap`` (relative to the given bracket)
    are proofs; ``stationary`` and the multipliers are a float first-order
    test at the worst-case kernels found.

    Attributes
    ----------
    policy : ndarray, shape (S, A)
        The tested policy.
    feasible : bool
        Proof: ``certificate.verdict == "meets"``, i.e. ``uhat(p0) <= d0`` exactly.
    vhat, uhat : float
        Float robust values (adversary policy iteration).
    vhat_bracket, uhat_bracket : tuple of float
        Certified ``(lower, upper)`` of ``vhat(p0)`` and ``uhat(p0)``.
    budget : float
        ``d0``.
    slack : float
        ``(d0 - uhat) / V_u``: relative slack (negative when violated).
    active : bool
        ``slack <= stat_tol`` (for display: the test itself uses the slack).
    decrease : float
        The predicted first-order decrease (``>= 0``, relative to ``V_c``):
        for a feasible policy ``-min g_c . (pi' - pi) / V_c`` over policies
        ``pi'`` with ``g_u . (pi' - pi) / V_u <= slack`` (0 exactly at a KKT
        point); for an infeasible one the Fritz John value
        ``-min_pi' max(g_c . E / V_c, g_u . E / V_u)`` (a direction lowering both).
    stationary : bool
        ``decrease <= tolerances["stat_tol"]``.
    predicted : dict
        ``{"cost": g_c . D, "constraint": g_u . D}`` in value units for
        ``D = target - pi``: first-order changes of ``vhat`` and ``uhat`` for a full step.
    target : ndarray, shape (S, A)
        The LP's policy ``pi'`` (equal to ``pi`` at states with no occupancy weight).
    direction : ndarray, shape (S, A)
        ``target - pi`` (rows sum to 0, ``pi + step D`` is a policy for steps in [0, 1]).
    weights : tuple of float
        Fritz John weights ``(w_c, w_u)`` (sum 1) of the rows ``g_c / V_c`` and
        ``g_u / V_u``: ``(1, mu_rel) / (1 + mu_rel)`` with ``mu_rel`` the LP's
        dual of the constraint row; ``w_c = 0`` at an abnormal point.
    multiplier : float
        KKT multiplier in cost units per constraint unit, ``mu = mu_rel V_c / V_u``
        (``inf`` at an abnormal Fritz John point of an infeasible policy).
    complementarity : float
        ``mu_rel * slack`` (relative to ``V_c``): the complementary-slackness
        part of ``decrease`` (0 for infeasible policies).
    lagrangian_gap : float or None
        ``decrease - complementarity``: the Frank-Wolfe gap of the Lagrangian
        ``g_c / V_c + mu_rel g_u / V_u`` at the optimal multiplier (LP duality:
        ``decrease = min_mu [mu slack + FW(mu)]``); None when infeasible.
    reached : ndarray of bool, shape (S,)
        States whose occupancy under ``K_c`` or ``K_d`` exceeds ``1e-12`` of
        the largest: the only states the first-order test can speak of.
    improvement : Improvement or None
        A certified better feasible policy (a proof of non-optimality), if found.
    gap, gap_upper : float or None
        ``relative_gap(vhat_bracket[1], reference_lower, scale=1e-3 V_c)`` and
        ``relative_gap(vhat, reference_upper, scale=1e-3 V_c)``; None without a reference.
    reference_lower, reference_upper : float or None
    scales : dict
        ``V_c`` and ``V_u``: the spread of the stage costs the policy pays at the
        states it reaches (:func:`check_optimality`; docs/optimality.md).
    tolerances : dict
        ``stat_tol``, ``gap`` (None without a reference).
    failures : tuple of str
        Every failed check in words (empty when :attr:`ok`).
    certificate, cost_certificate : Certificate
        The constraint and cost certificates of the tested policy.
    seconds : float
        Wall-clock time of the check.
    kernels : dict
        ``{"cost": n_c, "constraint": n_u}``: how many maximising kernels
        the stationarity LP used per term (more than 1 where worst cases tie).
    """

    policy: np.ndarray
    feasible: bool
    vhat: float
    uhat: float
    vhat_bracket: tuple
    uhat_bracket: tuple
    budget: float
    slack: float
    active: bool
    decrease: float
    stationary: bool
    predicted: dict
    target: np.ndarray
    direction: np.ndarray
    weights: tuple
    multiplier: float
    complementarity: float
    lagrangian_gap: float | None
    reached: np.ndarray
    improvement: Improvement | None
    gap: float | None
    gap_upper: float | None
    reference_lower: float | None
    reference_upper: float | None
    scales: dict
    tolerances: dict
    failures: tuple
    certificate: Any
    cost_certificate: Any
    seconds: float = field(default=0.0)
    kernels: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True when every check passed: certified feasible, stationary, no certified improvement, the gap."""
        return not self.failures

    @property
    def proofs(self) -> tuple:
        """The conclusions of this report that are proofs (exact arithmetic), in words."""
        out = [
            f"uhat(p0) {'<=' if self.feasible else '>'} d0 (certificate, exact)",
        ]
        if self.improvement is not None:
            out.append(
                f"not optimal: a certified-feasible policy has vhat(p0) <= {self.improvement.vhat_upper:.10g} "
                f"< {self.improvement.tested_lower:.10g} <= vhat(p0) of the tested policy"
            )
        if self.gap is not None:
            out.append(
                f"vhat(p0) <= {self.vhat_bracket[1]:.10g}: at most {100 * self.gap:.4g}% above the bracket's lower end"
            )
        return tuple(out)

    def verify(self, model: RCMDP) -> bool:
        """Re-check the report's proofs exactly with :func:`rcmdp_lp.verify` (certificates and the improvement)."""
        from rcmdp_lp import verify

        ok = verify(model, self.certificate, policy=self.policy) and verify(model, self.cost_certificate, policy=self.policy)
        ok = ok and (self.certificate.verdict == "meets") == self.feasible
        if self.improvement is not None:
            imp = self.improvement
            ok = ok and verify(model, imp.certificate, policy=imp.policy) and imp.certificate.verdict == "meets"
            ok = ok and verify(model, imp.cost_certificate, policy=imp.policy)
            ok = ok and imp.cost_certificate.upper < self.cost_certificate.lower
        return bool(ok)

    def __str__(self) -> str:
        t = self.tolerances
        w_c, w_u = self.weights
        lg = "" if self.lagrangian_gap is None else f", Lagrangian stationarity gap {self.lagrangian_gap:.3g}"
        lines = [
            f"optimality check: {'OK' if self.ok else 'FAILED'} ({self.seconds:.2f} s)",
            f"  feasibility (proof): uhat = {self.uhat:.10g} in [{self.uhat_bracket[0]:.10g}, {self.uhat_bracket[1]:.10g}]"
            f" vs d0 = {self.budget:.10g}: {'meets' if self.feasible else 'VIOLATES'}"
            f" (relative slack {self.slack:.3g} of the scale V_u = {self.scales['V_u']:.3g}, "
            f"{'active' if self.active else 'inactive'})",
            f"  objective (proof): vhat = {self.vhat:.10g} in [{self.vhat_bracket[0]:.10g}, {self.vhat_bracket[1]:.10g}]",
            f"  stationarity (local test, floats): predicted first-order decrease {self.decrease:.3g} of the value scale"
            f" (tolerance {t['stat_tol']:.3g}); full step changes vhat by {self.predicted['cost']:.4g}"
            + f", uhat by {self.predicted['constraint']:.4g}"
            + f"; {int(self.reached.sum())}/{self.reached.size} states reached",
            f"  multipliers: Fritz John weights (w_c, w_u) = ({w_c:.4g}, {w_u:.4g}), KKT mu = {self.multiplier:.6g}; "
            f"complementary slackness mu sigma = {self.complementarity:.3g}{lg}",
        ]
        if self.improvement is not None:
            imp = self.improvement
            lines.append(
                f"  certified improvement (proof of non-optimality): step {imp.step:.3g} towards the {imp.towards} gives a "
                f"certified-feasible policy with vhat <= {imp.vhat_upper:.10g} (tested vhat >= {imp.tested_lower:.10g})"
            )
        if self.gap is not None:
            lines.append(
                f"  optimality gap (proof relative to the bracket): reference [{self.reference_lower:.10g}, "
                f"{self.reference_upper:.10g}], certified vhat at most {100 * self.gap:.4g}% above the lower end "
                f"(tolerance {100 * t['gap']:.4g}%), {100 * self.gap_upper:.4g}% vs the upper end"
            )
        for f in self.failures:
            lines.append(f"  FAIL: {f}")
        return "\n".join(lines)


def _tol(value: Any, name: str) -> float:
    return float(as_float_array(value, name, shape=(), nonnegative=True))


def check_optimality(
    model: RCMDP,
    policy: Any,
    *,
    reference: Any = None,
    gap: float = 0.01,
    stat_tol: float = 1e-6,
    improve: bool = True,
    towards: Sequence[Any] | None = None,
) -> OptimalityReport:
    """Check a policy against the first-order optimality conditions of the RCMDP, with certificates.

    The RCMDP is ``min_pi vhat^pi(p0)`` s.t. ``uhat^pi(p0) <= d0`` (the
    paper's robust constrained problem; docs/optimality.md). The checks:

    - **feasible** (proof): ``rcmdp_lp.certify(model, policy)`` proves
      ``uhat(p0) <= d0`` in exact rational arithmetic (docs/certificates.md);
    - **stationary** (local test in floats): first-order conditions on the
      policy simplex with the worst-case kernels ``K_c`` (cost) and ``K_d``
      (constraint) found by adversary policy iteration. With occupancies
      ``d_K = p0^T (I - gamma P^pi_K)^{-1}``, ``Q_K = c + gamma K V_K`` and
      advantages ``A_K = Q_K - V_K``, the one-sided directional derivative
      of ``vhat`` in the direction ``E = pi' - pi`` is
      ``g_c . E = sum_s d_Kc(s) sum_a pi'(s, a) A_Kc(s, a)`` (and ``g_u . E``
      likewise for ``uhat``). For a feasible policy with relative slack
      ``sigma = (d0 - uhat) / V_u`` the LP
      ``decrease = -min g_c . E / V_c s.t. g_u . E / V_u <= sigma, pi' in simplex``
      (a Frank-Wolfe gap with the linearised constraint) is 0 at a KKT point;
      for an infeasible policy the Fritz John form
      ``-min_pi' max(g_c . E / V_c, g_u . E / V_u)``. Fails when
      ``decrease > stat_tol``. Where worst cases tie (a scenario set with
      two kernels at the maximum, equal values in a ball), Danskin's theorem
      makes the one-sided derivative the maximum of ``g_K . E`` over the
      maximising kernels: the LP gets one row per maximising kernel found.
      The worst-case kernels of ``pi + eps D`` (``eps`` = 1e-7, 1e-5, 1e-3,
      1e-2, 0.1, 1 along the LP's direction ``D``) join while their linear
      pieces break the LP's prediction (a bundle of at most 12 rounds;
      ``report.kernels`` counts the rows): a kernel attaining the robust value
      within ``stat_tol V`` as a maximising one, any other as the piece
      ``g_K . E - delta_K`` offset by its value gap ``delta_K = value - v_K``,
      which limits the step to where that kernel becomes the worst case (a
      worst case that switches a small step away no longer makes a kinked
      point look like a full-step decrease). It
      is still a float test, so a failure of it alone is evidence, not
      proof; the certified improvement below turns it into one;
    - **complementary slackness**: by LP duality
      ``decrease = min_{mu >= 0} [mu sigma + FW(mu)]`` with ``FW(mu)`` the
      Frank-Wolfe gap of the Lagrangian ``g_c / V_c + mu g_u / V_u``; the
      optimal dual ``mu`` (the KKT multiplier, rescaled to cost units in the
      report) splits the decrease into ``mu sigma`` (complementary slackness)
      and the Lagrangian's stationarity gap, so ``decrease <= stat_tol``
      bounds both;
    - **certified improvement** (proof; ``improve=True``): steps
      ``pi + s D`` for ``s = 1, 1/2, ..., 2**-39`` along the LP direction and
      along the segment to the reference's policy are screened in floats, and
      the best few are certified; a certified-feasible step whose certified
      ``vhat`` upper bound is below the tested policy's certified lower bound
      by more than ``stat_tol V_c`` proves non-optimality;
    - **gap** (proof relative to the bracket; with ``reference``):
      ``relative_gap(U, lo) <= gap`` with ``U`` the certified upper bound of
      ``vhat(p0)`` and ``relative_gap(v, r) = (v - r) / max(|r|, 1e-3 V_c)``
      (the floor keeps the gap meaningful near an optimum of 0).

    Tolerances are relative to the value scales ``V_c`` and ``V_u``: the
    spread of the costs the policy pays at the states it reaches,
    ``V_c = [max_s c_pi(s) - min_s c_pi(s) + max_s sum_a pi(s, a) |c(s, a) -
    c_pi(s)|] / (1 - gamma)`` with ``c_pi(s) = sum_a pi(s, a) c(s, a)`` (and
    ``V_u`` the same for ``d``), never below ``1e-6`` of ``(max c - min c) /
    (1 - gamma)`` over every pair. They do not change when the costs are
    shifted or when an action the policy does not use is added, however
    expensive.

    A ``reference`` with a certificate must be about ``model`` (the
    certificate's model digest, dense or sparse form): a bracket of another
    model raises ``ValueError``.

    Parameters
    ----------
    model : RCMDP
    policy : array_like, shape (S, A)
        Rows on the simplex (within 1e-9).
    reference : Reference, (lower, upper) or float, optional
        A ``rcmdp_lp.reference_optimum`` result (its policy also serves as a
        direction for the certified-improvement search), a pair, or a number
        (the bracket ``[x, x]``).
    gap : float, default 0.01
        Largest relative gap to the reference's lower end.
    stat_tol : float, default 1e-6
        Largest predicted first-order decrease (relative to the value scale)
        still counted as stationary; also the resolution of the certified
        improvement and of complementary slackness. The float robust values
        are accurate to about 1e-12 of the scale, so a Fritz John point
        passes with a wide margin, while a policy that a full step improves
        by more than a millionth of the value range fails.
    improve : bool, default True
        Search for a certified better feasible policy.
    towards : sequence of array_like (S, A), optional
        More policies ``q`` whose segments ``pi + s (q - pi)`` the
        certified-improvement search screens (besides the LP direction and
        the reference's policy).

    Returns
    -------
    OptimalityReport
        ``.ok``, ``.failures``, ``.proofs``; ``str(report)`` is a readable summary.

    References
    ----------
    Russel, Benosman and Van Baar (2020), Section 3 (the RCMDP); Kitamura et
    al. (ICLR 2025), "Near-optimal policy identification in robust
    constrained MDPs via epigraph form" (why a logit-space saddle test is not
    enough); docs/optimality.md.

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import RCMDP, L1Ball, reference_optimum
    >>> from rcmdp_pg import check_optimality
    >>> P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.1, 0.9]]])
    >>> m = RCMDP(transitions=P, costs=[[1.0, 2.0], [3.0, 0.5]], constraint_costs=[[0.0, 1.0], [1.0, 0.0]],
    ...           budget=3.0, gamma=0.9, initial=[1.0, 0.0], ambiguity=L1Ball(0.2))
    >>> ref = reference_optimum(m, time_limit=10, tol=1e-8)     # randomised optimum on the budget
    >>> good = check_optimality(m, ref.policy, reference=ref)
    >>> good.ok, good.active, round(good.multiplier, 6)
    (True, True, 0.125)
    >>> bad = check_optimality(m, [[1.0, 0.0], [0.0, 1.0]])     # feasible, deterministic, not optimal
    >>> bad.ok, bad.feasible, bad.stationary, bad.improvement is not None
    (False, True, False, True)
    """
    t0 = time.perf_counter()
    if not isinstance(model, RCMDP):
        raise ValueError(f"`model` must be an RCMDP, got {type(model).__name__}")
    if model.is_sparse:  # CSR rows: the set must have sparse worst cases and certificates (docs/sparse.md)
        from rcmdp_lp._sparse_cert import require_certifiable

        model.ambiguity.check_sparse("rcmdp_pg.check_optimality")
        require_certifiable(model, "rcmdp_pg.check_optimality (its feasibility test is a certificate)")
    pi = np.array(check_policy(policy, model, "policy"), dtype=np.float64)
    stat_tol = _tol(stat_tol, "stat_tol")
    gap_tol = _tol(gap, "gap")
    if not isinstance(improve, (bool, np.bool_)):
        raise ValueError(f"`improve` must be a bool, got {improve!r}")
    ref = None if reference is None else reference_bounds(reference)
    if ref is not None and ref[2] is not None:
        check_policy(ref[2], model, "reference.policy")
    if reference is not None:
        _check_reference_model(reference, model)
    if towards is not None and (isinstance(towards, np.ndarray) and towards.ndim == 2):
        raise ValueError("`towards` must be a sequence of (S, A) policies, got one (S, A) array: wrap it in a list")
    if towards is not None and (isinstance(towards, (str, bytes, dict)) or not hasattr(towards, "__iter__")):
        raise ValueError(f"`towards` must be a sequence of (S, A) policies or None, got {type(towards).__name__}")
    extra = [] if towards is None else [check_policy(q, model, f"towards[{i}]") for i, q in enumerate(towards)]

    g, p0, d0 = model.gamma, model.initial, model.budget
    c, d = model.costs, model.constraint_costs
    ev_c = robust_evaluate(model, pi, which="cost", method="pi")
    ev_u = robust_evaluate(model, pi, which="constraint", method="pi")
    occ0 = [occupancy(model, ev.kernel, pi) for ev in (ev_c, ev_u)]
    reached0 = np.zeros(model.S, dtype=bool)
    for o in occ0:
        reached0 |= o > 1e-12 * max(float(np.max(o)), np.finfo(float).tiny)
    Vc, Vu = _value_scale(c, g, pi, reached0), _value_scale(d, g, pi, reached0, abs(float(model.budget)))
    vhat, uhat = ev_c.value, ev_u.value
    cert_u = _certify(model, pi, "constraint")
    cert_c = _certify(model, pi, "cost")
    feasible = cert_u.verdict == "meets"
    c_lo, c_hi = _round_down(cert_c.lower), _round_up(cert_c.upper)
    if ref is not None:
        _check_reference_consistent(ref[0], c_hi, feasible)

    # --- first-order test on the simplex -------------------------------------------------------------
    slack = (d0 - uhat) / Vu
    sigma = max(slack, 0.0) if feasible else None
    fo = first_order(model, pi, (vhat, ev_c.kernel, ev_c.values, Vc), (uhat, ev_u.kernel, ev_u.values, Vu), sigma,
                     stat_tol)
    terms, target, D, decrease, w_c, w_u, reached = fo.terms, fo.target, fo.direction, fo.decrease, fo.w_c, fo.w_u, fo.reached
    pred = {"cost": terms["cost"].slope(D), "constraint": terms["constraint"].slope(D)}
    mu_rel = w_u / w_c if w_c > 0 else math.inf
    compl = mu_rel * sigma if (feasible and math.isfinite(mu_rel)) else 0.0
    stationary = decrease <= stat_tol
    active = bool(slack <= stat_tol)
    mu = mu_rel * Vc / Vu
    w_c, w_u = (1.0 / (1.0 + mu_rel), mu_rel / (1.0 + mu_rel)) if math.isfinite(mu_rel) else (0.0, 1.0)
    Kc, Kd = ev_c.kernel, ev_u.kernel

    failures = []
    if not feasible:
        lo_u = float(cert_u.lower)
        a, b = _distinct(lo_u, d0)
        failures.append(f"infeasible (certified): worst-case constraint {a} > d0 = {b} (by {lo_u - d0:.3g})")
        if not stationary:
            failures.append(
                f"not stationary: moving towards the LP's policy lowers vhat and uhat at first order by {decrease:.3g} "
                f"of the value scale > {stat_tol:.3g} (full step: vhat {pred['cost']:+.4g}, uhat {pred['constraint']:+.4g})"
            )
    elif not stationary:
        failures.append(
            f"not stationary: a direction within the constraint's slack lowers vhat at first order by {decrease:.3g} of "
            f"the value scale > {stat_tol:.3g} (full step: vhat {pred['cost']:+.4g}, uhat {pred['constraint']:+.4g}; "
            f"complementary slackness mu sigma = {compl:.3g}, Lagrangian stationarity {max(decrease - compl, 0.0):.3g})"
        )

    # --- certified improvement ------------------------------------------------------------------------
    imp = None
    if improve and feasible:
        dirs = []
        if not stationary:
            dirs.append(("direction", target))
        if ref is not None and ref[2] is not None:
            dirs.append(("reference", ref[2]))
        dirs.extend((f"policy towards[{i}]", q) for i, q in enumerate(extra))
        imp = _improvement(model, pi, dirs, c_lo, stat_tol * Vc, (Kc, Kd))
        if imp is not None:
            failures.append(
                f"not optimal (proof): step {imp.step:.3g} towards the {imp.towards} is certified feasible with "
                f"vhat <= {imp.vhat_upper:.10g} < {imp.tested_lower:.10g} <= vhat of the policy"
            )

    # --- gap ------------------------------------------------------------------------------------------
    gp = gpu = r_lo = r_up = None
    if ref is not None:
        r_lo, r_up = ref[0], ref[1]
        gp = relative_gap(c_hi, r_lo, scale=_GAP_FLOOR * Vc)
        gpu = relative_gap(vhat, r_up, scale=_GAP_FLOOR * Vc) if math.isfinite(r_up) else -math.inf
        if gp > gap_tol:
            failures.append(
                "gap to reference {}% > {}% ".format(*_distinct(100 * gp, 100 * gap_tol, 3))
                + f"(certified vhat <= {c_hi:.6g}, reference lower bound {r_lo:.6g})"
            )
    return OptimalityReport(
        policy=pi, feasible=feasible, vhat=float(vhat), uhat=float(uhat),
        vhat_bracket=(c_lo, c_hi), uhat_bracket=(_round_down(cert_u.lower), _round_up(cert_u.upper)),
        budget=float(d0), slack=float(slack), active=active, decrease=float(decrease), stationary=bool(stationary),
        predicted=pred, target=target, direction=D, weights=(w_c, w_u), multiplier=float(mu),
        complementarity=float(compl), lagrangian_gap=float(max(decrease - compl, 0.0)) if feasible else None,
        reached=reached, improvement=imp, gap=gp, gap_upper=gpu,
        reference_lower=r_lo, reference_upper=r_up, scales={"V_c": Vc, "V_u": Vu},
        tolerances={"stat_tol": stat_tol, "gap": gap_tol if ref is not None else None},
        failures=tuple(failures), certificate=cert_u, cost_certificate=cert_c, seconds=time.perf_counter() - t0,
        kernels={name: len(term.rows) for name, term in terms.items()},
    )


def _round_up(F: Any) -> float:
    f = float(F)
    from fractions import Fraction

    return f if Fraction(f) >= F else math.nextafter(f, math.inf)


def _round_down(F: Any) -> float:
    f = float(F)
    from fractions import Fraction

    return f if Fraction(f) <= F else math.nextafter(f, -math.inf)


def _improvement(
    model: RCMDP, pi: np.ndarray, dirs: list, tested_lower: float, margin: float, kernels: tuple
) -> Improvement | None:
    """Screen steps towards each target in floats and certify the promising ones; a certified improvement or None.

    Along each segment the steps ``1, 1/2, ...`` are screened (step 1 is the
    target itself, unrounded); a step that is feasible and cheaper by more
    than ``margin`` in floats is certified, and the first one whose
    certificates prove both feasibility and ``vhat <= tested_lower - margin``
    is returned. At most :data:`_MAX_CERTIFIED` steps are certified per segment.
    """
    d0 = model.budget
    Kc0, Kd0 = kernels
    for name, tgt in dirs:
        tgt = np.asarray(tgt, dtype=np.float64)
        D = tgt - pi
        if not np.any(D):
            continue
        tries = 0
        for k in range(_STEPS):
            s = 2.0**-k
            if k == 0:
                q = tgt
            else:
                q = np.clip(pi + s * D, 0.0, None)
                q /= q.sum(axis=1, keepdims=True)
            vc, _ = robust_values(model, model.costs, q, Kc0)
            vu, _ = robust_values(model, model.constraint_costs, q, Kd0)
            v, u = float(model.initial @ vc), float(model.initial @ vu)
            if not (u <= d0 and v < tested_lower - margin):
                continue
            tries += 1
            cu = _certify(model, q, "constraint")
            if cu.verdict == "meets":
                cc = _certify(model, q, "cost")
                up = _round_up(cc.upper)
                if up < tested_lower - margin:
                    return Improvement(policy=q, step=s, towards=name, vhat_upper=up, tested_lower=tested_lower,
                                       certificate=cu, cost_certificate=cc)
            if tries >= _MAX_CERTIFIED:
                break
    return None
