"""What the Hoeffding radius guarantees, measured: coverage of the L1 ball and false certificates about the truth.

Three parts (after helper-70's review; results in validation/results/study_radius_coverage.txt):

1. **Coverage.** For known true tables (Dirichlet rows, sparse rows with 3 next states, a row on one state),
   draw ``n`` samples per ``(s, a)`` and count how often some true row lies outside its ball of radius
   ``hoeffding_radius(n, S, A, delta)`` (the simultaneous failure rate; the claim is ``<= delta``), and the
   ratio of the empirical ``1 - delta`` quantile of ``max_sa ||p_hat - p||_1`` to the radius (how
   conservative the radius is).
2. **False certificates, the default set.** A Garnet model, a fixed stochastic policy, ``d0`` just below its
   true constraint value (the true answer is "violates"): how often ``certify(estimate(data), policy)``
   says "meets" (the claim: at most ``delta``), and how often the plug-in nominal model (no ball) does.
3. **False certificates, ``support_only=True``.** A true row with a rare costly next state (0.98 stay,
   0.02 to an absorbing state with constraint cost 1), ``d0`` half the true value: the set excludes the
   costly state whenever the data never saw it, with probability ``0.98^n``.

Usage: ``python validation/study_radius_coverage.py [--trials N]`` (default 4000 for part 1, a tenth for
parts 2 and 3).
"""

from __future__ import annotations

import argparse
import math
import time
import warnings

import numpy as np

from rcmdp_lp import RCMDP, SupportOnlyWarning, certify, domains, estimate, evaluate, hoeffding_radius


def se(p: float, n: int) -> float:
    return math.sqrt(max(p * (1 - p), 0.0) / n)


def coverage(T: int) -> None:
    rng = np.random.default_rng(12345)

    def sparse_table(S, A, k=3):
        P = np.zeros((S, A, S))
        for s in range(S):
            for a in range(A):
                P[s, a, rng.choice(S, k, replace=False)] = rng.dirichlet(np.ones(k))
        return P

    conc = rng.dirichlet(np.ones(8), size=(8, 2))
    conc[0, 0] = np.eye(8)[0]
    tables = {"Dirichlet(1) S=5 A=2": rng.dirichlet(np.ones(5), size=(5, 2)),
              "Dirichlet(1) S=20 A=4": rng.dirichlet(np.ones(20), size=(20, 4)),
              "Dirichlet(0.1) S=10 A=3": rng.dirichlet(np.full(10, 0.1), size=(10, 3)),
              "3 next states S=20 A=2": sparse_table(20, 2),
              "one row on one state S=8 A=2": conc}
    print(f"## 1. Coverage ({T} trials per cell)\n")
    print("| table | n | delta | radius | P(some row outside) | SE | quantile / radius |")
    print("|---|---|---|---|---|---|---|")
    for name, P in tables.items():
        S, A = P.shape[:2]
        rows = P.reshape(S * A, S)
        for n in (5, 100, 1000):
            dist = np.abs(rng.multinomial(n, rows, size=(T, S * A)) / n - rows[None]).sum(-1)
            for delta in (0.1, 0.9):
                psi = float(hoeffding_radius(n, S, A, delta))
                fail = float((dist > psi).any(1).mean())
                q = float(np.quantile(dist.max(1), 1 - delta)) / psi
                print(f"| {name} | {n} | {delta} | {psi:.4f} | {fail:.4f} | {se(fail, T):.4f} | {q:.2f} |", flush=True)


def false_certificates(T: int) -> None:
    d = domains.garnet(10, 3, 10, rng=7, gamma=0.9)
    true = d.model
    pi = np.random.default_rng(3).dirichlet(np.ones(true.A), size=true.S)
    u_true = evaluate(true, pi, which="constraint").value
    d0 = u_true - 1e-6 * max(1.0, abs(u_true))
    print(f"\n## 2. False certificates, the default set (Garnet S=10 A=3, u_true = {u_true:.6f}, d0 just below; "
          f"{T} datasets per n)\n")
    print("| n | delta | false 'meets' | smallest certified lower - u_true | plug-in nominal says 'meets' |")
    print("|---|---|---|---|---|")
    for n in (100, 1000):
        rng = np.random.default_rng(1000 + n)
        meets, margin, plug = {0.1: 0, 0.9: 0}, {0.1: math.inf, 0.9: math.inf}, 0
        for _ in range(T):
            counts = d.sample_counts(n, rng)
            for delta in (0.1, 0.9):
                m = estimate(counts, costs=true.costs, constraint_costs=true.constraint_costs, budget=d0,
                             gamma=true.gamma, initial=true.initial, delta=delta)
                c = certify(m, pi, which="constraint")
                meets[delta] += c.verdict == "meets"
                margin[delta] = min(margin[delta], float(c.lower) - u_true)
            plug += evaluate(m, pi, which="constraint").value <= d0
        for delta in (0.1, 0.9):
            print(f"| {n} | {delta} | {meets[delta]}/{T} | {margin[delta]:+.4f} | {plug}/{T} |", flush=True)


def support_only(T: int) -> None:
    P = np.zeros((3, 1, 3))
    P[0, 0] = [0.98, 0.0, 0.02]
    P[1, 0, 1] = P[2, 0, 2] = 1.0
    c, dc, p0, pi = np.zeros((3, 1)), np.array([[0.0], [0.0], [1.0]]), [1.0, 0.0, 0.0], np.ones((3, 1))
    u_true = evaluate(RCMDP(transitions=P, costs=c, constraint_costs=dc, budget=1.0, gamma=0.9, initial=p0),
                      pi, which="constraint").value
    d0 = u_true / 2
    print(f"\n## 3. False certificates with support_only=True (u_true = {u_true:.6f}, d0 = {d0:.6f}; "
          f"{T} datasets per cell)\n")
    print("| n | support_only | delta | false 'meets' | SE | P(costly state unseen) = 0.98^n |")
    print("|---|---|---|---|---|---|")
    rng = np.random.default_rng(5)
    for n in (20, 100, 200):
        for so in (False, True):
            meets = 0
            for _ in range(T):
                cnt = np.stack([rng.multinomial(n, P[s, 0]) for s in range(3)])[:, None, :]
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", SupportOnlyWarning)
                    m = estimate(cnt, costs=c, constraint_costs=dc, budget=d0, gamma=0.9, initial=p0, delta=0.1,
                                 support_only=so)
                meets += certify(m, pi, which="constraint").verdict == "meets"
            p = meets / T
            print(f"| {n} | {so} | 0.1 | {meets}/{T} = {p:.4f} | {se(p, T):.4f} | {0.98 ** n:.4f} |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=4000, help="Monte Carlo trials of part 1 (a tenth for 2 and 3)")
    args = ap.parse_args()
    t0 = time.time()
    print(f"# {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}\n")
    coverage(args.trials)
    false_certificates(max(args.trials // 10, 10))
    support_only(max(args.trials // 10, 10))
    print(f"\n({time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
