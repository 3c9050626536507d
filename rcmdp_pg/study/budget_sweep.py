"""The budget sweep: every row of the study at several budgets d0, over many seeds, with confidence intervals.

For every domain and data seed (``n`` samples per ``(s, a)``), the budget
rule of :func:`rcmdp_pg.study.choose_budget` is applied at each position
of :func:`rcmdp_pg.study.budget.budget_grid` (from just above the smallest
achievable worst-case constraint ``u_lo`` to the robust-unconstrained
optimum's ``u_hi``), and the study's rows are trained and evaluated there:
the robust-constrained variant with the epigraph solver (the library
default), the library's Lagrangian defaults, the paper's Algorithm 1 as
printed and with separate worst cases, and the non-robust constrained
baseline against the same rule on the nominal scale. The unconstrained
variants do not depend on ``d0``: they are trained once per seed and
judged against every position's ``d0``. The certified reference bracket
(:func:`rcmdp_lp.reference_optimum`) is computed at every position for the
``reference_seeds``.

Everything runs through :func:`rcmdp_pg._sweep.execute` (joblib processes or
a Dask cluster, one JSON per run, resumable). Statistics over the seeds:
means with 95% Student-t intervals, shares with 95% Wilson intervals
(:mod:`rcmdp_pg.study.stats`).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from .._train import MAX_ITERATIONS
from ._common import COLORS, PAPER_DOMAINS, _clearly_above, _meets_rounding, _norm_domain, _posint, _real
from .budget import MAX_POSITIONS, budget_grid
from .config import ALGORITHM_LABELS, COMPARE_ALGORITHMS, default_config
from .stats import mean_ci, wilson_ci

__all__ = ["budget_sweep", "budget_sweep_specs", "BudgetSweepResult", "SWEEP_ROWS"]

#: Rows of the budget sweep, in display order.
SWEEP_ROWS = ("nonrobust-unconstrained", "robust-unconstrained", "robust-constrained", "nonrobust-constrained",
              "robust-constrained@lagrangian", "robust-constrained@paper", "robust-constrained@paper-separate")
ROW_LABELS = {
    "nonrobust-unconstrained": "non-robust unconstrained",
    "robust-unconstrained": "robust unconstrained",
    "robust-constrained": "robust constrained, epigraph (default)",
    "nonrobust-constrained": "non-robust constrained (nominal-scale budget)",
    **{f"robust-constrained@{a}": f"robust constrained, {ALGORITHM_LABELS[a]}" for a in COMPARE_ALGORITHMS},
}
ROW_COLORS = {**COLORS, "robust-constrained@lagrangian": "#d62728", "robust-constrained@paper": "#8c564b",
              "robust-constrained@paper-separate": "#e377c2", "robust-constrained@epigraph": "#2ca02c"}
#: Robust-constrained rows (the claims are evaluated for each).
RC_ROWS = ("robust-constrained", "robust-constrained@lagrangian", "robust-constrained@paper",
           "robust-constrained@paper-separate")


def _positions(positions: Any) -> list[float]:
    """Budget positions: at most :data:`MAX_POSITIONS` distinct finite numbers in ``(0, 1]``.

    None: ``budget_grid(9)``.
    """
    from .._sweep import _items

    if positions is None:
        return list(budget_grid(9))
    if isinstance(positions, (str, bytes)):
        raise ValueError(f"`positions` must be an iterable of numbers in (0, 1], got {positions!r:.60}")
    vals = [_real(p, "positions", 0.0, 1.0, open_lo=True) for p in _items(positions, "positions", MAX_POSITIONS)]
    if len(set(vals)) != len(vals):
        raise ValueError(f"`positions` must not repeat a position, got {vals[:20]}")
    return vals


def _row_of(spec: dict) -> str:
    a = spec.get("algorithm", "auto")
    return spec["variant"] if a == "auto" else f"{spec['variant']}@{a}"


def budget_sweep_specs(
    domains: Iterable[str] = PAPER_DOMAINS,
    seeds: Iterable[int] = range(20),
    positions: Iterable[float] | None = None,
    *,
    algorithms: Iterable[str] = ("lagrangian", "paper", "paper-separate"),
    reference_seeds: Iterable[int] = (0,),
    reference_time: float = 5.0,
    quick: bool = True,
    iterations: int | None = 300,
    epigraph_iterations: int | None = 600,
    compare_seeds: Iterable[int] | None = None,
) -> list:
    """The :class:`rcmdp_pg._sweep.RunSpec` list of a budget sweep (module docstring).

    ``iterations`` applies to the Lagrangian, the paper's (Monte Carlo: 300
    episodes) and the unconstrained rows, ``epigraph_iterations`` (an upper
    bound; the epigraph stops when its bisection closes) to the epigraph
    rows (None: the study's). The comparison rows (``algorithms``) run for
    the seeds in ``compare_seeds`` (None: all seeds).

    Examples
    --------
    >>> specs = budget_sweep_specs(["river-swim"], [0, 1], [0.5, 1.0], algorithms=["lagrangian"],
    ...                            reference_seeds=[])
    >>> len(specs), specs[0].key
    (16, 'river_swim__seed0__nonrobust-unconstrained')
    """
    from .._sweep import RunSpec, _names, seed_list

    doms = [_norm_domain(d) for d in _names(domains, "domains")]
    seeds = seed_list(seeds)
    pos = _positions(positions)
    algs = _names(algorithms, "algorithms")
    for a in algs:
        if a not in COMPARE_ALGORITHMS:
            raise ValueError(f"`algorithms` must be a subset of {COMPARE_ALGORITHMS}, got {a!r:.60}")
    ref_seeds = set(seed_list(reference_seeds, "reference_seeds"))
    cmp_seeds = set(seeds) if compare_seeds is None else set(seed_list(compare_seeds, "compare_seeds"))
    reference_time = _real(reference_time, "reference_time", 0.0)  # finite: nan would skip the bracket silently
    if not isinstance(quick, (bool, np.bool_)):
        raise ValueError(f"`quick` must be a bool, got {quick!r:.60}")
    for name, v in (("iterations", iterations), ("epigraph_iterations", epigraph_iterations)):
        if v is not None and _posint(v, name) > MAX_ITERATIONS:
            raise ValueError(f"`{name}` must be at most {MAX_ITERATIONS:,} (rcmdp_pg.train's limit), got {v:,}")
    if not doms or not seeds or not pos:
        raise ValueError(f"`domains`, `seeds` and `positions` must be non-empty, got {doms}, {seeds}, {pos}")
    specs = []
    # seed-major order: an interrupted (or still running) sweep has every domain for its first seeds
    for seed, d in ((seed, d) for seed in seeds for d in doms):
        if True:
            base = default_config(d, quick=quick, seed=seed)

            def mk(variant: str, position: float, algorithm: str = "auto", rt: float = 0.0) -> Any:
                its = epigraph_iterations if (variant.endswith("-constrained") and algorithm in ("auto", "epigraph")) \
                    else iterations
                return RunSpec(domain=base.domain, domain_kwargs=dict(base.domain_kwargs), seed=seed, variant=variant,
                               n=base.n, delta=base.delta, iterations=base.iterations if its is None else int(its),
                               gradient=base.gradient,
                               pg=dict(base.pg), budget_position=float(position), budget_margin=base.budget_margin,
                               algorithm=algorithm, reference_time=rt)

            specs += [mk("nonrobust-unconstrained", 0.5), mk("robust-unconstrained", 0.5)]
            for p in pos:
                specs += [mk("robust-constrained", p), mk("nonrobust-constrained", p)]
                if seed in cmp_seeds:
                    specs += [mk("robust-constrained", p, a) for a in algs]
                if seed in ref_seeds and reference_time > 0:
                    specs.append(mk("robust-constrained", p, "reference", float(reference_time)))
    return specs


@dataclass(frozen=True)
class BudgetSweepResult:
    """Outcome of :func:`budget_sweep`: the run records and their statistics over seeds.

    Attributes
    ----------
    records : tuple of dict
        One per run (:func:`rcmdp_pg._sweep.run_one`).
    computed, skipped : tuple of str
        Keys computed now / reused from ``out_dir/runs``.
    backend, out_dir : str
    seconds : float
        Wall time of this call.
    positions : tuple of float
    """

    records: tuple
    computed: tuple
    skipped: tuple
    backend: str
    out_dir: str
    seconds: float
    positions: tuple

    # ------------------------------------------------------------------
    def _index(self) -> tuple[dict, dict, dict]:
        """``(by (domain, seed, position, row), d0 info by (domain, seed, position), references)``."""
        runs: dict = {}
        budgets: dict = {}
        refs: dict = {}
        for r in self.records:
            sp = r["spec"]
            key = (sp["domain"], sp["seed"], float(sp["budget_position"]))
            budgets.setdefault(key, {k: r[k] for k in ("d0", "u_lo", "u_hi", "nominal_d0")})
            if sp.get("algorithm") == "reference":
                refs[key] = r
            else:
                runs[key + (_row_of(sp),)] = r
        return runs, budgets, refs

    def _per_seed(self) -> dict:
        """``{(domain, position, row): [per-seed dict]}``: the values of every row judged at every position."""
        runs, budgets, _ = self._index()
        out: dict = {}
        for (dom, seed, pos), b in sorted(budgets.items()):
            if pos not in self.positions:
                continue
            for row in SWEEP_ROWS:
                r = runs.get((dom, seed, pos, row))
                if r is None and not row.endswith("-constrained") and "@" not in row:
                    r = runs.get((dom, seed, 0.5, row))  # unconstrained: trained once per seed
                if r is None:
                    continue
                span = b["u_hi"] - b["u_lo"]
                out.setdefault((dom, pos, row), []).append({
                    "seed": seed, "d0": b["d0"], "true_return": -r["true_cost"],
                    "worst_case_return": -r["robust_cost"], "certified_vhat": r.get("cost_upper", math.nan),
                    "constraint_upper": r["constraint_upper"],
                    "constraint_position": (r["constraint_upper"] - b["u_lo"]) / span if span > 0 else math.nan,
                    "certified_meets": bool(r["constraint_upper"] <= b["d0"]),
                    "true_meets": bool(r["true_constraint"] <= b["d0"]),
                    "nominal_meets_own": _meets_rounding(r["nominal_constraint"], _num(r.get("train_budget"), b["d0"]),
                                                        b["u_lo"], b["u_hi"]),
                })
        return out

    def rows(self) -> list[dict[str, Any]]:
        """Per domain, position and row over the seeds: means with 95% t intervals, shares with Wilson intervals."""
        out = []
        for (dom, pos, row), xs in sorted(self._per_seed().items(),
                                          key=lambda kv: (kv[0][0], kv[0][1], SWEEP_ROWS.index(kv[0][2]))):
            rec: dict[str, Any] = {"domain": dom, "position": pos, "row": row, "seeds": len(xs),
                                   "d0_mean": float(np.mean([x["d0"] for x in xs]))}
            for k in ("true_return", "worst_case_return", "certified_vhat", "constraint_position"):
                vals = np.array([x[k] for x in xs], dtype=float)
                vals = vals[np.isfinite(vals)]
                m, lo, hi = mean_ci(vals) if vals.size else (math.nan, math.nan, math.nan)
                rec[f"{k}_mean"], rec[f"{k}_lo"], rec[f"{k}_hi"] = m, lo, hi
            for k in ("certified_meets", "true_meets", "nominal_meets_own"):
                p, lo, hi = wilson_ci(sum(x[k] for x in xs), len(xs))
                rec[k], rec[f"{k}_lo"], rec[f"{k}_hi"] = p, lo, hi
            out.append(rec)
        return out

    def claims(self) -> list[dict[str, Any]]:
        """The paper's three claims per domain, position and robust-constrained row: share of seeds (Wilson 95%).

        ``nonrobust_higher_return``: the non-robust unconstrained policy's exact
        true-model return exceeds the robust-unconstrained one's and the row's;
        ``rc_beats_ru``: the row's exceeds the robust-unconstrained one's;
        ``rc_meets``: the row's certified worst-case constraint is ``<= d0``.
        """
        ps = self._per_seed()
        out = []
        for (dom, pos, row) in sorted(ps, key=lambda k: (k[0], k[1], SWEEP_ROWS.index(k[2]))):
            if row not in RC_ROWS:
                continue
            nu = {x["seed"]: x for x in ps.get((dom, pos, "nonrobust-unconstrained"), [])}
            ru = {x["seed"]: x for x in ps.get((dom, pos, "robust-unconstrained"), [])}
            xs = [x for x in ps[(dom, pos, row)] if x["seed"] in nu and x["seed"] in ru]
            if not xs:
                continue
            n = len(xs)
            c1 = sum(_clearly_above(nu[x["seed"]]["true_return"], ru[x["seed"]]["true_return"], x["true_return"]) for x in xs)
            c2 = sum(_clearly_above(x["true_return"], ru[x["seed"]]["true_return"]) for x in xs)
            c3 = sum(x["certified_meets"] for x in xs)
            rec: dict[str, Any] = {"domain": dom, "position": pos, "row": row, "seeds": n}
            for name, k in (("nonrobust_higher_return", c1), ("rc_beats_ru", c2), ("rc_meets", c3)):
                p, lo, hi = wilson_ci(int(k), n)
                rec[name], rec[f"{name}_lo"], rec[f"{name}_hi"] = p, lo, hi
            out.append(rec)
        return out

    def references(self) -> list[dict[str, Any]]:
        """The reference brackets (seeds of ``reference_seeds``) per domain and position."""
        _, budgets, refs = self._index()
        out = []
        for (dom, seed, pos), r in sorted(refs.items()):
            b = budgets[(dom, seed, pos)]
            span = b["u_hi"] - b["u_lo"]
            out.append({"domain": dom, "seed": seed, "position": pos, "d0": r["d0"],
                        "lower": r["reference_lower"], "upper": r["reference_upper"],
                        "status": r["reference_status"], "true_return": -r.get("true_cost", math.nan),
                        "constraint_position": ((r.get("robust_constraint", math.nan) - b["u_lo"]) / span
                                                if span > 0 else math.nan)})
        return out

    # ------------------------------------------------------------------
    def table_markdown(self, domain: str) -> str:
        """Per position and row: true return, certified vhat, normalised constraint (95% t) and shares (Wilson)."""
        head = ("| position | d0 (mean) | row | seeds | true return (95% t CI) | certified worst-case cost vhat | "
                "worst-case constraint position (uhat - u_lo)/(u_hi - u_lo) | certified meets d0 (Wilson) | "
                "true model meets d0 |")
        lines = [head, "|" + "---|" * 9]
        for r in self.rows():
            if r["domain"] != domain:
                continue
            lines.append(
                f"| {r['position']:g} | {r['d0_mean']:.4g} | {ROW_LABELS.get(r['row'], r['row'])} | {r['seeds']} "
                f"| {_ci(r, 'true_return')} | {_ci(r, 'certified_vhat')} | {_ci(r, 'constraint_position', 3)} "
                f"| {_share(r, 'certified_meets')} | {_share(r, 'true_meets')} |")
        return "\n".join(lines) + "\n"

    def claims_markdown(self, domain: str) -> str:
        """Per position and robust-constrained row: the share of seeds for which each claim holds (Wilson 95%)."""
        lines = ["| position | algorithm | seeds | 1: non-robust unconstrained has the highest true return | "
                 "2: robust-constrained beats robust-unconstrained | 3: robust-constrained certified to meet d0 |",
                 "|" + "---|" * 6]
        for r in self.claims():
            if r["domain"] != domain:
                continue
            lines.append(f"| {r['position']:g} | {ROW_LABELS.get(r['row'], r['row']).replace('robust constrained, ', '')}"
                         f" | {r['seeds']} | {_share(r, 'nonrobust_higher_return')} | {_share(r, 'rc_beats_ru')} "
                         f"| {_share(r, 'rc_meets')} |")
        return "\n".join(lines) + "\n"

    def to_dict(self) -> dict[str, Any]:
        return {"format": "rcmdp-budget-sweep-v1", "backend": self.backend, "seconds": self.seconds,
                "positions": list(self.positions), "computed": len(self.computed), "skipped": len(self.skipped),
                "rows": self.rows(), "claims": self.claims(), "references": self.references(),
                "statistics": "means: 95% Student-t intervals over seeds; shares: 95% Wilson score intervals"}

    def rows_csv(self) -> str:
        from .._sweep import rows_csv

        return rows_csv(self.rows())

    def figure(self, domain: str, path: Any) -> None:
        """PNG: true-model return and certified worst-case constraint against the budget position, per row."""
        from matplotlib.figure import Figure

        from rcmdp_lp._io import atomic_write_bytes

        from .figures import _png_bytes

        rows = [r for r in self.rows() if r["domain"] == domain]
        refs = [r for r in self.references() if r["domain"] == domain]
        fig = Figure(figsize=(13.0, 4.8))
        ax1, ax2 = fig.subplots(1, 2)
        spread = []
        for name in SWEEP_ROWS:
            rs = sorted((r for r in rows if r["row"] == name), key=lambda r: r["position"])
            if not rs:
                continue
            x = np.array([r["position"] for r in rs])
            col = ROW_COLORS.get(name, "grey")
            lab = ROW_LABELS.get(name, name)
            ls = "--" if name.startswith("nonrobust") else "-"
            for ax, k in ((ax1, "true_return"), (ax2, "constraint_position")):
                m = np.array([r[f"{k}_mean"] for r in rs])
                lo = np.array([r[f"{k}_lo"] for r in rs])
                hi = np.array([r[f"{k}_hi"] for r in rs])
                ax.plot(x, m, ls, color=col, marker="o", ms=3, lw=1.3, label=lab)
                ax.fill_between(x, lo, hi, color=col, alpha=0.15, lw=0)
                if k == "true_return":
                    spread.extend(m[np.isfinite(m)].tolist())
        for seed in sorted({r["seed"] for r in refs}):
            rr = sorted((r for r in refs if r["seed"] == seed), key=lambda r: r["position"])
            x = [r["position"] for r in rr]
            ax1.plot(x, [r["true_return"] for r in rr], ":", color="k", marker="*", ms=6, lw=1.2,
                     label=f"reference optimum's policy (seed {seed})")
            ax2.plot(x, [r["constraint_position"] for r in rr], ":", color="k", marker="*", ms=6, lw=1.2,
                     label=f"reference optimum's policy (seed {seed})")
        ax2.plot([0, 1], [0, 1], color="0.45", lw=2.0, ls=(0, (6, 3)), label="the budget d0 (meets: on or below)")
        if spread:
            a = np.abs(np.array(spread))
            med = float(np.median(a)) if a.size else 1.0
            if a.max() > 20 * max(med, 1e-12):  # returns that differ by orders of magnitude: symmetric log axis
                ax1.set_yscale("symlog", linthresh=max(med, 1e-6))
        ax1.set_xlabel("budget position: d0 = u_lo + position (u_hi - u_lo)")
        ax2.set_xlabel("budget position: d0 = u_lo + position (u_hi - u_lo)")
        ax1.set_ylabel("expected return on the TRUE model (mean over seeds, 95% t band)")
        ax2.set_ylabel("certified worst-case constraint, (uhat - u_lo)/(u_hi - u_lo)")
        n = max((r["seeds"] for r in rows), default=0)
        ax1.set_title("true-model return vs budget", fontsize=10)
        ax2.set_title("certified worst-case constraint vs budget (on or below the diagonal: meets d0)", fontsize=10)
        fig.suptitle(f"{domain}: budget sweep, {n} seeds", fontsize=11)
        ax2.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
        for ax in (ax1, ax2):
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=8)
        fig.tight_layout()
        atomic_write_bytes(Path(path), _png_bytes(fig))


def _num(x: Any, default: float) -> float:
    """``x`` as a float, ``default`` for None / nan (JSON stores nan as null)."""
    return default if x is None or not math.isfinite(float(x)) else float(x)


def _ci(r: dict, k: str, digits: int = 4) -> str:
    m, lo, hi = r[f"{k}_mean"], r[f"{k}_lo"], r[f"{k}_hi"]
    if not math.isfinite(m):
        return "n/a"
    if not math.isfinite(lo):
        return f"{m:.{digits}g}"
    return f"{m:.{digits}g} [{lo:.{digits}g}, {hi:.{digits}g}]"


def _share(r: dict, k: str) -> str:
    return f"{100 * r[k]:.0f}% [{100 * r[f'{k}_lo']:.0f}, {100 * r[f'{k}_hi']:.0f}]"


def budget_sweep(
    domains: Iterable[str] = PAPER_DOMAINS,
    seeds: Iterable[int] = range(20),
    positions: Iterable[float] | None = None,
    *,
    out_dir: Any,
    algorithms: Iterable[str] = ("lagrangian", "paper", "paper-separate"),
    reference_seeds: Iterable[int] = (0,),
    reference_time: float = 5.0,
    quick: bool = True,
    iterations: int | None = 300,
    epigraph_iterations: int | None = 600,
    compare_seeds: Iterable[int] | None = None,
    jobs: int | None = None,
    scheduler: Any = None,
    progress: Any = None,
) -> BudgetSweepResult:
    """Run the budget sweep (module docstring) through the resumable joblib/Dask sweep; write its outputs.

    Parameters
    ----------
    domains, seeds : iterables
        Default: the four domains, seeds 0-19.
    positions : iterable of float, optional
        Budget positions in ``(0, 1]``, distinct, at most
        :data:`rcmdp_pg.study.budget.MAX_POSITIONS` (1000) (default
        :func:`rcmdp_pg.study.budget.budget_grid` ``(9)``).
    out_dir : path
        ``runs/<key>.json`` per run (the resume state), ``budget_sweep.json``,
        ``budget_sweep.csv``, ``budget_sweep.md`` and one figure
        ``budget_sweep_<domain>.png`` per domain.
    algorithms : iterable of str
        Robust-constrained comparison rows (besides the epigraph default row).
    reference_seeds : iterable of int, default (0,)
        Seeds for which the reference bracket is computed at every position.
    reference_time : float, default 5
        Seconds per reference bracket (finite, >= 0; 0 skips it).
    quick : bool, default True
        The quick study's domain sizes (inventory S = 8, Garnet S = 8).
    iterations, epigraph_iterations, compare_seeds
        As :func:`budget_sweep_specs` (defaults 300, 600, all seeds).
    jobs, scheduler, progress
        As :func:`rcmdp_pg.sweep`.

    Returns
    -------
    BudgetSweepResult

    Examples
    --------
    >>> import tempfile
    >>> r = budget_sweep(["river-swim"], [0, 1], [0.5, 1.0], out_dir=tempfile.mkdtemp(), algorithms=[],
    ...                  reference_seeds=[], iterations=30, epigraph_iterations=60, jobs=1, progress=False)
    >>> sorted({x["row"] for x in r.rows()})[:2], len(r.claims())
    (['nonrobust-constrained', 'nonrobust-unconstrained'], 2)
    """
    from rcmdp_lp._io import atomic_write_text

    from .._sweep import check_jobs, check_out_dir, execute
    from .outputs import _jsonable

    t0 = time.perf_counter()
    out = check_out_dir(out_dir)
    check_jobs(jobs)
    pos = tuple(_positions(positions))
    specs = budget_sweep_specs(domains, seeds, pos, algorithms=algorithms, reference_seeds=reference_seeds,
                               reference_time=reference_time, quick=quick, iterations=iterations,
                               epigraph_iterations=epigraph_iterations, compare_seeds=compare_seeds)
    done, computed, skipped, backend = execute(specs, out, jobs=jobs, scheduler=scheduler, progress=progress,
                                               desc="rcmdp budget sweep")
    keys = {s.key for s in specs}
    res = BudgetSweepResult(records=tuple(done[k] for k in sorted(done) if k in keys), computed=tuple(sorted(computed)),
                            skipped=tuple(sorted(skipped)), backend=backend, out_dir=str(out), seconds=time.perf_counter() - t0,
                            positions=pos)
    doms = sorted({s.domain for s in specs})
    atomic_write_text(out / "budget_sweep.json", json.dumps(_jsonable(res.to_dict()), indent=1, allow_nan=False)
                      + "\n")
    atomic_write_text(out / "budget_sweep.csv", res.rows_csv())
    md = []
    for d in doms:
        md += [f"## {d}\n", res.table_markdown(d), "\nThe paper's claims, share of seeds (95% Wilson):\n",
               res.claims_markdown(d)]
        res.figure(d, out / f"budget_sweep_{d}.png")
    md.append(f"\n{len(specs)} runs ({len(computed)} computed now, {len(skipped)} reused), backend {backend}, "
              f"{res.seconds:.1f} s wall.\n")
    atomic_write_text(out / "budget_sweep.md", "\n".join(md))
    return res
