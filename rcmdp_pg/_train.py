"""Robust-constrained policy gradient: the paper's Algorithm 1, Monte Carlo and exact (docs/policy_gradient.md)."""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np
from scipy import sparse

from rcmdp_lp import RCMDP
from rcmdp_lp._model import require_dense
from rcmdp_lp._adversary import _best_response_csr, best_response
from rcmdp_lp._evaluate import policy_values, worst_kernel
from rcmdp_lp._mdp import _floor
from rcmdp_lp._validation import as_float_array, as_rng, check_choice

from ._config import ALGORITHMS, DEFAULT_A, DEFAULT_EPIGRAPH_INNER, DEFAULT_ITERATIONS, GRADIENTS, VARIANTS, PGConfig
from ._policy import _softmax, kernel_gradient, norm2
from ._result import HISTORY_FIELDS, PGResult

__all__ = ["train", "lagrangian_gradient"]


# ---------------------------------------------------------------------------
# pieces shared by train() and check_saddle()
# ---------------------------------------------------------------------------
def _flags(variant: str) -> tuple[bool, bool]:
    """(robust, constrained) of a variant name."""
    return variant.startswith("robust"), variant.endswith("-constrained")


def _robust_pi(model: RCMDP, pi: np.ndarray, c: np.ndarray, K0: np.ndarray | None, tol: float = 1e-10,
               v0: np.ndarray | None = None):
    """Adversary policy iteration (docs/evaluation.md) warm-started from ``K0``; returns ``(values, K)``.

    The same iteration as ``rcmdp_lp.robust_evaluate(method="pi")``
    (:func:`rcmdp_lp._adversary.best_response`: linear solve, then the set's
    worst case replaces the rows that strictly improve), started from the
    previous iteration's worst case, so that a slowly moving policy needs one
    solve per term. Unvalidated.
    """
    if model.is_sparse:  # the CSR route, its first Krylov solve started from v0 (the previous values)
        model.ambiguity.check_sparse("adversary policy iteration")
        v, K, _, _ = _best_response_csr(model, pi, c, K0, max_iter=1000, rtol=tol, floor=_floor(c, pi), x0=v0)
        return v, K
    v, K, _ = best_response(model, pi, c, K0, max_iter=1000, rtol=tol, floor=_floor(c, pi))
    return v, K


def _sparse_parts(model: RCMDP, pi: np.ndarray, variant: str, adversary: str, warm: dict | None):
    """``(gc, gd, vhat, uhat)`` of :func:`lagrangian_gradient` on a sparse model, with shared, warm solves.

    The same quantities as two :func:`kernel_gradient` calls under the
    kernels of :func:`_kernels`, with fewer solves: the robust values of a
    term are the adversary's last solve (``v^pi_K`` exactly), one
    occupancy serves both terms when they share a kernel (always for the
    nonrobust variants), and every Krylov solve starts from the previous
    iterate's vector in ``warm`` (values ``Vc``, ``Vd``, occupancies ``dc``,
    ``dd``; the worst kernels as before). Unvalidated.
    """
    from rcmdp_lp._adversary import policy_matrix_csr

    from ._policy import sparse_gradient_parts

    robust, constrained = _flags(variant)
    warm = {} if warm is None else warm
    g, p0 = model.gamma, model.initial
    Vc = Vd = None
    vhat = uhat = None
    if not robust:
        Kc = Kd = model.transitions
    else:
        Vc, Kc = _robust_pi(model, pi, model.costs, warm.get("cost"), v0=warm.get("Vc"))
        Vd, Kd = _robust_pi(model, pi, model.constraint_costs, warm.get("constraint"), v0=warm.get("Vd"))
        warm["cost"], warm["constraint"] = Kc, Kd
        vhat, uhat = float(p0 @ Vc), float(p0 @ Vd)
        if constrained and adversary == "cost":
            Kd, Vd = Kc, None  # the constraint under the cost's worst kernel: solved below
        elif constrained and adversary == "constraint":
            Kc, Vc = Kd, None
    Pc = policy_matrix_csr(Kc, pi)
    Pd = Pc if Kd is Kc else policy_matrix_csr(Kd, pi)
    gc = sparse_gradient_parts(Kc, model.costs, pi, g, p0, V=Vc, Ppi=Pc, x0=warm.get("Vc"), d0=warm.get("dc"))
    gd = sparse_gradient_parts(Kd, model.constraint_costs, pi, g, p0, V=Vd, Ppi=Pd, x0=warm.get("Vd"),
                               d0=warm.get("dd"), occupancy=gc.occupancy if Kd is Kc else None)
    warm["Vc"], warm["Vd"], warm["dc"], warm["dd"] = gc.V, gd.V, gc.occupancy, gd.occupancy
    return gc, gd, vhat, uhat


def _kernels(model: RCMDP, pi: np.ndarray, variant: str, adversary: str, warm: dict | None = None):
    """Kernels of the cost and constraint terms, and the values reported as vhat / uhat.

    Returns ``(Kc, Kd, vhat, uhat)``: for nonrobust variants both kernels are
    the nominal one and ``vhat``/``uhat`` are None (the nominal values are
    read off the gradient computation); for robust variants ``vhat`` and
    ``uhat`` are the exact robust values (adversary policy iteration,
    warm-started from the kernels stored in ``warm``, which is updated).
    """
    robust, constrained = _flags(variant)
    if not robust:
        P = model.transitions
        return P, P, None, None
    warm = {} if warm is None else warm
    p0 = model.initial
    vc, Kc = _robust_pi(model, pi, model.costs, warm.get("cost"))
    vd, Kd = _robust_pi(model, pi, model.constraint_costs, warm.get("constraint"))
    warm["cost"], warm["constraint"] = Kc, Kd
    vhat, uhat = float(p0 @ vc), float(p0 @ vd)
    if constrained and adversary == "cost":
        return Kc, Kc, vhat, uhat
    if constrained and adversary == "constraint":
        return Kd, Kd, vhat, uhat
    return Kc, Kd, vhat, uhat


def _natural(gc, gd, lam: float) -> np.ndarray:
    """Natural-gradient direction with the same stationary points as the Danskin gradient.

    ``grad_sa = dc(s) pi_sa A_c(s,a) + lam dd(s) pi_sa A_d(s,a)`` (occupancies
    ``dc``, ``dd`` of the two kernels). The direction is
    ``(dc(s) A_c + lam dd(s) A_d) / w(s)`` with the averaged occupancy
    ``w(s) = (dc(s) + lam dd(s)) / (1 + lam)``: the softmax Fisher
    preconditioner per state, so it is ``A_c + lam A_d`` (policy mirror
    descent) when both terms share a kernel, and it vanishes exactly where
    ``grad`` does (on the support of pi). States with ``w(s) = 0`` (never
    reached) get ``A_c + lam A_d``.
    """
    dc, dd = gc.occupancy, gd.occupancy
    w = (dc + lam * dd) / (1.0 + lam)
    num = dc[:, None] * gc.advantage + lam * dd[:, None] * gd.advantage
    fallback = gc.advantage + lam * gd.advantage
    pos = w > 0
    safe = np.where(pos, w, 1.0)
    return np.where(pos[:, None], num / safe[:, None], fallback)


def _scales(model: RCMDP) -> tuple[float, float]:
    c0 = float(np.max(np.abs(model.costs))) or 1.0
    d0 = float(np.max(np.abs(model.constraint_costs))) or 1.0
    return c0, d0


def lagrangian_gradient(
    model: RCMDP, theta: np.ndarray, lam: float, variant: str, adversary: str = "separate", warm: dict | None = None
) -> dict:
    """Exact Lagrangian, its theta gradient and the lambda gradient at ``(theta, lam)``.

    ``L = J_c + lam (J_d - d0)`` with ``J_c = v^pi_{Kc}(p0)`` (cost) and
    ``J_d = v^pi_{Kd}(p0)`` (constraint) under the kernels of the variant
    (nominal; worst cases by ``adversary``, docs/policy_gradient.md), and the Danskin
    gradient ``grad_c + lam grad_d`` (:func:`kernel_gradient`). Unvalidated.

    Returns a dict with ``L``, ``Jc``, ``Jd``, ``vhat``, ``uhat`` (robust
    values for robust variants, the nominal ones otherwise), ``grad``
    ``(S, A)``, ``advantage`` ``(S, A)`` (``A_c + lam A_d``) and ``lam_grad``
    ``= J_d - d0``.
    """
    pi = _softmax(theta)
    if model.is_sparse:
        gc, gd, vhat, uhat = _sparse_parts(model, pi, variant, adversary, warm)
    else:
        Kc, Kd, vhat, uhat = _kernels(model, pi, variant, adversary, warm)
        g, p0 = model.gamma, model.initial
        gc = kernel_gradient(Kc, model.costs, pi, g, p0)
        gd = kernel_gradient(Kd, model.constraint_costs, pi, g, p0)
    return {
        "L": gc.value + lam * (gd.value - model.budget),
        "Jc": gc.value,
        "Jd": gd.value,
        "vhat": gc.value if vhat is None else vhat,
        "uhat": gd.value if uhat is None else uhat,
        "grad": gc.grad + lam * gd.grad,
        "advantage": gc.advantage + lam * gd.advantage,
        "parts": (gc, gd),
        "lam_grad": gd.value - model.budget,
    }


# ---------------------------------------------------------------------------
# Monte Carlo rollouts (batched: no Python loop over episodes)
# ---------------------------------------------------------------------------
def _sample_rows(cdf_rows: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Inverse-CDF draws, row by row: the first index whose cumulative sum exceeds ``u`` (``u`` in [0, 1)).

    A zero-probability index repeats the previous sum, so it is never the first to exceed ``u`` (``u = 0``
    picks the first positive entry). When rounding leaves ``u`` at or above the row's total, the draw is
    the row's last positive entry (the first index that reaches the total), never a zero-probability one.
    """
    n = cdf_rows.shape[-1]
    idx = (cdf_rows <= u[:, None]).sum(axis=1)
    over = idx >= n
    if np.any(over):
        rows = cdf_rows[over]
        idx[over] = np.argmax(rows >= rows[:, -1:], axis=1)
    return idx


class _CSRSampler:
    """Next-state sampling from CSR kernel rows ``(S*A, S)``: the same draws as the dense cumulative rows.

    Each row's cumulative sums run over its stored entries in column order
    (adding the dense row's zeros changes no partial sum); a uniform ``u``
    picks the first entry whose cumulative sum exceeds ``u`` (the row's last
    positive entry if rounding leaves ``u`` at or above the row's total), as
    :func:`_sample_rows` does on dense rows, found by a bisection within the
    row, vectorised over the batch. Memory: ``O(nnz)``
    (a row of ``S`` entries, an unvisited pair's uniform row, no longer costs
    ``S*A`` times ``S``).
    """

    def __init__(self, K, A: int) -> None:
        from scipy import sparse

        K = sparse.csr_array(K)
        self.A = A
        ptr = np.asarray(K.indptr, dtype=np.int64)
        lens = np.diff(ptr)
        n = int(lens.max()) if lens.size else 1
        rows = np.repeat(np.arange(lens.size), lens)
        pos = np.arange(ptr[-1]) - ptr[rows]
        cum = np.asarray(K.data, dtype=np.float64).copy()
        order = np.argsort(pos, kind="stable")  # entries by position in their row: one pass per position
        bounds = np.searchsorted(pos[order], np.arange(n + 1))
        for j in range(1, n):  # sequential partial sums within each row, as np.cumsum along a dense row
            at = order[bounds[j]:bounds[j + 1]]
            cum[at] = cum[at - 1] + cum[at]
        self.cum, self.ptr, self.idx = cum, ptr, np.asarray(K.indices, dtype=np.int64)
        # the last stored entry with positive probability, per row (position within the row)
        pos_at = np.where(np.asarray(K.data) > 0, pos, -1)
        last = np.full(lens.size, -1, dtype=np.int64)
        np.maximum.at(last, rows, pos_at)
        self.last = np.maximum(last, 0)
        self.rounds = max(1, int(n).bit_length())

    def __call__(self, s: np.ndarray, a: np.ndarray, u: np.ndarray) -> np.ndarray:
        r = s * self.A + a
        lo, hi = self.ptr[r].copy(), self.ptr[r + 1].copy()
        for _ in range(self.rounds):  # first entry of the row with cum > u (the count of entries at or below u)
            go = lo < hi
            mid = (lo + hi) // 2
            below = go & (self.cum[np.minimum(mid, self.cum.size - 1)] <= u)
            lo = np.where(below, mid + 1, lo)
            hi = np.where(go & ~below, mid, hi)
        k = np.minimum(lo - self.ptr[r], self.last[r])
        return self.idx[self.ptr[r] + k]


def _rollout(kcdf: Any, pcdf: np.ndarray, p0cdf: np.ndarray, B: int, T: int, rng: np.random.Generator):
    """``B`` episodes of ``T`` steps advanced together; returns states and actions, shape (T, B).

    ``kcdf`` (S, A, S) and ``pcdf`` (S, A) are cumulative sums of the kernel
    and the policy rows. All uniforms are drawn at once, in a fixed order, so
    a seed fixes the result bit for bit.
    """
    U = rng.random((2 * T + 1, B))
    s = _sample_rows(np.broadcast_to(p0cdf, (B, p0cdf.shape[0])), U[0])
    states = np.empty((T, B), dtype=np.intp)
    actions = np.empty((T, B), dtype=np.intp)
    for t in range(T):
        a = _sample_rows(pcdf[s], U[2 * t + 1])
        states[t] = s
        actions[t] = a
        s = kcdf(s, a, U[2 * t + 2]) if callable(kcdf) else _sample_rows(kcdf[s, a], U[2 * t + 2])
    return states, actions


def _returns(r: np.ndarray, gamma: float) -> np.ndarray:
    """Discounted returns-to-go ``G_t = r_t + gamma G_{t+1}`` (the backward pass of Algorithm 1), (T, B)."""
    G = np.empty_like(r)
    acc = np.zeros(r.shape[1])
    for t in range(r.shape[0] - 1, -1, -1):
        acc = r[t] + gamma * acc
        G[t] = acc
    return G


def _score_sum(states, actions, weights, pi: np.ndarray) -> np.ndarray:
    """``sum_{t, episodes} w * grad_theta log pi(a_t|s_t)`` for the softmax policy, (S, A).

    ``grad log pi(a|s)`` w.r.t. ``theta[s', b]`` is ``1[s'=s] (1[b=a] - pi(b|s))``.
    """
    S, A = pi.shape
    w = weights.ravel()
    s = states.ravel()
    first = np.bincount(s * A + actions.ravel(), weights=w, minlength=S * A).reshape(S, A)
    per_state = np.bincount(s, weights=w, minlength=S)
    return first - per_state[:, None] * pi


def _mc_estimate(model, pi, kernels, B, T, rng, disc):
    """One Monte Carlo iteration: ``(grad_c, grad_d, Jc_hat, Jd_hat)``.

    ``grad_c = mean over episodes of sum_t gamma^t g_t grad log pi(a_t|s_t)``
    (``g_t`` the discounted cost-to-go of the backward pass), ``grad_d`` the
    same with the constraint costs ``h_t``; ``Jc_hat`` / ``Jd_hat`` the batch
    means of ``g_0`` / ``h_0``. With two kernels ("separate") the cost terms
    come from the first batch and the constraint terms from the second.
    """
    c, d = model.costs, model.constraint_costs
    p0cdf = np.cumsum(model.initial)
    pcdf = np.cumsum(pi, axis=1)
    batches = [_rollout(_CSRSampler(K, model.A) if sparse.issparse(K) else np.cumsum(K, axis=2), pcdf, p0cdf, B, T, rng)
               for K in kernels]
    st, ac = batches[0]
    st2, ac2 = batches[-1]
    G = _returns(c[st, ac], model.gamma)
    H = _returns(d[st2, ac2], model.gamma)
    grad_c = _score_sum(st, ac, disc[:, None] * G, pi) / B
    grad_d = _score_sum(st2, ac2, disc[:, None] * H, pi) / B
    return grad_c, grad_d, float(G[0].mean()), float(H[0].mean())


def _mc_kernels(model: RCMDP, pi: np.ndarray, variant: str, adversary: str, warm: dict) -> list[np.ndarray]:
    """Sampling kernels: worst cases against the exact robust values of the current policy."""
    robust, constrained = _flags(variant)
    if not robust:
        return [model.transitions if model.is_sparse else np.asarray(model.transitions)]
    if not constrained or adversary == "cost":
        whiches = ["cost"]
    elif adversary == "constraint":
        whiches = ["constraint"]
    else:
        whiches = ["cost", "constraint"]
    out = []
    for w in whiches:
        v, K = _robust_pi(model, pi, model.stage_costs(w), warm.get(w))
        # a non-rectangular set's worst case is the whole kernel best_response chose, not one against v
        out.append(K if model.ambiguity.rectangularity == "none" else worst_kernel(model, v, pi=pi))
        warm[w] = out[-1]
    return out


# ---------------------------------------------------------------------------
#: Most Monte Carlo steps in one iteration (``batch_size`` episodes of the horizon): a few arrays of this many
#: entries are held at once (2**27 int64 entries: 1 GiB each).
MAX_BATCH_STEPS = 1 << 27
#: Most iterations of one run: its history is six float64 arrays of this length (480 MB at the limit).
MAX_ITERATIONS = 10**7
#: Longest Monte Carlo episode: the batch advances one step at a time, so an iteration costs time linear in
#: the horizon (``gamma = 1 - 1e-6`` resolves to 6.9 million steps, hours per run).
MAX_HORIZON = 10**6


def _check_monte_carlo_size(config: PGConfig, gamma: float) -> None:
    """Refuse a Monte Carlo configuration whose episodes would not fit in memory or take hours, before any work."""
    T = config.resolved_horizon(gamma)
    if T > MAX_HORIZON:
        raise ValueError(f"the Monte Carlo horizon must be at most {MAX_HORIZON:,} steps, got {T:,} "
                         f"(`config.horizon`, or gamma = {gamma!r} with `config.horizon_tol` = {config.horizon_tol!r}); "
                         "set `config.horizon` or use gradient='exact'")
    steps = config.batch_size * T
    if steps > MAX_BATCH_STEPS:  # the episodes of one iteration are held as (batch_size, horizon) arrays
        raise ValueError(f"`config.batch_size` x horizon must be at most {MAX_BATCH_STEPS:,} steps per "
                         f"iteration, got {config.batch_size:,} x {T:,} = {steps:,}")


def train(
    model: RCMDP,
    *,
    variant: str,
    gradient: str = "exact",
    iterations: int | None = None,
    config: PGConfig | None = None,
    rng: Any = None,
    callback: Callable[[int, dict], Any] | None = None,
    algorithm: str | None = None,
) -> PGResult:
    """Robust-constrained policy gradient for ``min vhat(p0) s.t. uhat(p0) <= d0`` (the paper's Algorithm 1).

    ``algorithm`` (default ``config.algorithm``, whose default ``"auto"`` is
    the epigraph solver for the constrained variants) chooses between the
    paper's Lagrangian descent-ascent, described below, and the epigraph
    form (``algorithm="epigraph"``, docs/epigraph.md): bisection on a
    threshold ``b`` of ``F_b = max{vhat - b, uhat - d0}`` with a directly
    parametrised policy, exact (proximal bundle steps with each term's own
    worst-case kernels, :func:`rcmdp_lp._epigraph.epigraph_solve`) or Monte
    Carlo; its final policy is certified with ``rcmdp_lp.certify``. The
    epigraph is the default because the Lagrangian has no saddle point on
    some of the study's domains (machine replacement: a duality gap of at
    least 0.94) and stalls on others, while the epigraph reaches the
    certified reference on each (validation/bench_epigraph.py).

    Two-time-scale descent-ascent on the Lagrangian
    ``L(theta, lam) = vhat^pi(p0) + lam (uhat^pi(p0) - d0)`` (the paper's
    equation (2)) with the softmax tabular policy ``pi(a|s) ∝ exp(theta_sa)``::

        theta <- theta - zeta2(k) * grad_theta L(theta, lam_eff)     (fast)
        lam   <- max(0, lam + zeta1(k) * (J_d - d0))                  (slow)

    with the unit-free scaling, the damped multiplier ``lam_eff`` and, for
    the exact gradient, the natural-gradient direction by default (all in
    :class:`PGConfig`). None of these is in the paper: its Algorithm 1 as
    printed (one episode per iteration, raw steps, updates inside the
    backward loop, only four slips fixed) is ``algorithm="paper"`` with
    ``PGConfig.paper_algorithm1()`` (:mod:`rcmdp_pg._paper`).

    Parameters
    ----------
    model : RCMDP
    variant : {"nonrobust-unconstrained", "robust-unconstrained", "robust-constrained", "nonrobust-constrained"}
        Nonrobust variants use the nominal kernel; unconstrained variants keep
        ``lam = 0``. ``"robust-constrained"`` is the paper's problem (worst-case
        cost subject to the worst-case constraint), solved by ``config.algorithm``;
        for the Lagrangian methods its adversary is chosen by ``config.adversary``.
    gradient : {"exact", "monte-carlo"}, default "exact"
        ``"exact"``: exact values and Danskin gradients through
        :mod:`rcmdp_lp` (below). ``"monte-carlo"``: Algorithm 1, batched.
    iterations : int, optional
        Number of iterations (default ``config.iterations``, else 5000 exact /
        1000 Monte Carlo).
    config : PGConfig, optional
        All hyper-parameters (default ``PGConfig()``).
    rng : numpy Generator, int seed or None
        Randomness of the Monte Carlo version (:func:`rcmdp_lp._validation.as_rng`).
        An int (or None: a fresh seed is drawn and recorded) is stored as
        ``result.seed``; the same seed gives a bit-identical result (all
        fields except ``history["time"]`` and ``seconds``). The exact
        Lagrangian uses no randomness; the epigraph solver's restarts draw
        from ``rng`` in either version.
    callback : callable, optional
        ``callback(k, record)`` after iteration ``k`` with ``record`` a dict
        of that iteration's history entries; a truthy return value stops the
        run (``status="stopped"``).
    algorithm : {"auto", "epigraph", "lagrangian", "paper"}, optional
        Overrides ``config.algorithm`` (see :class:`PGConfig`). The epigraph
        needs a constrained variant; ``"paper"`` (the paper's Algorithm 1 as
        printed, :meth:`PGConfig.paper_algorithm1`) needs
        ``gradient="monte-carlo"``.

    Returns
    -------
    PGResult
        The last iterate ``theta``, ``lam``, ``policy = softmax(theta)`` and
        the history of every iteration (the values at the iterate *before*
        its update). ``status`` is ``"completed"``, ``"stopped"`` or
        ``"interrupted"`` (Ctrl-C / KeyboardInterrupt during the run: the
        last completed iterate is returned, not lost).

    Notes
    -----
    **Exact gradient.** At every iteration the worst-case kernels of the
    current policy are computed by adversary policy iteration (the
    iteration of ``robust_evaluate(model, pi, which, method="pi")``, built on
    ``rcmdp_lp._evaluate.policy_values`` / ``worst_kernel`` and warm-started
    from the previous iteration's kernels); the theta gradient
    is Danskin's: for a kernel K,
    ``d v^pi_K(p0) / d theta_sa = dK(s) pi(a|s) (Q(s,a) - V(s))`` with
    ``dK = p0^T (I - gamma P^pi_K)^{-1}`` (docs/policy_gradient.md). The cost term
    uses ``Kc`` and the constraint term ``Kd``:
    ``"separate"``: ``Kc`` worst for the cost, ``Kd`` worst for the
    constraint (the exact gradient of ``vhat + lam (uhat - d0)``, lambda step
    ``uhat - d0``); ``"cost"`` / ``"constraint"``: one common measure, the
    worst case of that value, for both terms and for the lambda step (the
    paper's Section 3.1 simplification; with ``"cost"`` the lambda step sees
    the constraint under the cost's worst case, which may be below
    ``uhat``: :func:`check_saddle` certifies the real ``uhat``). History
    ``vhat`` / ``uhat`` are the exact robust values (nominal values for the
    nonrobust variants); ``lagrangian`` is ``J_c + lam (J_d - d0)`` under the
    kernels used.

    **Monte Carlo (Algorithm 1).** Each iteration rolls out ``batch_size``
    episodes of ``T = config.resolved_horizon(gamma)`` steps from ``p0``,
    all advanced together with numpy (a loop over the T time steps only;
    categorical rows sampled by cumulative sums and one uniform each). Next
    states are sampled from the worst-case kernel
    ``rcmdp_lp._evaluate.worst_kernel(model, v)`` against ``v`` = the exact
    robust value of the current policy (cost or constraint, by the
    adversary), recomputed every ``config.kernel_every`` iterations (the
    "current value estimate" of line 9 is thus exact, not a critic);
    ``"separate"`` rolls out one batch under each kernel (cost returns from
    the first, constraint returns from the second). The backward pass
    computes ``g`` and ``h`` as printed. Deviations from the printed
    pseudo-code (docs/policy_gradient.md; 1-4 are slips of the printed version,
    5-7 are the library's design changes):

    1. theta *descends* (``theta -= ...``): the problem minimises costs;
    2. lambda is projected onto ``[0, lam_max]`` after each step;
    3. the adversary takes the *argmax* of ``p . v`` (the printed argmin
       belongs to rewards);
    4. step t of the score-function sum is weighted by ``gamma**t``: the
       estimator ``sum_t gamma^t (g_t + lam h_t) grad log pi(a_t|s_t)`` is
       unbiased for the gradient of the T-step discounted Lagrangian;
    5. the lambda step uses the episode's discounted constraint cost from
       ``t = 0`` (``h_0``, an estimate of ``uhat(p0)``), once per episode,
       not the cost-to-go of every step;
    6. ``d_t = d(s_t, a_t)`` from the model's ``(S, A)`` constraint costs
       (the paper's ``d(s)`` is the special case broadcast over actions);
    7. the per-step theta updates inside the backward loop use gradients
       computed at the episode's theta, so they are summed and applied once
       per iteration (averaged over the batch); lambda is updated after
       theta, with the batch mean of ``h_0``.

    History ``vhat`` / ``uhat`` are then the batch means of ``g_0`` and
    ``h_0`` (estimates of the values under the sampling kernels) and
    ``grad_norm`` is the norm of the estimated gradient.

    References
    ----------
    The paper, Section 3 and Algorithm 1; docs/evaluation.md, docs/reference.md and docs/policy_gradient.md.

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import RCMDP, L1Ball
    >>> from rcmdp_pg import train
    >>> P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.1, 0.9]]])
    >>> m = RCMDP(transitions=P, costs=[[1.0, 2.0], [3.0, 0.5]], constraint_costs=[[0.0, 1.0], [1.0, 0.0]],
    ...           budget=6.0, gamma=0.9, initial=[1.0, 0.0], ambiguity=L1Ball(0.2))
    >>> r = train(m, variant="robust-constrained", iterations=200)
    >>> r.status, r.policy.shape, bool(r.lam >= 0)
    ('completed', (2, 2), True)
    """
    if not isinstance(model, RCMDP):
        raise ValueError(f"`model` must be an RCMDP, got {type(model).__name__}")
    check_choice(variant, "variant", VARIANTS)
    check_choice(gradient, "gradient", GRADIENTS)
    if config is None:
        config = PGConfig()
    elif not isinstance(config, PGConfig):
        raise ValueError(f"`config` must be a PGConfig or None, got {type(config).__name__}")
    if iterations is None:
        iterations = config.iterations if config.iterations is not None else DEFAULT_ITERATIONS[gradient]
    if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) or iterations < 1:
        raise ValueError(f"`iterations` must be a positive integer, got {iterations!r}")
    if iterations > MAX_ITERATIONS:  # the history holds six float64 arrays of this length
        raise ValueError(f"`iterations` must be at most {MAX_ITERATIONS:,} (the history of each iteration is kept), "
                         f"got {int(iterations):,}")
    iterations = int(iterations)
    if callback is not None and not callable(callback):
        raise ValueError(f"`callback` must be callable or None, got {type(callback).__name__}")
    alg = config.algorithm if algorithm is None else check_choice(algorithm, "algorithm", ALGORITHMS)
    d_scale = abs(model.budget) + float(np.max(np.abs(model.constraint_costs))) / (1.0 - model.gamma)
    if config.budget_margin > d_scale:  # d0 - margin below every policy's worst-case constraint value
        raise ValueError(f"`config.budget_margin` must be at most |d0| + max|d| / (1 - gamma) = {d_scale:.6g} (a larger "
                         f"margin asks for a budget below every policy's constraint value), got {config.budget_margin!r}")
    if alg == "auto":
        alg = "epigraph" if variant.endswith("-constrained") else "lagrangian"
    if model.is_sparse and alg != "lagrangian" and not (alg == "epigraph" and gradient == "exact"):
        # sparse: the Lagrangian solver (exact or Monte Carlo) and the exact-gradient epigraph solver only
        require_dense(model, f"rcmdp_pg.train(algorithm={alg!r}, gradient={gradient!r})")
    if alg == "epigraph":
        if not variant.endswith("-constrained"):
            raise ValueError(f"`algorithm` 'epigraph' needs a constrained variant, got variant={variant!r}")
        if gradient == "monte-carlo":
            _check_monte_carlo_size(config, model.gamma)
        return _train_epigraph(model, variant, gradient, iterations, config, rng, callback)
    if alg == "paper":
        if gradient != "monte-carlo":
            raise ValueError(f"`algorithm` 'paper' (Algorithm 1 as printed) is Monte Carlo: it needs "
                             f"gradient='monte-carlo', got gradient={gradient!r}")
        from ._paper import train_paper

        if config.theta0 is not None:
            as_float_array(config.theta0, "config.theta0", shape=(model.S, model.A))
        if config.algorithm != "paper":  # train(algorithm="paper") with another config: the printed method's steps
            config = PGConfig.paper_algorithm1(
                adversary=config.adversary, lam0=config.lam0, theta0=config.theta0, budget_margin=config.budget_margin,
                horizon=config.horizon, horizon_tol=config.horizon_tol)
        _check_monte_carlo_size(config, model.gamma)
        seed, gen = _seed_of(rng)
        return train_paper(model, variant, iterations, config, gen, seed, callback)
    if config.b is None:
        raise ValueError("`config.b` None is only for algorithm='paper', got algorithm=" + repr(alg))
    natural = config.direction == "natural" or (config.direction == "auto" and gradient == "exact")
    if gradient == "monte-carlo" and config.direction == "natural":
        raise ValueError("`config.direction` 'natural' needs gradient='exact', got gradient='monte-carlo'")
    if gradient == "monte-carlo":
        _check_monte_carlo_size(config, model.gamma)
    S, A = model.S, model.A
    if config.theta0 is None:
        theta = np.zeros((S, A))
    else:
        theta = np.array(as_float_array(config.theta0, "config.theta0", shape=(S, A)))
    seed, gen = _seed_of(rng)

    robust, constrained = _flags(variant)
    adversary = config.adversary if (robust and constrained) else "separate"
    lam = config.lam0 if constrained else 0.0
    lam_max = np.inf if config.lam_max is None else config.lam_max
    d0_train = model.budget - config.budget_margin
    gamma = model.gamma
    c_scale, d_scale = _scales(model)
    T = config.resolved_horizon(gamma)
    a_used = config.a if config.a is not None else DEFAULT_A["natural" if natural else "gradient"]
    used = PGConfig.from_dict({**config.to_dict(), "horizon": T if gradient == "monte-carlo" else config.horizon,
                               "iterations": iterations, "a": a_used, "algorithm": "lagrangian"})
    disc = gamma ** np.arange(T, dtype=np.float64)
    # the multiplier's steps in the data's units: (1 - gamma) C0 / D**2 times a constraint difference, formed as
    # (C0 / D) ((J_d - d0) / D) so that neither factor under- or overflows at constraint scales near 2^+-600
    unit = d_scale if config.normalize else 1.0
    damp = config.lam_damping * ((1.0 - gamma) * (c_scale / d_scale) if config.normalize else 1.0)
    B = config.batch_size

    hist = {k: np.zeros(iterations) for k in HISTORY_FIELDS}
    status = "completed"
    done = 0
    kernels = None
    warm: dict = {}
    t0 = time.perf_counter()
    try:
        for k in range(iterations):
            pi = _softmax(theta)
            lam_eff = lam
            if gradient == "exact":
                out = lagrangian_gradient(model, theta, 0.0, variant, adversary, warm)
                gc, gd = out["parts"]
                Jd = gd.value
                if constrained and config.lam_damping > 0.0:
                    # damped multiplier (proportional term, docs/policy_gradient.md / PGConfig.lam_damping)
                    lam_eff = min(max(lam + damp * ((Jd - d0_train) / unit), 0.0), lam_max)
                grad = gc.grad + lam_eff * gd.grad
                direction = _natural(gc, gd, lam_eff) if natural else grad
                L, vh, uh = gc.value + lam_eff * (Jd - model.budget), out["vhat"], out["uhat"]
            else:
                if kernels is None or k % config.kernel_every == 0:
                    kernels = _mc_kernels(model, pi, variant, adversary, warm)
                grad_c, grad_d, Jc, Jd = _mc_estimate(model, pi, kernels, B, T, gen, disc)
                if constrained and config.lam_damping > 0.0:
                    lam_eff = min(max(lam + damp * ((Jd - d0_train) / unit), 0.0), lam_max)
                grad = grad_c + lam_eff * grad_d
                direction = grad
                L, vh, uh = Jc + lam_eff * (Jd - model.budget), Jc, Jd
            gnorm = norm2(grad)
            # --- updates (theta fast, lambda slow) -----------------------
            if config.normalize:
                C = c_scale + lam_eff * d_scale
                th_step = used.zeta2(k) * (1.0 - gamma) / C
                lam_step = config.zeta1(k) * (1.0 - gamma) * (c_scale / d_scale)
            else:
                th_step, lam_step = used.zeta2(k), config.zeta1(k)
            new_theta = theta - th_step * direction
            new_lam = lam
            if constrained:
                new_lam = float(min(max(lam + lam_step * ((Jd - d0_train) / unit), 0.0), lam_max))
            if not np.all(np.isfinite(new_theta)):
                raise FloatingPointError(f"theta became non-finite at iteration {k}: reduce `config.a`")
            # record the iterate before its update, then commit
            rec = {"lagrangian": L, "vhat": vh, "uhat": uh, "lam": lam, "grad_norm": gnorm,
                   "time": time.perf_counter() - t0}
            for key, val in rec.items():
                hist[key][k] = val
            theta, lam = new_theta, new_lam
            done = k + 1
            if callback is not None and callback(k, rec):
                status = "stopped"
                break
    except KeyboardInterrupt:
        status = "interrupted"
    seconds = time.perf_counter() - t0
    history = {key: val[:done].copy() for key, val in hist.items()}
    return PGResult(
        theta=theta,
        lam=float(lam),
        policy=_softmax(theta),
        history=history,
        config=used,
        seed=seed,
        variant=variant,
        gradient=gradient,
        status=status,
        iterations=done,
        model_digest=model.digest(),
        seconds=seconds,
    )


def _seed_of(rng: Any) -> tuple[int | None, np.random.Generator]:
    """``(seed, generator)`` by the conventions of :func:`train` (an int or None is recorded as the seed)."""
    if isinstance(rng, np.random.Generator):
        return None, rng
    if rng is None:
        seed = int(np.random.SeedSequence().entropy % (2**63))
    else:
        as_rng(rng)  # validates the type
        seed = int(rng)
        from ._result import SEED_LIMIT

        if seed >= SEED_LIMIT:  # the result file records the seed; its reader refuses larger ones
            raise ValueError(f"`rng` as a seed must be below 2**128 (a result records it), got an integer of "
                             f"{seed.bit_length()} bits")
    return seed, as_rng(seed)


def _train_epigraph(model, variant, gradient, iterations, config, rng, callback) -> PGResult:
    from ._epigraph import train_epigraph

    S, A = model.S, model.A
    if config.theta0 is not None:
        as_float_array(config.theta0, "config.theta0", shape=(S, A))
    seed, gen = _seed_of(rng)
    inner = config.epigraph_inner if config.epigraph_inner is not None else DEFAULT_EPIGRAPH_INNER[gradient]
    T = config.resolved_horizon(model.gamma)
    used = PGConfig.from_dict({**config.to_dict(), "horizon": T if gradient == "monte-carlo" else config.horizon,
                               "iterations": iterations, "algorithm": "epigraph", "epigraph_inner": inner})
    return train_epigraph(model, variant=variant, gradient=gradient, iterations=iterations, config=used, used=used,
                          gen=gen, seed=seed, callback=callback)
