"""The ``rcmdp solve`` command: reference optima from the command line (issue 4, item 6).

``rcmdp solve MODEL --method mdp|cmdp|robust|rcmdp [--out POLICY] [--json] [--time-limit T]
[--mccormick auto|on|off] [--exact-worker auto|on|off] [--save-reference REF.npz]``

* ``mdp``: nominal MDP optimum (Howard policy iteration), :func:`rcmdp_lp.solve_mdp`;
* ``cmdp``: nominal CMDP optimum (the Lagrangian dual by policy iteration, the occupancy LP as fallback),
  :func:`rcmdp_lp.solve_cmdp`;
* ``robust``: robust MDP optimum (robust policy iteration), :func:`rcmdp_lp.solve_robust_mdp`;
* ``rcmdp`` (default): the certified bracket of the RCMDP optimum,
  :func:`rcmdp_lp.reference_optimum`, with a progress line on stderr
  (overwritten in place on a terminal, one plain line every few seconds
  otherwise; ``--quiet`` turns it off). ``--save-reference`` writes the result
  with its proofs (:func:`rcmdp_lp.save_reference`) for ``rcmdp check-reference``.

Exit codes: 0 solved (``rcmdp``: the bracket closed to ``--tol``, its policy certified; ``mdp``,
``cmdp``, ``robust``: the solution passed its own ``ok()``), 1 the budget is infeasible, or the bracket
did not close within the time limit, or no certified-feasible policy was found; 2 bad input; 3 solver
failure, including a ``mdp``/``cmdp``/``robust`` solution that fails its ``ok()`` (printed, marked NOT
VERIFIED, with one line on stderr).

References
----------
docs/reference.md.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["register", "run"]

METHODS = ("mdp", "cmdp", "robust", "rcmdp")


def _cli_error(msg: str) -> Exception:
    from .cli import CLIError

    return CLIError(msg)


def _positive_float(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not math.isfinite(x) or x <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return x


#: ``auto|on|off`` of a switch option -> the library's ``None|True|False``
_SWITCH = {None: None, "auto": None, "on": True, "off": False}


def register(subparsers: Any) -> None:
    """Add the ``solve`` subcommand (see :mod:`rcmdp_lp.cli`)."""
    p = subparsers.add_parser(
        "solve",
        help="reference optima: nominal MDP / CMDP, robust MDP, or a certified bracket of the RCMDP optimum",
        description="Solve MODEL. --method mdp: nominal MDP (policy iteration); cmdp: nominal constrained MDP "
        "(occupancy-measure LP); robust: robust MDP (robust policy iteration; a deterministic policy, randomised for s-rectangular sets); "
        "rcmdp: a certified bracket lower <= OPT <= upper of the robust constrained optimum, with a policy "
        "certified to meet the budget whose certified worst-case cost is 'upper' (Lagrangian bound and "
        "branch and bound over policy boxes).",
        epilog="Exit codes: 0 solved (rcmdp: gap <= --tol and the policy certified), 1 infeasible budget / time "
        "limit reached with an open gap / no certified-feasible policy (also an uncertified one), 2 bad input, "
        "3 solver failure.",
    )
    p.add_argument("model", metavar="MODEL", help="model file (.json, see 'rcmdp evaluate --help')")
    p.add_argument("--method", choices=METHODS, default="rcmdp", help="what to solve (default: rcmdp)")
    p.add_argument("--which", choices=("cost", "constraint"), default=None,
                   help="stage cost minimised by --method mdp/robust (default: cost)")
    p.add_argument("--out", metavar="POLICY", type=Path, default=None,
                   help="write the policy (.json, .npy or .csv); not written when the budget is infeasible")
    p.add_argument("--json", action="store_true", help="print machine-readable JSON on stdout instead of text")
    p.add_argument("--time-limit", type=_positive_float, default=None, metavar="T",
                   help="seconds for the rcmdp branch and bound (default: 60)")
    p.add_argument("--tol", type=_positive_float, default=None,
                   help="absolute gap at which rcmdp stops (default: 1e-5 relative to the root bracket's ends, "
                   "the value the JSON's 'tol' reports)")
    p.add_argument("--mccormick", choices=("auto", "on", "off"), default=None,
                   help="rcmdp only: the two-kernel McCormick bound in the branch and bound (docs/reference.md, "
                   "'Separate kernels in the search'): auto (default) lets the search decide, on uses it from "
                   "the heuristics step on, off never")
    p.add_argument("--exact-worker", choices=("auto", "on", "off"), default=None,
                   help="rcmdp only: re-derive the certificates exactly in a second process while the search runs "
                   "(docs/reference.md, 'The lower end is proven'): auto (default) after 5 s of search on a "
                   "machine with two or more cores, on from the first box, off never (e.g. for parallel runs)")
    p.add_argument("--save-reference", metavar="REF.npz", type=Path, default=None,
                   help="rcmdp only: write the bracket with all its proofs (certificates, the search tree) to this "
                   "file, atomically, for 'rcmdp check-reference'")
    p.add_argument("--quiet", action="store_true", help="no progress line on stderr")
    p.set_defaults(func=run)


class _ProgressLine:
    """The branch-and-bound progress on stderr: ``\\r``-overwritten on a tty, plain lines otherwise.

    Plain lines come every :data:`rcmdp_lp._cli_progress.PROGRESS_EVERY`
    seconds; a :class:`rcmdp_lp._cli_progress.Heartbeat` fills the phases
    that report nothing (the Lagrangian bound before the first box).
    """

    def __init__(self, stream: Any, every: float | None = None):
        from ._cli_progress import PROGRESS_EVERY, Heartbeat, is_terminal

        self.stream = stream
        self.tty = is_terminal(stream)
        self.width = 0
        self.every = 0.5 if self.tty else (PROGRESS_EVERY if every is None else every)
        self.beat = None if self.tty else Heartbeat(stream, every=self.every, label="rcmdp solve:")
        if self.beat is not None:
            self.beat.set("Lagrangian bound and first boxes")

    def __call__(self, p: Any) -> None:
        up = "inf" if not math.isfinite(p.upper) else f"{p.upper:.10g}"
        gap = "inf" if not math.isfinite(p.gap) else f"{p.gap:.3g}"
        line = (f"rcmdp solve: {p.seconds:7.1f}s  lower {p.lower:.10g}  upper {up}  gap {gap}  "
                f"boxes {p.boxes} ({p.open_boxes} open)")
        if self.tty:
            self.stream.write("\r" + line.ljust(self.width))
            self.width = max(self.width, len(line))
            self.stream.flush()
        else:
            self.beat.set(f"branch and bound (last: {line.removeprefix('rcmdp solve: ').strip()})")
            self.beat.write(line)

    def close(self) -> None:
        if self.beat is not None:
            self.beat.stop()
        if self.tty and self.width:
            self.stream.write("\n")
            self.stream.flush()


def _solver_name(method: str) -> str:
    """``"occupancy-lp/highs"`` -> ``"occupancy LP, HiGHS"``: the solver that produced the answer."""
    if method == "lagrangian-pi":
        return "Lagrangian dual, policy iteration"
    kind, _, solver = method.partition("/")
    names = {"clarabel": "Clarabel", "highs": "HiGHS"}
    return f"{kind.replace('-lp', ' LP')}, {names.get(solver, solver)}" if solver else kind


def _f(x: float) -> Any:
    """JSON-safe float (inf/nan as strings)."""
    x = float(x)
    return x if math.isfinite(x) else str(x)


def _pq(x: Any) -> str | None:
    if x is None:
        return None
    from fractions import Fraction

    q = Fraction(x)
    return f"{q.numerator}/{q.denominator}"


def _policy_text(pi: np.ndarray) -> list[str]:
    if pi.size > 60:
        return [f"policy     ({pi.shape[0]} x {pi.shape[1]}; use --out or --json to get it)"]
    rows = ["policy     pi(a|s), one row per state:"]
    rows += ["           s=%-3d " % s + " ".join(f"{x:.6g}" for x in row) for s, row in enumerate(pi)]
    return rows


def run(args: argparse.Namespace) -> int:
    """Run ``rcmdp solve`` (see the module docstring); returns the exit code."""
    from ._io import load_model, save_policy

    t0 = time.perf_counter()
    if args.out is not None:  # before the solve, not after it
        from ._io import check_policy_path

        try:
            check_policy_path(args.out, "--out")
        except ValueError as exc:
            raise _cli_error(str(exc).replace("`--out`", "--out")) from None
    save_ref = getattr(args, "save_reference", None)
    if save_ref is not None and args.method != "rcmdp":
        raise _cli_error(f"--save-reference needs --method rcmdp, got --method {args.method}")
    for flag, given in (("--mccormick", args.mccormick), ("--exact-worker", args.exact_worker),
                        ("--time-limit", args.time_limit), ("--tol", args.tol)):
        if given is not None and args.method != "rcmdp":  # refused, not dropped: it would change nothing
            raise _cli_error(f"{flag} needs --method rcmdp, got --method {args.method}")
    if args.which is not None and args.method not in ("mdp", "robust"):
        raise _cli_error(f"--which needs --method mdp or robust, got --method {args.method}")
    which = args.which or "cost"
    time_limit = 60.0 if args.time_limit is None else args.time_limit
    from ._io import check_output_paths, model_inputs

    try:  # folders exist, no output replaces the model (or its .npz) or the other output
        check_output_paths({"--out": args.out, "--save-reference": save_ref}, model_inputs(args.model))
    except ValueError as exc:
        raise _cli_error(str(exc)) from None
    model = load_model(Path(args.model))
    out: dict[str, Any] = {"command": "solve", "model": str(args.model), "digest": model.digest(), "S": model.S, "A": model.A,
                           "gamma": model.gamma, "budget": model.budget, "method": args.method}
    lines: list[str] = []
    policy: np.ndarray | None = None
    code = 0
    if args.method == "mdp":
        from ._reference import solve_mdp

        r = solve_mdp(model, which=which)
        policy = r.policy
        out.update(status=r.status, which=r.which, value=r.value, residual=r.residual, solver=r.method)
        lines.append(f"nominal MDP optimum of the {r.which}: v*(p0) = {r.value:.12g} "
                     f"(Howard policy iteration, optimality residual {r.residual:.2g})")
    elif args.method == "cmdp":
        from ._reference import solve_cmdp

        r = solve_cmdp(model)
        out.update(status=r.status, value=_f(r.value), constraint_value=r.constraint_value,
                   multiplier=_f(r.multiplier), min_constraint=None if r.min_constraint is None else r.min_constraint,
                   solver=r.method, policy_value=_f(r.policy_value), policy_constraint=_f(r.policy_constraint))
        if r.status == "infeasible":
            code = 1
            lines.append(f"nominal CMDP INFEASIBLE: the smallest achievable nominal constraint value is "
                         f"{r.min_constraint:.12g} > d0 = {model.budget!r}")
        else:
            policy = r.policy
            # the returned policy's own values (linear solves), not the occupancy's d . x, which can read -4e-11
            # for a constraint that costs nothing
            pc = r.policy_constraint
            rel = "<= d0 =" if pc <= model.budget else f"= d0 + {pc - model.budget:.2g} (the solver's tolerance), d0 ="
            lines.append(f"nominal CMDP optimum: v(p0) = {r.value:.12g}; the policy's nominal constraint "
                         f"{pc:.12g} {rel} {model.budget!r}, multiplier {r.multiplier:.6g} "
                         f"({_solver_name(r.method)})")
    elif args.method == "robust":
        from ._reference import solve_robust_mdp

        r = solve_robust_mdp(model, which=which)
        policy = r.policy
        cert = r.certificate
        out.update(status=r.status, which=r.which, value=r.value, lower=r.lower, residual=r.residual, solver=r.method,
                   certified_upper=None if cert is None else _pq(cert.upper),
                   certified_upper_float=None if cert is None else float(cert.upper))
        sym = "vhat" if r.which == "cost" else "uhat"
        lines.append(f"robust MDP optimum of the {r.which}: min_pi {sym}(p0) = {r.value:.12g} "
                     f"(robust policy iteration; optimality residual {r.residual:.2g}, proven >= {r.lower:.12g})")
        if cert is not None:
            lines.append(f"certified  {sym}^pi(p0) <= {float(cert.upper):.12g} for the returned policy (exact)")
    else:
        from ._bnb import reference_optimum

        prog = None if (args.quiet or args.json) else _ProgressLine(sys.stderr)
        try:
            r = reference_optimum(model, time_limit=time_limit, tol=args.tol, progress=prog,
                                  mccormick=_SWITCH[args.mccormick], exact_worker=_SWITCH[args.exact_worker],
                                  progress_every=prog.every if prog is not None else 0.5)
        finally:
            if prog is not None:
                prog.close()
        policy = r.policy if r.status != "infeasible" else None
        if save_ref is not None:
            from ._reference_io import save_reference

            save_reference(r, save_ref)
            out["reference"] = str(save_ref)
            lines_after = [f"reference  written to {save_ref} (check it with: rcmdp check-reference MODEL {save_ref})"]
        else:
            lines_after = []
        out.update(status=r.status, lower=_f(r.lower), upper=_f(r.upper), gap=_f(r.gap), tol=_f(r.tol),
                   solver=r.method, lam=_f(r.lam), lagrangian_lower=_f(r.lagrangian_lower),
                   min_constraint=r.min_constraint, boxes=r.boxes, open_boxes=r.open_boxes,
                   certified=r.certificate is not None and r.status != "infeasible",
                   constraint_upper=None if r.certificate is None else _pq(r.certificate.upper),
                   cost_upper=None if r.cost_certificate is None else _pq(r.cost_certificate.upper))
        if r.status == "infeasible":
            code = 1
            if model.ambiguity.rectangularity != "none":
                lines.append(f"INFEASIBLE: even the most careful policy has worst-case constraint "
                             f"min_pi uhat(p0) = {r.min_constraint:.12g} > d0 = {model.budget!r}")
            else:  # a scenario set: the search proved no policy meets d0; its min_constraint is an upper estimate
                lines.append(f"INFEASIBLE: no policy meets d0 = {model.budget!r} (proven by the search's tree); "
                             f"the most careful policy found has worst-case constraint uhat(p0) = "
                             f"{r.min_constraint:.12g} (an upper estimate of min_pi uhat(p0))")
        else:
            code = 0 if r.status == "optimal" else 1  # not "optimal_uncertified": exit 0 means certified
            up = "inf" if not math.isfinite(r.upper) else f"{r.upper:.12g}"
            lines.append(f"bracket    {r.lower:.12g} <= OPT <= {up}   (gap {r.gap:.3g}, tol {r.tol:.3g})")
            lines.append(f"status     {r.status} after {r.boxes} boxes in {r.seconds:.1f}s "
                         f"(Lagrangian bound {r.lagrangian_lower:.12g} at lam = {r.lam:.6g})")
            if r.certificate is not None:
                lines.append(f"certified  the policy meets the budget (uhat(p0) <= {float(r.certificate.upper):.12g} "
                             f"<= d0 = {model.budget!r}) and its vhat(p0) <= upper, exactly")
            elif r.policy is not None:
                lines.append("NOT certified: the certificate module is unavailable; upper is a float value")
        lines.extend(lines_after)
    if policy is not None:
        out["policy"] = np.asarray(policy).tolist()
        if args.out is not None:
            save_policy(policy, args.out)
            out["out"] = str(args.out)
    unverified = False
    if args.method != "rcmdp" and r.status == "optimal":
        out["ok"] = bool(r.ok())
        unverified = not out["ok"]
    if unverified:
        # the solution's own re-check failed: its numbers are shown but are not an answer (exit 3, as for a
        # solver failure; e.g. an unused action of cost 1e11 beside costs of order 1, or gamma near 1)
        code = 3
        lines.append("NOT VERIFIED: the solution failed its own check (ok() is False); the numbers above are the "
                     "solver's, not a verified optimum")
    out["seconds"] = time.perf_counter() - t0
    out["exit_code"] = code
    if args.json:
        json.dump(out, sys.stdout, indent=2)
        sys.stdout.write("\n")
        if unverified:
            _unverified_line(args.method)
        return code
    print(f"model      {args.model}  (S={model.S}, A={model.A}, gamma={model.gamma!r}, d0={model.budget!r}, "
          f"digest {model.digest()[:16]})")
    print(f"method     {args.method}")
    for ln in lines:
        print(ln)
    if policy is not None:
        for ln in _policy_text(np.asarray(policy)):
            print(ln)
        if args.out is not None:
            print(f"policy written to {args.out}")
    elif args.out is not None:
        why = "the budget is infeasible" if out.get("status") == "infeasible" else "no certified-feasible policy was found"
        print(f"no policy written ({args.out}): {why}")
    if unverified:
        _unverified_line(args.method)
    return code


def _unverified_line(method: str) -> None:
    sys.stdout.flush()
    print(f"rcmdp: error: the {method} solution failed its own check (ok() is False): not a verified optimum",
          file=sys.stderr)
