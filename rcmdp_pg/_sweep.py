"""Sweeps of seeds x variants x domains: joblib processes by default, a Dask cluster on request, resumable.

A *run* is one ``(domain, seed, variant)``: draw the data of ``seed``
(``n`` samples per ``(s, a)``), choose the binding budget of
:func:`rcmdp_pg.study.choose_budget`, train ``variant`` with
:func:`rcmdp_pg.train` and evaluate the policy exactly (nominal, true and
worst-case cost and constraint values, certified verdict against ``d0``).
A run is a pure function of its :class:`RunSpec` (the exact gradient uses no
randomness, the data is seeded), so the serial, the joblib and the Dask
executions give bit-identical numbers.

Incremental and resumable: the parent process writes one JSON per finished
run, ``<out_dir>/runs/<key>.json``, atomically
(``rcmdp_lp._io.atomic_write_text``), as soon as it arrives, and appends a
line to ``<out_dir>/sweep.log``. A rerun skips every run whose file exists and
holds the same spec, so an interrupted sweep only computes what is missing.

References
----------
docs/sets.md, docs/policy_gradient.md and docs/domains.md; the paper, Section 4.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import os
import time
from dataclasses import MISSING, dataclass, fields
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np

from rcmdp_lp import evaluate, robust_evaluate
from rcmdp_lp._validation import check_choice

from ._config import VARIANTS
from ._train import train

__all__ = ["RunSpec", "SweepResult", "run_one", "sweep", "execute", "make_specs", "comparable", "RUN_FORMAT",
           "MAX_SEEDS", "MAX_JOBS"]

#: Most seeds one sweep takes (each is a full training run per variant and domain); also ``rcmdp sweep --seeds``.
MAX_SEEDS = 100_000
#: Most worker processes (``jobs``, ``--jobs``); a sweep never starts more workers than it has runs to compute.
MAX_JOBS = 256

RUN_FORMAT = "rcmdp-sweep-run-v2"  # v2: the reference runs use the relative default tol and keep it
#: Fields of a run record that depend on timing or the machine, excluded by :func:`comparable`.
VOLATILE = ("seconds", "cpu_seconds", "train_seconds", "pid")


@dataclass(frozen=True, eq=False)
class RunSpec:
    """Everything one run depends on (JSON-ready).

    Attributes
    ----------
    domain : str
    domain_kwargs : dict
    seed : int
        Seeds the data (``Domain.sample_counts(n, rng=seed)``).
    variant : str
    n, iterations : int
    delta, budget_position, budget_margin : float
    gradient : str
    pg : dict
        :class:`rcmdp_pg.PGConfig` fields.
    algorithm : str, default "auto"
        ``"auto"``: the study's default row of ``variant`` (the epigraph
        solver for constrained variants; the non-robust constrained baseline
        against the nominal-scale budget). Otherwise a robust-constrained
        comparison row of :data:`rcmdp_pg.study.COMPARE_ALGORITHMS`, or
        ``"reference"`` (with ``variant="robust-constrained"``): the
        certified reference bracket :func:`rcmdp_lp.reference_optimum` with
        a ``reference_time`` seconds limit.
    reference_time : float, default 0
    """

    domain: str
    domain_kwargs: dict
    seed: int
    variant: str
    n: int
    delta: float
    iterations: int
    gradient: str
    pg: dict
    budget_position: float
    budget_margin: float
    algorithm: str = "auto"
    reference_time: float = 0.0

    @property
    def key(self) -> str:
        """File stem ``<domain>__seed<seed>__<variant>[@<algorithm>][__pos<position>]``."""
        k = f"{self.domain}__seed{self.seed}__{self.variant}"
        if self.algorithm != "auto":
            k += f"@{self.algorithm}"
        if self.budget_position != 0.5:
            k += f"__pos{self.budget_position:.6g}"
        return k

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "RunSpec":
        """Inverse of :meth:`to_dict`; a missing or unknown key is a ``ValueError`` (the values are checked by
        :func:`run_one` through :class:`rcmdp_pg.study.StudyConfig`)."""
        if not isinstance(d, dict):
            raise ValueError(f"`spec` must be a dict of RunSpec fields, got {type(d).__name__}")
        names = [f.name for f in fields(cls)]
        required = [f.name for f in fields(cls) if f.default is MISSING and f.default_factory is MISSING]
        unknown = sorted(str(k) for k in d if k not in names)
        missing = [k for k in required if k not in d]
        if unknown or missing:
            what = "; ".join(([f"unknown field(s) {unknown}"] if unknown else [])
                             + ([f"missing field(s) {missing}"] if missing else []))
            raise ValueError(f"`spec` has {what}; expected the fields {names}")
        return cls(**d)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, RunSpec) and self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]



def policy_evaluations(est: Any, true: Any, pi: np.ndarray) -> dict[str, float]:
    """The six values every study and sweep row reports for a policy: nominal, true and robust, cost and constraint.

    ``est`` is the estimated model (nominal and robust values), ``true`` the
    true model (with the estimate's budget).
    """
    return {
        "nominal_cost": evaluate(est, pi).value,
        "true_cost": evaluate(true, pi).value,
        "robust_cost": robust_evaluate(est, pi, method="pi").value,
        "nominal_constraint": evaluate(est, pi, which="constraint").value,
        "true_constraint": evaluate(true, pi, which="constraint").value,
        "robust_constraint": robust_evaluate(est, pi, which="constraint", method="pi").value,
    }


def rows_csv(rows: list[dict[str, Any]]) -> str:
    """CSV text of a list of flat dicts (header from the first; floats as their exact ``repr``)."""
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()

def make_specs(
    domains: Iterable[str] = ("inventory",),
    seeds: Iterable[int] = (0,),
    variants: Iterable[str] = VARIANTS,
    *,
    quick: bool = False,
    **overrides: Any,
) -> list[RunSpec]:
    """The runs of a sweep: every domain x seed x variant, with the study's settings.

    Parameters
    ----------
    domains : str or iterable of str
        Names of :data:`rcmdp_pg.study.DOMAIN_NAMES` (hyphens accepted).
    seeds : int or iterable of int
        Non-negative, at most :data:`MAX_SEEDS` (100,000) of them; a
        ``range`` is counted without being listed.
    variants : str or iterable of str
    quick : bool, default False
        Use the quick study settings (smaller domains).
    **overrides
        :class:`rcmdp_pg.study.StudyConfig` fields (e.g. ``iterations=500``,
        ``domain_kwargs={...}`` applied to every domain).

    Examples
    --------
    >>> from rcmdp_pg._sweep import make_specs
    >>> [s.key for s in make_specs(["river-swim"], [0, 1], ["robust-constrained"])]
    ['river_swim__seed0__robust-constrained', 'river_swim__seed1__robust-constrained']
    """
    from .study import default_config

    doms = _names(domains, "domains")
    seeds = seed_list(seeds)
    variants = _names(variants, "variants")
    if not doms or not seeds or not variants:
        raise ValueError(f"`domains`, `seeds` and `variants` must be non-empty, got {doms!r}, {seeds!r}, {variants!r}")
    for v in variants:
        check_choice(v, "variants", VARIANTS)
    specs = []
    for d in doms:
        for seed in seeds:
            cfg = default_config(d, quick=quick, seed=seed, **overrides)
            for v in variants:
                specs.append(RunSpec(domain=cfg.domain, domain_kwargs=dict(cfg.domain_kwargs), seed=cfg.seed,
                                     variant=v, n=cfg.n, delta=cfg.delta, iterations=cfg.iterations,
                                     gradient=cfg.gradient, pg=dict(cfg.pg), budget_position=cfg.budget_position,
                                     budget_margin=cfg.budget_margin))
    keys = [s.key for s in specs]
    if len(set(keys)) != len(keys):
        dup = sorted({k for k in keys if keys.count(k) > 1})
        raise ValueError(f"`seeds`/`variants`/`domains` contain duplicates: {dup}")
    return specs


def _items(x: Any, name: str, limit: int, expected: str = "an iterable") -> list:
    """The items of an iterable argument, at most ``limit`` of them (a generator is not exhausted beyond that)."""
    try:
        it = iter(x)
    except TypeError:
        raise ValueError(f"`{name}` must be {expected}, got {type(x).__name__}") from None
    out = list(itertools.islice(it, limit + 1))
    if len(out) > limit:
        raise ValueError(f"`{name}` must hold at most {limit:,} entries, got more")
    return out


def _names(x: Any, name: str) -> list:
    """A name or an iterable of names (str) as a list."""
    vals = [x] if isinstance(x, str) else _items(x, name, 1000, "a name (str) or an iterable of names")
    bad = next((v for v in vals if not isinstance(v, str)), None)
    if bad is not None:
        raise ValueError(f"`{name}` must be a name or an iterable of names (str), got an entry {bad!r:.60}")
    return vals


def seed_list(seeds: Any, name: str = "seeds") -> list[int]:
    """An int or an iterable of at most :data:`MAX_SEEDS` non-negative ints, as a list (``ValueError`` otherwise)."""
    if isinstance(seeds, (int, np.integer)) and not isinstance(seeds, (bool, np.bool_)):
        seeds = [seeds]
    if isinstance(seeds, (str, bytes)):
        raise ValueError(f"`{name}` must be an int or an iterable of ints, got {seeds!r:.60}")
    n = len(seeds) if isinstance(seeds, range) else None  # a range is counted, not listed
    if n is not None and n > MAX_SEEDS:
        raise ValueError(f"`{name}` must hold at most {MAX_SEEDS:,} seeds, got {n:,}")
    try:
        vals = _items(seeds, name, MAX_SEEDS, "an int or an iterable of ints")
    except ValueError as exc:
        raise ValueError(str(exc).replace("entries", "seeds")) from None
    for v in vals:
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or not 0 <= v <= 2**63 - 1:
            raise ValueError(f"`{name}` must be non-negative integers below 2**63, got an entry {v!r:.60}")
    return [int(v) for v in vals]


def check_jobs(jobs: Any) -> None:
    """``jobs`` must be None or an integer from 1 to :data:`MAX_JOBS`."""
    if jobs is not None and (isinstance(jobs, (bool, np.bool_)) or not isinstance(jobs, (int, np.integer))
                             or not 1 <= jobs <= MAX_JOBS):
        raise ValueError(f"`jobs` must be a positive integer (at most {MAX_JOBS}) or None, got {jobs!r:.60}")


def check_out_dir(out_dir: Any, name: str = "out_dir") -> Path:
    """``out_dir`` (str or os.PathLike) as a Path; ``ValueError`` for anything else (None, numbers, bytes)."""
    if isinstance(out_dir, str) and out_dir:
        return Path(out_dir)
    if not isinstance(out_dir, (str, bytes)) and isinstance(out_dir, os.PathLike):
        p = os.fspath(out_dir)
        if isinstance(p, str) and p:
            return Path(p)
    raise ValueError(f"`{name}` must be a directory path (str or os.PathLike), got {out_dir!r:.60}")


#: Per-process cache of the data of the last few (domain, seed, ...) of :func:`run_one` (the budget sweep
#: runs many rows on the same data).
_DATA_CACHE: dict[str, Any] = {}


def _data(cfg: Any) -> Any:
    from .study import study_data

    key = json.dumps({k: v for k, v in cfg.to_dict().items()
                      if k in ("domain", "domain_kwargs", "n", "delta", "seed", "budget_position")}, sort_keys=True)
    if key not in _DATA_CACHE:
        if len(_DATA_CACHE) >= 8:
            _DATA_CACHE.pop(next(iter(_DATA_CACHE)))
        _DATA_CACHE[key] = study_data(cfg)
    return _DATA_CACHE[key]


def run_one(spec: RunSpec | dict) -> dict[str, Any]:
    """Compute one run (module docstring); returns its JSON-ready record.

    The record holds the spec, the budget choice (robust and nominal scale),
    the training outcome (``lam``, ``status``, the policy), the exact values
    and the certified brackets of both values (``cost_upper`` is the
    certified ``vhat``); for ``algorithm="reference"`` the bracket and its
    certified policy's values instead. ``seconds`` (wall), ``cpu_seconds``
    (this process's CPU time), ``train_seconds`` and ``pid`` are the only
    volatile fields.

    Examples
    --------
    >>> from rcmdp_pg._sweep import make_specs, run_one
    >>> rec = run_one(make_specs(["inventory"], [0], ["robust-constrained"], quick=True, iterations=50)[0])
    >>> rec["robust_constraint"] <= rec["d0"] or rec["verdict"] == "violates"
    True
    """
    from .study import StudyConfig, _certify_fn
    from .study.config import train_specs

    t0, c0 = time.perf_counter(), time.process_time()
    if isinstance(spec, dict):
        spec = RunSpec.from_dict(spec)
    if not isinstance(spec, RunSpec):
        raise ValueError(f"`spec` must be a RunSpec or dict, got {type(spec).__name__}")
    alg = spec.algorithm
    compare = () if alg in ("auto", "reference") else (alg,)
    cfg = StudyConfig(domain=spec.domain, domain_kwargs=spec.domain_kwargs, n=spec.n, delta=spec.delta,
                      seed=spec.seed, variants=(spec.variant,), gradient=spec.gradient,
                      iterations=spec.iterations, pg=spec.pg, budget_position=spec.budget_position,
                      budget_margin=spec.budget_margin, compare=compare)
    _, _, est, true_b, b = _data(cfg)
    rec: dict[str, Any] = {
        "format": RUN_FORMAT, "key": spec.key, "spec": spec.to_dict(), "d0": b.d0, "u_lo": b.u_lo, "u_hi": b.u_hi,
        "nominal_d0": b.nominal_d0, "nominal_lo": b.nominal_lo, "nominal_hi": b.nominal_hi,
        "radius": float(np.max(est.radius)), "model_digest": est.digest(),
    }
    if alg == "reference":
        from rcmdp_lp import reference_optimum

        # no second process for the exact pass: the sweep's runs already take the cores
        ref = reference_optimum(est, time_limit=spec.reference_time, exact_worker=False)
        rec.update({"reference_lower": float(ref.lower), "reference_upper": float(ref.upper),
                    "reference_status": ref.status, "reference_tol": float(ref.tol), "policy": None})
        if ref.policy is not None and math.isfinite(ref.upper):
            pi = np.asarray(ref.policy)
            rec.update({"true_cost": evaluate(true_b, pi).value,
                        "true_constraint": evaluate(true_b, pi, which="constraint").value,
                        "robust_constraint": robust_evaluate(est, pi, which="constraint", method="pi").value,
                        "policy": pi.tolist()})
        rec["train_seconds"] = 0.0
        rec["pid"] = os.getpid()
        rec["seconds"] = time.perf_counter() - t0
        rec["cpu_seconds"] = time.process_time() - c0
        return rec
    sp = next(x for x in train_specs(cfg, b) if (x.name == spec.variant if alg == "auto" else x.algorithm == alg))
    m = est if not math.isfinite(sp.budget) or sp.budget == b.d0 else est.replace(budget=sp.budget)
    res = train(m, variant=sp.variant, gradient=sp.gradient, config=sp.config, rng=cfg.seed,
                algorithm=sp.train_algorithm)
    pi = res.policy
    rec.update({
        "algorithm": sp.algorithm,
        "train_budget": sp.budget if math.isfinite(sp.budget) else None,  # None: unconstrained (JSON-exact)
        "lam": float(res.lam),
        "status": res.status,
        "iterations": int(res.iterations),
        **policy_evaluations(est, true_b, pi),
    })
    rec["meets_float"] = bool(rec["robust_constraint"] <= b.d0)
    certify = _certify_fn()
    if certify is not None:
        c = certify(est, pi, which="constraint")
        k = certify(est, pi, which="cost")
        rec["verdict"] = c.verdict
        rec["constraint_upper"] = float(c.upper)
        rec["constraint_lower"] = float(c.lower)
        rec["cost_upper"] = float(k.upper)
        rec["cost_lower"] = float(k.lower)
    else:
        rec["verdict"] = "unavailable"
        rec["constraint_upper"] = rec["constraint_lower"] = rec["cost_upper"] = rec["cost_lower"] = math.nan
    rec["policy"] = np.asarray(pi).tolist()
    rec["train_seconds"] = float(res.seconds)
    rec["pid"] = os.getpid()
    rec["seconds"] = time.perf_counter() - t0
    rec["cpu_seconds"] = time.process_time() - c0
    return rec


def comparable(record: dict[str, Any]) -> dict[str, Any]:
    """The record without its volatile fields (:data:`VOLATILE`): equal for equal specs on any backend."""
    return {k: v for k, v in record.items() if k not in VOLATILE}


# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class SweepResult:
    """Outcome of :func:`sweep`.

    Attributes
    ----------
    records : tuple of dict
        One record per run (:func:`run_one`), sorted by key, including the
        runs skipped because their file already existed.
    computed : tuple of str
        Keys computed by this call.
    skipped : tuple of str
        Keys whose result file was reused (resume).
    backend : str
        ``"serial"``, ``"joblib(n_jobs=N)"`` or ``"dask(<address>)"``.
    out_dir : str
    seconds : float
    """

    records: tuple
    computed: tuple
    skipped: tuple
    backend: str
    out_dir: str
    seconds: float

    def summary_rows(self) -> list[dict[str, Any]]:
        """Per domain and variant over the seeds: mean and standard deviation of the exact values.

        The standard deviation (``ddof=1``) is NaN for a single seed (None in the JSON, ``n/a`` in the
        Markdown table): one run measures no spread.
        """
        groups: dict[tuple[str, str], list[dict]] = {}
        for r in self.records:
            groups.setdefault((r["spec"]["domain"], r["spec"]["variant"]), []).append(r)
        rows = []
        order = {v: i for i, v in enumerate(VARIANTS)}
        for (dom, var), rs in sorted(groups.items(), key=lambda kv: (kv[0][0], order.get(kv[0][1], 99))):
            def ms(key: str, sign: float = 1.0) -> tuple[float, float]:
                x = sign * np.array([r[key] for r in rs], dtype=float)
                return float(x.mean()), float(x.std(ddof=1)) if x.size > 1 else math.nan  # one seed: no spread

            row: dict[str, Any] = {"domain": dom, "variant": var, "seeds": len(rs)}
            for key, name, sign in (("true_cost", "true_return", -1.0), ("robust_cost", "worst_case_return", -1.0),
                                    ("true_constraint", "true_constraint", 1.0),
                                    ("robust_constraint", "worst_case_constraint", 1.0)):
                row[f"{name}_mean"], row[f"{name}_sd"] = ms(key, sign)
            row["certified_meets"] = float(np.mean([r["verdict"] == "meets" for r in rs]))
            row["true_meets"] = float(np.mean([r["true_constraint"] <= r["d0"] for r in rs]))
            rows.append(row)
        return rows

    def claims_rows(self) -> list[dict[str, Any]]:
        """The paper's three claims per domain and seed (where the three paper variants were run).

        ``nonrobust_higher_return``: the non-robust unconstrained policy's exact
        true-model return exceeds both robust policies'; ``rc_beats_ru``:
        robust-constrained's exceeds robust-unconstrained's (by more than
        rounding, :func:`rcmdp_pg.study._common._clearly_above`: a tie is not
        higher); ``rc_meets``: the robust-constrained certificate says "meets" d0.
        """
        from .study._common import _clearly_above

        by: dict[tuple[str, int], dict[str, dict]] = {}
        for r in self.records:
            by.setdefault((r["spec"]["domain"], r["spec"]["seed"]), {})[r["spec"]["variant"]] = r
        rows = []
        for (dom, seed), vs in sorted(by.items()):
            if not {"nonrobust-unconstrained", "robust-unconstrained", "robust-constrained"} <= set(vs):
                continue
            a, b, c = (-vs[v]["true_cost"] for v in ("nonrobust-unconstrained", "robust-unconstrained",
                                                     "robust-constrained"))
            rows.append({"domain": dom, "seed": seed, "nonrobust_higher_return": _clearly_above(a, b, c),
                         "rc_beats_ru": _clearly_above(c, b), "rc_meets": vs["robust-constrained"]["verdict"] == "meets",
                         "return_nu": a, "return_ru": b, "return_rc": c})
        return rows

    def claims_markdown(self) -> str:
        """Per domain: in how many seeds each of the paper's claims held."""
        rows = self.claims_rows()
        lines = ["| domain | seeds | non-robust unconstrained has the highest true return | robust-constrained beats "
                 "robust-unconstrained | robust-constrained certified to meet d0 |", "|---|---|---|---|---|"]
        for dom in sorted({r["domain"] for r in rows}):
            rs = [r for r in rows if r["domain"] == dom]
            n = len(rs)
            cnt = [sum(r[k] for r in rs) for k in ("nonrobust_higher_return", "rc_beats_ru", "rc_meets")]
            lines.append(f"| {dom} | {n} | {cnt[0]}/{n} | {cnt[1]}/{n} | {cnt[2]}/{n} |")
        return "\n".join(lines) + "\n"

    def summary_csv(self) -> str:
        return rows_csv(self.summary_rows())

    def summary_markdown(self) -> str:
        rows = self.summary_rows()
        head = ("| domain | variant | seeds | return, true (mean ± sd) | return, worst case | constraint, true | "
                "constraint, worst case | certified meets d0 | true model meets d0 |")
        lines = [head, "|" + "---|" * 9]

        def pm(r: dict[str, Any], name: str) -> str:
            sd = r[f"{name}_sd"]
            return f"{r[f'{name}_mean']:.3f} ± " + (f"{sd:.3f}" if math.isfinite(sd) else "n/a")

        for r in rows:
            lines.append(
                f"| {r['domain']} | {r['variant']} | {r['seeds']} "
                f"| {pm(r, 'true_return')} | {pm(r, 'worst_case_return')} "
                f"| {pm(r, 'true_constraint')} | {pm(r, 'worst_case_constraint')} "
                f"| {100 * r['certified_meets']:.0f}% | {100 * r['true_meets']:.0f}% |")
        return "\n".join(lines) + "\n"


def _load_existing(path: Path, spec: RunSpec) -> dict[str, Any] | None:
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(rec, dict) or rec.get("format") != RUN_FORMAT or rec.get("spec") != spec.to_dict():
        return None
    return rec


def _iter_serial(specs: list[RunSpec]) -> Iterator[dict[str, Any]]:
    for s in specs:
        yield run_one(s)


def _iter_joblib(specs: list[RunSpec], jobs: int) -> Iterator[dict[str, Any]]:
    from joblib import Parallel, delayed

    par = Parallel(n_jobs=jobs, backend="loky", return_as="generator_unordered")
    yield from par(delayed(run_one)(s.to_dict()) for s in specs)


def _dask_client(scheduler: Any):
    try:
        from dask.distributed import Client
    except ImportError as exc:
        raise ImportError(
            "running a sweep on a Dask cluster (`scheduler`/--scheduler) needs dask.distributed, which is not "
            "installed: pip install 'dask[distributed]'"
        ) from exc
    if isinstance(scheduler, Client):
        return scheduler, False
    if not isinstance(scheduler, str) or not scheduler:
        raise ValueError(
            f"`scheduler` must be a scheduler address such as 'tcp://host:8786' or a Client, got {scheduler!r}")
    return Client(scheduler, timeout="30s"), True


def _address(client: Any) -> str:
    try:
        return str(client.scheduler.address)
    except AttributeError:  # pragma: no cover - depends on the distributed version
        return "?"


def _iter_dask(specs: list[RunSpec], client: Any) -> Iterator[dict[str, Any]]:
    from dask.distributed import as_completed

    futs = client.map(run_one, [s.to_dict() for s in specs], key=[f"rcmdp-run-{s.key}" for s in specs], pure=False)
    for fut in as_completed(futs):
        yield fut.result()


def execute(specs: list[RunSpec], out: Path, *, jobs: int | None = None, scheduler: Any = None,
            progress: Any = None, desc: str = "rcmdp sweep") -> tuple[dict[str, dict], list[str], tuple, str]:
    """Run the specs that have no result file yet under ``out/runs`` (resumable); returns what was done.

    Returns ``(records by key, keys computed now, keys reused, backend)``.
    One JSON per finished run is written atomically as soon as it arrives,
    and a line appended to ``out/sweep.log``.
    """
    from rcmdp_lp._io import atomic_write_text

    from .study import _jsonable, _Progress

    check_jobs(jobs)
    if not isinstance(specs, (list, tuple)) or not all(isinstance(s, RunSpec) for s in specs):
        raise ValueError(f"`specs` must be a list of RunSpec, got {type(specs).__name__}")
    out = check_out_dir(out, "out")
    runs = out / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    done: dict[str, dict] = {}
    todo: list[RunSpec] = []
    for s in specs:
        rec = _load_existing(runs / f"{s.key}.json", s)
        if rec is None:
            todo.append(s)
        else:
            done[s.key] = rec
    skipped = tuple(sorted(done))
    client, own = (None, False)
    if scheduler is not None:
        client, own = _dask_client(scheduler)
        backend = f"dask({_address(client)})"
    else:
        n_jobs = (os.cpu_count() or 1) if jobs is None else int(jobs)
        n_jobs = max(1, min(n_jobs, len(todo), MAX_JOBS))  # never more workers than runs to compute
        backend = "serial" if n_jobs == 1 or len(todo) <= 1 else f"joblib(n_jobs={n_jobs})"
    prog = _Progress(len(todo), progress, desc)
    prog.begin(f"{len(todo)} run(s) on {backend}")
    computed: list[str] = []
    log = out / "sweep.log"
    try:
        if not todo:
            it: Iterator[dict] = iter(())
        elif client is not None:
            it = _iter_dask(todo, client)
        elif backend == "serial":
            it = _iter_serial(todo)
        else:
            it = _iter_joblib(todo, n_jobs)
        for rec in it:
            atomic_write_text(runs / f"{rec['key']}.json", json.dumps(_jsonable(rec), allow_nan=False) + "\n")
            with open(log, "a", encoding="utf-8") as fh:
                fh.write(f"computed {rec['key']} {rec['seconds']:.3f}s backend={backend}\n")
            done[rec["key"]] = rec
            computed.append(rec["key"])
            prog.step(f"{rec['key']}: verdict {rec.get('verdict', rec.get('reference_status'))}, true return "
                      f"{-rec.get('true_cost', math.nan):.3f}")
    finally:
        prog.close()
        if own and client is not None:
            client.close()
    for k in skipped:
        with open(log, "a", encoding="utf-8") as fh:
            fh.write(f"skipped {k} (result file present)\n")
    return done, computed, skipped, backend


def sweep(
    domains: Iterable[str] = ("inventory",),
    seeds: Iterable[int] = (0,),
    variants: Iterable[str] = VARIANTS,
    *,
    out_dir: Any,
    jobs: int | None = None,
    scheduler: Any = None,
    quick: bool = False,
    progress: Any = None,
    **overrides: Any,
) -> SweepResult:
    """Run every domain x seed x variant (module docstring); resumable and incremental.

    Parameters
    ----------
    domains, seeds, variants
        As :func:`make_specs` (at most :data:`MAX_SEEDS` seeds, 100,000).
    out_dir : str or os.PathLike
        Results directory (created): ``runs/<key>.json`` per run,
        ``sweep.log``, ``sweep_summary.csv`` / ``.md`` and ``sweep.json``.
    jobs : int, optional
        Worker processes for joblib (loky backend), at most :data:`MAX_JOBS`
        (256). None: ``os.cpu_count()``; 1: serial, in this process. Never
        more workers than runs to compute (2 runs: 2 processes at most).
    scheduler : str or dask.distributed.Client, optional
        Run on this Dask cluster instead (address ``tcp://host:port``);
        needs ``dask.distributed`` (ImportError with the install hint
        otherwise). A Client passed in is not closed.
    quick : bool, default False
        Quick study settings (:func:`rcmdp_pg.study.default_config`).
    progress : None, bool or callable
        As :func:`rcmdp_pg.study.run_study`.
    **overrides
        :class:`rcmdp_pg.study.StudyConfig` fields.

    Returns
    -------
    SweepResult

    Examples
    --------
    >>> import tempfile
    >>> from rcmdp_pg._sweep import sweep
    >>> d = tempfile.mkdtemp()
    >>> r = sweep(["inventory"], [0], ["robust-constrained"], out_dir=d, jobs=1, quick=True, iterations=30,
    ...           progress=False)
    >>> r.computed, sweep(["inventory"], [0], ["robust-constrained"], out_dir=d, jobs=1, quick=True,
    ...                   iterations=30, progress=False).skipped
    (('inventory__seed0__robust-constrained',), ('inventory__seed0__robust-constrained',))
    """
    from rcmdp_lp._io import atomic_write_text

    from .study import _jsonable

    t0 = time.perf_counter()
    out = check_out_dir(out_dir)
    check_jobs(jobs)  # before the specs: a bad value costs nothing
    specs = make_specs(domains, seeds, variants, quick=quick, **overrides)
    done, computed, skipped, backend = execute(specs, out, jobs=jobs, scheduler=scheduler, progress=progress)
    result = SweepResult(records=tuple(done[k] for k in sorted(done)), computed=tuple(sorted(computed)),
                         skipped=tuple(sorted(skipped)), backend=backend, out_dir=str(out),
                         seconds=time.perf_counter() - t0)  # sorted: not the workers' completion order
    atomic_write_text(out / "sweep_summary.csv", result.summary_csv())
    atomic_write_text(out / "sweep_summary.md", result.summary_markdown() + "\nThe paper's claims per seed:\n\n"
                      + result.claims_markdown())
    atomic_write_text(out / "sweep.json", json.dumps({"backend": backend, "computed": list(result.computed),
                                                      "skipped": list(result.skipped), "seconds": result.seconds,
                                                      "summary": _jsonable(result.summary_rows()),
                                                      "claims": _jsonable(result.claims_rows())}, indent=1,
                                                     allow_nan=False) + "\n")
    return result
