"""Print the README's study tables from the files in validation/results (so every number comes from a file).

    python validation/study_readme.py > /tmp/study_tables.md

Reads ``<domain>_study.json`` (rcmdp_pg.study.run_study) and ``sweep_budget/budget_sweep.json``
(rcmdp_pg.study.budget_sweep); prints the per-algorithm table of each domain, the budget-sweep claim
tables and the verdict summary.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

RES = Path(__file__).resolve().parent / "results"
DOMS = ("inventory", "river_swim", "machine_replacement", "garnet")


def f(x, d=2):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    if isinstance(x, bool):
        return "yes" if x else "no"
    return f"{x:.{d}f}"


def study_table(dom: str) -> str:
    from rcmdp_pg.study import ALGORITHM_LABELS, LABELS

    d = json.loads((RES / f"{dom}_study.json").read_text())
    lines = ["| row | algorithm | return, true model (exact) | worst-case return | certified vhat (upper) | "
             "worst-case constraint (certified upper) vs d0 | gap to reference lower end | check_optimality | "
             "edge models meeting d0 | posterior models meeting d0 |", "|" + "---|" * 10]
    for v in d["variants"]:
        lab = LABELS.get(v["variant"], v["variant"])
        if "@" in v["name"]:
            lab += ", " + ALGORITHM_LABELS[v["algorithm"]]
        o = v.get("optimality") or {}
        gap = o.get("gap")
        lines.append(f"| {lab} | {v['algorithm']} | {f(-v['true_cost'])} | {f(-v['robust_cost'])} "
                     f"| {f(v['cost_bracket'][1], 3)} | {f(v['constraint_bracket'][1], 3)} {v['verdict']} "
                     f"| {'n/a' if gap is None else f'{100 * gap:.2f}%'} "
                     f"| {'n/a' if not o else ('passes' if o['ok'] else 'fails')} "
                     f"| {100 * v['edge_meets']:.0f}% | {100 * v['posterior_meets']:.0f}% |")
    b, r = d["budget"], d["reference"]
    cap = (f"d0 = {b['d0']:.4f} (position {b['position']} between u_lo = {b['u_lo']:.4f} and u_hi = {b['u_hi']:.4f}); "
           f"non-robust constrained baseline trained against the nominal-scale budget {b['nominal_d0']:.4f}; ")
    if r.get("status") != "skipped":
        cap += f"reference bracket [{r['lower']:.4f}, {r['upper']:.4f}] ({r['status']}); "
    cap += f"run {d['seconds']:.1f} s."
    return "\n".join(lines) + "\n\n" + cap + "\n"


def claims_table() -> str:
    lines = ["| domain | algorithm | 1: non-robust unconstrained highest true return (direction) | 2: robust-constrained "
             "beats robust-unconstrained | 3: certified to meet d0 |", "|---|---|---|---|---|"]
    for dom in DOMS:
        p = RES / f"{dom}_study.json"
        if not p.exists():
            continue
        d = json.loads(p.read_text())
        by: dict = {}
        for c in d["claims"]:
            by.setdefault(c["algorithm"], {})[c["name"].split("[")[0]] = (c["holds"], c.get("evidence", ""))
        for alg, cs in by.items():
            def w(k: str, cs: dict = cs) -> str:
                held, ev = cs.get(k, (False, ""))
                return "holds" if held else ("does not hold (a tie)" if "(a tie)" in ev else "does not hold")
            lines.append(f"| {dom} | {alg} | {w('nonrobust_higher_return')} | "
                         f"{w('robust_constrained_beats_robust_unconstrained')} | {w('robust_constrained_meets_budget')} |")
    return "\n".join(lines) + "\n"


def sweep_compact() -> str:
    """Per domain: claims by position (rows) and algorithm (columns), and the default rows' returns."""
    p = RES / "sweep_budget" / "budget_sweep.json"
    if not p.exists():
        return "(no budget sweep yet)\n"
    d = json.loads(p.read_text())
    algs = [("robust-constrained", "epigraph"), ("robust-constrained@lagrangian", "Lagrangian"),
            ("robust-constrained@paper", "paper as printed"), ("robust-constrained@paper-separate", "paper, separate")]
    out = []
    for dom in DOMS:
        cl = [c for c in d["claims"] if c["domain"] == dom]
        if not cl:
            continue
        pos = sorted({c["position"] for c in cl})
        seeds = {a: max((c["seeds"] for c in cl if c["row"] == a), default=0) for a, _ in algs}
        out.append(f"**{dom}**: claims 1 / 2 / 3 held for this share of seeds (95% Wilson intervals in "
                   f"`validation/results/sweep_budget/budget_sweep.md`); seeds: "
                   + ", ".join(f"{lab} {seeds[a]}" for a, lab in algs) + "\n")
        out.append("| position | " + " | ".join(lab for _, lab in algs) + " |")
        out.append("|---|" + "---|" * len(algs))
        for x in pos:
            cells = []
            for a, _ in algs:
                c = next((c for c in cl if c["row"] == a and c["position"] == x), None)
                cells.append("n/a" if c is None else " / ".join(
                    f"{100 * c[k]:.0f}%" for k in ("nonrobust_higher_return", "rc_beats_ru", "rc_meets")))
            out.append(f"| {x:g} | " + " | ".join(cells) + " |")
        rows = [r for r in d["rows"] if r["domain"] == dom]
        out.append("")
        out.append("| position | d0 (mean) | " + " | ".join(
            ("non-robust unconstrained", "robust unconstrained", "robust constrained (epigraph)",
             "non-robust constrained")) + " | robust constrained: certified meets d0 | non-robust constrained: "
            "certified meets d0 |")
        out.append("|---|---|---|---|---|---|---|---|")
        for x in pos:
            rr = {r["row"]: r for r in rows if r["position"] == x}
            ci = lambda r: f"{r['true_return_mean']:.4g} [{r['true_return_lo']:.4g}, {r['true_return_hi']:.4g}]"  # noqa: E731
            sh = lambda r: f"{100 * r['certified_meets']:.0f}% [{100 * r['certified_meets_lo']:.0f}, {100 * r['certified_meets_hi']:.0f}]"  # noqa: E731
            names = ("nonrobust-unconstrained", "robust-unconstrained", "robust-constrained", "nonrobust-constrained")
            if not all(n in rr for n in names):
                continue
            out.append(f"| {x:g} | {rr['robust-constrained']['d0_mean']:.4g} | " + " | ".join(ci(rr[n]) for n in names)
                       + f" | {sh(rr['robust-constrained'])} | {sh(rr['nonrobust-constrained'])} |")
        out.append(f"\n(true-model returns: mean over {rows[0]['seeds']} seeds with 95% t intervals)\n")
        out.append(f"![budget sweep, {dom}](validation/results/sweep_budget/budget_sweep_{dom}.png)\n")
    return "\n".join(out) + "\n"


def sweep_tables() -> str:
    p = RES / "sweep_budget" / "budget_sweep.json"
    if not p.exists():
        return "(no budget sweep yet)\n"
    d = json.loads(p.read_text())
    out = []
    for dom in DOMS:
        rows = [c for c in d["claims"] if c["domain"] == dom]
        if not rows:
            continue
        out.append(f"**{dom}** (share of seeds, 95% Wilson interval):\n")
        out.append("| position | algorithm | seeds | claim 1 | claim 2 | claim 3 |")
        out.append("|---|---|---|---|---|---|")
        for c in rows:
            s = lambda k: f"{100 * c[k]:.0f}% [{100 * c[k + '_lo']:.0f}, {100 * c[k + '_hi']:.0f}]"  # noqa: E731
            alg = c["row"].split("@")[1] if "@" in c["row"] else "epigraph"
            out.append(f"| {c['position']:g} | {alg} | {c['seeds']} | {s('nonrobust_higher_return')} "
                       f"| {s('rc_beats_ru')} | {s('rc_meets')} |")
        out.append("")
    return "\n".join(out) + "\n"


def main() -> None:
    for dom in DOMS:
        if (RES / f"{dom}_study.json").exists():
            print(f"### {dom}\n")
            print(study_table(dom))
    print("### claims per algorithm (single run, position 0.5)\n")
    print(claims_table())
    print("### budget sweep claims\n")
    print(sweep_compact())


if __name__ == "__main__":
    main()
