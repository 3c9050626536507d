"""Where the gridworld's gap at radius 0.3 lies (issue 13): the epigraph policy seen through the shared-adversary bound.

Instance: the one of ``bench_gridworld_epigraph.py`` that tests the goal (the 50 x 50 gridworld, gamma
0.99, ``L1Ball(0.3, support_only=True)``, the binding midpoint budget). The reference's lower end there
is the best shared-adversary Lagrangian bound at the root, ``max_lam g(lam)`` with

    g(lam) = min_pi L_shared(pi, lam) - lam d0,   L_shared(pi, lam) = max_P [v_P^pi + lam u_P^pi]

(docs/reference.md): ``L_shared(pi, lam)`` is the robust value of ``pi`` for the stage cost ``c + lam d``
against ONE adversary, and ``g(lam)`` is a robust MDP solve. For a feasible policy ``pi`` the gap
between its cost and the bound at ``lam`` splits exactly into three non-negative parts:

    vhat(pi) - g(lam) = slack(pi, lam) + lam (d0 - uhat(pi)) + [L_shared(pi, lam) - lam d0 - g(lam)]

- ``slack = vhat + lam uhat - L_shared >= 0``: two adversaries (one for the cost, one for the
  constraint) against one; what any shared-adversary bound gives away at this policy;
- ``lam (d0 - uhat)``: the budget left unused;
- the last term: how far ``pi`` is from minimising the shared Lagrangian (the only part a better
  policy search in that bound's own terms could remove).

If at the root's multiplier the last term is small and the slack makes up the gap, the epigraph policy
(nearly) minimises the shared Lagrangian there and the gap is the shared relaxation's loss at that
policy: evidence, not proof, that the lower end rather than the solver is weak (a better policy could still
exist; only a bound without the shared adversary could show there is none). The script also reports the
shared Lagrangian's own minimisers ``pi_lam`` (robust policy iteration on ``c + lam d``) as candidate
policies, with their certified ``vhat`` and ``uhat``.

Run: ``python validation/study_gridworld_gap.py [--epigraph-time 300]``; writes
validation/results/scale/study_gridworld_gap.md and .json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_gridworld_epigraph import instance  # noqa: E402

from rcmdp_lp import robust_evaluate  # noqa: E402
from rcmdp_lp._epigraph import epigraph_solve  # noqa: E402
from rcmdp_lp._mdp import box_pi, full_box  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "scale"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--side", type=int, default=50)
    ap.add_argument("--radius", type=float, default=0.3)
    ap.add_argument("--gamma", type=float, default=0.99)
    ap.add_argument("--epigraph-time", type=float, default=300.0)
    ap.add_argument("--lams", type=float, nargs="+", default=[0.0, 0.05, 0.1, 0.2, 0.3305, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0])
    ap.add_argument("--out", default="study_gridworld_gap")
    args = ap.parse_args()
    load0 = os.getloadavg()
    m, u_min, u_c, v_unc = instance(args.side, args.radius, args.gamma, support_only=True)
    d0 = float(m.budget)
    t = time.perf_counter()
    sol = epigraph_solve(m, rng=0, time_limit=args.epigraph_time)
    t_epi = time.perf_counter() - t
    pe = sol.policy
    vh = robust_evaluate(m, pe, which="cost").value
    uh = robust_evaluate(m, pe, which="constraint").value
    print(f"epigraph: vhat {vh:.10g} uhat {uh:.6g} (d0 {d0:.6g}) status {sol.status} in {t_epi:.0f} s", flush=True)
    lo, hi = full_box(m.S, m.A)
    rows = []
    for lam in args.lams:
        ml = m.replace(costs=m.costs + lam * m.constraint_costs)
        Ls = robust_evaluate(ml, pe, which="cost").value
        # the shared Lagrangian's minimiser at lam: robust policy iteration on c + lam d, certified values
        bl = box_pi(m, m.costs + lam * m.constraint_costs, lo, hi)
        g_lam = bl.lower(m) - lam * d0  # a lower bound on g(lam) (the deflation bound of the box solve)
        v_l = robust_evaluate(m, bl.policy, which="cost").value
        u_l = robust_evaluate(m, bl.policy, which="constraint").value
        row = {"lam": lam, "L_shared_pe": Ls, "bound_cap": Ls - lam * d0, "slack": vh + lam * uh - Ls,
               "g_lam_float": g_lam, "pi_lam_vhat": v_l, "pi_lam_uhat": u_l, "pi_lam_feasible": bool(u_l <= d0)}
        rows.append(row)
        print(f"lam {lam:7.4f}: L_shared(pe) - lam d0 {row['bound_cap']:.6f}, slack {row['slack']:.6f}, "
              f"g(lam) ~ {g_lam:.6f}; pi_lam vhat {v_l:.6f} uhat {u_l:.6f} ({'feasible' if u_l <= d0 else 'infeasible'})",
              flush=True)
    best_g = max(r["g_lam_float"] for r in rows)
    feas = [r for r in rows if r["pi_lam_feasible"]]
    res = {"instance": {"side": args.side, "radius": args.radius, "gamma": args.gamma, "support_only": True,
                        "d0": d0, "u_min": u_min, "u_cost_optimal": u_c, "v_unc_lower": v_unc},
           "epigraph": {"vhat": vh, "uhat": uh, "status": sol.status, "seconds": t_epi},
           "rows": rows, "best_g_over_grid": best_g,
           "machine": f"{platform.machine()} / {os.cpu_count()} cores", "load_before": load0,
           "load_after": os.getloadavg()}
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{args.out}.json").write_text(json.dumps(res, indent=1))
    md = ["# Where the gridworld's gap lies: the epigraph policy against any shared-adversary bound", "",
          f"`python validation/study_gridworld_gap.py --epigraph-time {args.epigraph_time:g}`; {res['machine']}, load "
          f"{load0[0]:.1f} before, {res['load_after'][0]:.1f} after. Instance: {args.side} x {args.side} gridworld, "
          f"gamma {args.gamma}, `L1Ball({args.radius}, support_only=True)`, d0 {d0:.6g} (midpoint of u_min "
          f"{u_min:.6g} and u(cost-optimal) {u_c:.6g}).", "",
          f"Epigraph policy: vhat **{vh:.8g}**, uhat {uh:.6g} ({'feasible' if uh <= d0 else 'INFEASIBLE'}), "
          f"status {sol.status}, {t_epi:.0f} s.", "",
          "| lam | g(lam) (float, deflation bound) | vhat - g(lam) | slack | lam (d0 - uhat) | "
          "L_shared(pi_e) - lam d0 - g(lam) | pi_lam: vhat | uhat | feasible |",
          "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['lam']:g} | {r['g_lam_float']:.6f} | {vh - r['g_lam_float']:.6f} | {r['slack']:.6f} | "
                  f"{r['lam'] * (d0 - uh):.6f} | {r['bound_cap'] - r['g_lam_float']:.6f} | "
                  f"{r['pi_lam_vhat']:.6f} | {r['pi_lam_uhat']:.6f} | {'yes' if r['pi_lam_feasible'] else 'no'} |")
    md += ["", f"Best g(lam) over the grid (float): {best_g:.6f} (the reference's exact root bound searches lam "
           "continuously)."]
    if feas:
        b = min(feas, key=lambda r: r["pi_lam_vhat"])
        md.append(f"Best feasible shared-Lagrangian minimiser: lam {b['lam']:g}, vhat {b['pi_lam_vhat']:.6f}.")
    (OUT / f"{args.out}.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
