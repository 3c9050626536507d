"""Benchmarks at scale (issue 13): the CRAAM table, the gridworld to 10**6 states, a sparse Bellman sweep.

(a) The rows of issue 13's CRAAM table (robust Bellman operator, exact robust evaluation
    ``robust_evaluate(method="pi")``, robust MDP solve ``solve_robust_mdp``) on dense S=200 A=5, dense
    S=1000 A=10 and sparse S=5000 A=5 with 10 next states per row. CRAAM is NOT installed here and not a
    dependency: the issue's ratios (this library's time over CRAAM's) were measured against this library
    at commit e1baeee. This script times e1baeee (a ``git worktree`` imported in a subprocess with its own
    PYTHONPATH) and the current code side by side, in the same run, on the same instances, and reports
    ``ratio_vs_CRAAM = (t_now / t_e1baeee) x (the issue's quoted ratio range)``: the CRAAM times are
    INFERRED this way, not measured.
(b) The gridworld (``rcmdp_lp.domains.gridworld``) at S = 10**4, 10**5, 10**6: time and peak RSS of
    building it and of ``robust_evaluate`` (L1, Hoeffding-size radius, gamma 0.95) of a randomised policy,
    each size in a fresh subprocess (``resource.getrusage`` ru_maxrss). Goals: 10**6 under 2 min and
    4 GB; 10**5 under 15 s. certify / verify at 10**5 when the library supports sparse models there.
(c) One robust Bellman sweep on the sparse rows of the 10**6 gridworld vs one sparse mat-vec ``P @ v``
    of the same matrix (goal <= 5x).
(d) A log-log figure of time and memory against S (validation/results/scale/scale.png).

Instances (a): a random model with a fixed seed (numpy only, generated identically in every subprocess):
dense rows Dirichlet(1, ..., 1) over all S states as in validation/bench_core.py; sparse rows: 10
distinct next states drawn uniformly, probabilities Dirichlet(1, ..., 1); costs Uniform[0, 1); the policy
Dirichlet(1, ..., 1) per state; ``v`` standard normal; the L1 ball of the paper's Hoeffding radius
``hoeffding_radius(100, S, A, 0.9)`` (above 2 for S >= 1000: the ball is then the whole simplex, as in the
review's runs); gamma 0.95. The robust solve is ``solve_robust_mdp(model, certified=False)`` (the float
solve; CRAAM certifies nothing), in both versions. The Bellman row times ``min_a c + gamma max_p p . v``
for one ``v``: at e1baeee through the public ``worst_case`` (which validates the rows and forms the
worst-case rows), now through ``bellman_operator(model, v)`` (the model's rows, validated once when it was
built; values only, no rows formed; a row whose ball holds the whole simplex is not read beyond
``p[argmax v]``). The route is recorded in the results.

Run: ``python validation/bench_scale.py [--quick] [--parts abc] [--old-root /tmp/e1b]``; results in
validation/results/scale/ (``--quick``: small sizes, printed only, unless ``--out`` is given).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
OLD_COMMIT = "e1baeee"
GAMMA = 0.95

#: Issue 13's table: this library's time over CRAAM's, measured at e1baeee (low, high).
QUOTED = {
    ("bellman", "dense200"): (0.66, 1.07), ("bellman", "dense1000"): (0.34, 1.61),
    ("bellman", "sparse5000"): (268.0, 330.0),
    ("evaluate", "dense200"): (2.3, 3.0), ("evaluate", "dense1000"): (3.9, 4.1),
    ("evaluate", "sparse5000"): (1.7, 1.9),
    ("solve_ppi", "dense200"): (2.5, 2.6), ("solve_ppi", "dense1000"): (0.96, 1.11),
    ("solve_ppi", "sparse5000"): (2.6, 3.5),
    ("solve_mpi", "dense200"): (0.22, 0.23), ("solve_mpi", "dense1000"): (0.05, 0.07),
    ("solve_mpi", "sparse5000"): (55.0, 93.0),
}
OPS = {"bellman": "robust Bellman operator", "evaluate": "exact robust evaluation (robust_evaluate pi; CRAAM PPI)",
       "solve_ppi": "robust MDP solve (solve_robust_mdp; CRAAM PPI)",
       "solve_mpi": "robust MDP solve (solve_robust_mdp; CRAAM MPI)"}
INSTANCES = {"dense200": dict(S=200, A=5, k=None), "dense1000": dict(S=1000, A=10, k=None),
             "sparse5000": dict(S=5000, A=5, k=10)}
QUICK_INSTANCES = {"dense200": dict(S=40, A=5, k=None), "dense1000": dict(S=60, A=10, k=None),
                   "sparse5000": dict(S=200, A=5, k=10)}


# ---------------------------------------------------------------------------
# workers (run in a subprocess; import rcmdp_lp from the PYTHONPATH the parent set)
# ---------------------------------------------------------------------------
def _rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kilobytes


def make_instance(S: int, A: int, k: int | None, seed: int = 0):
    """The random instance of (a): rows (dense (S, A, S) array or CSR (S*A, S)), costs, policy, v."""
    rng = np.random.default_rng(seed)
    if k is None:
        rows = rng.dirichlet(np.ones(S), size=(S, A))
    else:
        import scipy.sparse as sp

        R = S * A
        nxt = rng.integers(0, S, size=(R, k))
        while True:  # redraw the rows with a repeated next state (rare)
            srt = np.sort(nxt, axis=1)
            bad = np.flatnonzero((srt[:, 1:] == srt[:, :-1]).any(axis=1))
            if bad.size == 0:
                break
            nxt[bad] = rng.integers(0, S, size=(bad.size, k))
        w = rng.standard_exponential((R, k))
        w /= w.sum(axis=1, keepdims=True)
        rows = sp.csr_array((w.ravel(), nxt.ravel(), np.arange(0, R * k + 1, k)), shape=(R, S))
        rows.sort_indices()
    costs = rng.random((S, A))
    pi = rng.dirichlet(np.ones(A), size=S)
    v = rng.normal(size=S)
    return rows, costs, pi, v


def _best(fn, repeat: int) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def _setup_a(r, S: int, A: int, k: int | None, seed: int):
    """Model, rows, costs, policy, v and the route of one instance of (a) in the imported library."""
    rows, costs, pi, v = make_instance(S, A, k, seed)
    psi = float(r.hoeffding_radius(100, S, A, 0.9))
    amb = r.L1Ball(psi)
    kw = dict(costs=costs, constraint_costs=np.zeros(S), budget=0.0, gamma=GAMMA, initial=np.full(S, 1.0 / S),
              ambiguity=amb)
    if k is None:
        return r.RCMDP(transitions=rows, **kw), rows.reshape(S * A, S), costs, pi, v, amb, psi, "dense"
    try:  # the current code: a sparse model; e1baeee (or no sparse support yet): densified, as the review did
        m = r.RCMDP(transitions=rows, **kw)
        r.worst_case(rows, v, amb)
        return m, rows, costs, pi, v, amb, psi, "sparse"
    except Exception as exc:  # noqa: BLE001 - recorded: the route taken
        Prows = rows.toarray()
        return (r.RCMDP(transitions=Prows.reshape(S, A, S), **kw), Prows, costs, pi, v, amb, psi,
                f"dense ({type(exc).__name__}: {str(exc)[:80]})")


def worker_a(spec: dict) -> dict:
    """Time the Bellman operator, robust_evaluate(pi) and solve_robust_mdp on one instance.

    A warm-up on a small instance of the same kind first (compiled kernels load or compile), one untimed
    call of each operation on the instance itself (``spec["warm_instance"]``, default true: the routes
    and kernels that depend on the size load there), then the best of ``repeat`` runs of each operation.
    """
    import rcmdp_lp as r

    S, A, k = spec["S"], spec["A"], spec["k"]
    ops = spec.get("ops", ["bellman", "evaluate", "solve"])
    rep = spec["repeat"]

    def run(m, Prows, costs, pi, v, amb, reps):
        def bellman():
            if hasattr(r, "bellman_operator"):  # the model's operator: values only (rows validated at construction)
                return r.bellman_operator(m, v)
            _, val = r.worst_case(Prows, v, amb)  # e1baeee: the public worst case (validates, forms the rows)
            return (costs + GAMMA * np.asarray(val).reshape(costs.shape)).min(axis=1)

        out = {}
        if "bellman" in ops:
            t, Tv = _best(bellman, reps["bellman"])
            out["bellman"] = {"t": t, "value": float(np.asarray(Tv).sum())}
        if "evaluate" in ops:
            t, ev = _best(lambda: r.robust_evaluate(m, pi, method="pi"), reps["evaluate"])
            out["evaluate"] = {"t": t, "value": float(ev.value), "iterations": int(ev.iterations),
                               "residual": float(ev.residual)}
        if "solve" in ops:
            t, so = _best(lambda: r.solve_robust_mdp(m, certified=False), reps["solve"])
            out["solve"] = {"t": t, "value": float(so.value)}
        return out

    small = _setup_a(r, 24, A, None if k is None else min(k, 6), 99)
    run(*small[:6], {"bellman": 1, "evaluate": 1, "solve": 1})  # warm-up
    m, Prows, costs, pi, v, amb, psi, route = _setup_a(r, S, A, k, spec.get("seed", 0))
    if spec.get("warm_instance", True):
        # one untimed call of each operation on the instance itself: the small warm-up does not reach the
        # size-dependent routes (compiled kernels that load on their first call, e.g. value iteration from
        # 64 states, GMRES from 300) nor the allocator's steady state for arrays of this size
        run(m, Prows, costs, pi, v, amb, {op: 1 for op in ("bellman", "evaluate", "solve")})
    route += "; Bellman via " + ("bellman_operator(model, v)" if hasattr(r, "bellman_operator") else "worst_case(rows, v)")
    out = {"route": route, "psi": psi, "S": S, "A": A, "k": k}
    out.update(run(m, Prows, costs, pi, v, amb, rep))
    out["rss_mb"] = _rss_mb()
    return out


def worker_b(spec: dict) -> dict:
    """Build the gridworld of side ``side``, then robust_evaluate a randomised policy; times and peak RSS."""
    rss0 = _rss_mb()
    import rcmdp_lp as r
    from rcmdp_lp import domains

    side = spec["side"]
    rss_import = _rss_mb()
    if spec.get("warm", True):
        w = domains.gridworld(45, budget=1.0, rng=0).model  # warm-up: compiled kernels load (or compile) here
        w = w.replace(ambiguity=r.L1Ball(0.5))
        try:
            r.robust_evaluate(w, np.full((w.S, w.A), 1.0 / w.A), method=spec.get("method", "pi"))
        except Exception:  # noqa: BLE001 - the timed call below records the error
            pass
        del w
    t0 = time.perf_counter()
    d = domains.gridworld(side, budget=1.0, rng=0)
    t_build = time.perf_counter() - t0
    rss_build = _rss_mb()
    m0 = d.model
    S, A = m0.S, m0.A
    psi = float(r.hoeffding_radius(100, S, A, 0.9)) if spec["psi"] == "hoeffding" else float(spec["psi"])
    m = m0.replace(ambiguity=r.L1Ball(psi))
    pi = np.random.default_rng(1).dirichlet(np.ones(A), size=S)
    out = {"side": side, "S": S, "A": A, "nnz": int(m.nnz), "sparse": bool(m.is_sparse), "psi": psi,
           "t_build": t_build, "rss_start_mb": rss0, "rss_import_mb": rss_import, "rss_build_mb": rss_build}
    try:
        t0 = time.perf_counter()
        ev = r.robust_evaluate(m, pi, method=spec.get("method", "pi"))
        out.update(t_eval=time.perf_counter() - t0, value=float(ev.value), iterations=int(ev.iterations),
                   residual=float(ev.residual), method=str(getattr(ev, "method", spec.get("method", "pi"))))
    except Exception as exc:  # noqa: BLE001 - recorded as "not run" with the reason
        out.update(t_eval=None, error=f"{type(exc).__name__}: {str(exc)[:200]}")
    out["rss_peak_mb"] = _rss_mb()
    return out


def worker_c(spec: dict) -> dict:
    """One robust Bellman sweep on the gridworld's CSR rows vs one ``P @ v``."""
    import rcmdp_lp as r
    from rcmdp_lp import domains

    d = domains.gridworld(spec["side"], budget=1.0, rng=0)
    P = d.model.rows_csr()
    S, A = d.model.S, d.model.A
    v = np.random.default_rng(2).normal(size=S)
    psi = float(r.hoeffding_radius(100, S, A, 0.9)) if spec["psi"] == "hoeffding" else float(spec["psi"])
    amb = r.L1Ball(psi)
    rep = spec["repeat"]
    out = {"side": spec["side"], "S": S, "nnz": int(P.nnz), "psi": psi}
    t_mv, t_rows, t_vals = np.inf, np.inf, np.inf
    try:
        r.worst_case(P, v, amb)
        have_rows = True
    except Exception as exc:  # noqa: BLE001
        have_rows = False
        out["rows_error"] = f"{type(exc).__name__}: {str(exc)[:200]}"
    vals_fn = None
    try:  # the set protocol's values-only sweep (the route robust evaluation takes)
        psis = np.full(P.shape[0], psi)
        W = amb.csr_weights(P, P.shape)

        def vals_fn():
            return amb.worst_values_csr(P, v, psis, W)

        vals_fn()
    except Exception as exc:  # noqa: BLE001
        vals_fn = None
        out["values_error"] = f"{type(exc).__name__}: {str(exc)[:200]}"
    for _ in range(rep):  # interleaved: the mat-vec and the sweeps timed in the same loop
        t0 = time.perf_counter(); P @ v; t1 = time.perf_counter()
        t_mv = min(t_mv, t1 - t0)
        if vals_fn is not None:
            t0 = time.perf_counter(); vals = vals_fn(); t1 = time.perf_counter()
            t_vals = min(t_vals, t1 - t0)
        if have_rows:
            t0 = time.perf_counter(); _, val = r.worst_case(P, v, amb); t1 = time.perf_counter()
            t_rows = min(t_rows, t1 - t0)
    if vals_fn is not None and have_rows:
        out["values_agree"] = float(np.max(np.abs(vals - val)))
    out.update(t_matvec=t_mv, t_values=t_vals if vals_fn else None, t_rows=t_rows if have_rows else None)
    try:
        import numba

        out["numba_threads"] = int(numba.get_num_threads())
    except Exception:  # noqa: BLE001
        pass
    return out


def worker_cert(spec: dict) -> dict:
    """certify and verify (float-bracket route) on a gridworld saved as raw CSR arrays by the parent.

    Runs in the tree given to the parent (``--cert-root``, e.g. a checkout of the branch with sparse
    certificates), which need not have this gridworld builder: the model comes from the npz file.
    """
    import scipy.sparse as sp

    import rcmdp_lp as r

    z = np.load(spec["npz"])
    S, A = int(z["S"]), int(z["A"])
    P = sp.csr_array((z["data"], z["indices"], z["indptr"]), shape=(S * A, S))
    m = r.RCMDP(transitions=P, costs=z["costs"], constraint_costs=z["d"], budget=float(z["budget"]),
                gamma=float(z["gamma"]), initial=z["p0"], ambiguity=r.L1Ball(float(z["psi"])))
    pi = np.random.default_rng(1).dirichlet(np.ones(A), size=S)
    out = {"S": S, "nnz": int(P.nnz), "psi": float(z["psi"]), "budget": float(z["budget"])}
    t0 = time.perf_counter()
    cert = r.certify(m, pi)
    out["t_certify"] = time.perf_counter() - t0
    out["route"] = str(getattr(cert, "route", getattr(cert, "method", "")))
    out["verdict"] = str(getattr(cert, "verdict", ""))
    t0 = time.perf_counter()
    ok = r.verify(m, cert, policy=pi)
    out["t_verify"] = time.perf_counter() - t0
    out["verify_ok"] = bool(ok)
    out["rss_peak_mb"] = _rss_mb()
    return out


def worker_prof(spec: dict) -> dict:
    """cProfile of one robust_evaluate (pi): the sparse instance of (a) or a gridworld; top entries by own time."""
    import cProfile
    import io
    import pstats

    import rcmdp_lp as r
    from rcmdp_lp import domains

    if spec["what"] == "sparse5000":
        small = _setup_a(r, 24, 5, 6, 99)
        r.robust_evaluate(small[0], small[3])  # warm-up
        m, _, _, pi, *_ = _setup_a(r, 5000, 5, 10, 0)
    else:
        w = domains.gridworld(45, budget=1.0).model.replace(ambiguity=r.L1Ball(0.5))
        r.robust_evaluate(w, np.full((w.S, w.A), 1.0 / w.A))  # warm-up
        m0 = domains.gridworld(spec["side"], budget=1.0, rng=0).model
        m = m0.replace(ambiguity=r.L1Ball(float(r.hoeffding_radius(100, m0.S, m0.A, 0.9))))
        pi = np.random.default_rng(1).dirichlet(np.ones(m.A), size=m.S)
    pr = cProfile.Profile()
    t0 = time.perf_counter()
    pr.enable()
    r.robust_evaluate(m, pi)
    pr.disable()
    t = time.perf_counter() - t0
    buf = io.StringIO()
    pstats.Stats(pr, stream=buf).sort_stats("tottime").print_stats(6)
    return {"what": spec["what"], "S": m.S, "t": t, "profile": buf.getvalue()}


WORKERS = {"a": worker_a, "b": worker_b, "c": worker_c, "cert": worker_cert, "prof": worker_prof}


def part_prof(args, log) -> list[dict]:
    """Where robust_evaluate spends its time: sparse5000 (1 BLAS thread), gridworld side 150 (1 and default)."""
    out = []
    for what, side, bt in (("sparse5000", None, 1), ("gridworld", 150, 1), ("gridworld", 150, 0)):
        res = run_worker("prof", {"what": what, "side": side}, ROOT, blas_threads=bt)
        log(f"  (p) {what} {side or ''} BLAS threads {res.get('blas_threads')}: "
            + (res.get("error") or f"robust_evaluate {fmt(res['t'])} under the profiler"))
        out.append(res)
    return out


def part_cert(args, log) -> dict:
    """certify / verify at S = 99856 in ``--cert-root`` (the model saved as arrays from this tree's builder)."""
    import tempfile

    import rcmdp_lp as r
    from rcmdp_lp import domains

    side = 45 if args.quick else 316
    m = domains.gridworld(side, budget=1.0, rng=0).model
    P = m.rows_csr()
    psi = float(r.hoeffding_radius(100, m.S, m.A, 0.9)) if args.psi == "hoeffding" else float(args.psi)
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "grid.npz"
        np.savez(f, S=m.S, A=m.A, data=P.data, indices=P.indices, indptr=P.indptr, costs=np.asarray(m.costs),
                 d=np.asarray(m.constraint_costs), p0=np.asarray(m.initial), budget=m.budget, gamma=m.gamma, psi=psi)
        res = run_worker("cert", {"npz": str(f)}, Path(args.cert_root), blas_threads=args.blas_threads)
    res["cert_root"] = str(args.cert_root)
    try:
        res["cert_commit"] = subprocess.run(["git", "-C", str(args.cert_root), "rev-parse", "--short", "HEAD"],
                                            capture_output=True, text=True).stdout.strip()
    except OSError:
        pass
    log(f"  (b) certify/verify at S = {m.S} in {args.cert_root} ({res.get('cert_commit')}): "
        + (res.get("error") or f"certify {fmt(res['t_certify'])}, verify {fmt(res['t_verify'])}, "
                                f"ok {res['verify_ok']}, peak RSS {res['rss_peak_mb']:.0f} MB"))
    return res


# ---------------------------------------------------------------------------
# parent
# ---------------------------------------------------------------------------
BLAS_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


INPROCESS = False  # --inprocess (tests): run the workers here, no fresh interpreter (RSS is then the process's)


def run_worker(part: str, spec: dict, root: Path, timeout: float = 1800.0, blas_threads: int = 1) -> dict:
    """Run one worker in a fresh interpreter importing ``root``; ``blas_threads`` 0 leaves BLAS threading alone."""
    if INPROCESS:
        if Path(root).resolve() != ROOT and part != "cert":
            raise SystemExit("bench_scale: error: --inprocess runs only the current code (not part a's e1baeee)")
        t0 = time.perf_counter()
        try:
            res = json.loads(json.dumps(WORKERS[part](spec)))
        except Exception as exc:  # noqa: BLE001 - as a failed subprocess: recorded, the run goes on
            res = {"error": f"{type(exc).__name__}: {str(exc)[:200]}"}
        res.update(wall=time.perf_counter() - t0, blas_threads="in process")
        return res
    env = dict(os.environ, PYTHONPATH=str(root))
    for k in BLAS_VARS:
        env.pop(k, None)
        if blas_threads > 0:
            env[k] = str(blas_threads)
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", part, json.dumps(spec)]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout, cwd=str(root))
    except subprocess.TimeoutExpired:
        return {"error": f"timeout after {timeout:.0f} s", "wall": time.perf_counter() - t0}
    if proc.returncode != 0:
        return {"error": proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else f"rc {proc.returncode}",
                "wall": time.perf_counter() - t0}
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    res["wall"] = time.perf_counter() - t0
    res["blas_threads"] = blas_threads if blas_threads > 0 else "library default"
    return res


def uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "uptime unavailable"


def num(x, spec: str) -> str:
    return "" if x is None else format(x, spec)


def fmt(t) -> str:
    if t is None:
        return "not run"
    return f"{t * 1e3:.3g} ms" if t < 1 else f"{t:.3g} s"


def part_a(args, log) -> dict:
    old_root = Path(args.old_root)
    if not (old_root / "rcmdp_lp" / "__init__.py").exists():
        raise SystemExit(f"bench_scale: error: {old_root} is not a checkout of {OLD_COMMIT}; create it with "
                         f"`git worktree add --detach {old_root} {OLD_COMMIT}`")
    insts = QUICK_INSTANCES if args.quick else INSTANCES
    if args.instances:
        insts = {k: v for k, v in insts.items() if k in args.instances.split(",")}
    rounds = 1 if args.quick else args.rounds
    results: dict = {}
    for name, inst in insts.items():
        big = inst["S"] * inst["A"] >= 10_000
        rep = {"bellman": 3 if args.quick else (10 if not big else 5),
               "evaluate": 1 if args.quick else (3 if not big else 2), "solve": 1 if args.quick else (3 if not big else 1)}
        # one untimed call of each operation on the instance first, for both versions (the first calls there
        # load size-dependent kernels: 60-80 ms, then 8-9 ms, then 5 ms for the S = 200 evaluation; at S = 1000
        # the best of 2 evaluations was 108-129 ms against 71-83 ms for the best of 6). It costs e1baeee's
        # sparse evaluation and solve (about 40 s) once more per round
        spec = dict(inst, repeat=rep, seed=args.seed, warm_instance=True)
        runs = {"old": [], "now": []}
        for rd in range(rounds):  # interleaved: old, now, old, now ...
            for which, root in (("old", old_root), ("now", ROOT)):
                res = run_worker("a", spec, root, blas_threads=args.blas_threads)
                runs[which].append(res)
                log(f"  (a) {name} round {rd + 1} {which}: " + (res.get("error") or
                    ", ".join(f"{op} {fmt(res[op]['t'])}" for op in ("bellman", "evaluate", "solve") if op in res)
                    + f" [{res['route']}, rss {res['rss_mb']:.0f} MB]"))
        results[name] = {"instance": inst, "runs": runs}
    return results


def summarise_a(res_a: dict) -> list[dict]:
    rows = []
    for name, r in res_a.items():
        for op in ("bellman", "evaluate", "solve_ppi", "solve_mpi"):
            key = "solve" if op.startswith("solve") else op
            t_old = min((x[key]["t"] for x in r["runs"]["old"] if key in x), default=None)
            t_now = min((x[key]["t"] for x in r["runs"]["now"] if key in x), default=None)
            v_old = next((x[key]["value"] for x in r["runs"]["old"] if key in x), None)
            v_now = next((x[key]["value"] for x in r["runs"]["now"] if key in x), None)
            lo, hi = QUOTED[(op, name)]
            ratio = None if (t_old is None or t_now is None) else t_now / t_old
            route_now = next((x.get("route") for x in r["runs"]["now"] if "route" in x), "?")
            route_old = next((x.get("route") for x in r["runs"]["old"] if "route" in x), "?")
            rows.append({"op": op, "instance": name, "S": r["instance"]["S"], "A": r["instance"]["A"],
                         "t_e1baeee": t_old, "t_now": t_now, "now_over_e1baeee": ratio,
                         "quoted_vs_craam": [lo, hi],
                         "inferred_vs_craam": None if ratio is None else [ratio * lo, ratio * hi],
                         "value_diff": None if v_old is None or v_now is None else abs(v_old - v_now),
                         "value_scale": None if v_now is None else abs(v_now),
                         "route_now": route_now, "route_e1baeee": route_old})
    return rows


def part_b(args, log) -> list[dict]:
    sides = [45] if args.quick else [100, 316, 1000]
    if args.sides:
        sides = [int(x) for x in args.sides.split(",")]
    runs = [(s, args.blas_threads) for s in sides]
    if not args.quick and args.blas_threads > 0 and not INPROCESS and not args.sides:
        runs.append((316, 0))  # the same size with BLAS threading left at the library's default
    out = []
    for side, bt in runs:
        spec = {"side": side, "psi": args.psi, "warm": not args.quick, "certify": []}
        res = run_worker("b", spec, ROOT, blas_threads=bt)
        log(f"  (b) side {side}: " + (res.get("error") or
            f"S {res['S']}, build {fmt(res['t_build'])}, robust_evaluate {fmt(res.get('t_eval'))}"
            f" ({res.get('iterations')} it, residual {res.get('residual')}), peak RSS {res['rss_peak_mb']:.0f} MB"
            + (f", certify {fmt(res.get('t_certify'))} verify {fmt(res.get('t_verify'))}" if 't_certify' in res
               else (f", certify: {res['certify_error']}" if 'certify_error' in res else ""))
            + (f"; {res['error']}" if res.get("error") else "")))
        out.append(res)
    if args.certify:
        args.cert_root = args.cert_root or str(ROOT)
        cert = part_cert(args, log)
        cert["certify_row"] = True
        out.append(cert)
    return out


def part_c(args, log) -> dict:
    side = 45 if args.quick else 1000
    res = run_worker("c", {"side": side, "psi": args.psi, "repeat": 3 if args.quick else 20}, ROOT,
                     blas_threads=args.blas_threads)
    if "error" not in res:
        log(f"  (c) side {side}: P @ v {fmt(res['t_matvec'])}, values sweep {fmt(res.get('t_values'))}, "
            f"worst_case rows+values {fmt(res.get('t_rows'))}")
    else:
        log(f"  (c) {res['error']}")
    return res


def figure(res_b: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [x for x in res_b if "S" in x]
    S = np.array([x["S"] for x in ok], dtype=float)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3.6))
    tb = np.array([x["t_build"] for x in ok])
    ax1.loglog(S, tb, "o-", label="build gridworld")
    te = [(s, x["t_eval"]) for s, x in zip(S, ok) if x.get("t_eval") is not None]
    if te:
        ax1.loglog(*zip(*te), "s-", label="robust_evaluate (pi)")
    ax1.loglog(S, tb[-1] * S / S[-1], ":", color="gray", label="slope 1 (O(S))")
    ax1.axhline(120, color="r", lw=0.8, ls="--", label="goal at 1e6: 120 s")
    ax1.plot([1e5], [15], "rv", label="goal at 1e5: 15 s")
    ax1.set_xlabel("states S"); ax1.set_ylabel("seconds"); ax1.legend(fontsize=7); ax1.grid(True, which="both", alpha=0.3)
    rss = np.array([x["rss_peak_mb"] for x in ok]) / 1024
    ax2.loglog(S, rss, "o-", label="peak RSS (process)")
    ax2.loglog(S, np.array([x["rss_peak_mb"] - x["rss_import_mb"] for x in ok]) / 1024, "s-",
               label="peak RSS minus after import")
    ax2.loglog(S, [x["nnz"] * 12 / 2**30 for x in ok], ":", color="gray", label="12 bytes x nnz(P)")
    ax2.axhline(4, color="r", lw=0.8, ls="--", label="goal: 4 GB")
    ax2.set_xlabel("states S"); ax2.set_ylabel("GB"); ax2.legend(fontsize=7); ax2.grid(True, which="both", alpha=0.3)
    fig.suptitle("gridworld (A = 4, <= 3 next states): time and memory against S", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(path: Path, meta: dict, rows_a, res_b, res_c, res_p=()) -> str:
    L = [f"# bench_scale results ({meta['date']}, code at {meta.get('commit', '?')})", "", f"Machine: {meta['machine']}; BLAS threads of the "
         f"workers: {meta.get('blas_threads')} (OPENBLAS/OMP/MKL_NUM_THREADS)", "",
         f"Load before: `{meta['uptime_before']}`", f"Load after: `{meta['uptime_after']}`", ""]
    if rows_a:
        L += ["## (a) The CRAAM table (CRAAM times INFERRED, not measured)", "",
              f"CRAAM is not installed. The issue's ratios were measured against this library at {OLD_COMMIT}; "
              f"both versions were timed here side by side (best of the runs, interleaved subprocesses) and "
              f"ratio_vs_CRAAM = (t_now / t_{OLD_COMMIT}) x quoted range.", "",
              "| operation | instance | t e1baeee | t now | now / e1baeee | quoted vs CRAAM | inferred vs CRAAM | goal <= 1 | route now | value diff |",
              "|---|---|---|---|---|---|---|---|---|---|"]
        for x in rows_a:
            inf = x["inferred_vs_craam"]
            met = "n/a" if inf is None else ("met" if inf[1] <= 1.0 else ("partly" if inf[0] <= 1.0 else "NOT met"))
            L.append(f"| {OPS[x['op']]} | {x['instance']} (S={x['S']}, A={x['A']}) | {fmt(x['t_e1baeee'])} | "
                     f"{fmt(x['t_now'])} | {num(x['now_over_e1baeee'], '.3g')} | "
                     f"{x['quoted_vs_craam'][0]:g}-{x['quoted_vs_craam'][1]:g} | "
                     f"{'' if inf is None else num(inf[0], '.3g') + '-' + num(inf[1], '.3g')} | {met} | {x['route_now']} | "
                     f"{num(x['value_diff'], '.1e')} |")
        L.append("")
    if res_b:
        L += ["## (b) Gridworld: build and robust_evaluate (pi) of a randomised policy, each in a fresh process", "",
              "| S | nnz(P) | radius | BLAS threads | build | robust_evaluate | iterations | residual | peak RSS | goal |",
              "|---|---|---|---|---|---|---|---|---|---|"]
        goals = {10**4: "", 99856: "evaluate < 15 s", 10**6: "evaluate < 120 s, RSS < 4 GB"}
        for x in res_b:
            if x.get("certify_row"):
                continue
            if "S" not in x:
                L.append(f"| ? | | | | | {x.get('error')} | | | | |")
                continue
            te = x.get("t_eval")
            g = goals.get(x["S"], "")
            if te is not None and g:
                ok = (te < 15) if x["S"] == 99856 else (te < 120 and x["rss_peak_mb"] < 4096)
                g += " (met)" if ok else " (NOT met)"
            L.append(f"| {x['S']} | {x['nnz']} | {x['psi']:.3g} | {x.get('blas_threads')} | {fmt(x['t_build'])} | "
                     f"{fmt(te) if te is not None else 'not run: ' + x.get('error', '')} | {x.get('iterations', '')} | "
                     f"{num(x.get('residual'), '.1e')} | {x['rss_peak_mb'] / 1024:.2f} GB | {g} |")
        L.append("")
        cert = [x for x in res_b if x.get("certify_row")]
        if not cert:
            L.append("certify / verify at S = 99856: not run (--no-certify given)")
        for x in cert:
            where = f"in {x.get('cert_root')} at {x.get('cert_commit')}"
            if "t_certify" in x:
                ok = x["t_certify"] < 120 and x["t_verify"] < 120
                L.append(f"certify / verify (float-bracket route) at S = {x['S']} {where}: certify "
                         f"{fmt(x['t_certify'])}, verify {fmt(x['t_verify'])} (goal: each < 2 min: "
                         f"{'met' if ok else 'NOT met'}), verify ok: {x.get('verify_ok')}, verdict "
                         f"{x.get('verdict')} (route {x.get('route')}), peak RSS {x['rss_peak_mb'] / 1024:.2f} GB")
            else:
                L.append(f"certify / verify at S = 99856: not run ({x.get('error')}) {where}")
        L.append("")
    if res_c:
        L += ["## (c) One robust Bellman sweep on sparse rows vs one sparse mat-vec", ""]
        if "error" in res_c:
            L.append(f"not run: {res_c['error']}")
        else:
            tv, tr, tm = res_c.get("t_values"), res_c.get("t_rows"), res_c["t_matvec"]
            L += [f"Gridworld S = {res_c['S']}, nnz = {res_c['nnz']}, L1 radius {res_c['psi']:.3g} "
                  f"(numba threads {res_c.get('numba_threads')}; scipy's mat-vec is single-threaded).", "",
                  "| operation | time | / P @ v | goal |", "|---|---|---|---|",
                  f"| P @ v (scipy CSR) | {fmt(tm)} | 1 | |",
                  f"| robust Bellman sweep, values only (L1Ball.worst_values_csr) | {fmt(tv)} | "
                  f"{'' if tv is None else f'{tv / tm:.2f}'} | <= 5x{'' if tv is None else (' (met)' if tv / tm <= 5 else ' (NOT met)')} |",
                  f"| worst_case(P, v, L1Ball): rows and values | {fmt(tr)} | {'' if tr is None else f'{tr / tm:.2f}'} | |"]
        L.append("")
    if res_p:
        L += ["## (p) Profiles of robust_evaluate (pi), top entries by own time", ""]
        for x in res_p:
            L += [f"### {x.get('what')} S = {x.get('S')}, BLAS threads {x.get('blas_threads')}: "
                  f"{fmt(x.get('t')) if x.get('t') is not None else x.get('error')}", "", "```",
                  (x.get("profile") or "").strip(), "```", ""]
    text = "\n".join(L)
    path.write_text(text)
    return text


def main(argv: list[str] | None = None) -> None:
    global INPROCESS
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small sizes (a test runs this)")
    ap.add_argument("--parts", default="abc",
                    help="which parts to run (letters of a, b, c; v: only the certify/verify row of b; p: profiles)")
    ap.add_argument("--old-root", default="/tmp/e1b", help=f"a checkout of {OLD_COMMIT} for part (a)")
    ap.add_argument("--sides", default=None, help="comma-separated gridworld sides of (b) (default 100,316,1000)")
    ap.add_argument("--instances", default=None, help="comma-separated instances of (a) (default: all three)")
    ap.add_argument("--rounds", type=int, default=2, help="interleaved rounds per instance in (a)")
    ap.add_argument("--psi", default="hoeffding", help="L1 radius of (b), (c): 'hoeffding' (n=100, delta 0.9) or a number")
    ap.add_argument("--blas-threads", type=int, default=1,
                    help="OPENBLAS/OMP/MKL_NUM_THREADS of the workers (default 1; 0: the library default)")
    ap.add_argument("--cert-root", default=None,
                    help="a tree whose certify/verify support sparse models (part b's certify row; default: this one)")
    ap.add_argument("--no-certify", dest="certify", action="store_false")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="results directory (default validation/results/scale; --quick: none)")
    ap.add_argument("--inprocess", action="store_true", help="run parts b, c in this process (tests)")
    ap.add_argument("--replot", default=None, metavar="RESULTS.json",
                    help="redraw the figure of a results file (next to it) and exit")
    ap.add_argument("--worker", nargs=2, metavar=("PART", "SPEC"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    INPROCESS = bool(args.inprocess)
    if args.worker:
        part, spec = args.worker
        print(json.dumps(WORKERS[part](json.loads(spec))))
        return
    if args.replot:
        f = Path(args.replot)
        res_b = json.loads(f.read_text())["b"]
        figure([x for x in res_b if x.get("blas_threads") != "library default" and not x.get("certify_row")],
               f.with_name(f.stem.replace("results", "scale") + ".png"))
        return
    if args.psi != "hoeffding":
        args.psi = float(args.psi)
    out = Path(args.out) if args.out else (None if args.quick else HERE / "results" / "scale")
    lines: list[str] = []

    def log(s: str) -> None:
        print(s, flush=True)
        lines.append(s)

    meta = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                       f"{platform.system()} {platform.release()}, Python {platform.python_version()}, numpy {np.__version__}",
            "uptime_before": uptime(),
            "commit": subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                                     text=True).stdout.strip()}
    meta["blas_threads"] = args.blas_threads if args.blas_threads > 0 else "library default"
    log(f"bench_scale: {meta['machine']}; BLAS threads of the workers: {meta['blas_threads']}; "
        f"load: {meta['uptime_before']}")
    res_a = part_a(args, log) if "a" in args.parts else {}
    rows_a = summarise_a(res_a) if res_a else []
    res_b = part_b(args, log) if "b" in args.parts else []
    if "v" in args.parts and "b" not in args.parts:  # only the certify / verify row of (b)
        args.cert_root = args.cert_root or str(ROOT)
        res_b = [dict(part_cert(args, log), certify_row=True)]
    res_c = part_c(args, log) if "c" in args.parts else {}
    res_p = part_prof(args, log) if "p" in args.parts else []
    meta["uptime_after"] = uptime()
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        tag = "_" + "".join(sorted(args.parts)) + ("" if not args.quick else "_quick")
        (out / f"results{tag}.json").write_text(json.dumps(
            {"meta": meta, "a": rows_a, "a_runs": res_a, "b": res_b, "c": res_c, "p": res_p}, indent=1, default=str))
        if any(not x.get("certify_row") for x in res_b):
            figure([x for x in res_b if x.get("blas_threads") != "library default" and not x.get("certify_row")],
                   out / f"scale{tag}.png")
        text = write_report(out / f"results{tag}.md", meta, rows_a, res_b, res_c, res_p)
    else:
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            text = write_report(Path(tmp) / "r.md", meta, rows_a, res_b, res_c, res_p)
    print(text)


if __name__ == "__main__":
    main()
