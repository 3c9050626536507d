"""Re-measure the figures quoted in README.md and docs/*.md that had no producer of their own.

Each figure is one function below, named after the doc and the quantity; its docstring says which
sentence it backs and the instance (function, sizes, seeds, parameters). Timings are the minimum and the
median of ``--repeat`` runs in this process after one warm-up call (the compiled kernels loaded), unless
the doc speaks of a first call: those run in fresh subprocesses with an EMPTY numba cache
(``NUMBA_CACHE_DIR`` pointed at a new temporary folder), so they include the compilation of the kernels
that call needs, and then again with the cache that run left (a second process).

Measured here:

- docs/evaluation.md, dense solves: Porteus-extrapolated value iteration against the LU at ``S = 200``;
  the LU (``numpy.linalg.solve``, what ``policy_values`` falls back to) against the dense GMRES(20) across
  ``S`` (the crossover behind ``DENSE_KRYLOV_MIN_STATES = 300``);
- docs/evaluation.md, adversary policy iteration: the number of improvements on random policies of the
  four study domains (estimated models, ``n = 100``, delta 0.9), the time of ``robust_evaluate`` at
  ``S = 1000, A = 10`` (the instance of ``bench_robust_evaluate_overhead.py``), and README.md's first call
  of it in a fresh process (cold numba cache) and in a second process;
- README.md: ``rcmdp certify --example`` (``python -m rcmdp_lp certify --example``) wall time, cold and warm;
- README.md, Gymnasium block: the worst case without ``support_only`` (the README's block, run as printed
  but with ``support_only=False``);
- docs/gymnasium.md: FrozenLake 4x4 at gamma 0.99, the optimal policy's model cost against Monte Carlo
  runs of ``gym.make("FrozenLake-v1")`` (4,000 episodes; its 100-step time limit truncates some);
- docs/domains.md: the midpoint-rule builds ``river_swim(2048)`` and ``garnet(2048, 4, 10)`` (``--large``
  adds the builds at the ``2^25`` dense-entry limit, about 1 GB each, in subprocesses with their peak RSS;
  not run by default), and ``gridworld(316)`` with the rule;
- docs/sparse.md: ``splu_fill_bound`` (time and value) and SuperLU's COLAMD fill on gridworlds and on a
  random transition graph; the occupancy LU of a worst-case kernel at ``S = 10^4`` (banded model); the
  right-preconditioned sparse GMRES against the same refinement rounds without the preconditioner
  (``_gmres_cycle`` on ``P`` instead of ``P^2``) at ``S = 10^4``; the serial and the parallel L1 kernel on
  CSR rows at ``S = 5000, A = 5``, 10 entries per row;
- docs/certificates.md: the longest integer (decimal digits) in a float-route certificate of a sparse
  model at ``S = 2000``, with the data as drawn and scaled towards the ends of the float range.

Run from the repository root (about 2 minutes on the 2-core machine; ``--quick`` skips the cold-cache
subprocesses and the Gymnasium runs, about 1.5 minutes; ``--large`` is off by default)::

    nice -n 15 python validation/docs_figures.py [--quick] [--repeat 5] [--large]

The report is printed and written to ``validation/results/docs_figures.txt`` (``--out`` to change), with
``uptime`` before and after, the date, the CPU and the commit.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import io
import json
import math
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from scipy import linalg, sparse
from scipy.sparse import linalg as splinalg

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import rcmdp_lp as r  # noqa: E402
from rcmdp_lp import _adversary as adv  # noqa: E402
from rcmdp_lp import domains  # noqa: E402
from rcmdp_lp._porteus import porteus_solve  # noqa: E402

OUT: list[str] = []


def say(line: str = "") -> None:
    print(line, flush=True)
    OUT.append(line)


def timed(fn, repeat: int, warm: int = 1) -> tuple[float, float, object]:
    """``(min, median, last result)`` of ``repeat`` timed calls of ``fn`` after ``warm`` untimed ones."""
    out = None
    for _ in range(warm):
        out = fn()
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return min(ts), statistics.median(ts), out


def ms(t: float) -> str:
    return f"{1e3 * t:.3f} ms"


def uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def commit() -> str:
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                              text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=ROOT, capture_output=True,
                               text=True).stdout.strip()
        return head + (" (with uncommitted changes)" if dirty else "")
    except OSError:
        return "unknown"


def dirichlet_rows(S: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).dirichlet(np.ones(S), size=S)


# ---------------------------------------------------------------------------------------------------------
# docs/evaluation.md: dense solves
# ---------------------------------------------------------------------------------------------------------
def evaluation_porteus_vs_lu(repeat: int) -> None:
    """docs/evaluation.md, dense solve 1: "Dirichlet(1) rows, S = 200, gamma 0.95: 0.11 ms against 0.30 ms
    for scipy.linalg.lu_factor and lu_solve, best of 50". ``porteus_solve(P, b, 0.95, None, 60)`` (the
    call of ``policy_values``) against ``lu_solve(lu_factor(I - gamma P), b)``; ``b`` uniform on [0, 1)."""
    S, g = 200, 0.95
    P = dirichlet_rows(S)
    b = np.random.default_rng(1).random(S)
    M = np.eye(S) - g * P
    n = max(repeat, 50)
    tp, mp, v = timed(lambda: porteus_solve(P, b, g, None, adv.DENSE_PORTEUS_SWEEPS), n)
    tl, ml, x = timed(lambda: linalg.lu_solve(linalg.lu_factor(M), b), n)
    assert v is not None, "Porteus gave up on Dirichlet(1) rows"
    say(f"S = {S}, gamma {g}, Dirichlet(1) rows, {n} runs each:")
    say(f"  porteus_solve            min {ms(tp)}  median {ms(mp)}")
    say(f"  lu_factor + lu_solve     min {ms(tl)}  median {ms(ml)}")
    say(f"  ratio (min)              LU / Porteus = {tl / tp:.2f}; max |difference| {np.max(np.abs(v - x)):.1e}")


def evaluation_lu_vs_dense_gmres(repeat: int, sizes=(200, 250, 300, 350, 400, 500, 600)) -> None:
    """docs/evaluation.md, dense solve 2: "below it [300 states] the LU is faster than GMRES's
    Python-level steps, measured crossover 300-400 states". ``numpy.linalg.solve(I - gamma P, b)`` (the
    LU that ``policy_values`` falls back to) against ``dense_krylov(I - gamma P, b, None, max(24, S // 16))``
    on Dirichlet(1) rows, gamma 0.95, from a cold start."""
    g = 0.95
    n = max(repeat, 20)
    say(f"gamma {g}, Dirichlet(1) rows, cold start, {n} runs each (min / median):")
    say(f"  {'S':>5} {'LU (numpy.linalg.solve)':>26} {'dense GMRES(20)':>26}  faster (min)")
    for S in sizes:
        P = dirichlet_rows(S, seed=S)
        b = np.random.default_rng(S + 1).random(S)
        M = np.eye(S) - g * P
        tl, ml, _ = timed(lambda: np.linalg.solve(M, b), n)
        tk, mk, x = timed(lambda: adv.dense_krylov(M, b, None, max(24, S // 16)), n)
        assert x is not None
        say(f"  {S:>5} {ms(tl):>12} / {ms(ml):>11} {ms(tk):>12} / {ms(mk):>11}  {'LU' if tl < tk else 'GMRES'}")


# ---------------------------------------------------------------------------------------------------------
# docs/evaluation.md and README.md: adversary policy iteration
# ---------------------------------------------------------------------------------------------------------
def evaluation_improvements_on_study_domains(n_policies: int = 10) -> None:
    """docs/evaluation.md: "In practice it stops after 1-3 improvements (measured on random policies of the
    four study domains)". The study's builders (``rcmdp_pg.study._common.DOMAIN_DEFAULTS``), the estimated
    model ``Domain.sample(100, rng=seed)`` (delta 0.9, the study's L1 ball), ``n_policies`` Dirichlet(1)
    policies per domain and seed 0-1, ``robust_evaluate(method="pi")`` for the cost and the constraint;
    ``RobustEvaluation.iterations`` counts the improvements."""
    from rcmdp_pg.study._common import DOMAIN_DEFAULTS, PAPER_DOMAINS

    allc: list[int] = []
    for name in PAPER_DOMAINS:
        d = domains.make(name, **DOMAIN_DEFAULTS[name])
        counts: list[int] = []
        for seed in (0, 1):
            m = d.sample(100, rng=seed)
            rng = np.random.default_rng(100 + seed)
            for _ in range(n_policies):
                pi = rng.dirichlet(np.ones(m.A), size=m.S)
                for which in ("cost", "constraint"):
                    counts.append(int(r.robust_evaluate(m, pi, which=which, method="pi").iterations))
        allc += counts
        hist = {k: counts.count(k) for k in sorted(set(counts))}
        say(f"  {name:20s} S = {d.model.S:3d}, A = {d.model.A}: improvements min {min(counts)}, max {max(counts)}, "
            f"counts {hist} ({len(counts)} evaluations)")
    say(f"  all: {min(allc)}-{max(allc)} improvements, median {statistics.median(allc)}")


def _dense_1000():
    """bench_robust_evaluate_overhead.py's instance (bench_core.py's (c)): dense S = 1000, A = 10."""
    from validation.bench_robust_evaluate_overhead import dense_instance

    return dense_instance(np.random.default_rng(0))


def evaluation_robust_evaluate_dense_1000(repeat: int) -> None:
    """docs/evaluation.md: "Timing at S = 1000, A = 10 (dense, gamma 0.95, a random policy): 0.2-0.8 s ...
    once the compiled kernels are cached"; README.md: "later calls 0.3-0.5 s". In this process, after one
    warm-up call; the instance of ``validation/bench_robust_evaluate_overhead.py``."""
    m, pi = _dense_1000()
    t, med, e = timed(lambda: r.robust_evaluate(m, pi), repeat)
    say(f"  robust_evaluate(method='pi'), {repeat} runs: min {t:.3f} s, median {med:.3f} s "
        f"({e.iterations} improvements, residual {e.residual:.1e})")


CHILD_FIRST = r"""
import sys, time, json
t0 = time.perf_counter()
sys.path.insert(0, {root!r})
import numpy as np
import rcmdp_lp as r
from validation.docs_figures import _dense_1000
t1 = time.perf_counter()
m, pi = _dense_1000()
ts = []
for _ in range(4):
    t = time.perf_counter(); e = r.robust_evaluate(m, pi); ts.append(time.perf_counter() - t)
print(json.dumps(dict(imports=t1 - t0, calls=ts, iterations=e.iterations)))
"""


def _run_child(code: str, cache: str) -> tuple[float, str]:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONPATH=str(ROOT))
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise RuntimeError(p.stderr[-2000:])
    return wall, p.stdout


def readme_first_robust_evaluate() -> None:
    """README.md: "the first robust_evaluate of a random policy at S = 1000, A = 10 (dense, L1) took 13 s and
    later calls 0.3-0.5 s"; docs/evaluation.md: "The first call in a fresh installation also compiles the
    kernels (13 s in that review; ... a second process took 0.47 s)". Two fresh processes sharing one new,
    empty ``NUMBA_CACHE_DIR``: the first compiles (and caches) what ``robust_evaluate`` needs, the second
    loads it. Each makes four calls; imports are timed separately. (Python's own ``.pyc`` files are those
    already present, so this is a fresh numba cache, not a fresh installation.)"""
    with tempfile.TemporaryDirectory(prefix="rcmdp-docs-figures-numba-") as cache:
        for label in ("fresh process, empty numba cache", "second process, the cache it left"):
            wall, out = _run_child(CHILD_FIRST.format(root=str(ROOT)), cache)
            d = json.loads(out.strip().splitlines()[-1])
            c = d["calls"]
            say(f"  {label}: imports {d['imports']:.2f} s, first call {c[0]:.2f} s, "
                f"later calls {min(c[1:]):.2f}-{max(c[1:]):.2f} s (process wall {wall:.1f} s)")


def readme_first_certify_example(repeat: int) -> None:
    """README.md: "the first rcmdp certify --example 5.3 s; with the cache warm it took 2.0 s here, most of
    it imports". The wall time of ``python -m rcmdp_lp certify --example`` (the ``rcmdp`` command) in a
    fresh process with a new, empty ``NUMBA_CACHE_DIR``, then ``repeat`` more with the cache it left; and
    the bare ``python -c "import rcmdp_lp"`` for the share of the imports."""
    with tempfile.TemporaryDirectory(prefix="rcmdp-docs-figures-numba-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONPATH=str(ROOT))

        def run(args):
            t = time.perf_counter()
            p = subprocess.run([sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True)
            if p.returncode != 0:
                raise RuntimeError(p.stderr[-2000:])
            return time.perf_counter() - t

        cold = run(["-m", "rcmdp_lp", "certify", "--example"])
        warm = [run(["-m", "rcmdp_lp", "certify", "--example"]) for _ in range(repeat)]
        imp = [run(["-c", "import rcmdp_lp"]) for _ in range(repeat)]
    say(f"  certify --example, empty numba cache: {cold:.2f} s")
    say(f"  certify --example, warm cache, {repeat} runs: min {min(warm):.2f} s, median {statistics.median(warm):.2f} s")
    say(f"  python -c 'import rcmdp_lp', {repeat} runs: min {min(imp):.2f} s, median {statistics.median(imp):.2f} s")


# ---------------------------------------------------------------------------------------------------------
# README.md and docs/gymnasium.md: Gymnasium
# ---------------------------------------------------------------------------------------------------------
def readme_gym_support_only_true() -> None:
    """README.md, Gymnasium block: "`support_only=True` ... the same experience then gives 0.1942 and
    'meets'". The README's block (as ``tests/test_gym.py`` extracts it) run with ``support_only=True`` added
    to its ``from_gymnasium(counts=...)`` call; the worst case is ``robust_evaluate(model, policy,
    which="constraint").value`` and the certificate's verdict."""
    text = (ROOT / "README.md").read_text()
    block = re.search(r"## Gymnasium environments.*?```python\n(.*?)```", text, re.S).group(1)
    call = "budget=0.3, delta=0.1)"
    assert call in block and "support_only" not in block
    ns: dict = {}
    out = io.StringIO()
    with warnings.catch_warnings(), contextlib.redirect_stdout(out):
        warnings.simplefilter("ignore")
        exec(compile(block.replace(call, "budget=0.3, delta=0.1, support_only=True)", 1), "README gymnasium block",
                     "exec"), ns)
    model, policy, cert = ns["model"], ns["policy"], ns["cert"]
    u = r.robust_evaluate(model, policy, which="constraint").value
    say(f"  support_only=True: worst case uhat(p0) = {u:.4f} (robust_evaluate), certificate verdict {cert.verdict!r}")
    say(f"  the block printed: {out.getvalue().strip().splitlines()[0][:110]}")


def gymnasium_frozenlake_truncation(episodes: int = 4000, seed: int = 0) -> None:
    """docs/gymnasium.md: "at gamma = 0.99 the truncation is visible (FrozenLake 4x4 slippery, its optimal
    policy: model cost -0.5420 against -0.5242 +- 0.0053 from runs of the gym.make environment, 396 of 4,000
    episodes truncated)". ``from_gymnasium(gym.make("FrozenLake-v1"), gamma=0.99)`` (costs = minus the
    rewards), its optimal policy ``solve_mdp``, its model value ``evaluate``; then ``episodes`` episodes of
    ``gym.make("FrozenLake-v1")`` (slippery, ``TimeLimit`` 100 steps) under that policy, the discounted cost
    ``-sum gamma^t r_t``, mean +- standard error, and the count of truncated episodes. Seed ``seed``
    (the doc's seed is not recorded, so the Monte Carlo figures differ within their error)."""
    import gymnasium as gym

    g = 0.99
    env = gym.make("FrozenLake-v1")
    model = r.from_gymnasium(env, gamma=g)
    sol = r.solve_mdp(model)
    pol = sol.policy.argmax(axis=1)
    model_cost = r.evaluate(model, sol.policy).value
    rng = np.random.default_rng(seed)
    costs, trunc = [], 0
    for _ in range(episodes):
        s, _ = env.reset(seed=int(rng.integers(2**31)))
        total, disc, done = 0.0, 1.0, False
        while not done:
            s, rew, terminated, truncated, _ = env.step(int(pol[s]))
            total -= disc * rew
            disc *= g
            done = terminated or truncated
            trunc += bool(truncated and not terminated)
        costs.append(total)
    c = np.array(costs)
    se = c.std(ddof=1) / math.sqrt(len(c))
    say(f"  model cost of the optimal policy {model_cost:.4f} (solve_mdp value {sol.value:.4f})")
    say(f"  gym.make runs: {c.mean():.4f} +- {se:.4f} (s.e., {episodes} episodes, seed {seed}); "
        f"{trunc} of {episodes} truncated at the time limit")


# ---------------------------------------------------------------------------------------------------------
# docs/domains.md: builds with the midpoint rule
# ---------------------------------------------------------------------------------------------------------
def domains_midpoint_builds(repeat: int) -> None:
    """docs/domains.md: "river_swim(2048) ... takes 0.4 s" and "garnet(2048, 4, 10): 7.6 s" (the build with
    ``budget=None``, i.e. the midpoint rule's exact policy iteration; Garnet with ``rng=0``). The first build
    separately, then ``repeat`` more (river swim) or 2 more (Garnet)."""
    for label, fn, n in (("river_swim(2048)", lambda: domains.river_swim(2048), repeat),
                         ("garnet(2048, 4, 10, rng=0)", lambda: domains.garnet(2048, 4, 10, rng=0), 2)):
        t = time.perf_counter()
        d = fn()
        first = time.perf_counter() - t
        tmin, tmed, d = timed(fn, n, warm=0)
        say(f"  {label:28s} first {first:.2f} s; {n} more: min {tmin:.2f} s, median {tmed:.2f} s "
            f"(budget {d.model.budget:.6g}, rule {d.params.get('budget_rule')})")
        del d


CHILD_LARGE = r"""
import json, resource, sys, time
sys.path.insert(0, {root!r})
from rcmdp_lp import domains
t = time.perf_counter(); d = {call}; t = time.perf_counter() - t
print(json.dumps(dict(seconds=t, rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)))
"""


def domains_large_builds() -> None:
    """docs/domains.md (only with ``--large``; about 1 GB each): "Garnet S = 2896, A = 4 with a given
    budget: 2 s, 1.2 GB RSS", "river_swim(4096) 1.1 s, machine_replacement(4094) 0.9 s". Each build in its
    own subprocess (imports excluded from the time, included in the peak RSS)."""
    for call in ("domains.garnet(2896, 4, 10, rng=0, budget=1.0)", "domains.river_swim(4096)",
                 "domains.machine_replacement(4094)"):
        p = subprocess.run([sys.executable, "-c", CHILD_LARGE.format(root=str(ROOT), call=call)], cwd=ROOT,
                           capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)))
        if p.returncode != 0:
            say(f"  {call}: failed: {p.stderr.strip().splitlines()[-1]}")
            continue
        d = json.loads(p.stdout.strip().splitlines()[-1])
        say(f"  {call:50s} {d['seconds']:.2f} s, peak RSS {d['rss_mb']:.0f} MB")


def domains_gridworld_316(repeat: int) -> None:
    """docs/domains.md: "domains.gridworld(316) with the rule took 3.9 s" (``budget=None``, sparse, the
    midpoint rule by Gauss-Seidel value iteration; the default slip, hazards and seed)."""
    t = time.perf_counter()
    d = domains.gridworld(316)
    first = time.perf_counter() - t
    n = min(repeat, 3)
    tmin, tmed, d = timed(lambda: domains.gridworld(316), n, warm=0)
    say(f"  gridworld(316) (S = {d.model.S}): first {first:.2f} s; {n} more: min {tmin:.2f} s, median {tmed:.2f} s "
        f"(rule {d.params.get('budget_rule')})")


# ---------------------------------------------------------------------------------------------------------
# docs/sparse.md
# ---------------------------------------------------------------------------------------------------------
def _random_policy(S: int, A: int, seed: int = 1) -> np.ndarray:
    return np.random.default_rng(seed).dirichlet(np.ones(A), size=S)


def _colamd_fill(Ppi, gamma: float = 0.95) -> tuple[int, float]:
    S = Ppi.shape[0]
    M = sparse.csr_array(sparse.identity(S, format="csr") - gamma * sparse.csr_array(Ppi)).tocsc()
    t = time.perf_counter()
    lu = splinalg.splu(M, permc_spec="COLAMD")
    return int(lu.L.nnz + lu.U.nnz), time.perf_counter() - t


def sparse_fill_bound(repeat: int) -> None:
    """docs/sparse.md: "splu_fill_bound ... in O(nnz) (about 1 ms at S = 2,500); ... the gridworld up to about
    70 x 70 (COLAMD fills 2-3 times less than the bound there), not a random transition graph (the bound is
    2.8e6 at S = 2,000 with 5 next states per row)". ``P^pi`` of a Dirichlet(1) policy on the sparse
    gridworld's rows (``domains.gridworld(side, sparse=True, budget=1.0)``) and of its worst-case kernel
    for ``L1Ball(0.2)``; the random graph of ``validation/bench_sparse_cert.py`` (A = 4, 5 uniform next states
    per row) at S = 2,000, and the same with A = 1 (5 next states per row of ``P^pi``). The bound, its time
    (min / median of max(repeat, 50)), and SuperLU's ``L + U`` with COLAMD of ``I - 0.95 P^pi``."""
    from validation.bench_sparse_cert import random_sparse_model

    n = max(repeat, 50)
    cases = []
    for side in (50, 70):
        d = domains.gridworld(side, sparse=True, budget=1.0)
        pi = _random_policy(d.model.S, d.model.A)
        cases.append((f"gridworld {side}x{side}, nominal P^pi", adv.policy_matrix_csr(d.model.transitions, pi)))
        m = r.RCMDP(transitions=d.model.transitions, costs=d.model.costs, constraint_costs=d.model.constraint_costs,
                    budget=1.0, gamma=0.95, initial=d.model.initial, ambiguity=r.L1Ball(0.2))
        K = r.robust_evaluate(m, pi, which="cost").kernel
        cases.append((f"gridworld {side}x{side}, worst-case P^pi (L1 0.2)", adv.policy_matrix_csr(K, pi)))
    for A in (4, 1):
        m = random_sparse_model(2000, A=A, k=5, seed=0)
        pi = _random_policy(2000, A)
        cases.append((f"random graph S = 2000, A = {A}, 5 next", adv.policy_matrix_csr(m.transitions, pi)))
    say(f"  {'P^pi':46s} {'S':>5} {'nnz':>7} {'bound':>9} {'bound time min/med':>20} {'COLAMD L+U':>11} {'bound/COLAMD':>12}")
    for label, Ppi in cases:
        tmin, tmed, b = timed(lambda: adv.splu_fill_bound(Ppi), n)
        fill, _ = _colamd_fill(Ppi)
        say(f"  {label:46s} {Ppi.shape[0]:>5} {Ppi.nnz:>7} {b:>9.3g} {ms(tmin):>9}/{ms(tmed):>10} {fill:>11} "
            f"{b / fill:>12.2f}")


def sparse_occupancy_lu_fill(repeat: int) -> None:
    """docs/sparse.md: "(29 million entries and 3.6 s per factorisation at S = 10^4 on a banded model, against
    75 thousand entries and 0.01 s this way)". The banded model of
    ``tests/test_sparse_equivalence.py::test_occupancy_lu_of_a_worst_case_kernel_does_not_fill_in`` at
    S = 10^4 (A = 4, row (s, a) to s-2..s+2 mod S, Dirichlet(1) weights, L1Ball(0.2), gamma 0.95), the
    worst-case kernel of a Dirichlet(1) policy, and SuperLU (COLAMD) of ``I - gamma P^pi`` itself (the
    current route): ``L + U`` entries and the factorisation time. The old route (the transpose factored)
    is not re-run."""
    S, A, k = 10_000, 4, 5
    rng = np.random.default_rng(0)
    cols = (np.repeat(np.arange(S), A)[:, None] + np.arange(-2, 3)[None, :]) % S
    P = sparse.csr_array((rng.dirichlet(np.ones(k), size=S * A).reshape(-1),
                          (np.repeat(np.arange(S * A), k), cols.reshape(-1))), shape=(S * A, S))
    m = r.RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random((S, A)), budget=9.0,
                gamma=0.95, initial=np.full(S, 1.0 / S), ambiguity=r.L1Ball(0.2))
    pi = np.random.default_rng(1).dirichlet(np.ones(A), size=S)
    K = sparse.csr_array(r.robust_evaluate(m, pi, which="cost", method="pi").kernel)
    Ppi = adv.policy_matrix_csr(K, pi)
    col = int(np.bincount(Ppi.indices, minlength=S).max())
    fills, times = [], []
    for _ in range(max(repeat, 5)):
        f, t = _colamd_fill(Ppi)
        fills.append(f)
        times.append(t)
    say(f"  S = {S}: P^pi nnz {Ppi.nnz}, densest column {col} entries; solver rule {adv.sparse_solver_for(Ppi)!r}")
    say(f"  splu(I - gamma P^pi): L + U {fills[0]} entries; factorisation min {min(times):.4f} s, "
        f"median {statistics.median(times):.4f} s")


def _krylov_unpreconditioned(P, gamma: float, b: np.ndarray) -> tuple[np.ndarray, int, int]:
    """``_krylov`` without the right preconditioner: each round one GMRES(30) cycle of ``I - gamma P`` itself
    (``_gmres_cycle(P, gamma, ...)``), the same targets and the same 12-round cap. ``(x, steps, rounds)``."""
    eps = np.finfo(float).eps
    S = b.shape[0]
    bscale = float(np.max(np.abs(b)))
    x = np.zeros(S)
    steps = rounds = 0
    for _ in range(adv._KRYLOV_ROUNDS + 1):
        rr = b - (x - gamma * (P @ x))
        rn = float(np.max(np.abs(rr)))
        if rn <= adv._KRYLOV_ULPS * eps * (float(np.max(np.abs(x))) + bscale) or _ == adv._KRYLOV_ROUNDS:
            break
        xs = max(float(np.max(np.abs(x))), bscale / (1.0 + gamma))
        d, k = adv._gmres_cycle(P, gamma, rr, adv._KRYLOV_RESTART, 0.5 * adv._KRYLOV_ULPS * eps * (xs + bscale))
        steps += k
        rounds += 1
        x = x + d
    return x, steps, rounds


def sparse_preconditioned_gmres(repeat: int) -> None:
    """docs/sparse.md: "about half the Arnoldi steps at two mat-vecs each, 17 instead of 30 steps and 20-25%
    less time per cold solve at S = 10^4, A = 4, 5 next states". The random model of
    ``validation/bench_sparse.py`` (5 distinct uniform next states per row, Dirichlet(1) weights, its
    Dirichlet(1) policy, seed 0) at S = 10^4, and the same with the next states of
    ``validation/bench_sparse_cert.py`` (duplicates merged); the nominal ``P^pi``, ``b = c^pi``, gamma 0.95
    (the models') and 0.99, from ``x0 = None``: ``_adversary._krylov`` (right preconditioner ``I + gamma P``,
    Arnoldi on ``P^2``) against the same refinement rounds with ``_gmres_cycle`` on ``P`` (no
    preconditioner). Steps are Arnoldi steps summed over the rounds."""
    from validation import bench_sparse, bench_sparse_cert

    S, A = 10_000, 4
    m1, pi1 = bench_sparse.random_sparse_model(S, A, 5, seed=0)
    m2, pi2 = bench_sparse_cert.random_sparse_model(S, A=A, k=5, seed=0), bench_sparse_cert.random_policy(S, A)
    n = max(repeat, 20)
    for label, m, pi in (("bench_sparse.py model", m1, pi1), ("bench_sparse_cert.py model", m2, pi2)):
        P = adv._int32_csr(adv.policy_matrix_csr(m.transitions, pi))
        b = (pi * m.costs).sum(axis=1)
        for g in (0.95, 0.99):
            tp, mp, (xp, kp, _) = timed(lambda: adv._krylov(P, g, b, None), n)
            tu, mu, (xu, ku, ru) = timed(lambda: _krylov_unpreconditioned(P, g, b), n)
            resp = float(np.max(np.abs(b - (xp - g * (P @ xp)))))
            resu = float(np.max(np.abs(b - (xu - g * (P @ xu)))))
            say(f"  {label}, gamma {g}, {n} runs each:")
            say(f"    preconditioned   {kp:3d} steps ({2 * kp} mat-vecs), min {ms(tp)}, median {ms(mp)}, residual {resp:.1e}")
            say(f"    unpreconditioned {ku:3d} steps in {ru} rounds ({ku} mat-vecs), min {ms(tu)}, median {ms(mu)}, "
                f"residual {resu:.1e}")
            say(f"    time saved by the preconditioner: {100 * (1 - tp / tu):.0f}% (min), {100 * (1 - mp / mu):.0f}% (median)")


def sparse_l1_parallel_region(repeat: int) -> None:
    """docs/sparse.md: "a parallel region cost 10-30 ms on the shared 2-core machine under load, more than
    the whole pass at S = 5000, A = 5, 10 entries per row (0.2-0.4 ms)". The random model of
    ``validation/bench_sparse.py`` at S = 5000, A = 5, 10 next states (its L1 radius, the Hoeffding radius
    for n = 100 capped at 2: the ``psi >= 2`` shortcut, no scan of the rows), and the same rows with
    ``L1Ball(0.2)`` (the greedy scans every row); values uniform on [0, 1). Timed: ``worst_case`` (serial
    below ``L1_CSR_PARALLEL_MIN_ENTRIES``, with its validation pass), and the compiled kernel pair of
    ``l1_rows_csr`` called directly, serial and parallel (numba's default threads)."""
    import numba

    from rcmdp_lp.sets import _sparse_kernels as sk
    from validation import bench_sparse

    S, A, k = 5000, 5, 10
    m, _ = bench_sparse.random_sparse_model(S, A, k, seed=0)
    P = m.transitions
    R = S * A
    v = np.random.default_rng(1).random(S)
    istar = int(S - 1 - np.argmax(v[::-1]))
    n = max(repeat, 30)
    psi0 = float(np.max(m.radius))
    say(f"  S = {S}, A = {A}, {k} entries per row ({P.nnz} stored), {n} runs each, numba threads {numba.get_num_threads()}:")
    for label, psi in ((f"bench_sparse.py radius {psi0:g} (shortcut)", psi0), ("L1Ball(0.2) (greedy scan)", 0.2)):
        amb = r.L1Ball(psi)
        tw, mw, _ = timed(lambda: r.worst_case(P, v, amb), n)
        args = (P.indptr, P.indices, P.data, v, istar, np.full(R, psi), False)
        ts, mss, _ = timed(lambda: sk._L1_CSR[0](*args), n)
        tp, mpp, _ = timed(lambda: sk._L1_CSR[1](*args), n)
        say(f"  {label}:")
        say(f"    worst_case (serial)         min {ms(tw)}  median {ms(mw)}")
        say(f"    serial kernel alone         min {ms(ts)}  median {ms(mss)}")
        say(f"    parallel kernel             min {ms(tp)}  median {ms(mpp)}")


# ---------------------------------------------------------------------------------------------------------
# docs/certificates.md
# ---------------------------------------------------------------------------------------------------------
def _max_digits(obj) -> int:
    """The longest run of decimal digits in any number or string of a parsed certificate."""
    best = 0
    stack = [obj]
    while stack:
        x = stack.pop()
        if isinstance(x, dict):
            stack.extend(x.values())
        elif isinstance(x, list):
            stack.extend(x)
        elif isinstance(x, str):
            for run in re.findall(r"\d+", x):
                best = max(best, len(run))
        elif isinstance(x, int) and not isinstance(x, bool):
            best = max(best, len(str(abs(x))))
    return best


def certificates_float_route_digits() -> None:
    """docs/certificates.md: "float-route certificates only, whose numbers do not grow with S (38 digits at
    S = 2000, about 600 with data near the ends of the float range)". ``certify`` (constraint, the float
    route: the budget 1e6 is decided by the bracket) of ``validation/bench_sparse_cert.py``'s random sparse
    model at S = 2000 and its randomised policy; the longest integer in the certificate's JSON (numerators,
    denominators, the digests' digit runs excluded by counting only the ``evidence`` and the bracket). Then
    the same model with its constraint costs scaled by 2^-1000, by 2^990 (near the model's limit, ``max|d| /
    (1 - gamma) <= 2^1000``) and half of them each way (budgets far above), and S = 500 and 8000 for the
    growth with S."""
    from validation.bench_sparse_cert import random_policy, random_sparse_model

    def digits(m, pi):
        c = r.certify(m, pi)
        d = json.loads(c.to_json())
        keep = {k: v for k, v in d.items() if k not in ("model_sha256", "policy_sha256", "kernel_sha256")}
        ev = keep.get("evidence", {})
        if isinstance(ev, dict):
            keep["evidence"] = {k: v for k, v in ev.items() if not k.endswith("sha256")}
        return c.verdict, _max_digits(keep)

    for S in (500, 2000, 8000):
        m = random_sparse_model(S)
        verdict, n = digits(m, random_policy(S, 4))
        say(f"  S = {S:5d}, data as drawn: verdict {verdict}, longest integer {n} digits")
    for S in (1000, 2000):
        base = random_sparse_model(S)
        mixed = np.where(np.random.default_rng(5).random(base.constraint_costs.shape) < 0.5, 2.0**-1000, 2.0**990)
        for label, scale in (("constraint costs x 2^-1000", np.full_like(base.constraint_costs, 2.0**-1000)),
                             ("constraint costs x 2^990", np.full_like(base.constraint_costs, 2.0**990)),
                             ("constraint costs x 2^-1000 or x 2^990 (half each)", mixed)):
            d = base.constraint_costs * scale
            budget = float(np.max(d)) / (1.0 - base.gamma) * 2.0  # far above: the float bracket decides
            m = r.RCMDP(transitions=base.transitions, costs=base.costs, constraint_costs=d, budget=budget,
                        gamma=base.gamma, initial=base.initial, ambiguity=base.ambiguity)
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    verdict, n = digits(m, random_policy(S, 4))
            except Exception as exc:  # noqa: BLE001 - reported, not hidden
                say(f"  S = {S:5d}, {label}: certify raised {type(exc).__name__}: {str(exc)[:90]}")
                continue
            say(f"  S = {S:5d}, {label}: verdict {verdict}, longest integer {n} digits")


# ---------------------------------------------------------------------------------------------------------
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true",
                    help="skip the fresh-process (cold numba cache) runs and the Gymnasium runs")
    ap.add_argument("--large", action="store_true",
                    help="also the builds at the 2^25 dense-entry limit (about 1 GB each, subprocesses)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--out", default=str(ROOT / "validation" / "results" / "docs_figures.txt"))
    ap.add_argument("--only", default=None, help="run only the sections whose title contains this text")
    args = ap.parse_args()
    rep = args.repeat

    say("# docs_figures.py: figures of README.md and docs/*.md re-measured")
    say(f"date (UTC): {datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M')}")
    say(f"commit: {commit()}")
    say(f"cpu: {cpu_model()} (platform.processor(): {platform.processor() or 'empty'}), {os.cpu_count()} logical cores")
    say(f"python {platform.python_version()}, numpy {np.__version__}; options: quick={args.quick}, "
        f"large={args.large}, repeat={rep}")
    say(f"uptime before: {uptime()}")
    t_all = time.perf_counter()

    # warm-up: load (or compile) the kernels used below, so that warm timings are warm
    m, pi = _dense_1000()
    r.robust_evaluate(m, pi)
    del m, pi

    sections = [
        ("docs/evaluation.md: Porteus against the LU (S = 200)", lambda: evaluation_porteus_vs_lu(rep)),
        ("docs/evaluation.md: dense LU against dense GMRES (crossover)", lambda: evaluation_lu_vs_dense_gmres(rep)),
        ("docs/evaluation.md: improvements of adversary policy iteration on the study domains",
         evaluation_improvements_on_study_domains),
        ("docs/evaluation.md, README.md: robust_evaluate at S = 1000, A = 10 (warm)",
         lambda: evaluation_robust_evaluate_dense_1000(rep)),
    ]
    if not args.quick:
        sections += [
            ("README.md, docs/evaluation.md: first robust_evaluate in a fresh process", readme_first_robust_evaluate),
            ("README.md: rcmdp certify --example, cold and warm", lambda: readme_first_certify_example(3)),
            ("README.md: the Gymnasium block with support_only=True", readme_gym_support_only_true),
            ("docs/gymnasium.md: FrozenLake 4x4 at gamma 0.99, model against gym.make runs",
             gymnasium_frozenlake_truncation),
        ]
    sections += [
        ("docs/domains.md: midpoint-rule builds", lambda: domains_midpoint_builds(rep)),
        ("docs/domains.md: gridworld(316) with the rule", lambda: domains_gridworld_316(rep)),
    ]
    if args.large:
        sections.append(("docs/domains.md: builds at the 2^25 dense-entry limit", domains_large_builds))
    sections += [
        ("docs/sparse.md: splu_fill_bound and COLAMD fill", lambda: sparse_fill_bound(rep)),
        ("docs/sparse.md: the occupancy LU of a worst-case kernel (S = 10^4, banded)",
         lambda: sparse_occupancy_lu_fill(rep)),
        ("docs/sparse.md: right-preconditioned sparse GMRES (S = 10^4)", lambda: sparse_preconditioned_gmres(rep)),
        ("docs/sparse.md: the L1 kernel on CSR rows, serial and parallel", lambda: sparse_l1_parallel_region(rep)),
        ("docs/certificates.md: digits of float-route certificates of sparse models", certificates_float_route_digits),
    ]
    if args.only is not None:
        sections = [(t, f) for t, f in sections if args.only in t]
    for title, fn in sections:
        say("")
        say(f"## {title}")
        t = time.perf_counter()
        fn()
        say(f"  ({time.perf_counter() - t:.1f} s, load {os.getloadavg()[0]:.2f})")

    say("")
    say(f"total {time.perf_counter() - t_all:.0f} s")
    say(f"uptime after: {uptime()}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(OUT) + "\n")
    print(f"written {out}")


if __name__ == "__main__":
    main()
