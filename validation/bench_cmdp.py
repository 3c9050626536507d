"""solve_cmdp's two routes side by side: the Lagrangian dual by policy iteration (method="pi") and the LP.

For each instance, both routes run back to back, twice, in one process (the machine is shared: the ratio is
what to read), and the table gives each route's best time, the ratio LP / PI, both values, each result's own
gap (``policy_value - lower``, relative to ``max|c| / (1 - gamma)``) and ``ok()``.

Instances: random dense models (Dirichlet(0.1) rows, costs and constraint costs uniform on [0, 1], budget
halfway between the smallest constraint value and the cost-optimal policy's), sparse gridworlds
(rcmdp_lp.domains.gridworld with its midpoint budget), and the deterministic 4-state cycle of tests/test_cmdp_long_horizon.py at
horizons up to 2^30.

Usage: ``python validation/bench_cmdp.py [--quick]`` (results: validation/results/bench_cmdp.txt).
"""

from __future__ import annotations

import argparse
import platform
import sys
import time

import numpy as np

from rcmdp_lp import RCMDP, SolverError, evaluate, solve_cmdp, solve_mdp


def dense_model(S: int, A: int, gamma: float, seed: int = 0) -> RCMDP:
    rng = np.random.default_rng(seed)
    m = RCMDP(transitions=rng.dirichlet(np.full(S, 0.1), size=(S, A)), costs=rng.uniform(0, 1, (S, A)),
              constraint_costs=rng.uniform(0, 1, (S, A)), budget=0.0, gamma=gamma, initial=np.ones(S) / S)
    return with_mid_budget(m)


def with_mid_budget(m: RCMDP) -> RCMDP:
    lo = solve_mdp(m, which="constraint").value
    hi = evaluate(m, solve_mdp(m).policy, which="constraint").value
    return m.replace(budget=lo + 0.5 * (hi - lo))


def few_next_states_model(S: int, A: int, k: int, gamma: float, seed: int = 0) -> RCMDP:
    """Dense storage, ``k`` next states per row (Dirichlet(1) on a random support)."""
    rng = np.random.default_rng(seed)
    P = np.zeros((S, A, S))
    for s in range(S):
        for a in range(A):
            P[s, a, rng.choice(S, k, replace=False)] = rng.dirichlet(np.ones(k))
    m = RCMDP(transitions=P, costs=rng.uniform(0, 1, (S, A)), constraint_costs=rng.uniform(0, 1, (S, A)),
              budget=0.0, gamma=gamma, initial=np.ones(S) / S)
    return with_mid_budget(m)


def cycle_model(gamma: float, seed: int = 1, S: int = 4) -> RCMDP:
    rng = np.random.default_rng(seed)
    P = np.zeros((S, 2, S))
    for s in range(S):
        P[s, 0, (s + 1) % S] = 1.0
        P[s, 1, s] = 1.0
    c, d = rng.uniform(0, 1, (S, 2)), rng.uniform(0, 1, (S, 2))
    return RCMDP(transitions=P, costs=c, constraint_costs=d, budget=0.5 * (d.min() + d.max()) / (1 - gamma),
                 gamma=gamma, initial=np.ones(S) / S)


def gridworld_model(side: int) -> RCMDP:
    """The gridworld domain (sparse rows, its own midpoint budget); solve_cmdp uses the nominal rows."""
    from rcmdp_lp.domains import gridworld

    return gridworld(side, sparse=True).model


def run(m: RCMDP, method: str) -> tuple[float, str]:
    t = time.perf_counter()
    try:
        r = solve_cmdp(m, method=method)
    except SolverError as exc:
        return time.perf_counter() - t, f"SolverError ({str(exc)[:40]}...)"
    dt = time.perf_counter() - t
    scale = float(np.max(np.abs(m.costs))) / (1 - m.gamma)
    return dt, f"{r.value:.12g} gap {r.gap() / scale:+.1e} ok {r.ok()}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the small instances only")
    ap.add_argument("--only", default=None, help="only the instances whose name contains this text")
    args = ap.parse_args()
    cases = [("dense S=20 A=4 gamma 0.95", lambda: dense_model(20, 4, 0.95)),
             ("dense S=200 A=5 gamma 0.95", lambda: dense_model(200, 5, 0.95)),
             ("cycle S=4 gamma 1-1e-4", lambda: cycle_model(1 - 1e-4)),
             ("cycle S=4 gamma 1-1e-7", lambda: cycle_model(1 - 1e-7)),
             ("cycle S=4 gamma 1-2^-30", lambda: cycle_model(1 - 2.0**-30))]
    if not args.quick:
        cases += [("dense S=500 A=4, 5 next states, gamma 0.9", lambda: few_next_states_model(500, 4, 5, 0.9)),
                  ("dense S=500 A=4, 5 next states, gamma 0.99", lambda: few_next_states_model(500, 4, 5, 0.99)),
                  ("dense S=1000 A=4 gamma 0.99", lambda: dense_model(1000, 4, 0.99)),
                  ("gridworld 30x30 (sparse, S=900)", lambda: gridworld_model(30)),
                  ("gridworld 100x100 (sparse, S=10^4)", lambda: gridworld_model(100))]
    if args.only is not None:
        cases = [(n, b) for n, b in cases if args.only in n]
    print(f"# {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; {platform.processor() or platform.machine()}, "
          f"{platform.python_version()}; load {open('/proc/loadavg').read().split()[0]}")
    print("| instance | PI (s) | LP (s) | LP / PI | PI: value, gap, ok | LP: value, gap, ok |")
    print("|---|---|---|---|---|---|")
    for name, build in cases:
        m = build()
        solve_cmdp(m, method="pi")  # imports and compiled kernels
        times = {"pi": [], "lp": []}
        text = {}
        for _ in range(2):
            for meth in ("pi", "lp"):
                dt, text[meth] = run(m, meth)
                times[meth].append(dt)
        tp, tl = min(times["pi"]), min(times["lp"])
        print(f"| {name} | {tp:.3f} | {tl:.3f} | {tl / tp:.1f} | {text['pi']} | {text['lp']} |", flush=True)


if __name__ == "__main__":
    sys.exit(main())
