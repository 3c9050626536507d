"""Benchmark: exact certificates (issue 3 item 8; docs/certificates.md).

Times ``certify`` and ``verify`` side by side on random dense Dirichlet
instances with a Hoeffding-like L1 radius and a random policy, at
S=50, A=5 and S=200, A=10 (goal: verify < 10 s at S=200, A=10). For each
size it times three certificates:

- ``float``: the budget is far from the value, so the float bracket decides
  (the usual case);
- ``exact``: the budget is set inside the float bracket, which forces exact
  rational adversary policy iteration (python-flint solve when available);
- the JSON size of each certificate.

It also times the exact linear solve alone with python-flint against the
pure-Fraction fallback, to show whether flint is needed.

Run: ``python validation/bench_certify.py [--quick]``.
"""

from __future__ import annotations

import argparse
import time
from fractions import Fraction

import numpy as np

from rcmdp_lp import RCMDP, L1Ball, hoeffding_radius
from rcmdp_lp._certify import certify
from rcmdp_lp._exact import HAVE_FLINT, solve
from rcmdp_lp._verify import verify_report


def instance(S: int, A: int, seed: int = 0, n: int = 100) -> tuple[RCMDP, np.ndarray]:
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.ones(S), size=(S, A))
    psi = hoeffding_radius(n, S, A, 0.9) * 0.05  # a fraction of the Hoeffding radius (else it covers the simplex)
    m = RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random((S, A)), budget=1e6,
              gamma=0.95, initial=np.full(S, 1.0 / S), ambiguity=L1Ball(psi))
    pi = rng.dirichlet(np.ones(A), size=S)
    return m, pi


def timed(f, *a, **k):
    t = time.perf_counter()
    out = f(*a, **k)
    return out, time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="S=50 only")
    args = ap.parse_args()
    sizes = [(50, 5)] if args.quick else [(50, 5), (200, 10)]
    print(f"python-flint available: {HAVE_FLINT}")
    print(f"{'S':>4} {'A':>3} {'case':>6} {'verdict':>9} {'method':>18} {'certify s':>10} {'verify s':>9} {'ok':>3} "
          f"{'json MB':>8} {'bracket width':>14}")
    for S, A in sizes:
        m, pi = instance(S, A)
        c, tc = timed(certify, m, pi)
        rep, tv = timed(verify_report, m, c)
        js = len(c.to_json()) / 1e6
        print(f"{S:>4} {A:>3} {'float':>6} {c.verdict:>9} {c.method:>18} {tc:>10.2f} {tv:>9.2f} {str(rep.ok)[0]:>3} "
              f"{js:>8.1f} {float(c.upper - c.lower):>14.2e}")
        mid = float((c.lower + c.upper) / 2)
        m2 = m.replace(budget=mid)
        c2, tc2 = timed(certify, m2, pi)
        rep2, tv2 = timed(verify_report, m2, c2)
        js2 = len(c2.to_json()) / 1e6
        print(f"{S:>4} {A:>3} {'exact':>6} {c2.verdict:>9} {c2.method:>18} {tc2:>10.2f} {tv2:>9.2f} {str(rep2.ok)[0]:>3} "
              f"{js2:>8.1f} {float(c2.upper - c2.lower):>14.2e}")
    # exact solve alone: flint vs Fractions
    print("\nexact linear solve of (I - gamma P) v = c, integer system cleared of denominators")
    print(f"{'S':>4} {'flint s':>8} {'fraction s':>11} {'ratio':>7}")
    for S in (25, 50) if args.quick else (25, 50, 100, 200):
        rng = np.random.default_rng(S)
        P = rng.dirichlet(np.ones(S), size=S)
        M = np.eye(S) - 0.95 * P
        D = 1 << 60
        Mi = np.array([[int(Fraction(x) * D) for x in row] for row in M], dtype=object)
        b = np.array([int(Fraction(x) * D) for x in rng.random(S)], dtype=object)
        tf = timed(solve, Mi, b, backend="flint")[1] if HAVE_FLINT else float("nan")
        if S <= 50:
            tq = timed(solve, Mi, b, backend="fraction")[1]
            print(f"{S:>4} {tf:>8.3f} {tq:>11.3f} {tq / tf:>7.0f}")
        else:
            print(f"{S:>4} {tf:>8.3f} {'(skipped)':>11} {'':>7}")


if __name__ == "__main__":
    main()
