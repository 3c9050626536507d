"""Benchmarks of rcmdp_pg (issue 5, item 9), measured side by side in one run.

(a) Monte Carlo throughput (environment steps per second) of the batched
    estimator of ``rcmdp_pg.train(gradient="monte-carlo")`` against the
    per-step loop of ``validation/pg_baseline.py`` (same estimator, same
    instance, same policy and kernels). Goal: >= 20x. Also the end-to-end
    ``train()`` rate, which includes the worst-case kernel updates.
(b) Exact gradient on inventory at S = 10 (docs/domains.md: the true model
    sampled with n = 100 per (s, a), Hoeffding L1 ball with delta = 0.9,
    gamma = 0.99). The domain's default budget is not feasible for the
    robust model, so the budget is the midpoint between the smallest
    robust constraint value and that of the robust cost-optimal policy.
    Time to a policy that is certified feasible (``rcmdp_lp.certify``) and
    within 1 percent of the reference: ``relative_gap(vhat, reference.upper) <= 1%``
    (at least as good, up to 1 percent, as the reference's certified feasible
    policy); the gap to ``reference.lower`` is printed too, since the
    reference bracket may not be closed within its time limit. Goal: < 30 s.

Run: ``python validation/bench_pg.py [--quick]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from pg_baseline import baseline_estimate  # noqa: E402

from rcmdp_lp import RCMDP, L1Ball, robust_evaluate  # noqa: E402
from rcmdp_pg import PGConfig, check_saddle, relative_gap, train  # noqa: E402
from rcmdp_pg._policy import _softmax  # noqa: E402
from rcmdp_pg._train import _mc_estimate, _mc_kernels  # noqa: E402


def bench_throughput(quick: bool) -> None:
    rng = np.random.default_rng(0)
    S, A, gamma = 10, 10, 0.99
    P = rng.dirichlet(np.ones(S), (S, A))
    m = RCMDP(transitions=P, costs=rng.uniform(0, 1, (S, A)), constraint_costs=rng.uniform(0, 1, (S, A)),
              budget=50.0, gamma=gamma, initial=np.ones(S) / S, ambiguity=L1Ball(0.3))
    theta = rng.normal(size=(S, A))
    pi = _softmax(theta)
    kernels = _mc_kernels(m, pi, "robust-constrained", "separate", {})
    T = PGConfig().resolved_horizon(gamma)
    disc = gamma ** np.arange(T)
    B = 64
    reps = 3 if quick else 10
    best = np.inf
    gen = np.random.default_rng(1)
    for _ in range(reps):
        t0 = time.perf_counter()
        fast = _mc_estimate(m, pi, kernels, B, T, gen, disc)
        best = min(best, time.perf_counter() - t0)
    steps = B * T * len(kernels)
    fast_rate = steps / best
    Bb = 2 if quick else 4
    gen = np.random.default_rng(2)
    best_b = np.inf
    for _ in range(2):
        t0 = time.perf_counter()
        slow = baseline_estimate(m, pi, kernels, Bb, T, gen)
        best_b = min(best_b, time.perf_counter() - t0)
    slow_rate = Bb * T * len(kernels) / best_b
    print(f"(a) Monte Carlo, S={S}, A={A}, gamma={gamma}, T={T}, separate adversary (2 kernels)")
    print(f"    batched  (B={B} episodes per kernel): {fast_rate:12,.0f} steps/s  ({best * 1e3:.1f} ms per iteration)")
    print(f"    per-step loop baseline (B={Bb}):       {slow_rate:12,.0f} steps/s")
    print(f"    ratio: {fast_rate / slow_rate:.1f}x  (goal >= 20x)")
    # both estimate the same J_c: a loose consistency check (different sample sizes)
    print(f"    J_c estimates: batched {fast[2]:.4f}, baseline {slow[2]:.4f}, exact "
          f"{robust_evaluate(m, pi).value:.4f}")
    it = 10 if quick else 30
    t0 = time.perf_counter()
    r = train(m, variant="robust-constrained", gradient="monte-carlo", iterations=it, rng=0)
    dt = time.perf_counter() - t0
    print(f"    end-to-end train(): {it * steps / dt:12,.0f} steps/s over {it} iterations "
          f"(includes the kernel update every iteration), status {r.status}")


def inventory_model() -> RCMDP:
    from rcmdp_lp import domains
    from rcmdp_lp._reference import solve_robust_mdp

    m = domains.inventory(10).sample(100, rng=0)
    u_min = solve_robust_mdp(m, which="constraint", certified=False).value
    pc = solve_robust_mdp(m, which="cost", certified=False).policy
    u_c = robust_evaluate(m, pc, which="constraint").value
    return m.replace(budget=0.5 * (u_min + u_c))


def bench_inventory(quick: bool) -> None:
    from rcmdp_lp._bnb import reference_optimum

    m = inventory_model()
    t0 = time.perf_counter()
    ref = reference_optimum(m, time_limit=20 if quick else 60)
    t_ref = time.perf_counter() - t0
    print(f"(b) inventory S=10 (A=10, gamma=0.99, budget d0={m.budget:.4f})")
    print(f"    reference_optimum: [{ref.lower:.6f}, {ref.upper:.6f}] status {ref.status} in {t_ref:.1f} s")
    margin = 1e-3 * abs(m.budget)
    total = 0.0
    found = False
    for n in (500, 1000, 2000, 5000):
        t0 = time.perf_counter()
        r = train(m, variant="robust-constrained", iterations=n, config=PGConfig(budget_margin=margin))
        rep = check_saddle(m, r, reference=ref)
        dt = time.perf_counter() - t0
        total += dt
        within = rep.feasible and relative_gap(rep.vhat_bracket[1], ref.upper) <= 0.01
        print(f"    {n:5d} iterations: {dt:6.2f} s (train {r.seconds:.2f} s + certificates), "
              f"certified feasible {rep.feasible}, vhat <= {rep.vhat_bracket[1]:.6f}, "
              f"gap to upper {100 * rep.gap_upper:+.3f}%, to lower {100 * rep.gap:+.3f}%, lam {r.lam:.4g}")
        if within and not found:
            print(f"    -> time to a certified policy within 1% of the reference: {dt:.2f} s for this run "
                  f"({total:.2f} s including the shorter runs tried before)  (goal < 30 s)")
            found = True
    if not found:
        print("    NOT reached: no run was certified feasible and within 1% of the reference")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    print(f"python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}, "
          f"{os.cpu_count()} CPUs (load average {os.getloadavg()[0]:.1f})")
    bench_throughput(args.quick)
    bench_inventory(args.quick)


if __name__ == "__main__":
    main()
