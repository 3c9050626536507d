"""Unvalidated dynamic-programming kernels for the reference optima (docs/evaluation.md and docs/reference.md).

Everything here works on a validated :class:`~rcmdp_lp.RCMDP` and plain
arrays, without input checks, so that the branch and bound of
:mod:`rcmdp_lp._bnb` can call it thousands of times. The public, validated
entry points are in :mod:`rcmdp_lp._reference`.

The one building block is *policy iteration over a box of policies*:
``B = prod_s B_s`` with ``B_s = {pi_s in simplex : lo_s <= pi_s <= hi_s}``.
The full policy space is the box ``lo = 0, hi = 1``. For a value vector
``v`` the box-restricted robust Bellman operator (docs/reference.md) is

``(T_B v)(s) = min_{pi_s in B_s} sum_a pi_s(a) q(s, a)``,
``q(s, a) = c(s, a) + gamma max_{p in P_sa} p . v``,

and the inner minimum over ``B_s`` is the greedy fill :func:`greedy_fill`
(start at ``lo_s``, give the remaining mass to the actions in increasing
order of ``q``, each up to ``hi_s``). ``T_B`` is monotone and a
``gamma``-contraction, and its fixed point is ``min_{pi in B} vhat^pi``
(s,a-rectangularity: the adversary's choice at one row does not constrain
another). Policy iteration alternates an exact robust evaluation (adversary
policy iteration, docs/evaluation.md) with a greedy-fill improvement; each
policy it visits is a vertex of the box, the values decrease monotonically,
so it terminates.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import sparse

from ._errors import ConvergenceError
from ._adversary import NOISE_ULPS, best_response, best_response_values, policy_matrix, policy_values, row_magnitudes
from ._evaluate import worst_kernel
from ._model import RCMDP

__all__ = ["greedy_fill", "robust_values", "box_pi", "BoxSolution", "occupancy", "full_box", "lagrange_costs", "worst"]

#: Relative threshold below which a policy or adversary change is not an improvement.
IMPROVE_TOL = 1e-11


def _floor(c: np.ndarray, pi: np.ndarray | None = None) -> Any:
    """The absolute part of the improvement threshold: the stage costs' own scale.

    With a policy ``pi``, the cost it pays at each state, ``|c_pi(s)|`` with ``c_pi(s) = sum_a pi(s, a)
    c(s, a)``, shape ``(S,)``: one number per state, so that the adversary's threshold at a row
    (:func:`rcmdp_lp._adversary.gain_threshold`, which adds the row's own ``K_sa . |v|``) does not see
    the costs of other states. Without one, ``max |c|`` over every pair. The threshold is relative to the
    data, so the same problem in other units (costs of order 1e-9 or 1e9) takes the same steps; a fixed
    floor of 1 stopped policy iteration on costs of order 1e-9 at a non-minimiser (every improvement
    looked like noise). A floor over every pair, or over every state, let one unused action or one
    unreachable state of cost ``1e11`` beside costs of order 1 (a "big M") make the threshold 1, and the
    adversary ignored gains of 0.3: a policy's robust value came out as its nominal one (8.39 against 10).
    """
    if not np.size(c):
        return 0.0
    if pi is None:
        return float(np.max(np.abs(c)))
    return np.abs(np.sum(pi * c, axis=1))


def worst(model: RCMDP, v: np.ndarray) -> np.ndarray:
    """Worst-case kernel against ``v`` for the many calls of policy iteration.

    Radius 0 everywhere: the nominal kernel. Otherwise the compiled exact
    kernel (``method="fast"``), which runs small batches serially (about
    0.01 ms at S = 10, A = 10, against 0.08 ms for the numpy greedy) and
    only large ones in parallel threads.
    """
    amb = model.ambiguity
    if amb.rectangularity != "none" and not np.any(amb.radius > 0):  # a scenario set's radius is not a ball's
        return model.transitions if model.is_sparse else np.asarray(model.transitions)
    return worst_kernel(model, v, "fast")


def full_box(S: int, A: int) -> tuple[np.ndarray, np.ndarray]:
    """The box of all policies: ``lo = 0``, ``hi = 1``."""
    return np.zeros((S, A)), np.ones((S, A))


def _made_here(K: Any, kernel: Any, model: RCMDP) -> bool:
    """Whether ``K`` is a dense kernel :func:`box_pi` made itself (not the caller's ``kernel``, not the model's rows).

    Memory, not identity, decides: a view of the model's rows (or of the caller's kernel) is never written
    over, whatever its flags say (a model's arrays lose their read-only flag through pickle in older code).
    """
    if not (isinstance(K, np.ndarray) and K.flags.c_contiguous and K.flags.writeable):
        return False
    for other in (kernel, model.transitions):
        if isinstance(other, np.ndarray) and np.may_share_memory(K, other):
            return False
    return True


def greedy_fill(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``argmin {pi_s . q_s : lo_s <= pi_s <= hi_s, sum pi_s = 1}`` for every row ``s``.

    Assumes ``sum lo_s <= 1 <= sum hi_s``. Start at ``lo_s`` and pour the
    remaining mass ``1 - sum lo_s`` into the actions by increasing ``q``, each
    up to ``hi_s`` (docs/reference.md). With ``lo = 0, hi = 1`` this is the
    one-hot argmin (first index on ties).
    """
    if not lo.any() and (hi >= 1.0).all():  # the full box: the one-hot argmin (first index on ties), as below
        pi = np.zeros_like(q)
        pi[np.arange(q.shape[0]), np.argmin(q, axis=1)] = 1.0
        return pi
    order = np.argsort(q, axis=1, kind="stable")
    lo_o = np.take_along_axis(lo, order, axis=1)
    w = np.take_along_axis(hi, order, axis=1) - lo_o
    rest = 1.0 - lo.sum(axis=1)
    before = np.cumsum(w, axis=1) - w
    add = np.clip(rest[:, None] - before, 0.0, w)
    pi = np.empty_like(lo)
    np.put_along_axis(pi, order, lo_o + add, axis=1)
    return pi


def robust_values(
    model: RCMDP, c: np.ndarray, pi: np.ndarray, K: np.ndarray | None = None, *, robust: bool = True,
    max_iter: int = 1000,
) -> tuple[np.ndarray, np.ndarray]:
    """Robust values of ``pi`` for stage cost ``c`` by adversary policy iteration (docs/evaluation.md).

    ``K`` (a kernel inside the set) warm-starts the adversary; the nominal
    kernel by default. Returns ``(v, K)`` with ``v = v^pi_K`` and ``K`` worst
    against ``v`` up to the relative threshold :data:`IMPROVE_TOL`. With
    ``robust=False`` the nominal values and the nominal kernel.
    """
    if not robust:
        K = model.transitions if model.is_sparse else np.array(model.transitions)
        return policy_values(K, c, pi, model.gamma), K
    v, K, _ = best_response(model, pi, c, K, max_iter=max_iter, rtol=IMPROVE_TOL, floor=_floor(c, pi))
    return v, K


def occupancy(model: RCMDP, K: np.ndarray, pi: np.ndarray) -> np.ndarray:
    """Unnormalised discounted state occupancy ``p0^T (I - gamma P^pi_K)^{-1}``, shape ``(S,)``.

    A CSR ``K`` ``(S*A, S)``: one sparse LU of ``I - gamma P^pi_K``, solved with its transpose.
    """
    if sparse.issparse(K):
        from scipy.sparse import linalg as splinalg

        # the LU of I - gamma P^pi, solved with its transpose (rcmdp_lp._adversary.sparse_occupancy: a worst-case
        # kernel's dense column is cheap for COLAMD, the transpose's dense row fills in)
        M = (sparse.identity(model.S, format="csr") - model.gamma * policy_matrix(K, pi)).tocsc()
        return splinalg.splu(M, permc_spec="COLAMD").solve(np.asarray(model.initial, dtype=np.float64), trans="T")
    M = np.eye(model.S) - model.gamma * policy_matrix(K, pi)
    return np.linalg.solve(M.T, model.initial)


def lagrange_costs(model: RCMDP, lam: float) -> np.ndarray:
    """``c + lam d`` (docs/reference.md)."""
    return model.costs + lam * model.constraint_costs


@dataclass(frozen=True)
class BoxSolution:
    """Result of :func:`box_pi` (internal).

    Attributes
    ----------
    policy : (S, A)   an optimal policy of the box (a vertex of the box).
    values : (S,)     its robust values ``vhat^policy`` (float).
    kernel : (S, A, S) worst-case kernel against ``values`` (every row).
    q : (S, A)        ``c + gamma kernel @ values``.
    lower_values : (S,)  ``values - max(values - T_B values, 0) / (1 - gamma)``:
        a lower bound on ``min_{pi in B} vhat^pi`` (docs/certificates.md, the
        deflation argument applied to the monotone contraction ``T_B``).
    residual : float  ``||T_B values - values||_inf`` (Bellman optimality residual).
    iterations : int  policy improvements.
    """

    policy: np.ndarray
    values: np.ndarray
    kernel: np.ndarray
    q: np.ndarray
    lower_values: np.ndarray
    residual: float
    iterations: int

    def value(self, model: RCMDP) -> float:
        return float(model.initial @ self.values)

    def lower(self, model: RCMDP) -> float:
        return float(model.initial @ self.lower_values)


def _switches(cur: np.ndarray, best: np.ndarray, c: np.ndarray, K: Any, v: np.ndarray, gamma: float,
              pi: np.ndarray, new: np.ndarray) -> np.ndarray:
    """Boolean ``(S,)``: the states where the minimiser's new mixture improves on the current one.

    ``cur - best`` must exceed :data:`IMPROVE_TOL` times the rounding scale of the two Q-value mixtures
    compared, ``sum_a (pi + new)(s, a) (|c(s, a)| + gamma K_sa . |v|)``, local to the state and to the
    actions the two mixtures use, and the solves' float floor ``NOISE_ULPS eps max|v|``
    (:func:`rcmdp_lp._adversary.gain_threshold`; the larger of the two counts), so that an unused action or an unreachable state of cost
    ``1e11`` does not blunt it (one threshold for every state, ``1e-11 (max|c_pi| + max|v|)``, was 10 there
    and left improvements of 0.3 untaken). The row magnitudes are formed only where the gain exceeds the
    floor.
    """
    gain = cur - best
    imp = gain > NOISE_ULPS * np.finfo(float).eps * (float(np.max(np.abs(v))) if v.size else 0.0)
    idx = np.flatnonzero(imp)
    if idx.size:
        qmag = np.abs(c[idx]) + gamma * row_magnitudes(K, v, c.shape, idx)
        imp[idx] = gain[idx] > IMPROVE_TOL * ((pi[idx] + new[idx]) * qmag).sum(axis=1)
    return imp


def box_pi(
    model: RCMDP,
    c: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    *,
    robust: bool = True,
    policy: np.ndarray | None = None,
    kernel: np.ndarray | None = None,
    max_iter: int = 1000,
    worst_kernel: bool = True,
) -> BoxSolution:
    """``min_{pi in B} vhat^pi`` for stage cost ``c`` by policy iteration over the box (docs/reference.md).

    ``policy`` (inside the box) and ``kernel`` warm-start the iteration; the
    default start is the myopic greedy fill of ``c``. With ``robust=False``
    the nominal model (Howard's policy iteration when the box is full).
    A state's action distribution changes only where the greedy fill
    improves it by more than :data:`IMPROVE_TOL` (relative), so float noise
    cannot make it cycle. ``worst_kernel`` (default): the solution's kernel is
    the worst case against its values, bit for bit (the reference search
    rebuilds it from the values); False: the adversary's last kernel, for
    which ``values = v^policy_kernel`` and which is worst against them up to
    the improvement threshold (one pass over the rows fewer: 0.26 of 2.2 ms
    at ``S = 200``, ``A = 5``).
    """
    if model.is_sparse and robust:
        model.ambiguity.check_sparse("solve_robust_mdp")
    if robust and (own := model.ambiguity.box_pi(model, c, lo, hi, policy=policy, kernel=kernel,
                                                 max_iter=max_iter)) is not None:
        return own  # s-rectangular sets: per-state min-max LPs (randomised policies)
    if robust and model.ambiguity.rectangularity == "none":  # no robust Bellman operator: the set's own answer
        return model.ambiguity.box_solution(model, c, lo, hi, policy=policy, max_iter=max_iter)
    g = model.gamma
    pi = greedy_fill(c, lo, hi) if policy is None else np.array(policy, dtype=np.float64)
    K = kernel
    for it in range(max_iter + 1):
        floor = _floor(c, pi)  # the costs this iterate pays (a big-M action elsewhere must not blunt it)
        if robust:
            # the adversary's final check computed the worst-case values against v: q without a kernel. A kernel
            # an earlier step of this loop made (not the caller's warm start, not the model's rows) is
            # replaced in place: no fresh array of the kernel's size per step (their page faults cost as
            # much as the kernel pass at S = 200)
            v, K, _, Kv = best_response_values(model, pi, c, K, max_iter=1000, rtol=IMPROVE_TOL, floor=floor,
                                               k0_owned=_made_here(K, kernel, model))
            if Kv is None:  # a set that answered the adversary itself
                Kv = np.reshape(worst(model, v) @ v, c.shape)
        else:
            v, K = robust_values(model, c, pi, K, robust=False)
            Kv = np.reshape(model.transitions @ v, c.shape)
        q = c + g * Kv
        new = greedy_fill(q, lo, hi)
        cur = (pi * q).sum(axis=1)
        best = (new * q).sum(axis=1)
        imp = _switches(cur, best, c, K, v, g, pi, new)
        if not imp.any():
            break
        if it == max_iter:
            raise ConvergenceError(f"policy iteration over the box did not converge in {max_iter} iterations")
        pi = pi.copy()
        pi[imp] = new[imp]
    Tv = best
    r = float(np.max(v - Tv))
    lower = v - max(r, 0.0) / (1.0 - g)
    if not robust:
        Kw = model.transitions
    elif not worst_kernel and K is not None:
        Kw = K
    elif _made_here(K, kernel, model) and model.ambiguity.rectangularity == "sa" and not model.is_sparse:
        # the worst-case rows against the final values, once, written over the last step's kernel (the same
        # greedy, the same bits as worst(model, v))
        P = model.transitions.reshape(model.S * model.A, model.S)
        psi = np.ascontiguousarray(model.ambiguity.radius_for((model.S, model.A)), dtype=np.float64).reshape(-1)
        model.ambiguity.worst_rows_into(P, v, psi, model.ambiguity.row_weights((model.S, model.A, model.S)),
                                        np.arange(P.shape[0], dtype=np.int64), K.reshape(P.shape))
        Kw = K
    else:
        Kw = worst(model, v)  # the worst-case rows against the final values, once
    return BoxSolution(
        policy=pi, values=v, kernel=Kw, q=q, lower_values=lower,
        residual=float(np.max(np.abs(Tv - v))), iterations=it,
    )
