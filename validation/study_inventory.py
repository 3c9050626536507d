"""The paper's inventory study (issue 6), full run: writes ``validation/results/``.

A thin script over :func:`rcmdp_pg.study.run_study` with the embedded default
configuration (the one ``rcmdp demo`` runs): inventory S = 20 (docs/domains.md),
n = 100 samples per (s, a), delta = 0.9 in the paper's Hoeffding formula,
gamma = 0.99, the four variants trained with the exact gradient, 1000
simulated episodes per policy, 200 posterior models, 9 demand shifts, and a
60 s certified reference bracket.

Run: ``python validation/study_inventory.py [--quick] [--all-domains] [--sweep SEEDS] [--jobs N]``

- ``--all-domains`` also runs the study on river swim, machine replacement
  and Garnet (same outputs, prefixed by the domain name);
- ``--sweep 0-4`` also runs a seeds x variants x domains sweep into
  ``validation/results/sweep/`` (joblib processes; resumable).
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

from rcmdp_pg._cli_study import parse_seeds
from rcmdp_pg.study import default_config, run_study
from rcmdp_pg.study._common import PAPER_DOMAINS

RESULTS = Path(__file__).resolve().parent / "results"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--all-domains", action="store_true")
    ap.add_argument("--sweep", default=None, metavar="SEEDS", help="e.g. 0-4")
    ap.add_argument("--sweep-domains", nargs="+", default=None)
    ap.add_argument("--jobs", type=int, default=None)
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args()
    out = Path(args.out)
    print(f"python {platform.python_version()}, {platform.machine()}, output {out}")
    doms = list(PAPER_DOMAINS) if args.all_domains else ["inventory"]
    results, seconds = {}, {}
    sw = None
    for d in doms:
        t0 = time.perf_counter()
        res = run_study(default_config(d, quick=args.quick), out_dir=out)
        results[d], seconds[d] = res, time.perf_counter() - t0
        print(res.table_markdown())
        print(res.claims_markdown())
        print(f"{d}: {time.perf_counter() - t0:.1f} s (stages: "
              + ", ".join(f"{k} {v:.1f}s" for k, v in res.timings.items()) + ")")
        print(f"figures: {res.files['figure_returns']}, {res.files['figure_constraints']}\n")
    if args.sweep:
        from rcmdp_pg._sweep import sweep

        t0 = time.perf_counter()
        sw = sweep(args.sweep_domains or doms, parse_seeds(args.sweep), out_dir=out / "sweep", jobs=args.jobs,
                   quick=args.quick)
        print(sw.summary_markdown())
        print("The paper's claims per seed:\n")
        print(sw.claims_markdown())
        seconds["sweep"] = time.perf_counter() - t0
        print(f"sweep: {len(sw.computed)} computed, {len(sw.skipped)} reused, {sw.backend}, "
              f"{seconds['sweep']:.1f} s")
    summary = out / "SUMMARY.md"
    summary.write_text(summary_markdown(results, seconds, sw, out))
    print(f"README-ready summary: {summary}")
    return 0


def _rel(path: str, out: Path) -> str:
    """Path for the README at the repository root (``validation/results/...`` for the default output)."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(RESULTS.parent.parent))
    except ValueError:
        return str(p)


def summary_markdown(results: dict, seconds: dict, sw, out: Path) -> str:
    """The README section: figures, the inventory table, the claims, the other domains and the sweep."""
    lines = []
    inv = results.get("inventory")
    if inv is not None:
        c = inv.config
        lines += [
            "## The paper's study: inventory management (`rcmdp demo`)", "",
            "```", 'pip install -e ".[test]" && rcmdp demo     # < 5 min on 2 cores; rcmdp demo --quick < 60 s',
            "rcmdp study --domain river-swim              # also machine-replacement, garnet",
            "rcmdp sweep --domains inventory garnet --seeds 0-4 --jobs 2   # or --scheduler tcp://HOST:8786",
            "```", "",
            f"Setting (docs/domains.md): inventory with S = {c.domain_kwargs['S']} levels, n = {c.n} samples per "
            f"(s, a) from the true model, the Hoeffding L1 ball with delta = {c.delta} put into the paper's formula "
            f"as printed (`psi = sqrt(2/n log(S A 2^S / delta))`, radius {inv.radius:.4f}; under the usual reading "
            f"of Hoeffding's bound delta is a failure probability, so this is a *smaller* ball than a 90% "
            f"confidence set, which would use 0.1), gamma = {inv.domain_params['gamma']}. The paper's three variants "
            f"and a non-robust constrained baseline are trained with `rcmdp_pg.train(gradient=\"{c.gradient}\")` "
            f"({c.iterations} iterations; the exact gradient for speed and determinism; `PGConfig` defaults: the "
            f"epigraph solver for the constrained variants, the natural-gradient direction for the unconstrained "
            f"ones, a documented deviation from the paper's plain gradient, which stalls at gamma = 0.99); the "
            f"comparison rows name their algorithms (the printed Algorithm 1 with the library's step constants). "
            f"The budget binds: d0 = {inv.budget.d0:.4f} is the midpoint between the smallest achievable "
            f"worst-case constraint value min_pi uhat = {inv.budget.u_lo:.4f} and the worst-case constraint value "
            f"{inv.budget.u_hi:.4f} of the robust-unconstrained optimum (both by robust policy iteration). "
            f"Returns are minus the discounted cost, simulated on the TRUE model ({inv.simulation['episodes']} "
            f"episodes of T = {inv.simulation['horizon']} steps, truncation error <= "
            f"{inv.simulation['truncation_bound']:.2g}); the posterior models are Dirichlet(counts + "
            f"{inv.simulation['posterior_prior']:.3g}) per row (Perks prior, total mass 1 per row).", "",
            f"![Return distributions on the true model]({_rel(inv.files['figure_returns'], out)})", "",
            f"![Constraint values against d0]({_rel(inv.files['figure_constraints'], out)})", "",
            inv.table_markdown(), "",
            "The paper's claims, measured on this data:", "", inv.claims_markdown(),
            f"Full run: {seconds.get('inventory', inv.seconds):.1f} s (of which the reference search, time limit "
            f"{c.reference_time_limit:g} s: {inv.timings.get('reference', 0):.1f} s). Every number is in `{_rel(inv.files['json'], out)}`; "
            f"the saved policies, models and certificates in `{_rel(str(Path(inv.files['model_true']).parent), out)}`.",
            "",
        ]
    others = [d for d in results if d != "inventory"]
    if others:
        lines += ["### Other domains (`rcmdp study --domain NAME`)", "",
                  "| domain | d0 | robust-constrained: worst-case cost | certified verdict | reference bracket "
                  "[lower, upper] | claims held (1 / 2 / 3) | figures |", "|---|---|---|---|---|---|---|"]
        for d in others:
            r = results[d]
            rc = r.report("robust-constrained")
            ref = r.reference
            br = f"[{ref['lower']:.4f}, {ref['upper']:.4f}] ({ref['status']})" if ref.get("status") != "skipped" else "-"
            held = " / ".join("yes" if c.holds else "no" for c in r.claims)
            lines.append(f"| {d} | {r.budget.d0:.4f} | {rc.robust_cost:.4f} | {rc.verdict} | {br} | {held} | "
                         f"[returns]({_rel(r.files['figure_returns'], out)}), "
                         f"[constraints]({_rel(r.files['figure_constraints'], out)}) |")
        lines.append("")
    if sw is not None:
        lines += ["### Seed sweep (`rcmdp sweep`)", "", sw.summary_markdown(), "",
                  "The paper's claims per seed:", "", sw.claims_markdown(),
                  f"{len(sw.records)} runs, backend {sw.backend}, {seconds.get('sweep', sw.seconds):.1f} s.", ""]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
