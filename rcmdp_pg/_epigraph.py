"""``train(..., algorithm="epigraph")``: the epigraph form of the (robust) constrained problem (docs/epigraph.md).

For a threshold ``b`` the epigraph subproblem is
``Delta(b) = min_pi F_b(pi)``, ``F_b(pi) = max{ vhat^pi(p0) - b, uhat^pi(p0) - d0 }``
(nominal values for ``variant="nonrobust-constrained"``), and the optimum is
the smallest ``b`` with ``Delta(b) <= 0`` (Kitamura et al., ICLR 2025,
arXiv 2408.16286). The policy is parametrised directly (rows on the
simplex, Euclidean projection), so it cannot saturate into the flat
region of a softmax.

- ``gradient="exact"``: :func:`rcmdp_lp._epigraph.epigraph_solve`, the
  deterministic core (bisection; preconditioned proximal bundle steps on
  ``F_b`` with each term's exact worst-case kernels).
- ``gradient="monte-carlo"``: the same bisection with a stochastic inner
  solver: rollouts under each term's worst-case kernel (as in the
  Lagrangian's Monte Carlo version) estimate the direct-parametrisation
  gradient ``d_K(s) Q_K(s, a)`` of each term by
  ``sum_t gamma^t 1[s_t = s, a_t = a] G_t / pi(a|s)`` (:func:`mc_direct_gradient`),
  and the occupancy ``d_K(s)``; the step is
  ``pi(.|s) <- Proj_eps(pi(.|s) - eta_k (w g_c + (1 - w) g_d)(s, .) / m(s))``.

Either way the final policy is certified by :func:`rcmdp_lp.certify`.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable

import numpy as np

from rcmdp_lp import RCMDP
from rcmdp_lp._epigraph import EpigraphSolution, _certify_feasible, _Evaluator, epigraph_solve, project_simplex
from rcmdp_lp._adversary import pow2_unit
from rcmdp_lp._mdp import box_pi, full_box

from ._config import PGConfig
from ._policy import norm2
from ._result import EPIGRAPH_HISTORY_FIELDS, PGResult

__all__ = ["train_epigraph", "mc_direct_gradient"]


def _logits(pi: np.ndarray) -> np.ndarray:
    """``log pi`` (floored at the smallest positive float): ``softmax(_logits(pi)) == pi`` up to rounding."""
    return np.log(np.maximum(pi, np.finfo(float).tiny))


def mc_direct_gradient(
    model: RCMDP, pi: np.ndarray, K: np.ndarray, c: np.ndarray, B: int, T: int, rng: np.random.Generator,
) -> dict:
    """Monte Carlo estimate of ``v^pi_K(p0)``, its direct-parametrisation gradient and the occupancy (unvalidated).

    ``B`` episodes of ``T`` steps from ``p0`` under kernel ``K`` and policy
    ``pi``. With ``G_t`` the discounted cost-to-go from step ``t``::

        grad[s, a] = mean over episodes of sum_t gamma^t 1[s_t = s, a_t = a] G_t / pi(a|s)
        occ[s]     = mean over episodes of sum_t gamma^t 1[s_t = s]

    are unbiased for ``d_K(s) Q_K(s, a)`` and ``d_K(s)`` of the ``T``-step
    truncated problem (``d_K`` the unnormalised discounted occupancy), since
    ``E[sum_t gamma^t 1[s_t=s, a_t=a] G_t] = d_K(s) pi(a|s) Q_K(s, a)``.
    Returns a dict with ``value`` (mean of ``G_0``), ``grad`` (S, A), ``occ``
    (S,), and the per-episode ``grad`` samples' standard error ``grad_se`` (S, A).
    """
    from ._train import _returns, _rollout

    S, A = pi.shape
    st, ac = _rollout(np.cumsum(K, axis=2), np.cumsum(pi, axis=1), np.cumsum(model.initial), B, T, rng)
    G = _returns(c[st, ac], model.gamma)
    disc = model.gamma ** np.arange(T, dtype=np.float64)
    w = disc[:, None] * G / np.maximum(pi[st, ac], np.finfo(float).tiny)  # (T, B)
    idx = st * A + ac  # (T, B)
    flat = (np.arange(B)[None, :] * (S * A) + idx).ravel()
    per_ep = np.bincount(flat, weights=w.ravel(), minlength=B * S * A).reshape(B, S * A)
    grad = per_ep.mean(axis=0).reshape(S, A)
    top = float(np.max(np.abs(per_ep))) if per_ep.size else 0.0
    unit = pow2_unit(top)  # std squares: power-of-two units
    se = ((per_ep / unit).std(axis=0, ddof=1) * unit / math.sqrt(B)).reshape(S, A) if B > 1 else np.full((S, A), np.inf)
    occ = np.bincount(st.ravel(), weights=np.broadcast_to(disc[:, None], (T, B)).ravel(), minlength=S) / B
    return {"value": float(G[0].mean()), "grad": grad, "occ": occ, "grad_se": se}


def _project_eps(Y: np.ndarray, eps: float) -> np.ndarray:
    """Projection onto ``{pi : pi(a|s) >= eps / A}``: ``eps / A + (1 - eps) Proj((Y - eps / A) / (1 - eps))``."""
    A = Y.shape[1]
    if eps <= 0.0:
        return project_simplex(Y)
    return eps / A + (1.0 - eps) * project_simplex((Y - eps / A) / (1.0 - eps))


def _summary(sol: EpigraphSolution | None, **extra: Any) -> dict:
    if sol is None:
        return dict(extra)
    return {
        "status": sol.status, "b_lo": sol.b_lo, "b_hi": sol.b_hi, "lower_bound": sol.lower_bound,
        "lower_source": sol.lower_source, "undecided": sol.undecided, "feasible": sol.feasible,
        "vhat": sol.vhat, "uhat": sol.uhat, "method": sol.method,
        "trace": [{"b": s.b, "decision": s.decision, "F": s.F, "b_lo": s.b_lo, "b_hi": s.b_hi,
                   "iterations": s.iterations, "restarts": s.restarts} for s in sol.trace],
        **extra,
    }


def train_epigraph(
    model: RCMDP, *, variant: str, gradient: str, iterations: int, config: PGConfig, used: PGConfig,
    gen: np.random.Generator, seed: int | None, callback: Callable[[int, dict], Any] | None,
) -> PGResult:
    """The epigraph solver behind :func:`rcmdp_pg.train` (inputs validated there)."""
    robust = variant.startswith("robust")
    hist: dict[str, list] = {k: [] for k in EPIGRAPH_HISTORY_FIELDS}
    t0 = time.perf_counter()
    status = "completed"
    k_box = [0]

    last = [None]

    def record(rec: dict) -> bool:
        k = k_box[0]
        last[0] = rec["policy"]
        row = {"F": rec["F"], "b": rec["b"], "vhat": rec["vhat"], "uhat": rec["uhat"], "grad_norm": rec["gap"],
               "time": time.perf_counter() - t0}
        for key, val in row.items():
            hist[key].append(float(val))
        k_box[0] += 1
        return bool(callback(k, row)) if callback is not None else False

    sol = None
    cert = None
    try:
        if gradient == "exact":
            warm = None if config.theta0 is None else _softmax_rows(np.asarray(config.theta0))
            # budget_margin: solve against d0 - margin (as the Lagrangian trains), certify against d0 itself
            target = model if config.budget_margin <= 0.0 else model.replace(budget=model.budget - config.budget_margin)
            sol = epigraph_solve(
                target, max_bisections=config.epigraph_bisections, inner_iters=config.epigraph_inner,
                max_iterations=iterations, time_limit=config.epigraph_time_limit, warm=warm, rng=gen,
                robust=robust, rtol=config.epigraph_rtol, on_iteration=record,
            )
            pi, cert = sol.policy, sol.certificate
            extra = {}
            if target is not model:
                extra["training_budget"] = float(target.budget)
                if robust and pi is not None:  # the policy that runs, against the model's own d0, whatever the
                    # solver concluded about d0 - margin (a margin can make that budget infeasible while the
                    # policy meets d0 itself)
                    from rcmdp_lp import certify

                    cert = certify(model, pi)
            if sol.status == "stopped":
                status = "stopped"
        else:
            pi, cert, extra, stopped = _train_mc(model, robust, iterations, config, gen, record)
            if stopped:
                status = "stopped"
    except KeyboardInterrupt:
        status = "interrupted"
        pi = last[0] if last[0] is not None else np.full((model.S, model.A), 1.0 / model.A)
        extra = {"status": "interrupted"}
    seconds = time.perf_counter() - t0
    done = len(hist["time"])
    history = {k: np.asarray(v[:done], dtype=np.float64) for k, v in hist.items()}
    summary = _summary(sol, **extra)
    return PGResult(
        theta=_logits(pi), lam=0.0, policy=pi, history=history, config=used, seed=seed, variant=variant,
        gradient=gradient, status=status, iterations=done, model_digest=model.digest(), seconds=seconds,
        algorithm="epigraph", epigraph=summary, certificate=cert,
    )


def _softmax_rows(theta: np.ndarray) -> np.ndarray:
    z = theta - theta.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def _train_mc(model: RCMDP, robust: bool, iterations: int, config: PGConfig, gen: np.random.Generator,
              record: Callable[[dict], bool]):
    """Bisection with a stochastic inner solver (module docstring). Returns ``(policy, certificate, extra, stopped)``.

    Each block of ``config.epigraph_inner`` iterations runs projected
    stochastic steps on ``F_b`` from the previous block's policy; the
    block's threshold is judged feasible when the mean of the estimated
    ``F_b`` over the second half of the block is ``<= 0`` (then ``b_hi = b``),
    infeasible otherwise (``b_lo = b``); a block whose estimated ``uhat``
    (mean over its second half) meets ``d0`` with a lower estimated ``vhat``
    than the incumbent gives the new incumbent (its last policy) and
    ``b_hi <= `` that estimate. The bracket is an estimate, not a proof. The bracket starts at ``[min_pi vhat, vhat(pi_d)]``
    (exact robust policy iteration; ``pi_d`` minimises ``uhat``). The
    returned policy is the incumbent, certified by ``rcmdp_lp.certify`` and
    mixed towards ``pi_d`` until certified.
    """
    from rcmdp_lp._sets import L1Ball

    work = model if robust else model.replace(ambiguity=L1Ball(0.0))
    S, A = model.S, model.A
    d0 = model.budget - max(config.budget_margin, 0.0)  # trained against d0 - margin, certified against d0
    lo_box, hi_box = full_box(S, A)
    sol_d = box_pi(work, work.constraint_costs, lo_box, hi_box)
    sol_c = box_pi(work, work.costs, lo_box, hi_box)
    ev = _Evaluator(work, True)
    vd, ud, _, _ = ev.values(sol_d.policy)
    b_lo, b_hi = float(sol_c.lower(work)), float(vd)
    T = config.resolved_horizon(model.gamma)
    B = config.batch_size
    eps = config.epigraph_explore
    c_scale = float(np.max(np.abs(model.costs))) or 1.0
    d_scale = float(np.max(np.abs(model.constraint_costs))) or 1.0
    kappa = c_scale / d_scale  # F_b = max{vhat - b, kappa (uhat - d0)}: both terms in cost units
    pi = _project_eps(np.full((S, A), 1.0 / A), eps)
    incumbent = sol_d.policy
    block = config.epigraph_inner
    k = 0
    stopped = False
    steps = []
    Fs: list[float] = []
    Vs: list[tuple[float, float]] = []
    inc_v = float(vd)
    b = 0.5 * (b_lo + b_hi)
    while k < iterations and not stopped:
        kc_kd = _kernels_now(work, pi, ev)
        est_c = mc_direct_gradient(work, pi, kc_kd[0], work.costs, B, T, gen)
        est_d = mc_direct_gradient(work, pi, kc_kd[1], work.constraint_costs, B, T, gen)
        f1, f2 = est_c["value"] - b, kappa * (est_d["value"] - d0)
        Fhat = max(f1, f2)
        Fs.append(Fhat)
        m = np.maximum(np.maximum(est_c["occ"], est_d["occ"]), 1e-12)
        g1 = est_c["grad"] / m[:, None]
        g2 = est_d["grad"] / m[:, None] * kappa
        # mixture weight: the active term, or the min-norm point of the two (tangent-projected) directions near a tie
        t1 = g1 - g1.mean(axis=1, keepdims=True)
        t2 = g2 - g2.mean(axis=1, keepdims=True)
        tie = abs(f1 - f2) <= 0.05 * (abs(f1) + abs(f2)) + 1e-12 * abs(b)
        if tie:
            diff = t1 - t2
            # in units of the largest entry (a power of two: exact), so the squares neither over- nor underflow
            top = float(np.max(np.abs(diff))) if diff.size else 0.0
            unit = pow2_unit(top)
            du, t2u = diff / unit, t2 / unit
            den = float(np.sum(du * du))
            w = float(np.clip(-np.sum(t2u * du) / den, 0.0, 1.0)) if den > 0 else 0.5
        else:
            w = 1.0 if f1 > f2 else 0.0
        direction = w * t1 + (1.0 - w) * t2
        eta = config.epigraph_step / (1.0 + k / config.step_offset) ** config.a_power
        span = float(np.max(np.ptp(direction, axis=1))) or 1.0
        pi = _project_eps(pi - (eta / span) * direction, eps)
        Vs.append((est_c["value"], est_d["value"]))
        stopped = record({"b": b, "F": Fhat, "vhat": est_c["value"], "uhat": est_d["value"],
                          "gap": norm2(direction), "accepted": True, "policy": pi})
        k += 1
        if k % block == 0 or k >= iterations:
            h = len(Fs) // 2
            F_tail = float(np.mean(Fs[h:]))
            v_tail, u_tail = (float(x) for x in np.mean(np.array(Vs[h:]), axis=0))
            feas = F_tail <= 0.0
            if u_tail <= d0 and v_tail < inc_v:
                # estimated feasible and better than the incumbent: the new upper end
                incumbent, inc_v = pi.copy(), v_tail
                b_hi = min(b_hi, v_tail)
            if feas:
                b_hi = min(b_hi, b)
            elif b < b_hi:
                b_lo = max(b_lo, b)
            steps.append({"b": b, "decision": "feasible (estimated)" if feas else "infeasible (estimated)",
                          "F": F_tail, "b_lo": b_lo, "b_hi": b_hi, "iterations": len(Fs), "restarts": 0})
            Fs, Vs = [], []
            b = 0.5 * (b_lo + b_hi)
    pol, cert, meets = _certify_feasible(model, incumbent, sol_d.policy, robust)
    if not meets:
        pol, cert, meets = _certify_feasible(model, sol_d.policy, sol_d.policy, robust)
    extra = {"status": "mc-bisection", "b_lo": b_lo, "b_hi": b_hi, "feasible": bool(meets), "trace": steps,
             "lower_bound": float(sol_c.lower(work)), "lower_source": "robust-mdp" if robust else "mdp",
             "method": "epigraph-bisection+projected-mc-gradient"}
    if config.budget_margin > 0.0:
        extra["training_budget"] = float(d0)
    return pol, cert, extra, stopped


def _kernels_now(work: RCMDP, pi: np.ndarray, ev: _Evaluator) -> tuple[np.ndarray, np.ndarray]:
    """The exact worst-case kernels of both terms at ``pi`` (sampling kernels, as in the Lagrangian Monte Carlo)."""
    _, _, Kc, Kd = ev.values(pi)
    return Kc, Kd
