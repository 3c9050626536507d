"""Checking a policy-gradient run: saddle-point report and a regression check (docs/policy_gradient.md, docs/optimality.md)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rcmdp_lp import RCMDP
from rcmdp_lp._evaluate import check_policy
from rcmdp_lp._validation import as_float_array

from ._optimality import (_GAP_FLOOR, OptimalityReport, _distinct, _check_reference_consistent, _check_reference_model,
                          check_optimality, reference_bounds, relative_gap)
from ._policy import _softmax, norm2
from ._result import PGResult
from ._train import _flags, _scales, lagrangian_gradient

__all__ = ["SaddleReport", "check_saddle", "regression_check", "relative_gap"]


def _certify(model: RCMDP, policy: np.ndarray, which: str):
    from rcmdp_lp._certify import certify  # lazy: written in parallel (certificate issue)

    return certify(model, policy, which=which)


def _ref_bounds(reference: Any) -> tuple[float, float]:
    """(lower, upper) of a reference (see :func:`rcmdp_pg._optimality.reference_bounds`)."""
    lo, up, _ = reference_bounds(reference)
    return lo, up


@dataclass(frozen=True)
class SaddleReport:
    """What :func:`check_saddle` established about a run.

    Attributes
    ----------
    feasible : bool
        Certified: ``rcmdp_lp.certify(model, policy, which="constraint").verdict == "meets"``
        (an exact proof that ``uhat(p0) <= d0``).
    vhat, uhat : float
        Robust values of the policy (float adversary policy iteration).
    vhat_bracket, uhat_bracket : tuple of float
        Certified ``(lower, upper)`` brackets from the certificates (the
        certificate's Fractions rounded to floats).
    grad_norm : float
        ``||grad_theta L(theta, lam)||`` (Frobenius), exact (Danskin), at the
        result's ``theta`` and ``lam`` for the result's variant and adversary.
    grad_scale : float
        ``(max|c| + lam max|d|) / (1 - gamma)``: the scale the gradient
        tolerance is relative to.
    slackness : float
        Complementary slackness ``lam (uhat - d0)``.
    lam : float
        The multiplier (must be ``>= 0``).
    budget : float
        ``d0``.
    gap : float or None
        With a reference: ``relative_gap(vhat, reference.lower)`` (see
        :func:`relative_gap`); None without one.
    gap_upper : float or None
        ``relative_gap(vhat, reference.upper)``: negative when the run beats
        the reference's feasible policy.
    reference_lower, reference_upper : float or None
    tolerances : dict
        ``grad_tol``, ``slack_tol``, ``gap_tol`` used by :attr:`ok`.
    failures : tuple of str
        Every check that failed, in words (empty when :attr:`ok`).
    certificate : Certificate
        The constraint certificate (``.to_json()`` to store it).
    optimality : OptimalityReport
        :func:`rcmdp_pg.check_optimality` of the policy: the first-order
        (Fritz John) test on the policy simplex and the certified-improvement
        search. Its failures are part of :attr:`failures`: a vanishing logit
        gradient alone does not pass (a saturated softmax has one at every
        deterministic policy).
    """

    feasible: bool
    vhat: float
    uhat: float
    vhat_bracket: tuple
    uhat_bracket: tuple
    grad_norm: float
    grad_scale: float
    slackness: float
    lam: float
    budget: float
    gap: float | None
    gap_upper: float | None
    reference_lower: float | None
    reference_upper: float | None
    tolerances: dict
    failures: tuple
    certificate: Any
    optimality: OptimalityReport | None = None

    @property
    def ok(self) -> bool:
        """True when every check passed: feasible, both stationarity tests, slack, ``lam >= 0``, no certified
        improvement and (with a reference) the gap."""
        return not self.failures

    def __str__(self) -> str:
        t = self.tolerances
        lines = [
            f"saddle-point check: {'OK' if self.ok else 'FAILED'}",
            f"  feasibility (certified): uhat = {self.uhat:.10g} in [{self.uhat_bracket[0]:.10g}, "
            f"{self.uhat_bracket[1]:.10g}] vs d0 = {self.budget:.10g}: {'meets' if self.feasible else 'VIOLATES'}",
            f"  objective: vhat = {self.vhat:.10g} in [{self.vhat_bracket[0]:.10g}, {self.vhat_bracket[1]:.10g}]",
            f"  logit stationarity: ||grad_theta L|| = {self.grad_norm:.3g} "
            f"(tolerance {t['grad_tol']:.3g} x scale {self.grad_scale:.3g} = {t['grad_tol'] * self.grad_scale:.3g})",
            f"  complementary slackness: lam (uhat - d0) = {self.slackness:.3g} "
            f"(tolerance {t['slack_tol']:.3g} x scale = {t['slack_tol'] * self.grad_scale:.3g})",
            f"  multiplier: lam = {self.lam:.6g} ({'>= 0' if self.lam >= 0 else 'NEGATIVE'})",
        ]
        if self.optimality is not None:
            o = self.optimality
            lines.append(
                f"  policy-space stationarity (Fritz John on the simplex): predicted first-order decrease "
                f"{o.decrease:.3g} of the value scale (tolerance {o.tolerances['stat_tol']:.3g}), multiplier mu = "
                f"{o.multiplier:.6g}" + ("; a certified better feasible policy exists" if o.improvement is not None else "")
            )
        if self.gap is not None:
            lines.append(
                f"  optimality: reference bracket [{self.reference_lower:.10g}, {self.reference_upper:.10g}], "
                f"gap to lower bound {100 * self.gap:.4g}% (tolerance {100 * t['gap_tol']:.4g}%), "
                f"to upper {100 * self.gap_upper:.4g}%"
            )
        for f in self.failures:
            lines.append(f"  FAIL: {f}")
        return "\n".join(lines)


def _check_result(model: Any, result: Any) -> tuple[RCMDP, PGResult, np.ndarray]:
    if not isinstance(model, RCMDP):
        raise ValueError(f"`model` must be an RCMDP, got {type(model).__name__}")
    if not isinstance(result, PGResult):
        raise ValueError(f"`result` must be a PGResult, got {type(result).__name__}")
    theta = as_float_array(result.theta, "result.theta", shape=(model.S, model.A))
    check_policy(result.policy, model, "result.policy")
    return model, result, theta


def check_saddle(
    model: RCMDP,
    result: PGResult,
    *,
    reference: Any = None,
    grad_tol: float = 1e-3,
    slack_tol: float = 1e-3,
    gap_tol: float = 0.01,
    stat_tol: float = 1e-3,
) -> SaddleReport:
    """Check a run against the saddle-point conditions of the RCMDP Lagrangian, with certificates.

    The Lagrangian is ``L(theta, lam) = vhat(p0) + lam (uhat(p0) - d0)``
    (the paper's equation (2); for the variant and adversary of the run,
    docs/policy_gradient.md). The checks, each with a tolerance that can be
    overridden:

    - **feasible**: ``rcmdp_lp.certify(model, policy, which="constraint")``
      proves ``uhat <= d0`` (exact rational arithmetic, docs/certificates.md);
      always judged against the robust constraint, whatever the variant;
    - **stationary in policy space**: :func:`rcmdp_pg.check_optimality`
      (the Fritz John conditions of the RCMDP on the policy simplex with the
      worst-case kernels, tolerance ``stat_tol`` relative to the value scale,
      and its certified-improvement search; docs/optimality.md). This is the
      test that matters: the logit gradient below vanishes at every
      near-deterministic softmax policy, good or bad;
    - **stationary in logits**: ``||grad_theta L|| <= grad_tol * scale`` with
      ``scale = (max|c| + lam max|d|) / (1 - gamma)`` (the range of the
      Lagrangian's values), the exact Danskin gradient at the result's
      ``theta`` and ``lam`` (checks the pair ``(theta, lam)`` of the run);
    - **complementary slackness**: ``|lam (uhat - d0)| <= slack_tol * scale``;
    - **dual feasibility**: ``lam >= 0``;
    - the logit-stationarity and slackness conditions concern the pair
      ``(theta, lam)`` of the Lagrangian method; a result of
      ``algorithm="epigraph"`` (no multiplier) is judged by the policy-space
      test, feasibility and the gap only (its ``grad_norm`` is still reported);
    - **optimality** (with ``reference``): ``relative_gap(vhat, reference.lower) <= gap_tol``,
      ``relative_gap(v, r) = (v - r) / max(|r|, 1e-3 V_c)`` (:func:`relative_gap`, with the floor of
      :func:`rcmdp_pg.check_optimality`: a thousandth of its value scale ``V_c``).

    The policy-space test is always about the RCMDP of ``model`` (robust
    cost, robust constraint), whatever the run's variant. A point that
    passes every check is a Fritz John point of the RCMDP within the
    tolerances, not necessarily its optimum (the problem is not convex in
    the policy), which is why the reference bracket is reported.

    Parameters
    ----------
    model : RCMDP
        The model the run was trained on (the digest is not required to
        match: checking a policy on another model is allowed).
    result : PGResult
    reference : Reference or float, optional
        A ``rcmdp_lp.reference_optimum`` result (fields ``lower``, ``upper``)
        or a number (used as both ends).
    grad_tol, slack_tol, gap_tol : float
        Tolerances (defaults 1e-3, 1e-3, 1 percent).
    stat_tol : float, default 1e-3
        Tolerance of the policy-space stationarity test and of the certified
        improvement (relative to the value scale; see
        :func:`rcmdp_pg.check_optimality`). The default matches the other
        tolerances of this check (a saddle point to 1e-3 of the scale, e.g.
        a run that keeps a small ``budget_margin`` of slack); use
        :func:`rcmdp_pg.check_optimality` or :func:`regression_check`
        (default 1e-6) for a first-order optimum to float precision.

    Returns
    -------
    SaddleReport
        ``.ok`` and ``.failures``; ``str(report)`` is a readable summary.

    References
    ----------
    The paper, Section 3; docs/policy_gradient.md, docs/optimality.md.

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import RCMDP, L1Ball
    >>> from rcmdp_pg import train, check_saddle
    >>> P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.1, 0.9]]])
    >>> m = RCMDP(transitions=P, costs=[[1.0, 2.0], [3.0, 0.5]], constraint_costs=[[0.0, 1.0], [1.0, 0.0]],
    ...           budget=6.0, gamma=0.9, initial=[1.0, 0.0], ambiguity=L1Ball(0.2))
    >>> rep = check_saddle(m, train(m, variant="robust-constrained", iterations=300))
    >>> rep.feasible, rep.lam
    (True, 0.0)
    """
    model, result, theta = _check_result(model, result)
    tols = {}
    for name, val in (("grad_tol", grad_tol), ("slack_tol", slack_tol), ("gap_tol", gap_tol), ("stat_tol", stat_tol)):
        tols[name] = float(as_float_array(val, name, shape=(), nonnegative=True))
    lam = float(result.lam)
    if not np.isfinite(lam):
        raise ValueError(f"`result.lam` must be finite, got {lam!r}")
    policy = np.asarray(result.policy, dtype=np.float64)
    if np.max(np.abs(policy - _softmax(theta))) > 1e-9:
        raise ValueError("`result.policy` is not softmax(result.theta) (within 1e-9): the result was altered")
    if reference is not None:
        _ref_bounds(reference)  # validate before the work
        _check_reference_model(reference, model)  # as check_optimality does: not a bracket of another model
    ref_pol = None if reference is None else reference_bounds(reference)[2]
    opt = check_optimality(model, policy, stat_tol=tols["stat_tol"], towards=None if ref_pol is None else [ref_pol])
    cert_u, cert_v = opt.certificate, opt.cost_certificate
    adversary = result.config.adversary
    out = lagrangian_gradient(model, theta, max(lam, 0.0), result.variant, adversary)
    robust, constrained = _flags(result.variant)
    # exact robust values of the policy (the RCMDP's quantities, whatever the variant)
    vhat = out["vhat"] if robust else _robust_value(model, policy, "cost")
    uhat = out["uhat"] if robust else _robust_value(model, policy, "constraint")
    c_scale, d_scale = _scales(model)
    scale = (c_scale + max(lam, 0.0) * d_scale) / (1.0 - model.gamma)
    gnorm = norm2(out["grad"])
    d0 = model.budget
    slack = lam * (uhat - d0)
    failures = []
    feasible = cert_u.verdict == "meets"
    if not feasible:
        lo = float(cert_u.lower)
        a, b = _distinct(lo, d0)
        failures.append(f"worst-case constraint {a} > d0 = {b} (by {lo - d0:.3g}) under the witness kernel")
    # the policy-space test (its infeasibility line is the one above, its gap is reported below)
    failures.extend(f for f in opt.failures if not f.startswith(("infeasible", "gap to reference")))
    # the pair (theta, lam) is a saddle-point candidate only for the Lagrangian method; an epigraph run
    # (lam = 0, no multiplier) is judged by the policy-space test alone
    lagrangian = getattr(result, "algorithm", "lagrangian") != "epigraph"
    if lagrangian and gnorm > tols["grad_tol"] * scale:
        failures.append(f"not stationary in logits: ||grad_theta L|| = {gnorm:.3g} > {tols['grad_tol'] * scale:.3g}")
    if lagrangian and abs(slack) > tols["slack_tol"] * scale:
        failures.append(f"complementary slackness: lam (uhat - d0) = {slack:.3g}, |.| > {tols['slack_tol'] * scale:.3g}")
    if lam < 0:
        failures.append(f"lam = {lam:.6g} < 0")
    gap = gap_up = ref_lo = ref_up = None
    if reference is not None:
        ref_lo, ref_up = _ref_bounds(reference)
        _check_reference_consistent(ref_lo, opt.vhat_bracket[1], feasible)
        gs = _GAP_FLOOR * opt.scales["V_c"]  # the floor of check_optimality's gap (near a reference of 0)
        gap = relative_gap(vhat, ref_lo, scale=gs)
        gap_up = relative_gap(vhat, ref_up, scale=gs) if np.isfinite(ref_up) else float("-inf")
        if gap > tols["gap_tol"]:
            failures.append(
                "gap to reference {}% > {}% ".format(*_distinct(100 * gap, 100 * tols["gap_tol"], 3))
                + f"(vhat = {vhat:.6g}, reference lower bound = {ref_lo:.6g})"
            )
    return SaddleReport(
        feasible=feasible,
        vhat=float(vhat),
        uhat=float(uhat),
        vhat_bracket=(float(cert_v.lower), float(cert_v.upper)),
        uhat_bracket=(float(cert_u.lower), float(cert_u.upper)),
        grad_norm=gnorm,
        grad_scale=scale,
        slackness=float(slack),
        lam=lam,
        budget=d0,
        gap=gap,
        gap_upper=gap_up,
        reference_lower=ref_lo,
        reference_upper=ref_up,
        tolerances=tols,
        failures=tuple(failures),
        certificate=cert_u,
        optimality=opt,
    )


def _robust_value(model: RCMDP, policy: np.ndarray, which: str) -> float:
    from rcmdp_lp import robust_evaluate

    return robust_evaluate(model, policy, which=which, method="pi").value


def regression_check(
    model: RCMDP, result: PGResult | Any, reference: Any, *, gap: float = 0.01, stat_tol: float = 1e-6
) -> OptimalityReport:
    """Assert that a solver's answer is certified feasible, first-order optimal and within ``gap`` of a reference.

    For users' pytest tests of their own solvers. Runs
    :func:`rcmdp_pg.check_optimality` with the reference bracket (whose
    policy also serves as a direction for the certified-improvement search)
    and raises :class:`AssertionError` with a readable message when

    - the certificate of ``uhat <= d0`` fails: "worst-case constraint 5.21 >
      d0 = 5.0 (by 0.21) under the witness kernel" (the number is the
      certified lower bound of ``uhat``: the value under the certificate's
      witness kernel, a concrete plausible model breaking the budget);
    - ``relative_gap(vhat, reference.lower, scale=1e-3 V_c) > gap``: "gap to
      reference 3.2% > 1% ...", with ``relative_gap(v, r) = (v - r) / max(|r|,
      1e-3 V_c)`` (``|r|`` keeps the sign right for negative costs; the floor,
      a thousandth of :func:`rcmdp_pg.check_optimality`'s value scale ``V_c``,
      keeps it meaningful near a reference of 0).
      ``vhat`` is the certified upper bound of the policy's robust cost;
    - the policy is not stationary on the policy simplex (a direction lowers
      the active terms at first order by more than ``stat_tol`` of the value
      scale), or a certified better feasible policy was found: "not
      optimal: ..." followed by the report's failures (docs/optimality.md).

    A saturated softmax policy, a policy stopped early or a Lagrangian
    saddle point that is not the RCMDP optimum fails here even when it is
    within ``gap`` of the reference's lower end.

    Parameters
    ----------
    model : RCMDP
    result : PGResult or array_like (S, A)
        A run of :func:`rcmdp_pg.train`, or the policy of any solver.
    reference : Reference, (lower, upper) or float
        ``rcmdp_lp.reference_optimum(model)`` (its ``lower`` is used for the
        gap, its policy for the improvement search), a pair or a number.
    gap : float, default 0.01
        Largest relative gap allowed.
    stat_tol : float, default 1e-6
        Tolerance of the stationarity test (:func:`rcmdp_pg.check_optimality`).

    Returns
    -------
    OptimalityReport
        The passing report (when nothing was raised).

    References
    ----------
    docs/certificates.md, docs/reference.md, docs/optimality.md.

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import RCMDP, L1Ball
    >>> from rcmdp_pg import train, regression_check
    >>> P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.1, 0.9]]])
    >>> m = RCMDP(transitions=P, costs=[[1.0, 2.0], [3.0, 0.5]], constraint_costs=[[0.0, 1.0], [1.0, 0.0]],
    ...           budget=6.0, gamma=0.9, initial=[1.0, 0.0], ambiguity=L1Ball(0.2))
    >>> r = train(m, variant="robust-constrained", iterations=300)
    >>> regression_check(m, r, 9.0)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    AssertionError: gap to reference ...% > 1% (certified vhat <= 9.6..., reference lower bound 9)
    """
    if not isinstance(model, RCMDP):
        raise ValueError(f"`model` must be an RCMDP, got {type(model).__name__}")
    if isinstance(result, PGResult):
        model, result, _ = _check_result(model, result)
        policy = np.asarray(result.policy, dtype=np.float64)
    else:
        policy = check_policy(result, model, "result")
    g = float(as_float_array(gap, "gap", shape=(), nonnegative=True))
    ref_lo, _ = _ref_bounds(reference)
    rep = check_optimality(model, policy, reference=reference, gap=g, stat_tol=stat_tol)
    d0 = model.budget
    if not rep.feasible:
        lo = float(rep.certificate.lower)
        raise AssertionError(
            "worst-case constraint {} > d0 = {} (by {:.2g}) under the witness kernel".format(*_distinct(lo, d0), lo - d0)
        )
    vhat = rep.vhat_bracket[1]
    rel = rep.gap  # relative_gap(vhat, reference.lower, scale=1e-3 V_c), as check_optimality reports it
    if rel > g:
        floor = _GAP_FLOOR * rep.scales["V_c"]
        what = "{}% > {}%".format(*_distinct(100 * rel, 100 * g, 2))
        if abs(ref_lo) < floor:
            what += f" (of 1e-3 V_c = {floor:.3g}: the reference is near 0)"
        raise AssertionError(f"gap to reference {what} (certified vhat <= {vhat:.6g}, reference lower bound {ref_lo:.6g})")
    if not rep.ok:
        raise AssertionError("not optimal: " + "; ".join(rep.failures) + f"\n{rep}")
    return rep
