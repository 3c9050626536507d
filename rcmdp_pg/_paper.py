"""The paper's Algorithm 1 as printed, with only its four slips fixed (docs/policy_gradient.md).

Algorithm 1 of the paper (Section 3.2) is episodic Monte Carlo: per
iteration ``k`` ONE trajectory of ``T`` steps is simulated under a worst-case
kernel, then a backward loop over ``t = T-1, ..., 0`` accumulates the
discounted cost-to-go ``g`` and constraint-to-go ``h`` and, at every step,
updates both parameters::

    g      <- c_t + gamma g
    h      <- d_t + gamma h
    theta  <- theta - zeta2(k) gamma^t (g + lam h) grad log pi(a_t | s_t)   (fixes 1 and 4)
    lam    <- max(0, lam + zeta1(k) (h - d0))                                (fix 2)

with ``grad log pi(a_t|s_t)`` recorded during the forward pass (at the
episode's ``theta``), raw (unscaled) steps ``zeta2(k) = a / (k+1)^a_power``,
``zeta1(k) = b / (k+1)^b_power``, no damping, no batch, no natural
gradient. The next states are drawn from ONE worst-case kernel shared by
both terms (the paper's Section 3.1 simplification; the worst case of the
cost, line 9 of the algorithm), fix 3: the *argmax* of ``p . v`` over the
ambiguity set. ``adversary="separate"`` is the same loop with each term's
own worst case (two trajectories per iteration, the cost terms from the
first, the constraint terms and the lambda step from the second): the
gradient of the paper's Lagrangian, equation (2).

The four fixes, each making the printed pseudo-code well defined for a
cost-minimising problem (and nothing else changed):

1. **descent sign**: the printed ``theta <- theta + ...`` ascends the cost;
2. **lam >= 0**: the multiplier is projected onto ``[0, inf)`` after each step;
3. **argmax adversary**: the printed ``argmin_p p^T g`` is the worst case
   for rewards; for costs the adversary maximises;
4. **gamma^t weights**: the score term of step ``t`` is weighted by
   ``gamma^t`` so that the sum estimates the gradient of the discounted
   value (without it the estimator is biased towards late steps).

Two readings that are interpretations, not fixes: the value ``g(xi|s')``
against which line 9 takes the worst case is undefined during the forward
pass, so it is the exact robust cost value of the current policy
(adversary policy iteration, recomputed every iteration; the same as the
library's Monte Carlo route); and the constraint cost ``d(s_t)`` is the
model's ``d(s_t, a_t)`` (the paper's is the special case constant in ``a``).
The paper gives no step-size constants: :func:`paper_steps` sets ``a`` and
``b`` once from the data's scale (documented there).
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np
from numba import njit

from rcmdp_lp import RCMDP

from ._config import PGConfig
from ._policy import _softmax, norm2
from ._result import HISTORY_FIELDS, PGResult

__all__ = ["paper_update", "paper_steps", "train_paper"]


def paper_steps(model: RCMDP) -> tuple[float, float]:
    """Step constants ``(a, b)`` for :meth:`PGConfig.paper_algorithm1`, set once from the data's scale.

    The paper leaves ``zeta2`` and ``zeta1`` open. With ``C = max|c|`` and
    ``D = max|d|`` (each 1 when 0): a cost-to-go is at most ``C / (1 - gamma)``,
    so ``a = (1 - gamma) / C`` moves a visited logit by at most 1 per step at
    ``k = 0``; ``b = (1 - gamma)^2 C / D^2`` moves ``lam`` by at most
    ``(1 - gamma) C / D`` per step, i.e. by about ``C / D`` (the scale at
    which ``lam h`` is comparable to ``g``) over ``1 / (1 - gamma)`` violating
    steps. Both are constants, so the method keeps the printed raw steps.

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import RCMDP, L1Ball
    >>> m = RCMDP(transitions=np.full((2, 2, 2), 0.5), costs=[[2.0, 0.0], [1.0, 1.0]],
    ...           constraint_costs=[[1.0, 0.0], [0.0, 1.0]], budget=5.0, gamma=0.9, initial=[1.0, 0.0],
    ...           ambiguity=L1Ball(0.1))
    >>> [round(x, 6) for x in paper_steps(m)]
    [0.05, 0.02]
    """
    c = float(np.max(np.abs(model.costs))) or 1.0
    d = float(np.max(np.abs(model.constraint_costs))) or 1.0
    g = model.gamma
    return (1.0 - g) / c, (1.0 - g) ** 2 * (c / d) / d


def paper_update(
    theta: np.ndarray,
    lam: float,
    cost_path: tuple[np.ndarray, np.ndarray],
    constraint_path: tuple[np.ndarray, np.ndarray],
    c: np.ndarray,
    d: np.ndarray,
    gamma: float,
    d0: float,
    zeta2: float,
    zeta1: float,
) -> tuple[np.ndarray, float, float, float]:
    """One iteration's backward loop of Algorithm 1 (module docstring), on recorded trajectories.

    Parameters
    ----------
    theta : ndarray, shape (S, A)
        Logits at the start of the episode (the recorded score functions
        ``grad log pi(a_t|s_t) = e_{a_t} - pi(.|s_t)`` use ``softmax(theta)``).
    lam : float
        Multiplier at the start of the backward loop.
    cost_path, constraint_path : (states, actions), each an int array of shape (T,)
        The trajectory whose costs ``c_t`` drive ``g`` and the one whose
        constraint costs ``d_t`` drive ``h`` and the lambda steps (the same
        trajectory for a shared worst case).
    c, d : ndarray, shape (S, A)
    gamma, d0, zeta2, zeta1 : float

    Returns
    -------
    (theta, lam, g0, h0)
        The updated parameters and the discounted totals from ``t = 0``.

    Examples
    --------
    >>> import numpy as np
    >>> th, lam, g0, h0 = paper_update(np.zeros((1, 2)), 0.0, (np.array([0]), np.array([1])),
    ...                                (np.array([0]), np.array([1])), np.array([[0.0, 2.0]]),
    ...                                np.array([[0.0, 1.0]]), 0.5, 0.5, 0.1, 1.0)
    >>> th.tolist(), lam, g0, h0
    ([[0.1, -0.1]], 0.5, 2.0, 1.0)
    """
    pi = _softmax(theta)
    sc, ac = (np.asarray(x, dtype=np.intp) for x in cost_path)
    sd, ad = (np.asarray(x, dtype=np.intp) for x in constraint_path)
    T = sc.shape[0]
    cs, ds = c[sc, ac], d[sd, ad]
    g_to_go, h_to_go, lam_at, lam = _backward(np.ascontiguousarray(cs, dtype=np.float64),
                                              np.ascontiguousarray(ds, dtype=np.float64), float(gamma), float(lam),
                                              float(zeta1), float(d0))
    disc = gamma ** np.arange(T, dtype=np.float64)
    S, A = pi.shape
    step = np.zeros((S, A))
    for states, actions, w in ((sc, ac, disc * g_to_go), (sd, ad, disc * lam_at * h_to_go)):
        first = np.bincount(states * A + actions, weights=w, minlength=S * A).reshape(S, A)
        per_state = np.bincount(states, weights=w, minlength=S)
        step += first - per_state[:, None] * pi
    new_theta = np.asarray(theta, dtype=np.float64) - zeta2 * step
    return new_theta, float(lam), float(g_to_go[0]) if T else 0.0, float(h_to_go[0]) if T else 0.0


@njit(cache=True, nogil=True)
def _backward(cs, ds, gamma, lam, zeta1, d0):  # pragma: no cover - compiled
    """The printed backward loop's recursions: cost/constraint-to-go and lam before each step's lam update."""
    T = cs.shape[0]
    g_to_go = np.empty(T)
    h_to_go = np.empty(T)
    lam_at = np.empty(T)
    g = 0.0
    h = 0.0
    for t in range(T - 1, -1, -1):  # theta's step t uses lam before the lam update of step t
        g = cs[t] + gamma * g
        h = ds[t] + gamma * h
        g_to_go[t] = g
        h_to_go[t] = h
        lam_at[t] = lam
        lam = max(0.0, lam + zeta1 * (h - d0))
    return g_to_go, h_to_go, lam_at, lam


@njit(cache=True, nogil=True)
def _draw(c, u):  # pragma: no cover - compiled
    """The first index whose cumulative sum exceeds ``u``, else the last positive entry (as ``_train._sample_rows``)."""
    j = np.searchsorted(c, u, side="right")
    if j >= c.shape[0]:
        j = np.searchsorted(c, c[-1], side="left")
    return j


@njit(cache=True, nogil=True)
def _walk(kcdf, pcdf, p0cdf, U):  # pragma: no cover - compiled
    T = (U.shape[0] - 1) // 2
    states = np.empty(T, dtype=np.intp)
    actions = np.empty(T, dtype=np.intp)
    s = _draw(p0cdf, U[0])
    for t in range(T):
        a = _draw(pcdf[s], U[2 * t + 1])
        states[t] = s
        actions[t] = a
        s = _draw(kcdf[s, a], U[2 * t + 2])
    return states, actions


def _rollout_one(kcdf: np.ndarray, pcdf: np.ndarray, p0cdf: np.ndarray, T: int, rng: np.random.Generator):
    """One episode of ``T`` steps (inverse-CDF sampling, ``2T + 1`` uniforms drawn at once, in numpy)."""
    U = rng.random(2 * T + 1)
    return _walk(np.ascontiguousarray(kcdf), np.ascontiguousarray(pcdf), np.ascontiguousarray(p0cdf), U)


def train_paper(
    model: RCMDP,
    variant: str,
    iterations: int,
    config: PGConfig,
    gen: np.random.Generator,
    seed: int | None,
    callback: Callable[[int, dict], Any] | None,
) -> PGResult:
    """Algorithm 1 as printed (module docstring); called by :func:`rcmdp_pg.train` with ``algorithm="paper"``.

    ``config.a`` / ``config.b`` (None: :func:`paper_steps`) with
    ``zeta2(k) = a / (k+1)^a_power`` and ``zeta1(k) = b / (k+1)^b_power``;
    ``config.adversary`` ``"cost"`` (default of
    :meth:`PGConfig.paper_algorithm1`), ``"constraint"`` or ``"separate"``;
    ``config.budget_margin`` is honoured (the study passes 0). Unvalidated
    (``train`` validates).
    """
    from ._train import _flags, _mc_kernels

    S, A = model.S, model.A
    theta = np.zeros((S, A)) if config.theta0 is None else np.array(config.theta0, dtype=np.float64)
    robust, constrained = _flags(variant)
    adversary = config.adversary if (robust and constrained) else "cost"
    T = config.resolved_horizon(model.gamma)
    a_def, b_def = paper_steps(model)
    a = config.a if config.a is not None else a_def
    b = config.b if config.b is not None else b_def
    used = PGConfig.from_dict({**config.to_dict(), "horizon": T, "iterations": iterations, "a": a, "b": b,
                               "algorithm": "paper", "step_offset": 1.0, "normalize": False, "lam_damping": 0.0,
                               "batch_size": 1, "direction": "gradient"})
    lam = config.lam0 if constrained else 0.0
    d0 = model.budget - config.budget_margin
    c, d, gamma = np.asarray(model.costs), np.asarray(model.constraint_costs), model.gamma
    p0cdf = np.cumsum(model.initial)
    hist = {k: np.zeros(iterations) for k in HISTORY_FIELDS}
    warm: dict = {}
    status = "completed"
    done = 0
    t0 = time.perf_counter()
    try:
        for k in range(iterations):
            pi = _softmax(theta)
            kernels = _mc_kernels(model, pi, variant, adversary, warm)
            pcdf = np.cumsum(pi, axis=1)
            paths = [_rollout_one(np.cumsum(K, axis=2), pcdf, p0cdf, T, gen) for K in kernels]
            z2 = a / (1.0 + k) ** used.a_power
            z1 = (b / (1.0 + k) ** used.b_power) if constrained else 0.0
            new_theta, new_lam, g0, h0 = paper_update(theta, lam, paths[0], paths[-1], c, d, gamma, d0, z2, z1)
            if not constrained:
                new_lam = 0.0
            if not np.all(np.isfinite(new_theta)):
                raise FloatingPointError(f"theta became non-finite at iteration {k}: reduce `config.a`")
            rec = {"lagrangian": g0 + lam * (h0 - model.budget), "vhat": g0, "uhat": h0, "lam": lam,
                   "grad_norm": norm2(new_theta - theta) / z2, "time": time.perf_counter() - t0}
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
    return PGResult(theta=theta, lam=float(lam), policy=_softmax(theta),
                    history={key: val[:done].copy() for key, val in hist.items()}, config=used, seed=seed,
                    variant=variant, gradient="monte-carlo", status=status, iterations=done,
                    model_digest=model.digest(), seconds=seconds, algorithm="paper")
