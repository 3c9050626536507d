"""Certificates, the exact tie-break and the exact-gradient step on sparse models (issue 13; docs/certificates.md).

Random sparse model: ``A = 4`` actions, 5 next states per row (uniformly
drawn, Dirichlet(1) weights), costs and constraint costs uniform on [0, 1),
gamma 0.95, an L1 ball of the Hoeffding size for n = 1000 samples per pair on
a 5-state support, ``psi = sqrt(2/n log(S A 2^5 / delta))``, delta = 0.05
(0.18 at S = 10^4, 0.20 at S = 10^5), a randomised policy, budget ``d0`` at
the midpoint of the certified bracket plus 1 (the float bracket decides).

Usage::

    python validation/bench_sparse_cert.py certify 10000 100000
    python validation/bench_sparse_cert.py exact 200 500 1000
    python validation/bench_sparse_cert.py pg 10000
    python validation/bench_sparse_cert.py cmdp 10000
    python validation/bench_sparse_cert.py compare --old-root /tmp/old --repeats 2 10000 100000

Prints one line per measurement (and ``uptime``); results go to
validation/results/sparse_cert/. ``compare`` runs ``certify`` on this tree and on an older one
(``--old-root``, e.g. ``git archive <commit> | tar -x -C /tmp/old``) alternating, each in a fresh
process, and prints the ratios.
"""

from __future__ import annotations

import math
import os
import resource
import subprocess
import sys
import time

import numpy as np
from scipy import sparse

from rcmdp_lp import RCMDP, L1Ball, certify, verify_report


def random_sparse_model(S: int, A: int = 4, k: int = 5, *, seed: int = 0, gamma: float = 0.95,
                        support_only: bool = False, budget: float = 1e6) -> RCMDP:
    rng = np.random.default_rng(seed)
    R = S * A
    cols = rng.integers(0, S, size=(R, k))
    w = rng.dirichlet(np.ones(k), size=R)
    rows = np.repeat(np.arange(R), k)
    P = sparse.csr_array((w.reshape(-1), (rows, cols.reshape(-1))), shape=(R, S))
    P.sum_duplicates()
    n, delta = 1000, 0.05
    psi = math.sqrt(2.0 / n * (math.log(S) + math.log(A) + k * math.log(2.0) - math.log(delta)))
    return RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random((S, A)), budget=budget,
                 gamma=gamma, initial=np.full(S, 1.0 / S), ambiguity=L1Ball(psi, support_only=support_only))


def local_sparse_model(S: int, A: int = 4, *, seed: int = 0, gamma: float = 0.95, budget: float = 1e6) -> RCMDP:
    """Like :func:`random_sparse_model` but local: row ``(s, a)`` moves to ``s - 2 .. s + 2`` (mod S), as a gridworld does."""
    rng = np.random.default_rng(seed)
    R, k = S * A, 5
    cols = (np.repeat(np.arange(S), A)[:, None] + np.arange(-2, 3)[None, :]) % S
    w = rng.dirichlet(np.ones(k), size=R)
    P = sparse.csr_array((w.reshape(-1), (np.repeat(np.arange(R), k), cols.reshape(-1))), shape=(R, S))
    P.sum_duplicates()
    n, delta = 1000, 0.05
    psi = math.sqrt(2.0 / n * (math.log(S) + math.log(A) + k * math.log(2.0) - math.log(delta)))
    return RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random((S, A)), budget=budget,
                 gamma=gamma, initial=np.full(S, 1.0 / S), ambiguity=L1Ball(psi))


def random_policy(S: int, A: int, seed: int = 1) -> np.ndarray:
    pi = np.random.default_rng(seed).random((S, A)) + 0.1
    return pi / pi.sum(axis=1, keepdims=True)


def load() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bench_certify(S: int) -> None:
    m = random_sparse_model(S)
    pi = random_policy(S, m.A)
    t = time.perf_counter()
    c = certify(m, pi)
    tc = time.perf_counter() - t
    t = time.perf_counter()
    text = c.to_json()
    tj = time.perf_counter() - t
    t = time.perf_counter()
    r = verify_report(m, text)
    tv = time.perf_counter() - t
    print(f"certify S={S} A={m.A} nnz={m.nnz} psi={float(m.ambiguity.radius):.4f}: certify {tc:.1f} s "
          f"({c.method}, {c.verdict}, bracket width {float(c.upper - c.lower):.3g}, kernel nnz {c.kernel_csr.nnz}), "
          f"JSON {len(text) / 2**20:.0f} MiB (to_json {tj:.1f} s), verify {tv:.1f} s (valid {r.ok}), "
          f"peak RSS {peak_mb():.0f} MB, lower {c.lower}, upper {c.upper} | {load()}", flush=True)


def bench_compare(sizes: list[int], old_root: str, repeats: int = 1) -> None:
    """``certify`` on this tree and on ``old_root`` (e.g. a ``git archive`` of the previous commit), alternating.

    Each measurement is a fresh process (``PYTHONPATH`` = the tree measured) running this script's
    ``certify`` part; the order alternates (new, old, old, new, ...) so that a change of load hits both.
    Prints each line and the ratios old / new of certify, to_json and verify, and whether the two trees
    certified the same bracket (exact rationals).
    """
    import re

    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    pat = re.compile(r"certify ([0-9.]+) s .*to_json ([0-9.]+) s\), verify ([0-9.]+) s .*lower (\S+), upper (\S+) \|")
    for S in sizes:
        got: dict[str, list] = {"new": [], "old": []}
        order = [("new", here), ("old", old_root)]
        for i in range(repeats):
            for name, root in (order if i % 2 == 0 else order[::-1]):
                env = dict(os.environ, PYTHONPATH=root, PYTHONHASHSEED="0")
                out = subprocess.run([sys.executable, os.path.abspath(__file__), "certify", str(S)], env=env,
                                     capture_output=True, text=True).stdout.strip().splitlines()
                line = out[-1] if out else "(no output)"
                print(f"  [{name}: {root}] {line}", flush=True)
                mt = pat.search(line)
                if mt is None:
                    old_pat = re.search(r"certify ([0-9.]+) s .*verify ([0-9.]+) s", line)  # a tree without to_json timing
                    if old_pat:
                        got[name].append((float(old_pat[1]), float("nan"), float(old_pat[2]), None, None))
                    continue
                got[name].append((float(mt[1]), float(mt[2]), float(mt[3]), mt[4], mt[5]))
        if got["new"] and got["old"]:
            n, o = np.array([g[:3] for g in got["new"]]), np.array([g[:3] for g in got["old"]])
            same = {(g[3], g[4]) for g in got["new"] + got["old"]}
            print(f"compare S={S}: old/new certify {o[:, 0].mean() / n[:, 0].mean():.2f}x "
                  f"({o[:, 0].mean():.1f} s / {n[:, 0].mean():.1f} s), to_json {o[:, 1].mean() / n[:, 1].mean():.2f}x "
                  f"({o[:, 1].mean():.1f} s / {n[:, 1].mean():.1f} s), verify {o[:, 2].mean() / n[:, 2].mean():.2f}x "
                  f"({o[:, 2].mean():.1f} s / {n[:, 2].mean():.1f} s); same bracket in both trees: "
                  f"{len(same) == 1} | {load()}", flush=True)


def bench_exact(S: int) -> None:
    m = random_sparse_model(S, budget=0.0)
    pi = random_policy(S, m.A)
    c0 = certify(m, pi, which="cost")
    thr = (c0.lower + c0.upper) / 2  # inside the float bracket: forces the exact tie-break
    t = time.perf_counter()
    c = certify(m, pi, which="cost", threshold=thr)
    tc = time.perf_counter() - t
    t = time.perf_counter()
    r = verify_report(m, c)
    tv = time.perf_counter() - t
    print(f"exact S={S} A={m.A}: certify {tc:.1f} s ({c.method}, {c.iterations} exact steps, {c.verdict}), "
          f"verify {tv:.1f} s (valid {r.ok}), peak RSS {peak_mb():.0f} MB | {load()}", flush=True)


def bench_pg(S: int) -> None:
    from rcmdp_pg import train

    kinds = [x for x in sys.argv[2:] if not x.isdigit()] or ["random", "local"]
    for name, make in (("random", random_sparse_model), ("local", local_sparse_model)):
        if name not in kinds:
            continue
        m = make(S, budget=9.0)
        for variant in ("nonrobust-constrained", "robust-constrained"):
            n = 3
            r = train(m, variant=variant, gradient="exact", algorithm="lagrangian", iterations=n, rng=0)
            per = np.diff(np.concatenate([[0.0], r.history["time"]]))
            print(f"pg S={S} {name} {variant}: exact-gradient iteration {per[0]:.2f} s (first), "
                  f"{float(np.median(per[1:])):.2f} s (median of the next {n - 1}), peak RSS {peak_mb():.0f} MB | "
                  f"{load()}", flush=True)


def bench_cmdp(S: int) -> None:
    from rcmdp_lp import solve_cmdp

    for name, make in (("local", local_sparse_model), ("random", random_sparse_model)):
        if name == "random" and S > 1000:
            print(f"cmdp S={S} random: skipped (HiGHS took 8-40 s at S = 1000 and 169 s at S = 3000 on random "
                  f"graphs: the factorisations fill in)", flush=True)
            continue
        m = make(S, budget=9.0)
        t = time.perf_counter()
        r = solve_cmdp(m)
        print(f"cmdp S={S} {name}: solve_cmdp {time.perf_counter() - t:.1f} s ({r.method}, {r.status}, ok {r.ok()}, "
              f"flow residual {r.flow_residual:.2g}), peak RSS {peak_mb():.0f} MB | {load()}", flush=True)


def main(argv: list[str]) -> None:
    what, sizes = argv[0], [int(x) for x in argv[1:] if x.isdigit()]
    if what == "compare":  # compare --old-root PATH [--repeats N] S...
        root = argv[argv.index("--old-root") + 1]
        reps = int(argv[argv.index("--repeats") + 1]) if "--repeats" in argv else 1
        sizes = [int(x) for i, x in enumerate(argv[1:], 1) if x.isdigit() and argv[i - 1] != "--repeats"]
        bench_compare(sizes, root, reps)
        return
    for S in sizes:
        {"certify": bench_certify, "exact": bench_exact, "pg": bench_pg, "cmdp": bench_cmdp}[what](S)


if __name__ == "__main__":
    os.environ.setdefault("PYTHONHASHSEED", "0")
    main(sys.argv[1:])
