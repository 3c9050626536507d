"""``rcmdp demo``, ``rcmdp study`` and ``rcmdp sweep`` (issue 6): the toolkit's main job.

Registered with :func:`register` (the ``register(subparsers)`` protocol of
:mod:`rcmdp_lp.cli`; wired into the ``rcmdp`` command by ``rcmdp_pg._cli``).

- ``rcmdp demo [--quick] [--out DIR]``: the paper's inventory study on the
  embedded default configuration (:data:`rcmdp_pg.study.DEFAULT_CONFIG`:
  S = 20, n = 100 samples per (s, a), delta = 0.9, gamma = 0.99, four
  variants, 1000 simulated episodes, 200 posterior models, a 60 s reference
  search); ``--quick`` (S = 8, 5 s reference) is the CI run. Shows a progress
  bar on a terminal, plain lines at least every few seconds otherwise, and
  prints a short table, the claims and the output paths (``--verbose``: the
  full table and the claims' evidence; ``--json``: the study document).
- ``rcmdp study --domain NAME``: the same study on inventory, river_swim,
  machine_replacement or garnet (hyphens accepted on input; every output
  uses the underscore spelling).
- ``rcmdp sweep --domains ... --seeds ...``: seeds x variants x domains in
  parallel (joblib processes, ``--jobs``; a Dask cluster with
  ``--scheduler ADDRESS``), resumable. ``--budget``: the budget sweep of
  :func:`rcmdp_pg.study.budget_sweep` (every row at ``--positions`` budgets,
  confidence intervals over the seeds), on the same machinery.

Output folders: ``--out DIR``, or by default ``rcmdp_results/<command>``
(``demo``, ``study``, ``sweep``) in the current directory; ``rcmdp_results/``
holds a ``.gitignore`` of ``*``, so it never shows up as untracked in a git
checkout. ``--config FILE.json`` problems (not UTF-8, not JSON, not an
object, unknown fields, bad values, unknown ``domain_kwargs``) are one line
``rcmdp: error: FILE.json: <problem>``, exit 2. See docs/cli.md.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

__all__ = ["register", "run_demo", "run_study_cmd", "run_sweep_cmd", "parse_seeds", "read_config_file", "RESULTS_DIR"]


def _cli_error(msg: str) -> Exception:
    try:
        from rcmdp_lp.cli import CLIError
    except ImportError:  # pragma: no cover
        return ValueError(msg)
    return CLIError(msg)


from ._sweep import MAX_JOBS, MAX_SEEDS  # noqa: E402  (re-exported: the limits of rcmdp sweep)
from .study.budget import MAX_POSITIONS  # noqa: E402

#: Largest ``--config`` file read (a StudyConfig is a few hundred bytes; a ``pg.theta0`` of a large domain more).
MAX_CONFIG_BYTES = 16 * 2**20


def parse_seeds(text: str, option: str = "--seeds") -> list[int]:
    """``"0-4"`` -> [0, 1, 2, 3, 4]; ``"0,3,7"`` -> [0, 3, 7]; ``"5"`` -> [5] (mixtures allowed).

    Errors name ``option``, the command-line option the text came from.

    Examples
    --------
    >>> parse_seeds("0-2,7")
    [0, 1, 2, 7]
    """
    out: list[int] = []
    try:
        for part in str(text).split(","):
            part = part.strip()
            if not part:
                continue
            if "-" in part[1:]:
                a, b = part.split("-", 1)
                lo, hi = int(a), int(b)
                if hi < lo:
                    raise ValueError
                if hi - lo + 1 + len(out) > MAX_SEEDS:
                    raise _cli_error(f"{option}: at most {MAX_SEEDS:,} seeds, got {text[:60]!r}")
                out.extend(range(lo, hi + 1))
            else:
                if len(out) + 1 > MAX_SEEDS:
                    raise _cli_error(f"{option}: at most {MAX_SEEDS:,} seeds, got {text[:60]!r}...")
                out.append(int(part))
    except ValueError:
        raise _cli_error(f"{option}: expected integers or ranges like '0-4,7', got {text!r}") from None
    if not out or min(out) < 0:
        raise _cli_error(f"{option}: expected non-negative integers, got {text!r}")
    return out


#: Root of the default output folders (in the current directory); it holds a ``.gitignore`` of ``*``, so git
#: ignores it in any checkout.
RESULTS_DIR = "rcmdp_results"


def _default_out(command: str) -> str:
    return f"{RESULTS_DIR}/{command}"


def _out_dir(args: argparse.Namespace, command: str) -> Path:
    """``--out DIR`` as given, or ``rcmdp_results/<command>`` whose root git ignores (a ``.gitignore`` of ``*``)."""
    if args.out is not None:
        return Path(args.out)
    root = Path(RESULTS_DIR)
    root.mkdir(exist_ok=True)
    ignore = root / ".gitignore"
    if not ignore.exists():
        from rcmdp_lp._io import atomic_write_text

        atomic_write_text(ignore, "# written by rcmdp: the default output folder of demo/study/sweep, not for git\n*\n")
    return root / command


def _add_common(p: argparse.ArgumentParser, command: str) -> None:
    default_out = _default_out(command)
    p.add_argument("--quick", action="store_true", help="small, fast settings (CI): smaller domain, fewer iterations, "
                   "5 s reference search")
    p.add_argument("--out", default=None, metavar="DIR",
                   help=f"output directory (default: {default_out} in the current directory; git ignores "
                   f"{RESULTS_DIR}/, which holds a .gitignore of '*')")
    p.add_argument("--seed", type=int, default=None, help="data seed (default 0)")
    p.add_argument("--iterations", type=int, default=None, help="policy-gradient iterations per variant")
    p.add_argument("--episodes", type=int, default=None, help="simulated episodes per policy (default 1000)")
    p.add_argument("--models", type=int, default=None, help="posterior models (default 200)")
    p.add_argument("--reference-time", type=float, default=None, metavar="SECONDS",
                   help="time limit of the reference bracket search (0 skips it)")
    p.add_argument("--config", default=None, metavar="FILE.json",
                   help="a JSON object of StudyConfig fields overriding the defaults (the command-line options "
                   "above override the file)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar or progress lines")
    p.add_argument("--json", action="store_true",
                   help="print the study's JSON document (format rcmdp-study-v1, as in <domain>_study.json) "
                   "instead of the table")
    p.add_argument("--verbose", action="store_true",
                   help="print the full table and the evidence of each claim (always written to the output "
                   "directory)")
    p.add_argument("--show-config", action="store_true", help="print the configuration (JSON) and exit")


def _domain_help() -> str:
    from .study import DOMAIN_NAMES

    return (f"one of {', '.join(DOMAIN_NAMES)} (hyphens are accepted, e.g. river-swim; file names, tables "
            "and JSON use the underscore spelling)")


def register(subparsers: Any) -> None:
    """Add the ``demo``, ``study`` and ``sweep`` commands to an argparse subparsers object."""
    d = subparsers.add_parser(
        "demo", help="run the paper's inventory study (the main job; < 5 min, --quick < 60 s)",
        description="Run the paper's inventory-management study end to end on the embedded default configuration "
        "(S = 20, n = 100 samples per (s, a), delta = 0.9 in the paper's Hoeffding formula, gamma = 0.99): train the "
        "paper's three variants, a non-robust constrained baseline and three comparison rows of the robust-constrained "
        "variant (seven rows; the constrained ones by the epigraph solver unless the row names another algorithm), evaluate them exactly and by simulation, certify the budget, and write "
        "figures, tables and policies. Prints a short table; the full table, the figures and every number go "
        f"to the output directory (default {_default_out('demo')}, ignored by git; --out DIR to choose).",
    )
    _add_common(d, "demo")
    d.set_defaults(func=run_demo)

    s = subparsers.add_parser(
        "study", help="the same study on another domain (--domain NAME)",
        description="Run the study (data, binding budget, four variants, exact/simulated/posterior/shift "
        "evaluations, reference bracket) on one domain. Prints a short table; the full table, the figures and "
        f"every number go to the output directory (default {_default_out('study')}, ignored by git).",
    )
    s.add_argument("--domain", default="inventory", metavar="NAME", help=_domain_help() + " (default inventory)")
    _add_common(s, "study")
    s.set_defaults(func=run_study_cmd)

    w = subparsers.add_parser(
        "sweep", help="seeds x variants x domains in parallel (joblib or Dask), resumable",
        description="Train and evaluate every domain x seed x variant. Runs in parallel through joblib processes "
        "(--jobs) or on a Dask distributed cluster (--scheduler ADDRESS). One JSON per finished run is written "
        "atomically; a rerun skips finished runs.",
    )
    w.add_argument("--domains", nargs="+", default=["inventory"], metavar="NAME",
                   help=_domain_help() + " (default inventory)")
    w.add_argument("--seeds", default="0-4", help="data seeds, e.g. '0-4' or '0,3,7' (default 0-4)")
    w.add_argument("--variants", nargs="+", default=None, metavar="VARIANT",
                   help="policy-gradient variants to train (default: all four)")
    w.add_argument("--out", default=None, metavar="DIR",
                   help=f"results directory, also the resume state (default: {_default_out('sweep')} in the "
                   "current directory, ignored by git)")
    w.add_argument("--jobs", type=int, default=None,
                   help=f"joblib worker processes, at most {MAX_JOBS} (default: all cores; 1: serial; never more "
                   "than the runs to compute)")
    w.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="Dask scheduler address (tcp://host:port); needs dask.distributed")
    w.add_argument("--quick", action="store_true", help="the quick study settings (smaller domains)")
    w.add_argument("--iterations", type=int, default=None,
                   help="policy-gradient iterations per run (default: the study's, 3000; 1500 with --quick; "
                   "with --budget: 300 for the unconstrained, Lagrangian and paper rows, while the epigraph rows "
                   "always take at most 600)")
    w.add_argument("--no-progress", action="store_true", help="no progress bar or progress lines")
    w.add_argument("--json", action="store_true",
                   help="print a JSON object (summary rows, claims, computed and reused runs, files) on stdout")
    w.add_argument("--budget", action="store_true",
                   help="the budget sweep (docs/study.md): every study row at --positions budget positions from "
                   "min uhat to the robust-unconstrained value, t and Wilson 95%% intervals over the seeds, one "
                   "figure per domain; uses the quick domain sizes (--quick is implied) and runs every row "
                   "(--variants does not apply)")
    w.add_argument("--positions", type=int, default=None,
                   help=f"budget positions of --budget, 2 to {MAX_POSITIONS} (default 9; only with --budget)")
    w.add_argument("--compare-seeds", default=None, metavar="SEEDS",
                   help="seeds for the comparison algorithms of --budget (default: all of --seeds; only with "
                   "--budget)")
    w.add_argument("--reference-time", type=float, default=None, metavar="SECONDS",
                   help="--budget: seconds per reference bracket, computed for the first seed (default 5; 0 "
                   "skips; only with --budget)")
    w.set_defaults(func=run_sweep_cmd)


def _json_kind(x: Any) -> str:
    if x is None:
        return "null"
    if isinstance(x, bool):
        return "a boolean"
    if isinstance(x, (int, float)):
        return "a number"
    if isinstance(x, str):
        return "a string"
    if isinstance(x, list):
        return "a list"
    return type(x).__name__


def read_config_file(path: str | Path) -> dict[str, Any]:
    """The StudyConfig fields of a ``--config`` file; every problem is a CLIError ``<file>: <problem>``.

    The file must be UTF-8 JSON holding one object whose keys are
    :class:`rcmdp_pg.study.StudyConfig` fields (the values are checked by
    the config itself). See docs/cli.md ("Configuration files").

    Examples
    --------
    >>> import json, os, tempfile
    >>> path = os.path.join(tempfile.mkdtemp(), "cfg.json")
    >>> _ = open(path, "w").write(json.dumps({"n": 50, "domain": "river-swim"}))
    >>> read_config_file(path)
    {'n': 50, 'domain': 'river-swim'}
    """
    from rcmdp_lp._limits import InputTooLarge, read_regular, unique_keys

    from .study import StudyConfig

    path = Path(path)
    try:  # regular files only (a FIFO or /dev/zero is refused, not read), at most MAX_CONFIG_BYTES
        data = read_regular(path, MAX_CONFIG_BYTES)  # OSError (missing, no permission) names the file
    except InputTooLarge:
        raise _cli_error(f"{path}: larger than the limit of {MAX_CONFIG_BYTES:,} bytes of a --config file") from None
    except ValueError as exc:  # not a regular file: the message names the file
        raise _cli_error(str(exc)) from None
    try:
        text = data.decode("utf-8-sig")  # a leading BOM is accepted, as in model and policy files
    except UnicodeDecodeError as exc:
        raise _cli_error(f"{path}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})") from None
    try:
        over = json.loads(text, object_pairs_hook=unique_keys)
    except json.JSONDecodeError as exc:
        raise _cli_error(f"{path}: malformed JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except RecursionError:
        raise _cli_error(f"{path}: JSON nested too deeply") from None
    except ValueError as exc:  # a repeated key
        raise _cli_error(f"{path}: malformed JSON: {exc}") from None
    if not isinstance(over, dict):
        raise _cli_error(f"{path}: expected a JSON object of StudyConfig fields, got {_json_kind(over)}")
    names = sorted(StudyConfig.__dataclass_fields__)
    unknown = sorted(set(over) - set(names))
    if unknown:
        raise _cli_error(f"{path}: unknown StudyConfig field(s) {unknown}; expected a subset of {names}")
    return over


def _config_from_args(args: argparse.Namespace, domain: str):
    from .study import default_config
    from .study.config import build_domain

    over: dict[str, Any] = {}
    if args.config:
        over = read_config_file(args.config)
        domain = over.pop("domain", domain)
        try:
            cfg = default_config(domain, quick=args.quick, **over)
            build_domain(cfg.domain, cfg.domain_kwargs)  # the builder checks the values of domain_kwargs
        except (TypeError, ValueError) as exc:
            raise _cli_error(f"{args.config}: {exc}") from None
    else:
        try:
            cfg = default_config(domain, quick=args.quick)
        except (TypeError, ValueError) as exc:
            raise _cli_error(_option_message(str(exc), {"domain": "--domain"})) from None
    flags: dict[str, Any] = {}
    given: list[str] = []
    for name, key, flag in (("seed", "seed", "--seed"), ("iterations", "iterations", "--iterations"),
                            ("episodes", "episodes", "--episodes"), ("models", "posterior_models", "--models"),
                            ("reference_time", "reference_time_limit", "--reference-time")):
        val = getattr(args, name)
        if val is not None:
            flags[key] = val
            given.append(flag)
    if flags:
        try:
            cfg = cfg.replace(**flags)
        except (TypeError, ValueError) as exc:
            raise _cli_error(f"{'/'.join(given)}: {exc}") from None
    return cfg


def _run(args: argparse.Namespace, domain: str, command: str) -> int:
    from .study import run_study

    cfg = _config_from_args(args, domain)
    if args.show_config:
        print(json.dumps(cfg.to_dict(), indent=1))
        return 0
    out = _out_dir(args, command)
    progress = False if args.no_progress else None
    res = run_study(cfg, out_dir=out, progress=progress)
    if args.json:
        print(Path(res.files["json"]).read_text(), end="")
        return 0
    print()
    if args.verbose:
        print(res.table_markdown())
        print("Claims of the paper, measured:")
        print(res.claims_markdown())
    else:
        print(res.short_table_markdown())
        print("Claims of the paper, measured (evidence: --verbose or the table file):")
        print(res.claims_markdown(evidence=False))
    print(f"figure (return distributions): {res.files['figure_returns']}")
    print(f"figure (constraint values vs d0): {res.files['figure_constraints']}")
    print(f"full table: {res.files['table_md']} and {res.files['table_csv']}")
    print(f"all numbers: {res.files['json']}; policies: {Path(res.files['policy:' + res.variants[0].variant]).parent}")
    print(f"total {res.seconds:.1f} s")
    return 0


def run_demo(args: argparse.Namespace) -> int:
    """``rcmdp demo``: the inventory study."""
    return _run(args, "inventory", "demo")


def run_study_cmd(args: argparse.Namespace) -> int:
    """``rcmdp study --domain NAME``."""
    return _run(args, args.domain, "study")


def run_sweep_cmd(args: argparse.Namespace) -> int:
    """``rcmdp sweep``: prints the per-domain/variant summary and what was computed or reused."""
    from ._config import VARIANTS
    from ._sweep import sweep
    from .study import _jsonable

    seeds = parse_seeds(args.seeds)
    variants = args.variants or list(VARIANTS)
    over: dict[str, Any] = {}
    if args.iterations is not None:
        over["iterations"] = args.iterations
    if args.jobs is not None and not 1 <= args.jobs <= MAX_JOBS:
        raise _cli_error(f"--jobs must be from 1 to {MAX_JOBS}, got {args.jobs}")
    _check_mode_args(args)
    if getattr(args, "budget", False):
        _check_budget_args(args)  # before the output folder is created
        return _run_budget_sweep(args, seeds, _out_dir(args, "sweep"))
    from ._sweep import make_specs

    try:  # domains, variants and settings checked before the output folder is created
        make_specs(args.domains, seeds, variants, quick=args.quick, **over)
    except ValueError as exc:
        raise _cli_error(_option_message(str(exc), {"domain": "--domains", "variants": "--variants",
                                                    "iterations": "--iterations"})) from None
    out = _out_dir(args, "sweep")
    try:
        res = sweep(args.domains, seeds, variants, out_dir=out, jobs=args.jobs, scheduler=args.scheduler,
                    quick=args.quick, progress=False if args.no_progress else None, **over)
    except ImportError as exc:
        raise _cli_error(str(exc)) from None
    except OSError as exc:
        if args.scheduler is not None:
            raise _cli_error(f"could not reach the Dask scheduler {args.scheduler!r}: {exc}") from None
        raise
    runs_dir, summary = Path(res.out_dir) / "runs", Path(res.out_dir) / "sweep_summary.md"
    if args.json:
        doc = {"command": "sweep", "format": "rcmdp-sweep-v1", "backend": res.backend, "out_dir": res.out_dir,
               "computed": list(res.computed), "skipped": list(res.skipped), "seconds": res.seconds,
               "summary": res.summary_rows(), "claims": res.claims_rows(),
               "files": {"runs": str(runs_dir), "summary_md": str(summary),
                         "summary_csv": str(Path(res.out_dir) / "sweep_summary.csv"),
                         "json": str(Path(res.out_dir) / "sweep.json"), "log": str(Path(res.out_dir) / "sweep.log")},
               "exit_code": 0}
        print(json.dumps(_jsonable(doc), indent=1, allow_nan=False))
        return 0
    print(res.summary_markdown())
    print(f"{len(res.computed)} run(s) computed, {len(res.skipped)} reused, backend {res.backend}, "
          f"{res.seconds:.1f} s; results in {runs_dir}, summary {summary}")
    return 0


def _option_message(msg: str, options: dict[str, str]) -> str:
    """A library message about a field (`` `domain` must be ...``) as one about the option it came from
    (``--domains: `domain` must be ...``), so that a command-line error names what the user typed."""
    for field, option in options.items():
        if msg.startswith(f"`{field}`"):
            return f"{option}: {msg}"
    return msg


def _check_mode_args(args: argparse.Namespace) -> None:
    """``rcmdp sweep``: options of the other mode are refused, not dropped (a seed sweep with ``--positions``,
    forgetting ``--budget``, would otherwise start a full multi-process sweep)."""
    if getattr(args, "budget", False):
        if args.variants:
            raise _cli_error("--variants does not apply to --budget: the budget sweep runs every row of the study")
        if args.positions is None:
            args.positions = 9
        if args.reference_time is None:
            args.reference_time = 5.0
        return
    for opt, val in (("--positions", args.positions), ("--compare-seeds", args.compare_seeds),
                     ("--reference-time", args.reference_time)):
        if val is not None:
            raise _cli_error(f"{opt} needs --budget (it is an option of the budget sweep)")


def _check_budget_args(args: argparse.Namespace) -> None:
    """``--positions`` and ``--reference-time`` of ``rcmdp sweep --budget`` (one-line errors)."""
    if not 2 <= args.positions <= MAX_POSITIONS:
        raise _cli_error(f"--positions must be from 2 to {MAX_POSITIONS}, got {args.positions}")
    if not (math.isfinite(args.reference_time) and args.reference_time >= 0):
        raise _cli_error(f"--reference-time must be a finite number of seconds >= 0, got {args.reference_time}")


def _run_budget_sweep(args: argparse.Namespace, seeds: list[int], out: Path) -> int:
    """``rcmdp sweep --budget``: :func:`rcmdp_pg.study.budget_sweep`, prints the per-domain tables and claims."""
    from .study import budget_sweep
    from .study._common import _norm_domain
    from .study.budget import budget_grid

    _check_budget_args(args)
    try:
        doms = [_norm_domain(d) for d in args.domains]
    except ValueError as exc:
        raise _cli_error(f"--domains: {exc}") from None
    cmp_seeds = parse_seeds(args.compare_seeds, "--compare-seeds") if args.compare_seeds is not None else None
    kw: dict[str, Any] = {}
    if args.iterations is not None:
        kw["iterations"] = args.iterations
    try:
        res = budget_sweep(doms, seeds, budget_grid(args.positions), out_dir=out, jobs=args.jobs,
                           scheduler=args.scheduler, reference_seeds=seeds[:1], reference_time=args.reference_time,
                           compare_seeds=cmp_seeds, progress=False if args.no_progress else None, **kw)
    except ImportError as exc:
        raise _cli_error(str(exc)) from None
    if args.json:
        from .study import _jsonable

        print(json.dumps(_jsonable({**res.to_dict(), "out_dir": str(out), "exit_code": 0}), indent=1,
                         allow_nan=False))
        return 0
    for d in doms:
        print(f"## {d}\n")
        print(res.table_markdown(d))
        print(res.claims_markdown(d))
    print(f"{len(res.records)} runs ({len(res.computed)} computed, {len(res.skipped)} reused), backend "
          f"{res.backend}, {res.seconds:.1f} s; tables {out / 'budget_sweep.md'}, figures {out}/budget_sweep_*.png")
    return 0


class _EntryPoint:
    """A stand-in ``rcmdp.commands`` entry point for :func:`main` (until the package metadata lists this module)."""

    name = "study"
    value = "rcmdp_pg._cli_study:register"

    def load(self) -> Any:
        return register


def main(argv: list[str] | None = None) -> int:
    """``python -m rcmdp_pg._cli_study ...``: the ``rcmdp`` CLI (its error handling) with these commands added."""
    from rcmdp_lp import cli

    have = cli._entry_points()
    if any(getattr(ep, "value", "") == _EntryPoint.value for ep in have):
        return cli.main(argv)
    orig = cli._entry_points
    cli._entry_points = lambda: have + [_EntryPoint()]  # type: ignore[assignment]
    try:
        return cli.main(argv)
    finally:
        cli._entry_points = orig  # type: ignore[assignment]


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
