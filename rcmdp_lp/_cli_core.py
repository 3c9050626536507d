"""Core ``rcmdp`` commands: ``evaluate``, ``certify`` and ``verify`` (issue 3, item 5).

Registered by :mod:`rcmdp_lp.cli` through :func:`register`. The certificate
modules (``rcmdp_lp._certify``, ``rcmdp_lp._verify``) are imported lazily
inside the commands, so ``rcmdp --help`` and ``rcmdp evaluate`` do not
depend on them.

Exact numbers are printed as decimals rounded *outwards* (a lower bound
rounded down, an upper bound rounded up, so the printed bracket is still a
true bracket). The exact ``p/q`` of the bounds and of the threshold is in
``certify --json`` and ``certify --verbose`` (see docs/cli.md).

References
----------
docs/evaluation.md (robust evaluation) and docs/certificates.md (certificates).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from decimal import ROUND_CEILING, ROUND_FLOOR, ROUND_HALF_EVEN, Context, Decimal
from fractions import Fraction
from pathlib import Path
from typing import Any

__all__ = ["register", "format_fraction", "format_bracket"]

#: Significant digits of printed exact numbers.
DIGITS = 15
#: Show ``p/q`` when ``len("p/q")`` is at most this.
SHORT_FRACTION = 41


# ---------------------------------------------------------------------------
# number formatting
# ---------------------------------------------------------------------------
def format_fraction(x: Fraction, *, digits: int = DIGITS, rounding: str = "nearest") -> str:
    """``x`` as a decimal with ``digits`` significant digits.

    ``rounding`` is ``"nearest"``, ``"down"`` (towards -inf) or ``"up"``
    (towards +inf); the division is exact, so ``"down"`` never exceeds ``x``
    and ``"up"`` is never below it. Exactly representable short values are
    printed exactly (``Fraction(1, 4)`` is ``0.25``).

    Examples
    --------
    >>> from fractions import Fraction
    >>> format_fraction(Fraction(2, 3), digits=4, rounding="down"), format_fraction(Fraction(2, 3), digits=4, rounding="up")
    ('0.6666', '0.6667')
    >>> format_fraction(Fraction(5, 4))
    '1.25'
    """
    x = Fraction(x)
    if x == 0:
        return "0"
    mode = {"nearest": ROUND_HALF_EVEN, "down": ROUND_FLOOR, "up": ROUND_CEILING}[rounding]
    ctx = Context(prec=digits, rounding=mode)
    d = ctx.divide(Decimal(x.numerator), Decimal(x.denominator))
    if 1e-6 <= abs(d) < Decimal(10) ** digits:
        s = format(d, "f")
        if "." in s:
            s = s.rstrip("0").rstrip(".")
        return s
    return format(d, "e")


def _short_pq(x: Fraction) -> str | None:
    x = Fraction(x)
    if x.denominator == 1:
        return None
    s = f"{x.numerator}/{x.denominator}"
    return s if len(s) <= SHORT_FRACTION else None


def format_exact(x: Fraction, *, pq: bool = True) -> str:
    """``x`` to :data:`DIGITS` digits, with ``= p/q`` when short, not exactly shown and ``pq`` is true.

    A rounded value ends in ``...`` (``pq=False``) or ``... (= p/q)``; a
    value whose ``p/q`` is long is marked ``~``.

    Examples
    --------
    >>> from fractions import Fraction
    >>> format_exact(Fraction(1, 3)), format_exact(Fraction(1, 3), pq=False), format_exact(Fraction(1, 4))
    ('0.333333333333333... (= 1/3)', '0.333333333333333...', '0.25')
    """
    x = Fraction(x)
    dec = format_fraction(x)
    if Fraction(Decimal(dec)) == x:
        return dec
    if not pq:
        return f"{dec}..."
    short = _short_pq(x)
    return f"{dec}... (= {short})" if short else f"~{dec}"


def format_bracket(lower: Fraction, upper: Fraction, name: str, *, pq: bool = True) -> str:
    """``lower <= name <= upper`` with outward rounding, or ``name = value`` if they are equal.

    With ``pq`` (default) the exact bounds are appended when they are short.

    Examples
    --------
    >>> from fractions import Fraction
    >>> format_bracket(Fraction(1, 3), Fraction(1, 2), "u", pq=False)
    '0.333333333333333 <= u <= 0.5'
    """
    lower, upper = Fraction(lower), Fraction(upper)
    if lower == upper:
        return f"{name} = {format_exact(lower, pq=pq)}"
    # outward rounding keeps the printed bracket true (and lo < hi whenever lower < upper)
    lo = format_fraction(lower, rounding="down")
    hi = format_fraction(upper, rounding="up")
    text = f"{lo} <= {name} <= {hi}"
    pql, pqu = _short_pq(lower), _short_pq(upper)
    if pq and pql and pqu:
        text += f"   (exact bounds {pql} and {pqu})"
    return text


def _positive_int(text: str) -> int:
    """argparse type: a positive integer."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r:.40}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def _fraction_arg(text: str) -> Fraction:
    """argparse type: an exact decimal (``0.1`` is 1/10) or ``p/q`` (``rcmdp_lp._validation.as_fraction``: bounded)."""
    from ._validation import MAX_NUMBER_DIGITS, as_fraction

    try:
        return as_fraction(text, "T")
    except ValueError as e:
        if "must be a decimal" in str(e):
            raise argparse.ArgumentTypeError(f"expected a decimal number or p/q, got {text!r}") from None
        raise argparse.ArgumentTypeError(f"expected a decimal number or p/q of at most {MAX_NUMBER_DIGITS} "
                                         f"characters with an exponent within +-{MAX_NUMBER_DIGITS}, "
                                         f"got {text[:60]!r}") from None


# ---------------------------------------------------------------------------
# shared plumbing
# ---------------------------------------------------------------------------
def _cli_error(msg: str) -> Exception:
    from .cli import CLIError

    return CLIError(msg)


def _resolve_pair(args: argparse.Namespace, second: str) -> tuple[Path, Path, bool]:
    """``(model_path, second_path, is_example)`` from MODEL/SECOND and ``--example``."""
    from ._io import example_paths

    given = [p for p in (args.model, getattr(args, second)) if p is not None]
    if getattr(args, "example", False):
        ex_model, ex_policy = example_paths()
        if second == "policy":
            if given:
                raise _cli_error(f"{args.command}: --example takes no MODEL or POLICY (got {' '.join(given)})")
            return ex_model, ex_policy, True
        if len(given) != 1:  # verify --example CERT
            raise _cli_error(f"{args.command}: with --example give exactly one file, the certificate CERT")
        return ex_model, Path(given[0]), True
    if len(given) != 2:
        raise _cli_error(f"{args.command}: MODEL and {second.upper()} are required (or use --example)")
    return Path(given[0]), Path(given[1]), False


def _load(model_path: Path, policy_path: Path | None):
    from ._io import load_model, load_policy

    model = load_model(model_path)
    policy = None if policy_path is None else load_policy(policy_path, model)
    return model, policy


def _describe_ambiguity(model: Any) -> str:
    return model.ambiguity.describe()


def _model_line(path: Path, model: Any, example: bool) -> str:
    label = f"{path} (bundled example)" if example else str(path)
    return (f"model      {label}\n"
            f"           S={model.S}, A={model.A}, gamma={model.gamma!r}, budget d0={model.budget!r}, "
            f"{_describe_ambiguity(model)}, digest {model.digest()[:16]}")


def _print_json(obj: Any) -> None:
    json.dump(obj, sys.stdout, indent=2)
    sys.stdout.write("\n")


def _add_json(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print machine-readable JSON on stdout instead of text")


# ---------------------------------------------------------------------------
# rcmdp evaluate
# ---------------------------------------------------------------------------
def run_evaluate(args: argparse.Namespace) -> int:
    """Nominal and worst-case values of a policy, cost and constraint, against d0 (floats)."""
    from ._evaluate import evaluate, robust_evaluate

    model_path, policy_path, example = _resolve_pair(args, "policy")
    model, policy = _load(model_path, policy_path)
    rows = {}
    for which in ("cost", "constraint"):
        nom = evaluate(model, policy, which=which)
        rob = robust_evaluate(model, policy, which=which, method="pi")
        rows[which] = (nom, rob)
    worst_u = rows["constraint"][1].value
    within = bool(worst_u <= model.budget)
    if args.json:
        _print_json({
            "command": "evaluate",
            "model": str(model_path), "policy": str(policy_path), "example": example,
            "digest": model.digest(), "S": model.S, "A": model.A, "gamma": model.gamma,
            "budget": model.budget, "ambiguity": model.ambiguity.kind,
            "nominal": {w: rows[w][0].value for w in rows},
            "worst_case": {w: rows[w][1].value for w in rows},
            "worst_case_residual": {w: rows[w][1].residual for w in rows},
            "within_budget": within,
            "method": "pi", "exact": False, "exit_code": 0,
        })
        return 0
    print(_model_line(model_path, model, example))
    print(f"policy     {policy_path}")
    print()
    print(f"{'':12}{'nominal':>22}{'worst case':>22}")
    for which, label in (("cost", "cost v(p0)"), ("constraint", "constraint u(p0)")):
        nom, rob = rows[which]
        print(f"{label:<18}{nom.value:>16.12g}{rob.value:>22.12g}")
    print()
    verdict = "within" if within else "OVER"
    print(f"worst-case constraint {worst_u:.12g} is {verdict} the budget d0 = {model.budget!r} "
          f"(floating point; run 'rcmdp certify' for an exact proof)")
    return 0


# ---------------------------------------------------------------------------
# rcmdp certify
# ---------------------------------------------------------------------------
def _import_certify():
    try:
        from ._certify import certify
    except ModuleNotFoundError as exc:
        if exc.name not in ("rcmdp_lp._certify",):
            raise
        raise _cli_error("certificates are not available: module rcmdp_lp._certify is not installed") from None
    return certify


def _certificate_summary(cert: Any) -> dict[str, Any]:
    def pq(x: Any) -> str | None:
        if x is None:
            return None
        x = Fraction(x)
        return f"{x.numerator}/{x.denominator}"

    return {
        "verdict": cert.verdict,
        "which": cert.which,
        "lower": pq(cert.lower),
        "upper": pq(cert.upper),
        "exact": pq(cert.exact),
        "threshold": pq(cert.threshold),
        "lower_float": float(cert.lower),
        "upper_float": float(cert.upper),
        "threshold_float": float(cert.threshold),
        "threshold_source": getattr(cert, "threshold_source", None),
        "model_digest": cert.model_digest,
        "method": getattr(cert, "method", None),
    }


def run_certify(args: argparse.Namespace) -> int:
    """Prove that the policy meets the budget (exit 0) or that it violates it (exit 1).

    The text output shows decimals rounded outwards; ``--verbose`` adds the
    exact ``p/q`` of the bounds and the threshold and how the certificate
    was obtained; ``--json`` gives both (``lower``/``upper``/``threshold`` as
    ``"p/q"`` strings and ``*_float`` decimals).
    """
    model_path, policy_path, example = _resolve_pair(args, "policy")
    if args.out is not None:  # before the certificate is computed, not after
        from ._io import check_output_paths, model_inputs

        try:
            check_output_paths({"--out": args.out}, {**model_inputs(model_path), "POLICY": policy_path})
        except ValueError as exc:
            raise _cli_error(str(exc)) from None
    model, policy = _load(model_path, policy_path)
    certify = _import_certify()
    kw = {} if args.threshold is None else {"threshold": args.threshold}
    cert = certify(model, policy, which=args.which, **kw)
    if args.out is not None:
        from ._io import atomic_write_text

        atomic_write_text(args.out, cert.to_json())
    if cert.verdict not in ("meets", "violates"):
        raise ValueError(f"certify returned an unknown verdict {cert.verdict!r}")
    code = 0 if cert.verdict == "meets" else 1
    if args.json:
        out = {"command": "certify"}
        out.update(_certificate_summary(cert))
        out.update({"model": str(model_path), "policy": str(policy_path), "example": example,
                    "certificate": None if args.out is None else str(args.out), "exit_code": code})
        _print_json(out)
        return code
    verbose = bool(getattr(args, "verbose", False))
    sym = "uhat(p0)" if cert.which == "constraint" else "vhat(p0)"
    what = ("worst-case discounted constraint cost" if cert.which == "constraint"
            else "worst-case discounted objective cost")
    source = getattr(cert, "threshold_source", "budget" if cert.which == "constraint" else "given")
    thr_name = "d0" if source == "budget" else "t"
    print(_model_line(model_path, model, example))
    print(f"policy     {policy_path}")
    print(f"quantity   {sym}: the {what} from p0, maximised over the ambiguity set")
    print(f"bracket    {format_bracket(cert.lower, cert.upper, sym, pq=verbose)}")
    lo_q, up_q = Fraction(cert.lower), Fraction(cert.upper)
    if verbose and lo_q != up_q and not (_short_pq(lo_q) and _short_pq(up_q)):
        pq = f"[{lo_q.numerator}/{lo_q.denominator}, {up_q.numerator}/{up_q.denominator}]"
        print(f"as p/q     {pq}" if len(pq) <= 2000 else f"as p/q     ({len(pq)} characters; see --json)")
    if cert.exact is not None and lo_q != up_q:
        print(f"exact      {sym} = {format_exact(cert.exact, pq=verbose)}")
    thr = Fraction(cert.threshold)
    if source == "upper":
        print("threshold  none given (use --threshold T): the bracket is the result")
        code = 0
    else:
        label = "budget" if source == "budget" else "threshold"
        print(f"{label:<10} {thr_name} = {format_exact(thr, pq=verbose)}")
        if code == 0:
            margin = thr - up_q
            detail = (f"margin {thr_name} - {sym} >= {format_fraction(margin, digits=6, rounding='down')}"
                      if margin > 0 else f"{sym} = {thr_name} exactly")
            print(f"verdict    MEETS: {sym} <= {thr_name} under every model in the ambiguity set ({detail})")
        else:
            excess = lo_q - thr
            print(f"verdict    VIOLATES: a model in the ambiguity set gives {sym} > {thr_name} "
                  f"(excess >= {format_fraction(excess, digits=6, rounding='down')}); "
                  f"the certificate holds that transition model")
    if verbose:
        print(f"method     {getattr(cert, 'method', '?')}, {getattr(cert, 'iterations', '?')} iteration(s), "
              f"threshold source {source}; model digest {cert.model_digest}")
    if args.out is not None:
        again = f"--example {args.out}" if example else f"{model_path} {args.out}"
        from ._limits import MAX_FILE_BYTES

        try:
            size = os.path.getsize(args.out)
        except OSError:  # the file was written (atomically) above; a failing stat must not turn the verdict into 3
            size = None
        if size is not None and size > MAX_FILE_BYTES:  # verify's default limit would refuse the file the hint names
            again += f" --max-bytes {size}"
        shown = "" if size is None else f"{size:,} bytes; "
        print(f"certificate written to {args.out} ({shown}check it with: rcmdp verify {again})")
    return code


# ---------------------------------------------------------------------------
# rcmdp verify
# ---------------------------------------------------------------------------
def run_verify(args: argparse.Namespace) -> int:
    """The deploy gate: exit 0 only if CERT is valid AND proves uhat(p0) <= d0 for the model's own budget.

    Exit 1 when the certificate is invalid (the failures are listed) or valid
    but proving something else (a violation, another threshold, a cost
    bracket: one line says what it proves); exit 2 on bad input (unreadable
    or oversized files). The exit code survives a closed pipe on stdout.
    """
    model_path, cert_path, example = _resolve_pair(args, "cert")
    model, _ = _load(model_path, None)
    try:
        from ._verify import verify_report
    except ModuleNotFoundError as exc:
        if exc.name != "rcmdp_lp._verify":
            raise
        raise _cli_error(f"certificates are not available: module {exc.name} is not installed") from None
    from ._io import read_text
    from ._limits import certificate_count_error, kernel_entries_of, unique_keys

    text = read_text(cert_path, args.max_bytes)  # regular file, size limit, UTF-8: errors name the file (exit 2)
    why = certificate_count_error(text, model.S, model.A, model.ambiguity.verify_value_rows(),
                                 kernel_entries=kernel_entries_of(model))
    if why:  # refused before parsing: json.loads of a hostile file could cost gigabytes
        raise _cli_error(f"{cert_path}: not a valid certificate file ({why})")
    try:
        doc = json.loads(text, object_pairs_hook=unique_keys)
    except json.JSONDecodeError as exc:
        raise _cli_error(f"{cert_path}: not a valid certificate file (malformed JSON: {exc.msg} at line "
                         f"{exc.lineno} column {exc.colno})") from None
    except (ValueError, RecursionError) as exc:
        raise _cli_error(f"{cert_path}: not a valid certificate file (malformed JSON: "
                         f"{str(exc).split(';')[0] or 'nested too deeply'})") from None
    if not isinstance(doc, dict) or doc.get("schema") != "rcmdp-certificate":
        raise _cli_error(f"{cert_path}: not a valid certificate file (expected a JSON object with "
                         f"\"schema\": \"rcmdp-certificate\")")
    del doc  # verify_report parses the text itself: not two parsed copies at once
    policy = None
    if getattr(args, "policy", None):
        from ._io import load_policy

        policy = load_policy(args.policy, model)
    report = verify_report(model, text, policy=policy, max_bytes=args.max_bytes)
    code = 0 if report.proves_budget else 1
    lines: list[str] = []
    if args.json:
        out = {"command": "verify", **report.to_dict()}
        out.update(model=str(model_path), certificate=str(cert_path), example=example,
                   policy_checked=policy is not None, exit_code=code)
        lines.append(json.dumps(out, indent=2, sort_keys=True))
    elif report.proves_budget:
        lines.append(f"PASS: certificate VALID and the budget is met: {cert_path} against {model_path} "
                     f"(model digest {model.digest()[:16]})")
        lines.append(f"  {report.statement}")
        if policy is None:
            lines.append("  note: no --policy given, so the certificate may be about another policy "
                         f"(certified policy sha256 {str(report.policy_sha256)[:16]}...)")
    elif report.ok:
        lines.append(f"FAIL: certificate VALID but it does not prove the budget d0 is met: {report.statement}")
    else:
        lines.append(f"FAIL: certificate INVALID: {cert_path} against {model_path} "
                     f"({len(report.failures)} failure(s))")
        lines.extend(f"  - {f}" for f in report.failures)
    _emit(lines)
    return code


def _emit(lines: list[str]) -> None:
    """Print ``lines`` (a closed pipe is absorbed by ``rcmdp_lp.cli.main``, keeping the exit code)."""
    for ln in lines:
        print(ln)


# ---------------------------------------------------------------------------
def register(subparsers: Any) -> None:
    """Add ``evaluate``, ``certify`` and ``verify`` to the ``rcmdp`` parser."""
    p = subparsers.add_parser(
        "evaluate", help="nominal and worst-case values of a policy against the budget d0",
        description="Print the nominal and the worst-case (robust) discounted cost and constraint values of "
        "POLICY from the initial distribution p0, and compare the worst-case constraint value with the "
        "budget d0. Floating-point evaluation (adversary policy iteration); use 'rcmdp certify' for a proof.",
    )
    p.add_argument("model", nargs="?", metavar="MODEL", help="model file (.json, see the README for the format)")
    p.add_argument("policy", nargs="?", metavar="POLICY", help="policy file (.json, .npy or .csv, S rows x A columns)")
    p.add_argument("--example", action="store_true", help="use the bundled example model and policy")
    _add_json(p)
    p.set_defaults(func=run_evaluate)

    p = subparsers.add_parser(
        "certify", help="prove that a policy meets (exit 0) or violates (exit 1) its budget",
        description="Decide exactly whether the worst-case constraint value uhat(p0) of POLICY over the "
        "ambiguity set is at most the budget d0, and print the exact bracket. Exit 0 if the policy meets the "
        "budget, 1 if it violates it, 2 on bad input. With --out the certificate (a super-solution, or a "
        "witness transition model) is written as JSON for 'rcmdp verify'.",
        epilog="Example: rcmdp certify --example",
    )
    p.add_argument("model", nargs="?", metavar="MODEL", help="model file (.json)")
    p.add_argument("policy", nargs="?", metavar="POLICY", help="policy file (.json, .npy or .csv)")
    p.add_argument("--example", action="store_true", help="certify the bundled example model and policy")
    p.add_argument("--out", metavar="CERT.json", type=Path, help="write the certificate to this file (atomically)")
    p.add_argument("--which", choices=("constraint", "cost"), default="constraint",
                   help="bracket the worst-case constraint value uhat (default) or the objective vhat")
    p.add_argument("--threshold", metavar="T", type=_fraction_arg,
                   help="compare with T instead of the budget d0 (an exact decimal such as 0.1, or p/q); "
                   "with --which cost and no T only the bracket is reported")
    p.add_argument("--verbose", action="store_true",
                   help="also print the exact p/q of the bounds and the threshold, and how the certificate "
                   "was obtained (the default text shows decimals rounded outwards)")
    _add_json(p)
    p.set_defaults(func=run_certify)

    p = subparsers.add_parser(
        "verify", help="deploy gate: exit 0 only if the certificate is valid and proves uhat(p0) <= d0",
        description="Re-derive every claim of the certificate CERT from MODEL in exact rational arithmetic "
        "(kernel rows inside their sets, Bellman inequalities, the budget comparison, the model digest). "
        "Exit 0 only if the certificate is valid AND proves that the worst-case constraint value uhat(p0) "
        "is at most the model's own budget d0; exit 1 if it is invalid (the failures are listed) or proves "
        "anything else (a violation, another threshold, a cost bracket: one line says what); exit 2 on bad "
        "input. Give --policy to also require that the certificate is about the policy you deploy.",
    )
    p.add_argument("model", nargs="?", metavar="MODEL", help="model file (.json)")
    p.add_argument("cert", nargs="?", metavar="CERT", help="certificate file written by 'rcmdp certify --out'")
    p.add_argument("--example", action="store_true", help="use the bundled example model (then give only CERT)")
    p.add_argument("--policy", metavar="POLICY", help="also require the certificate to be about this policy file")
    p.add_argument("--max-bytes", metavar="N", type=_positive_int, default=None,
                   help="refuse a certificate file larger than N bytes (default 268435456 = 256 MiB)")
    _add_json(p)
    p.set_defaults(func=run_verify)
