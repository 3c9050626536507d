"""The ``rcmdp check-reference`` command: re-check a saved bracket of the RCMDP optimum against a model.

``rcmdp check-reference MODEL REF.npz [--no-tree] [--time-limit T] [--exact-worker auto|on|off] [--json]
[--max-bytes N]``

Reads a reference file (:func:`rcmdp_lp.load_reference`, written by ``rcmdp solve --save-reference`` or
:func:`rcmdp_lp.save_reference`) and runs :meth:`rcmdp_lp.Reference.check` against MODEL: the upper
end's two certificates, the root's certificate and, unless ``--no-tree``, the kept search tree behind a
lower end raised above the root, all in exact arithmetic, trusting nothing in the file.

Exit codes: 0 the bracket is proven for MODEL (whatever its status: an open bracket can be a true
one); 1 it is not (the file is about another model, or a proof fails); 2 bad input (an unreadable,
oversized or malformed file).

References
----------
docs/reference.md ("Reference files").
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

__all__ = ["register", "run"]


def register(subparsers: Any) -> None:
    """Add the ``check-reference`` subcommand (see :mod:`rcmdp_lp.cli`)."""
    from ._cli_core import _positive_int
    from ._cli_solve import _positive_float

    p = subparsers.add_parser(
        "check-reference",
        help="re-check a saved bracket lower <= OPT <= upper (rcmdp solve --save-reference) against a model",
        description="Re-derive every proof of the reference file REF against MODEL in exact arithmetic: the "
        "certificates of the upper end (the policy meets the model's own budget, its worst-case cost is "
        "'upper'), the root's Lagrangian certificate and, unless --no-tree, the kept branch-and-bound tree "
        "behind a lower end above the root. Exit 0 only if the bracket the PASS line states is proven for "
        "MODEL (with --no-tree: from the root's bound up, when the file's lower end rests on the tree), 1 if it "
        "is not, 2 on bad input.",
    )
    p.add_argument("model", metavar="MODEL", help="model file (.json)")
    p.add_argument("reference", metavar="REF", help="reference file written by 'rcmdp solve --save-reference'")
    p.add_argument("--no-tree", action="store_true",
                   help="skip the search tree (fast; a lower end above the root is then not re-proven)")
    p.add_argument("--time-limit", metavar="T", type=_positive_float, default=None,
                   help="seconds for the tree's replay (default: none); past it the lower end above the root "
                   "counts as not proven (exit 1)")
    p.add_argument("--exact-worker", choices=("auto", "on", "off"), default="auto",
                   help="re-derive the tree's certificates with the help of a second process (the same code, "
                   "refused otherwise; docs/reference.md, 'The lower end is proven'): auto (default) for a tree "
                   "of 200 or more certificates on a machine with two or more cores, on always, off never; the "
                   "verdict is proven either way")
    p.add_argument("--max-bytes", metavar="N", type=_positive_int, default=None,
                   help="refuse a reference file that is, or inflates to, more than N bytes (default 1 GiB)")
    p.add_argument("--json", action="store_true", help="print machine-readable JSON on stdout instead of text")
    p.set_defaults(func=run)


def _outward(x: float, up: bool) -> str:
    """A float bound as 12-digit decimal text rounded outwards (``up``: never below ``x``; else never above)."""
    if not math.isfinite(x):
        return "inf" if x > 0 else "-inf"
    from ._verify import _dec_outward, _Q

    return _dec_outward(_Q.of_float(x), up)


def run(args: argparse.Namespace) -> int:
    """Run ``rcmdp check-reference``; returns the exit code."""
    from ._bnb import _cert_digests, matching_form
    from ._cli_solve import _f
    from ._io import load_model
    from ._reference_io import load_reference

    t0 = time.perf_counter()
    model = load_model(Path(args.model))
    ref = load_reference(Path(args.reference), max_bytes=args.max_bytes, model=model)  # certificates counted for MODEL
    digests = _cert_digests(ref)
    other = bool(digests) and matching_form(model, ref).digest() not in digests  # (either form of MODEL)
    t1 = time.perf_counter()
    ok = (not other) and ref.check(model, tree=not args.no_tree, time_limit=args.time_limit,
                                   exact_worker={"auto": None, "on": True, "off": False}[args.exact_worker])
    timed_out = (not ok and not other and args.time_limit is not None
                 and time.perf_counter() - t1 >= args.time_limit)
    code = 0 if ok else 1
    secs = time.perf_counter() - t0
    # what exit 0 proves: the file's bracket, or with --no-tree and a lower end raised by the tree (not re-checked)
    # the bracket from the root's bound up
    above = ok and ref.lower > ref.lagrangian_lower and ref.status != "infeasible"
    proven_lower = ref.lagrangian_lower if (args.no_tree and above) else ref.lower
    if args.json:
        out = {"command": "check-reference", "model": str(args.model), "reference": str(args.reference),
               "digest": model.digest(), "ok": ok, "tree": not args.no_tree, "status": ref.status,
               "lower": _f(ref.lower), "upper": _f(ref.upper), "gap": _f(ref.gap), "tol": _f(ref.tol),
               "lower_check": ref.lower_check, "proven_lower": _f(proven_lower) if ok else None,
               "other_model": other, "timed_out": timed_out, "boxes": None if ref.lower_proof is None else ref.lower_proof.nodes,
               "seconds": secs, "exit_code": code}
        print(json.dumps(out, indent=2, sort_keys=True))
        return code
    # printed outwards (lower ends down, upper ends up, 12 digits), so the printed bracket is a proven one too
    up, lo = _outward(ref.upper, True), _outward(ref.lower, False)
    if ok and args.no_tree and above:
        print(f"PASS: the bracket {_outward(ref.lagrangian_lower, False)} <= OPT <= {up} (the root's bound up) is "
              f"proven for {args.model} (digest {model.digest()[:16]}); the file's lower end {lo} (status "
              f"{ref.status}, {ref.lower_check}) rests on the kept tree, not re-checked with --no-tree, in {secs:.1f}s")
    elif ok:
        print(f"PASS: the bracket {lo} <= OPT <= {up} (gap {ref.gap:.3g}; status {ref.status} at its "
              f"tol {ref.tol:.3g}; lower end {ref.lower_check}) is proven for {args.model} (digest "
              f"{model.digest()[:16]}), in {secs:.1f}s")
    elif other:
        big = model.is_sparse and model.S * model.A * model.S > 10**7
        why = (" or about its dense form, which is too large to build here" if big else "")
        print(f"FAIL: {args.reference} is about another model{why} (certificates for {sorted(digests)[0][:16]}, "
              f"{args.model} has digest {model.digest()[:16]})")
    elif timed_out:
        print(f"FAIL: the bracket of {args.reference} is NOT proven for {args.model} within --time-limit "
              f"{args.time_limit:g} s (the tree's replay was cut short)")
    elif args.no_tree and ref.status == "infeasible" and getattr(ref.lower_proof, "nodes", 1) > 1:
        print(f"FAIL: the infeasibility claimed by {args.reference} is NOT proven for {args.model} with --no-tree: "
              f"it rests on the kept tree ({ref.lower_proof.nodes} boxes), which only a check without --no-tree "
              f"replays")
    else:
        print(f"FAIL: the bracket {lo} <= OPT <= {up} of {args.reference} is NOT proven for "
              f"{args.model}: a certificate, the root's bound or the kept tree does not re-derive it")
    return code
