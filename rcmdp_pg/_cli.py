"""``rcmdp train``: the policy-gradient command (registered through the ``rcmdp.commands`` entry point).

``rcmdp train MODEL --variant V [--gradient exact|monte-carlo] [--adversary A] [--iterations N]
[--seed S] --out RESULT [--policy-out POLICY]``

On a terminal (stderr is a tty) a one-line progress display is redrawn with
a carriage return (iteration, L, uhat vs d0, lambda); otherwise plain log
lines are written about 20 times per run and at least every
:data:`rcmdp_lp._cli_progress.PROGRESS_EVERY` seconds (a "still working"
line if one iteration takes longer). Ctrl-C stops training, saves the
last completed iterate to ``--out`` (``status: interrupted``) and exits 130.

Output: a one-line summary on stderr; with ``--json`` a JSON object on
stdout (``"command": "train"``, the status, iterations, seconds, final
multiplier and last values; keys listed in docs/cli.md).
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from ._config import ADVERSARIES, ALGORITHMS, GRADIENTS, VARIANTS, PGConfig

__all__ = ["register", "run"]


def register(subparsers: Any) -> None:
    """Add the ``train`` command to the ``rcmdp`` CLI (protocol of ``rcmdp_lp.cli``)."""
    p = subparsers.add_parser(
        "train",
        help="train a policy by (robust-constrained) policy gradient",
        description="Train a policy on MODEL: the epigraph solver for the constrained variants (the default, "
        "--algorithm auto), the Lagrangian policy gradient, or the paper's Algorithm 1 as printed (--algorithm paper); "
        "writes a PGResult (.json or .npz) and optionally the policy file that 'rcmdp certify' takes.",
    )
    p.add_argument("model", metavar="MODEL", help="model file (.json, see 'rcmdp evaluate --help')")
    p.add_argument("--variant", required=True, choices=VARIANTS,
                   help="robust or nominal worst case x constrained (solved by --algorithm: the epigraph form by default) or unconstrained")
    p.add_argument("--gradient", default="exact", choices=GRADIENTS,
                   help="exact policy gradient (deterministic) or the paper's Monte Carlo estimate "
                   "(uses --seed) (default: exact)")
    p.add_argument("--adversary", default="separate", choices=ADVERSARIES,
                   help="worst case used by robust-constrained (default: separate)")
    p.add_argument("--algorithm", default="auto", choices=ALGORITHMS,
                   help="auto (default: epigraph for constrained variants), epigraph, lagrangian or paper "
                        "(Algorithm 1 as printed)")
    p.add_argument("--iterations", type=int, default=None, help="number of iterations (default: 5000 exact, 1000 MC)")
    p.add_argument("--seed", type=int, default=None, help="integer seed (Monte Carlo; default: fresh, recorded)")
    p.add_argument("--batch-size", type=int, default=None, help="Monte Carlo episodes per iteration (default 64)")
    p.add_argument("--budget-margin", type=float, default=None, help="train against d0 - margin (default 0)")
    p.add_argument("--out", required=True, metavar="RESULT", help="result file (.json or .npz)")
    p.add_argument("--policy-out", default=None, metavar="POLICY", help="also write the policy (.json/.csv/.npy)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--json", action="store_true",
                   help="print a JSON object (status, iterations, lambda, last values, files) on stdout")
    p.set_defaults(func=run)


class _Progress:
    """The training progress on ``stream``: a redrawn line on a terminal, plain lines otherwise.

    Plain lines: the first and last iteration, every ``total // 20``
    iterations, any iteration ``every`` seconds after the previous line, and
    a heartbeat line (:class:`rcmdp_lp._cli_progress.Heartbeat`) when one
    iteration is silent for longer.
    """

    def __init__(self, total: int, budget: float, stream: Any, quiet: bool, every: float | None = None) -> None:
        from rcmdp_lp._cli_progress import PROGRESS_EVERY, Heartbeat, is_terminal

        self.total, self.budget, self.stream, self.quiet = total, budget, stream, quiet
        self.tty = is_terminal(stream)
        self.every = max(1, total // 20)
        self.last = 0.0
        self.beat = None
        if not quiet and not self.tty:
            self.beat = Heartbeat(stream, every=PROGRESS_EVERY if every is None else every, label="rcmdp train")
            self.beat.set("iteration 1")

    def line(self, k: int, rec: dict) -> str:
        if "F" in rec:  # the epigraph solver's record
            return (f"iter {k + 1}/{self.total}  F = {rec['F']:.6g}  b = {rec['b']:.6g}  uhat = {rec['uhat']:.6g} "
                    f"vs d0 = {self.budget:.6g}")
        return (f"iter {k + 1}/{self.total}  L = {rec['lagrangian']:.6g}  uhat = {rec['uhat']:.6g} "
                f"vs d0 = {self.budget:.6g}  lambda = {rec['lam']:.4g}")

    def __call__(self, k: int, rec: dict) -> bool:
        if self.quiet:
            return False
        if self.tty:
            now = time.monotonic()
            if now - self.last >= 0.1 or k + 1 == self.total:
                self.last = now
                width = 30
                done = int(width * (k + 1) / self.total)
                bar = "#" * done + "-" * (width - done)
                self.stream.write(f"\r[{bar}] {self.line(k, rec)}\x1b[K")
                self.stream.flush()
        elif self.beat is not None:
            self.beat.set(f"iteration {k + 2}/{self.total} (last: {self.line(k, rec)})")
            if (k + 1) % self.every == 0 or k == 0 or k + 1 == self.total or self.beat.due():
                self.beat.write(self.line(k, rec))
        return False

    def close(self) -> None:
        if self.beat is not None:
            self.beat.stop()
        if self.tty and not self.quiet:
            self.stream.write("\n")
            self.stream.flush()


def run(args: argparse.Namespace) -> int:
    """Run ``rcmdp train``; returns 0 (completed) or 130 (interrupted, last iterate saved)."""
    from rcmdp_lp.cli import CLIError
    from rcmdp_lp._io import load_model

    from ._result import _suffix
    from ._train import train

    try:
        _suffix(args.out, "--out")
    except ValueError as exc:
        raise CLIError(str(exc).replace("`--out`", "--out")) from None
    if args.iterations is not None and args.iterations < 1:
        raise CLIError(f"--iterations must be a positive integer, got {args.iterations}")
    if args.seed is not None and args.seed < 0:
        raise CLIError(f"--seed must be a non-negative integer, got {args.seed}")
    if args.algorithm == "paper" and args.gradient != "monte-carlo":  # before the model is read, in the CLI's words
        raise CLIError(f"--algorithm paper (Algorithm 1 as printed) is Monte Carlo: it needs --gradient monte-carlo, "
                       f"got --gradient {args.gradient}")
    from rcmdp_lp._io import check_policy_path

    if args.policy_out:
        try:
            check_policy_path(args.policy_out, "--policy-out")
        except ValueError as exc:
            raise CLIError(str(exc).replace("`--policy-out`", "--policy-out")) from None
    from rcmdp_lp._io import check_output_paths, model_inputs

    try:  # before training, not after: folders exist, no output replaces the model (or its .npz) or the other output
        check_output_paths({"--out": args.out, "--policy-out": args.policy_out or None}, model_inputs(args.model))
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    model = load_model(args.model)
    kw: dict[str, Any] = {"adversary": args.adversary}
    if args.batch_size is not None:
        kw["batch_size"] = args.batch_size
    if args.budget_margin is not None:
        kw["budget_margin"] = args.budget_margin
    try:
        config = PGConfig(**kw)
    except ValueError as exc:  # name the option, not the field
        from ._cli_study import _option_message

        raise CLIError(_option_message(str(exc), {"config.batch_size": "--batch-size",
                                                  "config.budget_margin": "--budget-margin",
                                                  "config.adversary": "--adversary"})) from None
    iterations = args.iterations if args.iterations is not None else None
    from ._config import DEFAULT_ITERATIONS

    total = iterations or DEFAULT_ITERATIONS[args.gradient]
    progress = _Progress(total, model.budget, sys.stderr, args.quiet)
    try:
        result = train(model, variant=args.variant, gradient=args.gradient, iterations=iterations,
                       config=config, rng=args.seed, callback=progress, algorithm=args.algorithm)
    finally:
        progress.close()
    result.save(args.out)
    if args.policy_out:
        result.save_policy(args.policy_out)
    h = result.history
    code = 130 if result.status == "interrupted" else 0
    epi = getattr(result, "epigraph", None) if getattr(result, "algorithm", None) == "epigraph" else None
    cert = getattr(result, "certificate", None)
    if epi:  # the epigraph solver's own outcome: its status, the values of its policy and the certificate's verdict
        summary = (f"{result.status}: epigraph {epi.get('status')}, {result.iterations} inner iterations in "
                   f"{result.seconds:.2f} s")
        if epi.get("status") == "infeasible":
            tb = epi.get("training_budget")
            which = f"d0 = {model.budget:.6g}" if tb is None else f"the training budget d0 - margin = {tb:.6g}"
            summary += f", no policy meets {which} (its lower bound on min uhat exceeds it)"
        elif epi.get("vhat") is not None and epi.get("uhat") is not None:  # exact: the final policy's values
            summary += f", vhat = {float(epi['vhat']):.6g}, uhat = {float(epi['uhat']):.6g} (d0 = {model.budget:.6g})"
        elif result.iterations:  # Monte Carlo: the last iterate's estimates
            summary += f", last vhat = {h['vhat'][-1]:.6g}, uhat = {h['uhat'][-1]:.6g} (d0 = {model.budget:.6g})"
    else:
        summary = f"{result.status}: {result.iterations} iterations in {result.seconds:.2f} s, lambda = {result.lam:.6g}"
        if result.iterations:
            summary += f", last vhat = {h['vhat'][-1]:.6g}, uhat = {h['uhat'][-1]:.6g} (d0 = {model.budget:.6g})"
            if args.variant.endswith("-constrained") and h["uhat"][-1] > model.budget:  # say it, not only show it
                summary += (", over the budget (the last recorded iterate, before its final step, uncertified: "
                            "`rcmdp certify` decides for the saved policy; `--algorithm epigraph` reports when no "
                            "policy meets d0)")
    if cert is not None:
        summary += f", certified: {cert.verdict}"
    print(summary + f"; wrote {args.out}", file=sys.stderr)
    if args.json:
        _print_json(_train_json(args, model, result, code))
    return code


def _last(history: dict, key: str) -> Any:
    vals = history.get(key)
    if vals is None or len(vals) == 0:
        return None
    x = float(vals[-1])
    return x if x == x and abs(x) != float("inf") else str(x)


def _last_json(result: Any) -> dict[str, Any]:
    """``last`` of ``rcmdp train --json``: the last iterate's values; for the exact epigraph solver its final
    policy's (its history records inner iterates, which need not meet the budget; the result is the
    certified incumbent). The Monte Carlo epigraph has no exact values: its last iterate's estimates."""
    h = result.history
    last = {k: _last(h, k) for k in ("vhat", "uhat", "lagrangian")}
    epi = _epigraph_json(result)
    if epi is not None and epi.get("vhat") is not None and epi.get("uhat") is not None:
        last["vhat"], last["uhat"] = epi["vhat"], epi["uhat"]
    return last


def _epigraph_json(result: Any) -> dict[str, Any] | None:
    """The epigraph solver's summary for ``rcmdp train --json`` (None for the other algorithms)."""
    epi = getattr(result, "epigraph", None) if getattr(result, "algorithm", None) == "epigraph" else None
    if not epi:
        return None
    out: dict[str, Any] = {}
    for k in ("status", "feasible", "vhat", "uhat", "lower_bound", "lower_source", "b_lo", "b_hi"):
        v = epi.get(k)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            v = float(v)
            v = v if v == v and abs(v) != float("inf") else str(v)
        out[k] = v
    return out


def _train_json(args: argparse.Namespace, model: Any, result: Any, code: int) -> dict[str, Any]:
    """The ``rcmdp train --json`` object (keys documented in docs/cli.md)."""
    h = result.history
    return {
        "command": "train",
        "model": str(args.model),
        "model_digest": model.digest(),
        "budget": model.budget,
        "variant": args.variant,
        "gradient": args.gradient,
        "adversary": args.adversary,
        "algorithm": getattr(result, "algorithm", None),
        "seed": getattr(result, "seed", args.seed),
        "status": result.status,
        "iterations": int(result.iterations),
        "seconds": float(result.seconds),
        "lam": float(result.lam),
        "last": _last_json(result),
        "epigraph": _epigraph_json(result),
        "verdict": None if getattr(result, "certificate", None) is None else result.certificate.verdict,
        "out": str(args.out),
        "policy_out": None if not args.policy_out else str(args.policy_out),
        "exit_code": code,
    }


def _print_json(obj: Any) -> None:
    import json

    json.dump(obj, sys.stdout, indent=2, allow_nan=False)
    sys.stdout.write("\n")
