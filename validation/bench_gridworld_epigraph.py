"""The epigraph solver on the 50 x 50 gridworld (sparse, S = 2,500, A = 4) against the reference's lower end (issue 13).

Instance: ``rcmdp_lp.domains.gridworld(50)`` (seed 0, slip 0.2, hazard
density 0.1, gamma 0.95; sparse CSR rows, at most 3 next states per row)
with an L1 ball of a SMALL radius (``--radii``, default 0.1 and 0.3; the
paper's Hoeffding radius is 5.9 at n = 100 and 0.59 at n = 10^4 samples per
pair here, delta = 0.9). The budget binds: ``d0`` is halfway between
``min_pi uhat`` (robust policy iteration on the constraint) and the smallest
``uhat`` among the robust cost minimisers (:func:`instance`: independent of
how ties between equally short paths are broken).

Measured side by side, in one run:

- epigraph: ``rcmdp_lp._epigraph.epigraph_solve`` (the exact core of
  ``rcmdp_pg.train(algorithm="epigraph")``): certified ``vhat`` and ``uhat``
  (``robust_evaluate``), ``certify`` verdict on the constraint, time;
- reference: ``rcmdp_lp.reference_optimum(branch=False)`` on the sparse
  model (docs/reference.md, "Sparse models"): the lower end is the best
  shared-adversary Lagrangian bound re-derived in exact arithmetic at the
  root (``lower_check = "exact-root"``); the epigraph policy is passed as a
  candidate (the certified upper end);
- Lagrangian PG: ``rcmdp_pg.train(algorithm="lagrangian", gradient="exact")``
  (``--pg-iterations``), its policy's certified values.

The gap is ``(vhat - lower) / |lower|`` (goal: <= 1%). Because every
policy's cost on this grid lies in ``[v_unc, 1 / (1 - gamma)]`` (``v_unc``
the unconstrained robust optimum: the goal is about 98 steps away, so
``gamma^98 ~ 0.0065`` of the value depends on the policy at all), the gap
is also reported as a fraction of that attainable range.

The instance that tests the goal (``--gamma 0.99 --support-only --radii 0.1
--out gridworld_epigraph_g099``): with ``support_only=True`` the goal stays
absorbing (without it the adversary moves ``psi / 2`` of the goal's mass back
every step and every cost is within ``1e-4`` of ``1 / (1 - gamma)``), and at
gamma 0.99 the horizon (~100 steps) is that of the path to the goal (~98
steps), so reaching it early or never changes the cost by tens of percent:
the attainable range ``[v_unc, 1 / (1 - gamma)] = [73.8, 100]`` is 35% of
``v_unc`` (the run records ``range_ratio = (v_max - v_unc) / |v_unc|`` and
requires it above 10%; ``v_max`` is ``1 / (1 - gamma)``, costs being at most
1 per step, and the robust cost of the policy "always up" is recorded as an
attained value near it). At gamma 0.95 (the default, as in the first runs)
the range is ``[19.98, 20]``, 0.12%: any feasible policy is within 1%.

Run: ``python validation/bench_gridworld_epigraph.py [--radii 0.1 0.3]``;
writes ``validation/results/scale/gridworld_epigraph.json`` and ``.md``
(``--out`` names other files).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from rcmdp_lp import L1Ball, certify, domains, reference_optimum, robust_evaluate
from rcmdp_lp._data import hoeffding_radius
from rcmdp_lp._epigraph import epigraph_solve
from rcmdp_lp._mdp import box_pi, full_box
from rcmdp_pg import train

OUT = Path(__file__).resolve().parent / "results" / "scale"


def instance(side: int, radius: float, gamma: float, support_only: bool = False):
    """The gridworld with an L1 ball of ``radius`` and the binding midpoint budget (and the two ends).

    ``u_c`` is the smallest ``uhat`` among the robust cost minimisers: robust policy iteration on the
    constraint over the policies that use only cost-optimal actions (``q_c`` within ``1e-9 (1 + max|v|)``
    of its row minimum; every such policy has the optimal robust cost, to that tolerance). Unlike the ``uhat`` of the one
    minimiser policy iteration returns, it does not depend on how ties between equally short paths are
    broken (that moved ``d0`` at radius 0.3 from 7.88078 to 7.91395 between two versions of the code).
    Every robust cost minimiser violates the budget.
    """
    amb = L1Ball(radius, support_only=support_only)
    m = domains.gridworld(side, gamma=gamma, budget=1.0).model.replace(ambiguity=amb)
    lo, hi = full_box(m.S, m.A)
    sd = box_pi(m, m.constraint_costs, lo, hi)
    s0 = box_pi(m, m.costs, lo, hi)
    u_min = sd.value(m)
    optimal = s0.q <= s0.q.min(axis=1, keepdims=True) + 1e-9 * (1.0 + float(np.max(np.abs(s0.values))))
    su = box_pi(m, m.constraint_costs, lo, optimal.astype(np.float64))
    u_c = float(robust_evaluate(m, su.policy, which="constraint").value)
    return m.replace(budget=0.5 * (u_min + u_c)), u_min, u_c, s0.lower(m)


def certified(m, pi) -> dict:
    c = certify(m, pi)
    return {"vhat": float(robust_evaluate(m, pi, which="cost").value),
            "uhat": float(robust_evaluate(m, pi, which="constraint").value), "verdict": c.verdict}


def run(side: int, radius: float, gamma: float, epi_time: float, ref_time: float, pg_iterations: int,
        support_only: bool = False) -> dict:
    t = time.perf_counter()
    m, u_min, u_c, v_unc = instance(side, radius, gamma, support_only)
    row: dict = {"side": side, "S": m.S, "A": m.A, "nnz": int(m.transitions.nnz), "radius": radius, "gamma": gamma,
                 "support_only": support_only,
                 "budget": m.budget, "u_min": u_min, "u_cost_optimal": u_c, "v_unconstrained_lower": v_unc,
                 "setup_seconds": time.perf_counter() - t}
    print(f"S={m.S} radius={radius}: d0={m.budget:.6g} (u_min {u_min:.6g}, u(cost-opt) {u_c:.6g})", flush=True)

    t = time.perf_counter()
    sol = epigraph_solve(m, rng=0, time_limit=epi_time)
    t_epi = time.perf_counter() - t
    row["epigraph"] = {"vhat": sol.vhat, "uhat": sol.uhat, "verdict": sol.certificate.verdict if sol.certificate
                       else None, "status": sol.status, "seconds": t_epi, "iterations": sol.iterations,
                       "bisections": len(sol.trace), "lower_bound": sol.lower_bound, "undecided": sol.undecided,
                       "b_lo": sol.b_lo, "b_hi": sol.b_hi, "trace": [dataclasses.asdict(t) for t in sol.trace]}
    print(f"  epigraph: {sol!r} in {t_epi:.1f} s", flush=True)

    t = time.perf_counter()
    ref = reference_optimum(m, branch=False, candidates=[sol.policy], time_limit=ref_time, epigraph=False)
    t_ref = time.perf_counter() - t
    row["reference"] = {"lower": ref.lower, "upper": ref.upper, "lower_check": ref.lower_check, "lam": ref.lam,
                        "status": ref.status, "upper_source": ref.upper_source, "seconds": t_ref,
                        "how": "reference_optimum(branch=False): best Lagrangian bound at the root, "
                               f"re-derived exactly ({ref.lower_check})"}
    print(f"  reference: [{ref.lower:.10g}, {ref.upper:.10g}] {ref.lower_check} lam={ref.lam:.4g} in {t_ref:.1f} s",
          flush=True)
    lower = ref.lower
    span = 1.0 / (1.0 - gamma) - v_unc
    up = np.zeros((m.S, m.A))
    up[:, 0] = 1.0  # "always up": never heads for the goal on purpose
    row["v_max"] = 1.0 / (1.0 - gamma)
    row["v_always_up"] = float(robust_evaluate(m, up, which="cost").value)
    row["range_ratio"] = span / abs(v_unc)
    row["discriminates"] = bool(row["range_ratio"] > 0.1)
    print(f"  attainable range [{v_unc:.6g}, {row['v_max']:.6g}] (always up: {row['v_always_up']:.6g}): "
          f"(v_max - v_unc)/|v_unc| = {row['range_ratio']:.3g}", flush=True)

    t = time.perf_counter()
    res = train(m, variant="robust-constrained", gradient="exact", algorithm="lagrangian", iterations=pg_iterations,
                rng=0)
    t_pg = time.perf_counter() - t
    pg = certified(m, res.policy)
    pg.update({"seconds": t_pg, "iterations": int(res.iterations), "status": res.status})
    row["lagrangian_pg"] = pg
    print(f"  lagrangian PG: vhat {pg['vhat']:.10g} uhat {pg['uhat']:.6g} {pg['verdict']} in {t_pg:.1f} s", flush=True)

    # the first bisection step whose upper end (a feasible policy's float vhat) is within 1% of the lower end
    first = [t for t in sol.trace if t.b_hi <= lower + 0.01 * abs(lower)]
    row["epigraph"]["seconds_to_1pct"] = first[0].seconds if first else None
    for key in ("epigraph", "lagrangian_pg"):
        r = row[key]
        r["gap"] = (r["vhat"] - lower) / abs(lower)
        r["gap_of_range"] = (r["vhat"] - lower) / span if span > 0 else float("nan")
        r["meets_goal"] = bool(r["verdict"] == "meets" and r["gap"] <= 0.01)
    return row


def markdown(rows: list[dict], meta: dict) -> str:
    out = ["# The epigraph solver on the 50 x 50 gridworld (sparse) against the reference's lower end", "",
           f"`{meta.get('command', 'python validation/bench_gridworld_epigraph.py')}` on {meta['machine']}; load average "
           f"{meta['load_before'][0]:.1f} before, {meta['load_after'][0]:.1f} after (2 cores shared: times are "
           "inflated). Goal (issue 13): a certified-feasible policy within 1% of the reference's lower end.", "",
           f"Hoeffding radius of the paper (delta 0.9) here: {meta['hoeffding_n100']:.3g} at n = 100, "
           f"{meta['hoeffding_n1e4']:.3g} at n = 10^4 samples per pair; the radii below are chosen small (the ball "
           "at 2 is the whole simplex).", "",
           f"Ambiguity: `L1Ball(radius{', support_only=True' if rows[0]['support_only'] else ''})`, gamma "
           f"{rows[0]['gamma']}.", "",
           "| radius | attainable range [v_unc, v_max] | always up | (v_max - v_unc)/abs(v_unc) | the 1% goal "
           "discriminates (> 10%) |", "|---|---|---|---|---|"]
    for r in rows:
        if "range_ratio" in r:
            out.append(f"| {r['radius']} | [{r['v_unconstrained_lower']:.6g}, {r['v_max']:.6g}] | "
                       f"{r['v_always_up']:.6g} | {r['range_ratio']:.3g} | {'yes' if r['discriminates'] else 'NO'} |")
    out += ["",
           "| radius | d0 | solver | vhat (certified) | uhat | verdict | time (s) | lower end | gap (vhat - lower)/|lower| "
           "| gap / attainable range | goal met |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lo = r["reference"]["lower"]
        for key, name in (("epigraph", "epigraph"), ("lagrangian_pg", "Lagrangian PG (exact)")):
            x = r[key]
            out.append(f"| {r['radius']} | {r['budget']:.6g} | {name} | {x['vhat']:.10g} | {x['uhat']:.6g} | "
                       f"{x['verdict']} | {x['seconds']:.1f} | {lo:.10g} | {x['gap']:.2e} | {x['gap_of_range']:.2e} | "
                       f"{'yes' if x['meets_goal'] else 'no'} |")
    out += ["", "Lower end: `reference_optimum(model, branch=False, candidates=[epigraph policy])` on the sparse "
            "model: the best shared-adversary Lagrangian bound at the root, re-derived in exact rational "
            "arithmetic on the CSR rows (`lower_check`); branch and bound is not run on sparse models "
            "(docs/reference.md, 'Sparse models').", ""]
    for r in rows:
        ref = r["reference"]
        out.append(f"- radius {r['radius']}: reference [{ref['lower']:.10g}, {ref['upper']:.10g}], "
                   f"lower_check {ref['lower_check']}, lam {ref['lam']:.4g}, {ref['seconds']:.1f} s; epigraph "
                   f"status {r['epigraph']['status']}, {r['epigraph']['bisections']} bisections, "
                   f"first within 1% of the lower end after {r['epigraph'].get('seconds_to_1pct') or float('nan'):.1f} s, "
                   f"{r['epigraph']['iterations']} inner iterations; u_min {r['u_min']:.6g}, u(cost-optimal) "
                   f"{r['u_cost_optimal']:.6g}; the unconstrained robust optimum is at least "
                   f"{r['v_unconstrained_lower']:.10g} and every cost is at most {1 / (1 - r['gamma']):.6g}.")
    return "\n".join(out) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--side", type=int, default=50)
    ap.add_argument("--radii", type=float, nargs="+", default=[0.1, 0.3])
    ap.add_argument("--gamma", type=float, default=0.95)
    ap.add_argument("--epigraph-time", type=float, default=300.0)
    ap.add_argument("--ref-time", type=float, default=600.0)
    ap.add_argument("--pg-iterations", type=int, default=300)
    ap.add_argument("--support-only", action="store_true",
                    help="L1Ball(radius, support_only=True): the adversary keeps each row's support (the goal stays "
                         "absorbing)")
    ap.add_argument("--out", default="gridworld_epigraph")
    args = ap.parse_args()
    S = args.side * args.side
    meta = {"machine": f"{platform.machine()} / {os.cpu_count()} cores", "load_before": os.getloadavg(),
            "command": " ".join(["python validation/bench_gridworld_epigraph.py"] + sys.argv[1:]),
            "hoeffding_n100": float(hoeffding_radius(100, S, 4, 0.9)),
            "hoeffding_n1e4": float(hoeffding_radius(10**4, S, 4, 0.9))}
    rows = [run(args.side, r, args.gamma, args.epigraph_time, args.ref_time, args.pg_iterations, args.support_only)
            for r in args.radii]
    meta["load_after"] = os.getloadavg()
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{args.out}.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1, default=float))
    (OUT / f"{args.out}.md").write_text(markdown(rows, meta))
    print(markdown(rows, meta))


if __name__ == "__main__":
    main()
