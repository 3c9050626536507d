"""The study's figures (Agg canvas, no global backend change)."""

from __future__ import annotations

import io
import math
import textwrap
from pathlib import Path
from typing import Any

import numpy as np

from ._common import COLORS, LABELS
from .reports import StudyResult

__all__: list[str] = []


def _png_bytes(fig: Any) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    return buf.getvalue()


def _wrap(text: str, width: int = 22) -> str:
    import textwrap

    return "\n".join(textwrap.wrap(text, width)) or text


def _write_figures(result: StudyResult, sims: dict, post_vals: dict, edge_vals: dict | None = None) -> None:
    """Two PNGs (Agg canvas, no global backend change): return distributions and constraint values vs d0.

    The return panels have their own x axes: the rows' returns can differ by
    orders of magnitude (river swim: a few hundred against several
    thousand), and a shared axis squeezes a panel into one bar.
    """
    from matplotlib.figure import Figure

    from rcmdp_lp._io import atomic_write_bytes

    reps = result.variants
    name = result.config.domain
    n = len(reps)
    ncol = 2 if n > 1 else 1
    nrow = int(math.ceil(n / ncol))
    fig = Figure(figsize=(5.4 * ncol, 3.2 * nrow))
    axes = fig.subplots(nrow, ncol, squeeze=False)
    for i, r in enumerate(reps):
        ax = axes[i // ncol][i % ncol]
        x = sims[r.row]
        lo, hi = np.quantile(x, [0.001, 0.999])
        marks = [r.sim_mean, -r.true_cost]
        lo, hi = min(lo, *marks), max(hi, *marks)
        mid = 0.5 * (lo + hi)
        if hi - lo < 1e-3 * max(1.0, abs(mid)):  # (nearly) deterministic returns: a readable window around them
            lo, hi = mid - 0.01 * max(1.0, abs(mid)), mid + 0.01 * max(1.0, abs(mid))
        pad = 0.03 * (hi - lo)
        bins = np.linspace(lo - pad, hi + pad, 40)
        counts, _, _ = ax.hist(np.clip(x, bins[0], bins[-1]), bins=bins, color=COLORS.get(r.variant, "grey"),
                               alpha=0.8)
        if counts.max() > 0.5 * x.size and np.count_nonzero(counts) > 1:  # one bar dominates: show the tail
            ax.set_yscale("log")
        ax.ticklabel_format(axis="x", useOffset=False)
        ax.axvline(r.sim_mean, color="k", lw=1.5, label=f"simulated mean {r.sim_mean:.1f}")
        ax.axvline(-r.true_cost, color="k", lw=1, ls="--", label=f"exact expected {-r.true_cost:.1f}")
        # the row's label on its own line(s), wrapped to the panel's width (long labels ran into the next panel)
        ax.set_title(textwrap.fill(r.label, 62) + f"\n({r.verdict} d0); worst-case return {-r.robust_cost:.1f}",
                     fontsize=8.5)
        ax.legend(fontsize=7, loc="best")
        ax.set_ylabel("episodes" + (" (log)" if ax.get_yscale() == "log" else ""), fontsize=8)
        ax.set_xlabel("discounted return on the true model (own axis per panel)", fontsize=8)
        ax.tick_params(labelsize=7)
    for j in range(n, nrow * ncol):
        axes[j // ncol][j % ncol].set_visible(False)
    fig.suptitle(f"{name}: return distributions, {result.simulation['episodes']} episodes, "
                 f"T = {result.simulation['horizon']}, n = {result.config.n}, delta = {result.config.delta}",
                 fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    atomic_write_bytes(Path(result.files["figure_returns"]), _png_bytes(fig))

    fig = Figure(figsize=(max(7.0, 1.45 * n + 2.5), 4.8))
    ax = fig.subplots()
    xs = np.arange(n)
    pv = [post_vals[r.row] for r in reps]
    ax.boxplot(pv, positions=xs, widths=0.3, showfliers=True, flierprops={"markersize": 2},
               medianprops={"color": "grey"})
    off = 0.22
    ax.scatter(xs - off, [r.nominal_constraint for r in reps], marker="s", color="tab:blue", label="nominal", zorder=3)
    ax.scatter(xs + off, [r.true_constraint for r in reps], marker="o", color="k", label="true model", zorder=3)
    ax.scatter(xs, [r.robust_constraint for r in reps], marker="v", s=60, color="red",
               label="worst case (certified)", zorder=3)
    if edge_vals:
        for i, r in enumerate(reps):
            ev = edge_vals.get(r.row, {})
            for key, mk, col, lab in (("others", "x", "tab:orange", "worst cases of the other rows"),
                                      ("random", "_", "tab:brown", "random extreme points of the set")):
                ys = np.asarray(ev.get(key, []))
                if ys.size:
                    ax.scatter(np.full(ys.size, xs[i] - 1.7 * off), ys, marker=mk, color=col, s=16,
                               label=lab if i == 0 else None, zorder=2, linewidths=1)
    if any(r.shifts for r in reps):
        for i, r in enumerate(reps):
            ys = [s["true_constraint"] for s in r.shifts]
            ax.scatter(np.full(len(ys), xs[i] + 1.7 * off), ys, marker=".", color="tab:purple", s=14,
                       label="demand shifts" if i == 0 else None, zorder=2)
    ax.axhline(result.budget.d0, color="tab:green", lw=1.5, ls="--", label=f"budget d0 = {result.budget.d0:.3g}")
    nb = result.budget.nominal_d0
    if any(r.variant == "nonrobust-constrained" for r in reps) and math.isfinite(nb):
        ax.axhline(nb, color="tab:purple", lw=1, ls=":", label=f"nominal-scale budget {nb:.3g} (baseline)")
    ax.set_xticks(xs)
    ax.set_xticklabels([_wrap(r.label, 18) for r in reps], fontsize=7)
    ax.set_ylabel("discounted constraint cost")
    ax.set_title(f"{name}: constraint values vs d0 (boxes: {result.config.posterior_models} posterior models)",
                 fontsize=10)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    atomic_write_bytes(Path(result.files["figure_constraints"]), _png_bytes(fig))
