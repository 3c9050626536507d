"""The study itself: :func:`study_data` and :func:`run_study` (package docstring)."""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from rcmdp_lp import RCMDP, estimate, evaluate, robust_evaluate
from rcmdp_lp import domains as _domains

from .._sweep import policy_evaluations
from .._train import train
from .budget import BudgetChoice, choose_budget
from .config import DEFAULT_CONFIG, StudyConfig, build_domain, train_specs
from .figures import _write_figures
from .outputs import _write_json, _write_outputs
from .posterior import edge_transitions, posterior_transitions
from .progress import _Progress
from .reports import StudyResult, VariantReport, _certify_fn, _claims
from .simulation import batch_policy_values, simulate_returns

__all__ = ["run_study", "study_data"]


_SHIFT_FRACTIONS = ((1 / 6, 1 / 8), (1 / 6, 1 / 6), (1 / 6, 1 / 4), (1 / 4, 1 / 8), (1 / 4, 1 / 6), (1 / 4, 1 / 4),
                    (1 / 3, 1 / 8), (1 / 3, 1 / 6), (1 / 3, 1 / 4))



def _within_bracket(x: float, bracket: tuple[float, float], model: Any) -> bool:
    """``lower <= x <= upper`` up to the rounding of the evaluations: ``1e-9`` of the finite ends' magnitude
    (an infinite upper end, no feasible policy found, must not make the slack infinite) or of a thousandth of
    the data's value scale (:func:`rcmdp_lp._firstorder.value_floor`), whichever is larger."""
    from rcmdp_lp._firstorder import value_floor

    ends = [abs(float(e)) for e in bracket if math.isfinite(float(e))]
    slack = 1e-9 * max(ends + [value_floor(model)])
    return bool(bracket[0] - slack <= x <= bracket[1] + slack)

def _shift_models(cfg: StudyConfig, d0: float) -> list[tuple[float, float, RCMDP]]:
    S = int(cfg.domain_kwargs.get("S", 20))
    rest = {k: v for k, v in cfg.domain_kwargs.items() if k not in ("S", "demand_mean", "demand_std", "budget")}
    out = []
    for fm, fs in _SHIFT_FRACTIONS:
        dom = _domains.inventory(S, demand_mean=S * fm, demand_std=S * fs, budget=d0, **rest)
        out.append((S * fm, S * fs, dom.model))
    return out


def run_study(
    config: StudyConfig | None = None,
    *,
    out_dir: Any = None,
    progress: Any = None,
) -> StudyResult:
    """Run the study (module docstring): data, budget, trained variants, evaluations, outputs.

    By default seven trained rows: the four variants (non-robust / robust x unconstrained / constrained)
    and three comparison rows of the robust-constrained variant (``StudyConfig.compare``: the Lagrangian,
    the paper's Algorithm 1, and Algorithm 1 with separate worst cases).

    Parameters
    ----------
    config : StudyConfig, optional
        Default :data:`DEFAULT_CONFIG` (inventory, S = 20, n = 100,
        delta = 0.9, gamma = 0.99, 1000 episodes, 200 posterior models).
    out_dir : str or os.PathLike, optional
        Directory for the outputs (created); None writes nothing.
    progress : None, bool or callable
        None / True: a tqdm bar when stderr is a terminal, plain lines
        otherwise; False: silent; a callable receives one line per stage.

    Returns
    -------
    StudyResult

    References
    ----------
    The paper, Section 4; docs/sets.md, docs/certificates.md, docs/reference.md, docs/policy_gradient.md and docs/domains.md.

    Examples
    --------
    >>> from rcmdp_pg.study import run_study, QUICK_CONFIG
    >>> r = run_study(QUICK_CONFIG.replace(iterations=200, episodes=200, posterior_models=20,
    ...               reference_time_limit=0, shifts=False), progress=False)
    >>> [v.variant for v in r.variants][:2]
    ['nonrobust-unconstrained', 'robust-unconstrained']
    """
    if config is None:
        config = DEFAULT_CONFIG
    if not isinstance(config, StudyConfig):
        raise ValueError(f"`config` must be a StudyConfig or None, got {type(config).__name__}")
    if progress is not None and not isinstance(progress, (bool, np.bool_)) and not callable(progress):
        raise ValueError(f"`progress` must be None, a bool or a callable, got {type(progress).__name__}")
    out = None
    if out_dir is not None:
        from .._sweep import check_out_dir

        out = check_out_dir(out_dir)
        out.mkdir(parents=True, exist_ok=True)
    cfg = config
    shifts_on = cfg.shifts and cfg.domain == "inventory"
    nvar = len(cfg.variants) + len(cfg.compare)
    total = 1 + 2 * nvar + int(shifts_on) + 2 + int(cfg.reference_time_limit > 0) + (2 if out else 0)
    prog = _Progress(total, progress, f"rcmdp study {cfg.domain}")
    timings: dict[str, float] = {}
    t_start = time.perf_counter()
    try:
        result = _run(cfg, out, prog, timings, shifts_on)
    finally:
        prog.close()
    result = replace(result, seconds=time.perf_counter() - t_start)
    if out is not None:
        _write_json(result)
    return result


def _stage(timings: dict, name: str, t0: float) -> float:
    t = time.perf_counter()
    timings[name] = timings.get(name, 0.0) + (t - t0)
    return t


def study_data(cfg: StudyConfig) -> tuple[Any, np.ndarray, RCMDP, RCMDP, BudgetChoice]:
    """The data of a study run: ``(domain, counts, estimated model, true model, budget)``.

    Draws ``cfg.n`` samples per (s, a) with seed ``cfg.seed``, estimates the
    nominal model and its Hoeffding L1 ball, and sets the binding budget of
    :func:`choose_budget` on both the estimated and the true model. Shared
    by :func:`run_study` and the sweep, so their numbers agree.
    """
    if not isinstance(cfg, StudyConfig):
        raise ValueError(f"`cfg` must be a StudyConfig, got {type(cfg).__name__}")
    dom = build_domain(cfg.domain, cfg.domain_kwargs)  # the builder's errors as ValueErrors naming domain_kwargs
    true = dom.model
    counts = dom.sample_counts(cfg.n, rng=cfg.seed)
    est0 = estimate(counts, costs=true.costs, constraint_costs=true.constraint_costs, budget=true.budget,
                    gamma=true.gamma, initial=true.initial, delta=cfg.delta)
    budget = choose_budget(est0, cfg.budget_position)
    return dom, counts, est0.replace(budget=budget.d0), true.replace(budget=budget.d0), budget


def _run(cfg: StudyConfig, out: Path | None, prog: _Progress, timings: dict, shifts_on: bool) -> StudyResult:
    t = time.perf_counter()
    prog.begin(f"drawing n={cfg.n} samples per (s, a) and choosing the budget")
    dom, counts, est, true_b, budget = study_data(cfg)
    true = dom.model
    t = _stage(timings, "data+budget", t)
    prog.step(f"data: n={cfg.n} per (s,a), radius {float(est.radius.max()):.4f}; d0 = {budget.d0:.4f}")

    specs = train_specs(cfg, budget)
    trained = {}
    for sp in specs:
        every = max(1, cfg.iterations // 20)

        def cb(k: int, rec: dict, name=sp.name) -> None:
            if (k + 1) % every == 0:
                prog.note(f"{name}: it {k + 1}/{cfg.iterations}")

        prog.begin(f"training {sp.name} ({sp.algorithm}, {cfg.iterations} iterations)")
        m = est if not math.isfinite(sp.budget) or sp.budget == budget.d0 else est.replace(budget=sp.budget)
        res = train(m, variant=sp.variant, gradient=sp.gradient, config=sp.config, rng=cfg.seed, callback=cb,
                    algorithm=sp.train_algorithm)
        trained[sp.name] = res
        t = _stage(timings, "training", t)
        prog.step(f"trained {sp.name} ({res.seconds:.1f}s, lam = {res.lam:.4g})")

    horizon = cfg.resolved_horizon(true.gamma)
    cmax = float(np.max(np.abs(true.costs)))
    trunc = true.gamma**horizon / (1.0 - true.gamma) * cmax
    sim_seed = int(np.random.SeedSequence([cfg.seed, 1]).generate_state(1)[0])
    post_seed = int(np.random.SeedSequence([cfg.seed, 2]).generate_state(1)[0])
    edge_seed = int(np.random.SeedSequence([cfg.seed, 3]).generate_state(1)[0])
    prior = cfg.prior if cfg.prior is not None else 1.0 / true.S
    certify = _certify_fn()

    sims: dict[str, np.ndarray] = {}
    evals: dict[str, dict[str, Any]] = {}
    certs: dict[str, Any] = {}
    for sp in specs:
        v = sp.name
        pi = trained[v].policy
        prog.begin(f"evaluating and certifying {v}, simulating {cfg.episodes} episodes")
        e = policy_evaluations(est, true_b, pi)
        if certify is not None:
            cc = certify(est, pi, which="constraint")
            ck = certify(est, pi, which="cost")
            certs[v] = cc
            e["constraint_bracket"] = (float(cc.lower), float(cc.upper))
            e["cost_bracket"] = (float(ck.lower), float(ck.upper))
            e["verdict"] = cc.verdict
        else:
            e["constraint_bracket"] = (math.nan, math.nan)
            e["cost_bracket"] = (math.nan, math.nan)
            e["verdict"] = "unavailable"
        e["optimality"] = {}
        t = _stage(timings, "exact+certificates", t)
        G, H = simulate_returns(true_b, pi, episodes=cfg.episodes, horizon=horizon, rng=sim_seed)
        sims[v] = -G
        e["sim_mean"] = float(-G.mean())
        e["sim_std"] = float(G.std(ddof=1)) if G.size > 1 else 0.0
        e["sim_se"] = e["sim_std"] / math.sqrt(G.size)
        e["sim_constraint_mean"] = float(H.mean())
        evals[v] = e
        t = _stage(timings, "simulation", t)
        prog.step(f"evaluated {v}: verdict {e['verdict']}, return {e['sim_mean']:.2f} +- {e['sim_se']:.2f}")

    shift_rows: dict[str, list[dict]] = {sp.name: [] for sp in specs}
    if shifts_on:
        prog.begin("evaluating the 9 demand shifts")
        for mean, std, m in _shift_models(cfg, budget.d0):
            for sp in specs:
                pi = trained[sp.name].policy
                tc, td = evaluate(m, pi).value, evaluate(m, pi, which="constraint").value
                shift_rows[sp.name].append({"mean": mean, "std": std, "true_cost": tc, "true_constraint": td,
                                            "meets": bool(td <= budget.d0)})
        t = _stage(timings, "shifts", t)
        prog.step("demand shifts: 9 true models")

    prog.begin(f"evaluating {cfg.posterior_models} posterior models")
    Ppost = posterior_transitions(counts, prior=prior, models=cfg.posterior_models, rng=post_seed)
    post: dict[str, dict[str, Any]] = {}
    post_vals: dict[str, np.ndarray] = {}
    c_arr, d_arr, p0 = np.asarray(true.costs), np.asarray(true.constraint_costs), np.asarray(true.initial)
    for sp in specs:
        pi = trained[sp.name].policy
        ud = batch_policy_values(Ppost, d_arr, pi, true.gamma, p0)
        uc = batch_policy_values(Ppost, c_arr, pi, true.gamma, p0)
        post_vals[sp.name] = ud
        post[sp.name] = {"posterior_meets": float(np.mean(ud <= budget.d0)),
                         "posterior_constraint_mean": float(ud.mean()),
                         "posterior_constraint_q05": float(np.quantile(ud, 0.05)),
                         "posterior_constraint_q95": float(np.quantile(ud, 0.95)),
                         "posterior_cost_mean": float(uc.mean())}
    t = _stage(timings, "posterior", t)
    prog.step(f"posterior: {cfg.posterior_models} models, prior {prior:.4g} per entry")

    reference: dict[str, Any] = {"status": "skipped"}
    bracket = None
    if cfg.reference_time_limit > 0:
        from rcmdp_lp import reference_optimum

        def rp(p: Any) -> None:
            prog.note(f"reference: [{p.lower:.4g}, {p.upper:.4g}] boxes {p.boxes}")

        prog.begin(f"reference bracket search (time limit {cfg.reference_time_limit:g} s)")
        cands = [trained[sp.name].policy for sp in specs if sp.variant == "robust-constrained"]
        ref = reference_optimum(est, time_limit=cfg.reference_time_limit, tol=cfg.reference_tol, progress=rp,
                                candidates=cands)
        bracket = (float(ref.lower), float(ref.upper))
        reference = {"lower": float(ref.lower), "upper": float(ref.upper), "gap": float(ref.gap),
                     "status": ref.status, "method": ref.method, "boxes": int(ref.boxes),
                     "seconds": float(ref.seconds), "lam": float(ref.lam),
                     "lagrangian_lower": float(ref.lagrangian_lower), "tol": float(ref.tol),
                     "lower_check": ref.lower_check,
                     "candidates": "the trained robust-constrained policies"}
        if ref.policy is not None and math.isfinite(ref.upper):
            rp_pi = np.asarray(ref.policy)
            reference["policy"] = rp_pi.tolist()
            reference["policy_true_return"] = -evaluate(true_b, rp_pi).value
            reference["policy_nominal_return"] = -evaluate(est, rp_pi).value
            reference["policy_true_constraint"] = evaluate(true_b, rp_pi, which="constraint").value
            reference["policy_worst_case_constraint"] = robust_evaluate(est, rp_pi, which="constraint",
                                                                        method="pi").value
            cert = getattr(ref, "certificate", None)
            reference["policy_verdict"] = getattr(cert, "verdict", "unavailable")
        t = _stage(timings, "reference", t)
        prog.step(f"reference bracket [{ref.lower:.4f}, {ref.upper:.4f}] ({ref.status})")

    for sp in specs:  # the first-order optimality test against the bracket, robust-constrained rows
        if sp.variant == "robust-constrained":
            evals[sp.name]["optimality"] = _optimality(est, trained[sp.name].policy, bracket)
    t = _stage(timings, "optimality", t)

    prog.begin(f"evaluating the edge of the set ({2 * len(specs)} worst cases, {cfg.edge_models} random points)")
    edge = edge_transitions(est, [trained[sp.name].policy for sp in specs], random=cfg.edge_models, rng=edge_seed)
    edge_vals: dict[str, dict[str, np.ndarray]] = {}
    edge_rows: dict[str, dict[str, float]] = {}
    for sp in specs:
        pi = trained[sp.name].policy
        vo = batch_policy_values(edge["others"], d_arr, pi, est.gamma, p0) if len(edge["others"]) else np.zeros(0)
        vr = batch_policy_values(edge["random"], d_arr, pi, est.gamma, p0) if len(edge["random"]) else np.zeros(0)
        edge_vals[sp.name] = {"others": vo, "random": vr}
        allv = np.concatenate([vo, vr])
        frac = lambda x: float(np.mean(x <= budget.d0)) if x.size else math.nan  # noqa: E731
        edge_rows[sp.name] = {"edge_meets": frac(allv), "edge_others_meets": frac(vo),
                              "edge_random_meets": frac(vr),
                              "edge_constraint_max": float(allv.max()) if allv.size else math.nan}
    t = _stage(timings, "edge", t)
    prog.step(f"edge of the set: {len(edge['others'])} worst cases, {len(edge['random'])} random extreme points")

    reports = tuple(
        VariantReport(variant=sp.variant, policy=np.asarray(trained[sp.name].policy), lam=float(trained[sp.name].lam),
                      train_seconds=float(trained[sp.name].seconds), train_status=trained[sp.name].status,
                      shifts=tuple(shift_rows[sp.name]), **{k: x for k, x in evals[sp.name].items()},
                      meets_float=bool(evals[sp.name]["robust_constraint"] <= budget.d0),
                      **post[sp.name], **edge_rows[sp.name], name=sp.name, algorithm=sp.algorithm,
                      train_budget=sp.budget, d0=budget.d0)
        for sp in specs
    )
    if "robust-constrained" in trained and bracket is not None:
        rc = next(r for r in reports if r.row == "robust-constrained")
        reference["pg_robust_cost"] = rc.robust_cost
        reference["pg_algorithm"] = rc.algorithm
        reference["pg_gap_to_lower"] = rc.robust_cost - bracket[0]
        reference["pg_gap_to_upper"] = rc.robust_cost - bracket[1]
        reference["pg_within_bracket"] = _within_bracket(rc.robust_cost, bracket, est)

    simulation = {"episodes": cfg.episodes, "horizon": horizon, "truncation_bound": trunc, "seed": sim_seed,
                  "max_abs_cost": cmax, "common_random_numbers": True, "posterior_prior": prior,
                  "posterior_seed": post_seed, "edge_seed": edge_seed, "edge_others": int(len(edge["others"])),
                  "edge_random": int(len(edge["random"]))}
    result = StudyResult(
        config=cfg, domain_params=dom.params, budget=budget, radius=float(np.max(est.radius)), variants=reports,
        reference=reference, simulation=simulation, claims=tuple(_claims(reports, budget)), files={},
        timings=timings, seconds=0.0,
        method=(f"rcmdp_pg.train (default rows: gradient={cfg.gradient!r}, PGConfig {cfg.pg or 'defaults'}; "
                f"comparison rows: {', '.join(cfg.compare) or 'none'}) + exact evaluation (adversary PI) + "
                "rcmdp_lp.certify + rcmdp_pg.check_optimality against the reference bracket"),
    )
    if out is not None:
        prog.begin(f"writing tables, policies, models and certificates to {out}")
        files = _write_outputs(result, out, est, true_b, certs, sims, post_vals, trained)
        result = replace(result, files=files)
        t = _stage(timings, "outputs", t)
        prog.step("tables and policies written")
        prog.begin("drawing the figures")
        _write_figures(result, sims, post_vals, edge_vals)
        t = _stage(timings, "figures", t)
        prog.step(f"figures written to {out}")
    return result


def _optimality(est: RCMDP, pi: np.ndarray, bracket: tuple | None) -> dict[str, Any]:
    """:func:`rcmdp_pg.check_optimality` against the reference bracket, as a JSON-ready dict."""
    from .._optimality import check_optimality

    rep = check_optimality(est, pi, reference=bracket)
    return {"ok": bool(rep.ok), "feasible": bool(rep.feasible), "stationary": bool(rep.stationary),
            "vhat_upper": float(rep.vhat_bracket[1]), "decrease": float(rep.decrease),
            "gap": None if rep.gap is None else float(rep.gap),
            "improvement_found": rep.improvement is not None, "failures": list(rep.failures),
            "seconds": float(rep.seconds)}
