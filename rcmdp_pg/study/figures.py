"""The study's figures (Agg canvas, no global backend change)."""

from __future__ import annotations

import io
import math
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


def _write_figures(result: StudyResult, sims: dict, post_vals: dict) -> None:
    """Two PNGs (Agg canvas, no global backend change): return distributions and constraint values vs d0."""
    from matplotlib.figure import Figure

    from rcmdp_lp._io import atomic_write_bytes

    reps = result.variants
    name = result.config.domain
    n = len(reps)
    ncol = 2 if n > 1 else 1
    nrow = int(math.ceil(n / ncol))
    fig = Figure(figsize=(5.2 * ncol, 3.2 * nrow))
    allv = np.concatenate([sims[r.variant] for r in reps])
    lo, hi = np.quantile(allv, [0.001, 0.999])
    pad = 0.03 * (hi - lo + 1e-12)
    bins = np.linspace(lo - pad, hi + pad, 50)
    axes = fig.subplots(nrow, ncol, squeeze=False, sharex=True)
    for i, r in enumerate(reps):
        ax = axes[i // ncol][i % ncol]
        x = sims[r.variant]
        ax.hist(np.clip(x, bins[0], bins[-1]), bins=bins, color=COLORS.get(r.variant, "grey"), alpha=0.8)
        ax.axvline(r.sim_mean, color="k", lw=1.5, label=f"simulated mean {r.sim_mean:.1f}")
        ax.axvline(-r.true_cost, color="k", lw=1, ls="--", label=f"exact expected {-r.true_cost:.1f}")
        ax.axvline(-r.robust_cost, color="red", lw=1, ls=":", label=f"worst-case value {-r.robust_cost:.1f}")
        ax.set_title(f"{LABELS.get(r.variant, r.variant)} ({r.verdict} d0)", fontsize=10)
        ax.legend(fontsize=7, loc="best")
        ax.set_ylabel("episodes")
    for j in range(n, nrow * ncol):
        axes[j // ncol][j % ncol].set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("discounted return on the true model")
    fig.suptitle(f"{name}: return distributions, {result.simulation['episodes']} episodes, "
                 f"T = {result.simulation['horizon']}, n = {result.config.n}, delta = {result.config.delta}",
                 fontsize=11)
    atomic_write_bytes(Path(result.files["figure_returns"]), _png_bytes(fig))

    fig = Figure(figsize=(max(6.0, 1.9 * n + 2), 4.2))
    ax = fig.subplots()
    xs = np.arange(n)
    pv = [post_vals[r.variant] for r in reps]
    ax.boxplot(pv, positions=xs, widths=0.35, showfliers=True, flierprops={"markersize": 2},
               medianprops={"color": "grey"})
    off = 0.25
    ax.scatter(xs - off, [r.nominal_constraint for r in reps], marker="s", color="tab:blue", label="nominal", zorder=3)
    ax.scatter(xs + off, [r.true_constraint for r in reps], marker="o", color="k", label="true model", zorder=3)
    ax.scatter(xs, [r.robust_constraint for r in reps], marker="v", s=60, color="red",
               label="worst case (certified)", zorder=3)
    if any(r.shifts for r in reps):
        for i, r in enumerate(reps):
            ys = [s["true_constraint"] for s in r.shifts]
            ax.scatter(np.full(len(ys), xs[i] + 1.6 * off), ys, marker=".", color="tab:purple", s=14,
                       label="demand shifts" if i == 0 else None, zorder=2)
    ax.axhline(result.budget.d0, color="tab:green", lw=1.5, ls="--", label=f"budget d0 = {result.budget.d0:.3g}")
    ax.set_xticks(xs)
    ax.set_xticklabels([LABELS.get(r.variant, r.variant).replace(" ", "\n", 1) for r in reps], fontsize=8)
    ax.set_ylabel("discounted constraint cost")
    ax.set_title(f"{name}: constraint values vs d0 (boxes: {result.config.posterior_models} posterior models)",
                 fontsize=10)
    ax.legend(fontsize=7, loc="best")
    atomic_write_bytes(Path(result.files["figure_constraints"]), _png_bytes(fig))
