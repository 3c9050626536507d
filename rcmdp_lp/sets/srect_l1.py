"""The s-rectangular L1 set: one L1 budget per state, shared by its actions (docs/sets.md, "s-rectangular L1").

``P_s = {(p_a)_a : p_a in simplex, sum_a ||p_a - pbar_{s,a}||_1 <= r_s}``
(with ``support_only``, every ``p_a`` on the support of ``pbar_{s,a}``).

One module holds what the algorithms need from this set:

* the float worst case for a fixed policy: a fractional knapsack over the
  per-action L1 curves, compiled in :mod:`rcmdp_lp.sets._srect_kernels`
  (``method="fast"``), a second implementation in numpy that sorts all
  segments of a state (``"numpy"``), and the joint per-state LP in cvxpy
  (``"lp"``);
* the robust evaluation LP (least super-solution with the joint per-state
  dual) for ``robust_evaluate(method="lp")``;
* the robust optimal policy: robust policy iteration whose improvement step
  solves the per-state min-max exactly as one LP per state (HiGHS, all
  states in one sparse program), which randomises where it must;
* the certificate builder's exact greedy on rationals and, written
  separately, the verifier's weak-duality bound with the certificate's
  per-state multiplier ``lam_s``:
  ``max_joint <= lam_s r_s + sum_a sum_i pbar_ai max(pi_a u_i, pi_a max_j u_j - 2 lam_s)``.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, ClassVar

import numpy as np

from .._highs import highs_direct
from .._validation import as_float_array
from . import _srect_kernels
from .base import AmbiguitySet, _readonly

__all__ = ["SRectL1Ball", "srect_worst_numpy", "srect_worst_lp", "srect_lp_values", "srect_box_pi",
           "srect_exact_greedy", "srect_box_kernel", "srect_row_values"]


@dataclass(frozen=True, eq=False, repr=False)
class SRectL1Ball(AmbiguitySet):
    """s-rectangular L1 set: ``sum_a ||p_{s,a} - pbar_{s,a}||_1 <= r_s`` at every state (docs/sets.md).

    The adversary picks the rows of all actions of a state jointly; its
    budget ``r_s`` is shared by them. ``radius`` is a scalar (the same
    budget at every state) or an array of shape ``(S,)``. ``r_s >= 2 A``
    holds every choice of rows. The worst case depends on the policy's
    weights ``pi(.|s)``, so ``rectangularity = "s"``: the row-wise entry
    point :func:`rcmdp_lp.worst_case` refuses it; everything that evaluates
    or optimises a policy accepts it (docs/sets.md lists what applies).

    Examples
    --------
    State 1 is absorbing with cost 1 (value 2). State 0's budget 0.5 is
    shared by its two actions: 1/4 of one row's mass moves to state 1,
    so ``vhat(p0) = 2/9``; an L1 ball of radius 0.5 around each row
    moves 1/4 in both rows and gives 2/5.

    >>> import numpy as np
    >>> from rcmdp_lp import RCMDP, L1Ball, SRectL1Ball, robust_evaluate
    >>> P = np.array([[[1.0, 0.0], [1.0, 0.0]], [[0.0, 1.0], [0.0, 1.0]]])
    >>> m = RCMDP(transitions=P, costs=[[0.0, 0.0], [1.0, 1.0]], constraint_costs=[0.0, 0.0],
    ...           budget=0.0, gamma=0.5, initial=[1.0, 0.0], ambiguity=SRectL1Ball([0.5, 0.0]))
    >>> pi = [[0.5, 0.5], [0.5, 0.5]]
    >>> r = robust_evaluate(m, pi)
    >>> round(r.value, 12), float(np.abs(r.kernel[0] - P[0]).sum())
    (0.222222222222, 0.5)
    >>> round(robust_evaluate(m.replace(ambiguity=L1Ball(0.5)), pi).value, 12)
    0.4
    """

    kind: ClassVar[str] = "srect_l1"
    rectangularity: ClassVar[str] = "s"
    needs_multipliers: ClassVar[bool] = True

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.radius.ndim > 1:
            raise ValueError(f"`radius` of an SRectL1Ball must be a scalar or have shape (S,) (one budget per "
                             f"state), got shape {self.radius.shape}")

    # -- shapes ------------------------------------------------------------
    def state_radius(self, S: int) -> np.ndarray:
        """The per-state budgets ``r`` ``(S,)``."""
        if self.radius.ndim == 1 and self.radius.shape[0] != S:
            raise ValueError(f"`radius` has shape {self.radius.shape}, expected a scalar or shape ({S},) "
                             f"(one budget per state)")
        return np.broadcast_to(self.radius, (S,))

    def radius_for(self, batch_shape: tuple[int, ...]) -> np.ndarray:
        """The state budget repeated over the actions: ``(S, A)`` for ``batch_shape = (S, A)``."""
        if len(batch_shape) != 2:
            raise ValueError(f"an SRectL1Ball has one budget per state: rows must come as (S, A), got batch "
                             f"shape {tuple(batch_shape)}")
        S, A = batch_shape
        return np.broadcast_to(self.state_radius(S)[:, None], (S, A))

    def validate(self, S: int, A: int) -> None:
        self.state_radius(S)

    # -- float geometry -----------------------------------------------------
    def norm(self, diff: np.ndarray) -> np.ndarray:
        """The L1 norm of ``p - pbar`` along the last axis (a row's share of its state's budget)."""
        return np.abs(diff).sum(axis=-1)

    def contains(self, p: Any, nominal: Any, *, tol: float = 1e-9) -> np.ndarray:
        """Float membership per state: ``p`` and ``nominal`` ``(S, A, S)``, returns ``(S,)`` booleans."""
        p = np.asarray(p, dtype=np.float64)
        nominal = np.asarray(nominal, dtype=np.float64)
        if p.ndim != 3 or p.shape != nominal.shape:
            raise ValueError(f"`p` and `nominal` must both have shape (S, A, S), got {p.shape} and {nominal.shape}")
        ok = ((p >= -tol).all(axis=-1) & (np.abs(p.sum(axis=-1) - 1.0) <= tol)).all(axis=-1)
        ok &= np.abs(p - nominal).sum(axis=(1, 2)) <= self.state_radius(p.shape[0]) + tol
        if self.support_only:
            ok &= (np.where(nominal > 0, 0.0, np.abs(p)) <= tol).all(axis=(1, 2))
        return ok

    def radius_violation(self, K: np.ndarray, P: np.ndarray, radius: np.ndarray) -> float:
        """Largest excess of a state's total L1 deviation over its budget."""
        return float(np.max(_srect_kernels.state_deviation(K, P) - self.state_radius(P.shape[0])))

    # -- row-wise routes do not apply -----------------------------------------
    def _rowwise(self, what: str):
        raise ValueError(f"{what} needs an sa-rectangular ambiguity set, got SRectL1Ball (rectangularity 's'): "
                         "its worst case is a joint choice per state; use policy_worst_kernel")

    def worst_rows(self, P, v, psi, W, method="fast"):
        self._rowwise("worst_rows")

    def lp_constraints(self, cp, p, P, psi, W):
        self._rowwise("lp_constraints")

    def lp_dual_constraints(self, cp, z, alpha, diff, P, psi, W):
        self._rowwise("lp_dual_constraints")

    def verify_row_values(self, NP, Npsi, Dpsi, Nu, Du, lam, S, A):
        self._rowwise("verify_row_values")

    # -- the adversary's response to a fixed policy ---------------------------
    def policy_worst_kernel(self, model, pi, v, method="fast"):
        """``(K, K @ v)``: at every state the joint choice maximising ``sum_a pi(a|s) K[s, a] . v``.

        ``method``: ``"fast"`` (compiled knapsack), ``"numpy"`` (sort of all
        segments per state) or ``"lp"`` (the joint per-state LP in cvxpy).
        """
        if pi is None:
            raise ValueError("the worst case of an SRectL1Ball depends on the policy: `pi` (S, A) is required")
        return self.joint_worst_case(model.transitions, np.asarray(v, dtype=np.float64), pi, method)

    def joint_worst_case(self, P, v, pi, method="fast"):
        """``(K, K @ v)`` for nominal ``P`` (S, A, S): the joint per-state choice against ``pi`` (inputs validated)."""
        rad = self.state_radius(P.shape[0])
        if method == "fast":
            K, Kv, _ = _srect_kernels.srect_worst(P, v, pi, rad, self.support_only)
        elif method == "numpy":
            K, Kv, _ = srect_worst_numpy(P, v, pi, rad, self.support_only)
        elif method == "lp":
            K = srect_worst_lp(P, v, pi, rad, self.support_only)
            Kv = K @ v
        else:
            raise ValueError(f"`method` must be one of 'fast', 'numpy', 'lp', got {method!r}")
        return K, Kv

    def improving(self, pi, gain, threshold):
        """Replace every row of a state whose ``pi``-weighted gain exceeds the ``pi``-weighted ``threshold``
        (a joint choice; ``threshold`` a scalar or per row, :func:`rcmdp_lp._adversary.gain_threshold`)."""
        state = (pi * gain).sum(axis=1) > (pi * threshold).sum(axis=1)
        return np.broadcast_to(state[:, None], gain.shape)

    def lp_robust_values(self, model, pi, c):
        """``(v, K, solver)`` for ``robust_evaluate(method="lp")``: the joint dual LP, then the LP worst kernel."""
        cpi = (pi * c).sum(axis=1)
        v, solver = srect_lp_values(model, pi, cpi)
        K = srect_worst_lp(model.transitions, v, pi, self.state_radius(model.S), self.support_only)
        return v, K, solver

    def box_pi(self, model, c, lo, hi, *, policy=None, kernel=None, max_iter=1000):
        """Robust policy iteration over the box ``lo <= pi <= hi`` (see :func:`srect_box_pi`)."""
        return srect_box_pi(model, c, lo, hi, policy=policy, kernel=kernel, max_iter=max_iter)

    # -- reference bounds (rcmdp_lp._bnb_exact) -------------------------------
    def exact_box_row_values(self, X, model, cost, lo, hi, v, vq):
        """Exact ``p_r . v`` of the adversary's max-min kernel for the box, made exactly feasible.

        See :func:`srect_box_kernel`: a kernel exactly inside the set, so the
        box bound it gives is valid whatever the float LP did.
        """
        K = srect_box_kernel(X, model, cost, lo, hi, v)
        return srect_row_values(X, K, vq)

    # -- exact side, certificate builder ------------------------------------
    def exact_rows(self, X, v, vq):
        K, lam = srect_exact_greedy(X, vq)
        out = np.empty(X.S * X.A, dtype=object)
        out[:] = [lam[r // X.A] for r in range(X.S * X.A)]
        return K, out

    def exact_bound_and_kernel(self, X, v, vq):
        from .._exact import QA

        K, lam = srect_exact_greedy(X, vq)
        lamf = np.array([float(x) for x in lam])  # any lam >= 0 gives a bound (weak duality)
        lamr = np.repeat(lamf, X.A)
        B = _builder_dual_rows(X, vq, QA.from_float(lamr), self.support_only)
        return B, K, lamr

    def exact_improving(self, X, K, Knew, vq, gain):
        """Builder: states whose exact ``pi``-weighted gain is positive, as a row mask ``(S*A,)``."""
        gain = (Knew.dot(vq) - K.dot(vq)).reshape(X.S, X.A)
        state = np.array([sum((p * g for p, g in zip(X.pi[s], gain[s])), Fraction(0)) > 0 for s in range(X.S)],
                         dtype=bool)
        return np.repeat(state, X.A)

    # -- exact side, verifier ---------------------------------------------------
    def verify_policy_row_values(self, NP, Npsi, Dpsi, Nu, Du, lam, Npi, Dpi, S, A):
        return _verify_dual_rows(NP, Npsi, Dpsi, Nu, Du, lam, Npi, Dpi, S, A, self.support_only)

    def verify_sizes(self, dev, unit, S, A):
        return _verify_state_sizes(dev, unit, S, A)

    # -- description --------------------------------------------------------
    def describe(self) -> str:
        r = self.radius
        rad = f"budget {float(r)!r} per state" if r.ndim == 0 else \
            f"budget per state in [{float(r.min())!r}, {float(r.max())!r}]"
        extra = ", support only" if self.support_only else ""
        return f"srect_l1 (s-rectangular L1) set, {rad}{extra}"

    @classmethod
    def _field_doc(cls, name: str) -> str:  # pragma: no cover - no extra fields
        return super()._field_doc(name)


# ---------------------------------------------------------------------------
# float, numpy (the second implementation, method="numpy")
# ---------------------------------------------------------------------------
def srect_worst_numpy(P: np.ndarray, v: np.ndarray, pi: np.ndarray, rad: np.ndarray,
                      support_only: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(K, K @ v, lam)`` by sorting all ``A * S`` segments of every state (numpy).

    Segment ``(a, j)`` (``j`` not the best entry ``i*_a`` of row ``a``,
    ``pbar_aj > 0``) has length ``2 pbar_aj`` in L1 budget and gain
    ``pi_a (v*_a - v_j) / 2`` per unit. The segments of a state are sorted by
    gain (decreasing) and taken while the budget lasts (a fractional
    knapsack); the mass they free, half the budget they use, goes to
    ``i*_a``. ``lam`` is the gain of the first segment not taken in full (0
    if there is none): a multiplier of the budget.
    """
    S, A, _ = P.shape
    v = np.asarray(v, dtype=np.float64)
    if support_only:
        vs = np.where(P > 0, v[None, None, :], -np.inf)
        istar = np.argmax(vs, axis=2)  # first index of the best supported value
    else:
        istar = np.full((S, A), int(np.argmax(v)))
    vstar = v[istar]  # (S, A)
    gain = pi[:, :, None] * (vstar[:, :, None] - v[None, None, :]) / 2.0
    length = 2.0 * P
    ok = (P > 0) & (gain > 0)
    ok[np.arange(S)[:, None], np.arange(A)[None, :], istar] = False
    gain = np.where(ok, gain, 0.0).reshape(S, A * S)
    length = np.where(ok, length, 0.0).reshape(S, A * S)
    idx = np.argsort(-gain, axis=1, kind="stable")
    g_sorted = np.take_along_axis(gain, idx, axis=1)
    l_sorted = np.take_along_axis(length, idx, axis=1)
    before = np.cumsum(l_sorted, axis=1) - l_sorted
    take = np.clip(rad[:, None] - before, 0.0, l_sorted)
    rest = (take < l_sorted) & (g_sorted > 0)  # segments not taken in full
    first = np.argmax(rest, axis=1)
    lam = np.where(rest.any(axis=1), g_sorted[np.arange(S), first], 0.0)
    moved = np.empty_like(take)
    np.put_along_axis(moved, idx, take / 2.0, axis=1)
    moved = moved.reshape(S, A, S)
    full = moved >= P  # whole entries moved: exactly 0 left
    K = np.where(full & (moved > 0), 0.0, P - moved)
    K[np.arange(S)[:, None], np.arange(A)[None, :], istar] += moved.sum(axis=2)
    return K, K @ v, lam


# ---------------------------------------------------------------------------
# the LP references (cvxpy): the joint per-state worst case and the robust evaluation LP
# ---------------------------------------------------------------------------
def srect_worst_lp(P: np.ndarray, v: np.ndarray, pi: np.ndarray, rad: np.ndarray, support_only: bool) -> np.ndarray:
    """The joint per-state worst case as one cvxpy LP (Clarabel, HiGHS fallback): ``K`` ``(S, A, S)``.

    ``P`` ``(n, A, S)``: the rows of ``n`` states (``pi`` ``(n, A)``, ``rad``
    ``(n,)``). ``max sum_{s,a} pi(a|s) p_{s,a} . v`` over ``p >= 0`` with rows summing
    to 1, ``|p - pbar| <= t`` and ``sum_a sum_j t_{s,a,j} <= r_s``; values
    scaled to ``[-1, 1]`` and budgets capped at ``2 A`` (neither changes the
    maximiser).
    """
    import cvxpy as cp

    from .._lp import solve_lp

    n, A, S = P.shape  # n states' rows (n = S in a model; any n for a subsample)
    out = np.array(P, dtype=np.float64, copy=True)
    mid = 0.5 * (float(v.max()) + float(v.min()))
    half = 0.5 * (float(v.max()) - float(v.min()))
    if half == 0 or not np.any(rad > 0):
        return out
    vs = (v - mid) / half
    R = n * A
    Pr = P.reshape(R, S)
    p = cp.Variable((R, S), nonneg=True)
    t = cp.Variable((R, S), nonneg=True)
    G = np.kron(np.eye(n), np.ones((1, A)))  # (n, R): sums the rows of a state
    cons = [cp.sum(p, axis=1) == 1, p - Pr <= t, Pr - p <= t,
            G @ cp.sum(t, axis=1) <= np.minimum(rad, 2.0 * A)]
    if support_only:
        off = (Pr <= 0).astype(float)
        if off.any():
            cons.append(cp.multiply(off, p) == 0)
    w = pi.reshape(R)
    prob = cp.Problem(cp.Maximize(cp.sum(cp.multiply(w, p @ vs))), cons)
    solve_lp(prob, f"the s-rectangular worst case of {n} states")
    out[...] = np.clip(p.value, 0.0, None).reshape(n, A, S)
    return out


def srect_lp_values(model: Any, pi: np.ndarray, cpi: np.ndarray) -> tuple[np.ndarray, str]:
    """The robust value of ``pi`` as the least super-solution with the joint per-state dual (cvxpy).

    ``min sum(u)`` s.t. ``u_s >= c^pi_s + gamma (lam_s r_s + sum_a sum_i
    pbar_sai y_sai)``, ``y_sai >= pi_sa u_i``, ``y_sai >= pi_sa m_sa -
    2 lam_s``, ``m_sa >= u_i`` (over the support with ``support_only``),
    ``lam >= 0``: by weak duality every feasible ``u`` satisfies
    ``T^pi u <= u``, and the dual is tight at the optimum. Costs shifted
    and scaled to ``[-1, 1]`` first. Returns ``(vhat^pi, solver)``.
    """
    import cvxpy as cp

    from .._lp import solve_lp

    S, A, g = model.S, model.A, model.gamma
    mid = 0.5 * (float(np.max(cpi)) + float(np.min(cpi)))
    half = 0.5 * (float(np.max(cpi)) - float(np.min(cpi)))
    if half == 0.0:
        return np.full(S, mid / (1.0 - g)), ""
    cs = (cpi - mid) / half
    R = S * A
    Pr = model.transitions.reshape(R, S)
    rad = np.minimum(np.asarray(model.ambiguity.state_radius(S), dtype=float), 2.0 * A)
    u = cp.Variable(S)
    lam = cp.Variable(S, nonneg=True)
    m = cp.Variable(R)
    y = cp.Variable((R, S))
    ones = np.ones((1, S))
    U = np.ones((R, 1)) @ cp.reshape(u, (1, S), order="C")
    w = pi.reshape(R)
    lam_r = cp.reshape(np.kron(np.eye(S), np.ones((A, 1))) @ lam, (R, 1), order="C") @ ones
    cons = [y >= cp.multiply(w[:, None] @ ones, U),
            y >= cp.multiply(w[:, None] @ ones, cp.reshape(m, (R, 1), order="C") @ ones) - 2 * lam_r]
    if model.ambiguity.support_only:
        on = (Pr > 0).astype(float)
        cons.append(cp.multiply(on, U - cp.reshape(m, (R, 1), order="C") @ ones) <= 0)
    else:
        cons.append(U - cp.reshape(m, (R, 1), order="C") @ ones <= 0)
    inner = cp.sum(cp.multiply(Pr, y), axis=1)  # (R,)
    G = np.kron(np.eye(S), np.ones((1, A)))
    cons.append(u >= cs + g * (cp.multiply(rad, lam) + G @ inner))
    prob = cp.Problem(cp.Minimize(cp.sum(u)), cons)
    _, solver = solve_lp(prob, f"the s-rectangular robust evaluation LP (S={S}, A={A})")
    return half * np.asarray(u.value, dtype=np.float64) + mid / (1.0 - g), solver


# ---------------------------------------------------------------------------
# robust optimal policies: robust policy iteration with an exact per-state min-max LP
# ---------------------------------------------------------------------------
def _minmax_lp(model: Any, c: np.ndarray, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               moves: bool = False) -> tuple[np.ndarray, np.ndarray] | tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(pi, Tv)``: ``argmin_{lo_s <= pi_s <= hi_s} max_{p in P_s} sum_a pi_a (c_sa + gamma p_a . v)`` per state.

    The inner maximum is replaced by its LP dual (exact: strong duality),
    ``min_{lam >= 0} lam r_s + sum_a sum_i pbar_sai max(gamma pi_a v_i,
    gamma pi_a v*_sa - 2 lam)``, so the min-max is one LP in ``(pi_s,
    lam_s, y_s)`` per state; all states go into one sparse HiGHS program
    (they are independent). ``v`` is shifted by its midpoint first (the
    objective moves by ``gamma`` times the shift), and the costs and the
    shifted values are divided by their largest magnitude (``pi`` and the
    adversary's moves do not change; ``lam`` and ``y`` scale back): costs of
    order 1e8 under a Lagrange multiplier of 1e16 gave coefficients above
    HiGHS's infinity (1e20) and a "Model error".

    With ``moves=True`` also returns the adversary's max-min choice read
    from the LP's dual: ``z`` ``(S*A, S)``, the mass row ``(s, a)`` moves
    from entry ``i`` to its best entry ``i*`` (the multipliers of the
    constraints ``gamma pi_r v*_r - 2 lam_s <= y_ri``; those of
    ``gamma pi_r v_i <= y_ri`` are the mass that stays, and the two sum to
    ``pbar_ri``).
    """
    from scipy import sparse
    from scipy.optimize import linprog

    from .._errors import SolverError

    S, A, g = model.S, model.A, model.gamma
    amb = model.ambiguity
    mid = 0.5 * (float(v.max()) + float(v.min()))
    vs = v - mid
    k = max(float(np.max(np.abs(c))), float(np.max(np.abs(vs))))
    k = k if np.isfinite(k) and k > 0.0 else 1.0
    c, vs = c / k, vs / k
    R = S * A
    Pr = model.transitions.reshape(R, S)
    rad = np.minimum(np.asarray(amb.state_radius(S), dtype=float), 2.0 * A)
    if amb.support_only:
        vstar = np.where(Pr > 0, vs[None, :], -np.inf).max(axis=1)
    else:
        vstar = np.full(R, vs.max())
    rows, cols = np.nonzero(Pr > 0)
    nz = rows.size
    n = R + S + nz  # pi (R), lam (S), y (nz)
    iy = R + S + np.arange(nz)
    state = rows // A
    # (1) g v_i pi_r - y <= 0 ; (2) g v*_r pi_r - 2 lam_s - y <= 0
    r1 = np.arange(nz)
    r2 = nz + np.arange(nz)
    data = np.concatenate([g * vs[cols], -np.ones(nz), g * vstar[rows], -2.0 * np.ones(nz), -np.ones(nz)])
    ri = np.concatenate([r1, r1, r2, r2, r2])
    ci = np.concatenate([rows, iy, rows, R + state, iy])
    obj = np.concatenate([c.reshape(R), rad, Pr[rows, cols]])
    col_lo = np.concatenate([lo.reshape(R), np.zeros(S), np.full(nz, -np.inf)])
    col_hi = np.concatenate([hi.reshape(R), np.full(S, np.inf), np.full(nz, np.inf)])
    # the rows above, then sum_a pi_sa = 1, as one column-wise matrix (one sort, no scipy.sparse overhead)
    ri_all = np.concatenate([ri, 2 * nz + np.repeat(np.arange(S), A)])
    ci_all = np.concatenate([ci, np.arange(R)])
    d_all = np.concatenate([data, np.ones(R)])
    order = np.lexsort((ri_all, ci_all))
    start = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(ci_all, minlength=n), out=start[1:])
    fast = highs_direct(obj, (start, ri_all[order], d_all[order], 2 * nz + S, n),
                         np.concatenate([np.full(2 * nz, -np.inf), np.ones(S)]),
                         np.concatenate([np.zeros(2 * nz), np.ones(S)]), col_lo, col_hi)
    if fast is not None:
        x, row_dual = fast
        marg = row_dual[:2 * nz]
    else:
        A_ub = sparse.csr_matrix((data, (ri, ci)), shape=(2 * nz, n))
        A_eq = sparse.csr_matrix((np.ones(R), (np.repeat(np.arange(S), A), np.arange(R))), shape=(S, n))
        bounds = [(float(l), float(h)) for l, h in zip(lo.reshape(R), hi.reshape(R))] + [(0, None)] * S \
            + [(None, None)] * nz
        res = linprog(obj, A_ub=A_ub, b_ub=np.zeros(2 * nz), A_eq=A_eq, b_eq=np.ones(S), bounds=bounds,
                      method="highs-ds", options={"primal_feasibility_tolerance": 1e-10,
                                                  "dual_feasibility_tolerance": 1e-10})
        if res.status != 0:
            res = linprog(obj, A_ub=A_ub, b_ub=np.zeros(2 * nz), A_eq=A_eq, b_eq=np.ones(S), bounds=bounds,
                          method="highs-ipm")
            if res.status != 0:
                raise SolverError(f"HiGHS failed on the s-rectangular min-max LP (S={S}, A={A}): {res.message}")
        x = res.x
        marg = getattr(getattr(res, "ineqlin", None), "marginals", None)
    pi = np.clip(x[:R].reshape(S, A), lo, hi)
    pi = pi / pi.sum(axis=1, keepdims=True)
    per = c.reshape(R) * x[:R]
    Tv = k * (per.reshape(S, A).sum(axis=1) + rad * x[R:R + S]
              + np.bincount(state, weights=Pr[rows, cols] * x[iy], minlength=S)) + g * mid
    if not moves:
        return pi, Tv
    z = np.zeros((R, S))
    if marg is not None:
        z[rows, cols] = np.clip(-np.asarray(marg, dtype=np.float64)[nz:], 0.0, None)
    return pi, Tv, z


def srect_box_pi(model: Any, c: np.ndarray, lo: np.ndarray, hi: np.ndarray, *, policy: np.ndarray | None = None,
                 kernel: np.ndarray | None = None, max_iter: int = 1000):
    """``min_{pi in B} vhat^pi`` for an s-rectangular L1 set by robust policy iteration (docs/sets.md).

    Evaluate the current policy robustly (adversary policy iteration over
    joint per-state choices), then improve: at every state solve the
    min-max ``min_{pi_s in B_s} max_{p in P_s} sum_a pi_a (c_sa + gamma
    p_a . v)`` exactly by its LP (:func:`_minmax_lp`; the optimum may be
    randomised), and switch the states whose robust Bellman value improves
    by more than ``1e-11`` of the rounding scale of the two mixtures compared
    (local to the state, as :func:`rcmdp_lp._mdp.box_pi`). The operator is a monotone
    ``gamma``-contraction whose fixed point is the box optimum
    (s-rectangularity), and each step does not increase the values, so the
    iteration converges at least as fast as value iteration. Returns a
    :class:`rcmdp_lp._mdp.BoxSolution`.
    """
    from .._errors import ConvergenceError
    from .._mdp import BoxSolution, _switches, greedy_fill, robust_values

    g = model.gamma
    amb = model.ambiguity
    pi = greedy_fill(c, lo, hi) if policy is None else np.array(policy, dtype=np.float64)
    K = kernel
    it = 0
    for it in range(max_iter + 1):
        v, K = robust_values(model, c, pi, K)
        new, Tv_lp = _minmax_lp(model, c, v, lo, hi)
        _, Kvn = amb.policy_worst_kernel(model, new, v)
        best = (new * (c + g * Kvn)).sum(axis=1)
        cur = (pi * (c + g * (K @ v))).sum(axis=1)
        imp = _switches(cur, best, c, K, v, g, pi, new)
        if not imp.any():
            break
        if it == max_iter:
            raise ConvergenceError(f"s-rectangular robust policy iteration did not converge in {max_iter} iterations")
        pi = pi.copy()
        pi[imp] = new[imp]
    Tv = np.minimum(np.minimum(cur, best), Tv_lp)
    r = float(np.max(v - Tv))
    q = c + g * (K @ v)
    return BoxSolution(policy=pi, values=v, kernel=K, q=q, lower_values=v - max(r, 0.0) / (1.0 - g),
                       residual=float(np.max(np.abs(Tv - v))), iterations=it)


# ---------------------------------------------------------------------------
# exact reference bounds: the adversary's max-min kernel for a box (rcmdp_lp._bnb_exact)
# ---------------------------------------------------------------------------
def srect_box_kernel(X: Any, model: Any, cost: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                     v: np.ndarray) -> list[tuple[int, dict[int, Fraction]]]:
    """An exact kernel of the set close to the adversary's max-min choice for the box ``lo <= pi <= hi``.

    The lower bound on the box-restricted operator ``(T_B v)(s) = min_{pi_s
    in B_s} max_{p in P_s} sum_a pi_a (cost_sa + gamma p_a . v)`` fixes the
    adversary: ``T_B v >= min_{pi_s in B_s} sum_a pi_a (cost_sa + gamma
    phat_a . v)`` for any ``phat`` in ``P_s``, with equality at the
    adversary's max-min choice (the per-state game is bilinear over
    compact convex sets, so min-max = max-min, von Neumann). That choice is
    read from the dual of the min-max LP (:func:`_minmax_lp`), then made
    exactly feasible: row ``r`` moves ``m_ri = min(z_ri, pbar_ri)`` (exact
    rationals from the floats) from entry ``i`` to its best entry ``i*_r``
    (the first maximiser of ``v``, over the support with ``support_only``);
    if a state's total ``2 sum m`` exceeds its exact budget ``r_s``, all its
    moves are scaled by ``r_s / (2 sum m)``. Every row stays on the simplex
    (and on the support), and the state's L1 deviation is ``2 sum m <=
    r_s``: the kernel is exactly in the set, so the bound does not depend
    on the LP's accuracy (only its tightness does).

    Returns, per row ``r = s A + a``, ``(i*_r, {i: m_ri})``: the exact
    moves (``i != i*_r``; the mass goes to ``i*_r``).
    """
    S, A = X.S, X.A
    amb = model.ambiguity
    v = np.asarray(v, dtype=np.float64)
    _, _, z = _minmax_lp(model, np.asarray(cost, dtype=np.float64), v, np.asarray(lo, dtype=np.float64),
                         np.asarray(hi, dtype=np.float64), moves=True)
    NP = X.NP
    tot0 = NP.sum(axis=1)
    istar = _istar(model.transitions.reshape(S * A, S), v, amb.support_only)
    psiN, psiD = X.psi.N.reshape(-1), X.psi.D
    out: list[tuple[int, dict[int, Fraction]]] = []
    for s in range(S):
        state = []
        used = Fraction(0)
        for a in range(A):
            r = s * A + a
            mv: dict[int, Fraction] = {}
            for i in np.nonzero(z[r] > 0)[0].tolist():
                if i == istar[r] or NP[r, i] == 0:
                    continue
                m = min(Fraction(float(z[r, i])), Fraction(int(NP[r, i]), int(tot0[r])))
                mv[i] = m
                used += m
            state.append(mv)
        budget = Fraction(int(psiN[s * A]), psiD)
        if 2 * used > budget:
            f = budget / (2 * used)
            state = [{i: m * f for i, m in mv.items()} for mv in state]
        out.extend((int(istar[s * A + a]), mv) for a, mv in enumerate(state))
    return out


def _istar(Pr: np.ndarray, v: np.ndarray, support_only: bool) -> np.ndarray:
    """The best entry of each row ``(R,)``: the first maximiser of ``v`` (over the row's support with ``support_only``)."""
    if support_only:
        return np.argmax(np.where(Pr > 0, v[None, :], -np.inf), axis=1)
    return np.full(Pr.shape[0], int(np.argmax(v)))


def srect_row_values(X: Any, moves: list[tuple[int, dict[int, Fraction]]], vq: Any) -> tuple[np.ndarray, np.ndarray]:
    """Exact ``p_r . v`` for the kernel :func:`srect_box_kernel` describes, as integer ``(num, den)`` ``(S*A,)``.

    ``p_r . v = pbar_r . v + sum_i m_ri (v_{i*_r} - v_i)`` with the exact
    nominal rows ``NP_r / sum(NP_r)`` and the exact values ``vq``.
    """
    R = X.S * X.A
    NP = X.NP
    tot0 = NP.sum(axis=1)
    vN, vD = vq.N.reshape(-1), vq.D
    num = np.empty(R, dtype=object)
    den = np.empty(R, dtype=object)
    for r in range(R):
        w = Fraction(int(NP[r].dot(vN)), int(tot0[r]) * vD)
        istar, mv = moves[r]
        top = int(vN[istar])
        for i, m in mv.items():
            w += m * Fraction(top - int(vN[i]), vD)
        num[r], den[r] = w.numerator, w.denominator
    return num, den


# ---------------------------------------------------------------------------
# exact, certificate BUILDER side (rcmdp_lp._certify)
# ---------------------------------------------------------------------------
def srect_exact_greedy(X: Any, vq: Any):
    """Builder: the exact joint worst case at every state against exact values ``vq`` (a ``QA``).

    The fractional knapsack of :mod:`rcmdp_lp.sets._srect_kernels` on
    rationals: segments compared by the integer ``piN_a (vN*_a - vN_j)``
    (common positive denominators dropped), taken in decreasing order of
    gain through a heap until the exact budget ``r_s`` is used. Returns
    ``(K, lam)``: ``RowQ`` rows exactly inside the set and the exact
    multiplier per state (the gain per unit of budget of the last segment
    taken; 0 if the budget does not bind).
    """
    from .._exact import RowQ

    S, A = X.S, X.A
    amb = X.amb
    NP = X.NP  # (R, S) ints
    tot0 = NP.sum(axis=1)
    vN = vq.N
    order = np.argsort(np.array(vN, dtype=object), kind="stable")
    piN, piD = X.piq.N, X.piq.D
    psiN, psiD = X.psi.N.reshape(-1), X.psi.D
    KN = np.empty_like(NP)
    KD = np.empty(S * A, dtype=object)
    lam_out: list[Fraction] = []
    for s in range(S):
        heap = []
        info = []
        for a in range(A):
            r = s * A + a
            row = NP[r]
            if amb.support_only:
                k = S - 1
                while k > 0 and row[order[k]] == 0:
                    k -= 1
                istar = int(order[k])
            else:
                istar = int(order[-1])
            seq = [int(j) for j in order if j != istar and row[j] != 0 and vN[j] < vN[istar]]
            info.append((istar, seq))
            if seq and piN[s, a] > 0:
                j = seq[0]
                heapq.heappush(heap, (-(piN[s, a] * (vN[istar] - vN[j])), a, 0))
        budget = Fraction(int(psiN[s * A]), psiD)
        moved: dict[tuple[int, int], Fraction] = {}
        last = None  # the gain (integer scale) of the first segment not taken in full
        while budget > 0 and heap:
            negk, a, pos = heapq.heappop(heap)
            istar, seq = info[a]
            j = seq[pos]
            r = s * A + a
            mass = Fraction(int(NP[r, j]), int(tot0[r]))
            if budget >= 2 * mass:
                budget -= 2 * mass
            else:
                mass = budget / 2
                budget = Fraction(0)
                last = -negk
            moved[(a, j)] = mass
            if last is None and pos + 1 < len(seq):
                j2 = seq[pos + 1]
                heapq.heappush(heap, (-(piN[s, a] * (vN[istar] - vN[j2])), a, pos + 1))
        if last is None:
            last = -heap[0][0] if (budget == 0 and heap) else 0
        lam_out.append(Fraction(int(last), 2 * piD * vq.D))
        for a in range(A):
            r = s * A + a
            istar = info[a][0]
            ch = {j: m for (aa, j), m in moved.items() if aa == a}
            if not ch:
                KN[r] = NP[r]
                KD[r] = int(tot0[r])
                continue
            D = int(tot0[r])
            for m in ch.values():
                D = math.lcm(D, m.denominator)
            row = NP[r] * (D // int(tot0[r]))
            add = 0
            for j, m in ch.items():
                q = m.numerator * (D // m.denominator)
                row[j] -= q
                add += q
            row[istar] += add
            KN[r] = row
            KD[r] = D
    return RowQ(KN, KD), lam_out


def _builder_dual_rows(X: Any, vq: Any, lamq: Any, support_only: bool) -> np.ndarray:
    """Builder: exact row values ``B`` with ``sum_a pi_a B_a`` the weak-duality bound at multipliers ``lamq``.

    ``B_a = lam r + sum_i pbar_ai max(v_i, v*_a - 2 lam / pi_a)`` for
    ``pi_a > 0`` (the nominal row value where ``pi_a = 0``: weight 0), so
    ``sum_a pi_a B_a = lam r + sum_a sum_i pbar_ai max(pi_a v_i, pi_a v*_a - 2 lam)``
    (rows of ``pi`` sum to exactly 1): the bound the verifier recomputes.
    """
    NP = X.NP
    R, S = NP.shape
    tot0 = NP.sum(axis=1)
    vN, vD = vq.N, vq.D
    piN = X.piq.N.reshape(-1)
    piD = X.piq.D
    Ln, Ld = lamq.N.reshape(-1), lamq.D
    if support_only:
        vstar = np.array([max(vN[i] for i in np.nonzero(NP[r] != 0)[0]) for r in range(R)] + [None],
                         dtype=object)[:-1]
    else:
        vstar = np.full(R, max(vN), dtype=object)
    out = np.empty(R, dtype=object)
    psiN, psiD = X.psi.N.reshape(-1), X.psi.D
    for r in range(R):
        if piN[r] == 0:
            out[r] = Fraction(int(NP[r].dot(vN)), int(tot0[r]) * vD)
            continue
        a1 = vN * (Ld * piN[r])
        a2 = vstar[r] * Ld * piN[r] - 2 * Ln[r] * piD * vD
        term = np.where(np.asarray(a1 >= a2, dtype=bool), a1, a2)
        inner = Fraction(int(NP[r].dot(term)), int(tot0[r]) * vD * Ld * int(piN[r]))
        out[r] = Fraction(int(Ln[r]) * int(psiN[r]), Ld * psiD) + inner
    return out


# ---------------------------------------------------------------------------
# exact, VERIFIER side (rcmdp_lp._verify): written independently of the
# builder's code above; integer arithmetic only.
# ---------------------------------------------------------------------------
def _verify_dual_rows(NP, Npsi, Dpsi, Nu, Du, lam, Npi, Dpi, S, A, support_only):
    """Verifier: per-row numbers whose ``pi``-weighted sum bounds the joint maximum (weak duality).

    For every state ``s`` and ``lam_s >= 0`` (the certificate's
    ``evidence.lam[s][a]``, the same in every column):
    ``max_joint sum_a pi_a p_a . u <= lam_s r_s + sum_a sum_i pbar_ai max(pi_a u_i, pi_a u*_a - 2 lam_s)``.
    Row ``(s, a)`` with ``pi_a > 0`` carries
    ``lam_s r_s + sum_i pbar_ai max(u_i, u*_a - 2 lam_s / pi_a)``, rows with
    ``pi_a = 0`` carry 0, so the verifier's ``sum_a pi_a (c + gamma B)``
    is the bound (policy rows sum to exactly 1; checked elsewhere).
    Returned as ``(num, drow, dglob)``: row ``r`` is ``num[r] / (drow[r] dglob)``.
    """
    if lam is None:
        raise ValueError("`evidence.lam` is required: one multiplier per state")
    Nl, Dl = lam
    L2 = Nl.reshape(S, A)
    if any(any(x != row[0] for x in row) for row in L2):
        raise ValueError("`evidence.lam` of an s-rectangular certificate holds one multiplier per state "
                         "(the same in every column); it differs within a state")
    R = S * A
    mass = NP.sum(axis=1)
    pin = Npi.reshape(R)
    if support_only:
        star = np.empty(R, dtype=object)
        for r in range(R):
            sup = [Nu[i] for i in range(NP.shape[1]) if NP[r, i] != 0]
            star[r] = max(sup)
    else:
        star = np.full(R, max(Nu), dtype=object)
    num = np.empty(R, dtype=object)
    drow = np.empty(R, dtype=object)
    dglob = Du * Dl * Dpsi
    for r in range(R):
        p = int(pin[r])
        if p <= 0:
            num[r], drow[r] = 0, 1
            continue
        hi = Nu * (Dl * p)
        cut = star[r] * Dl * p - 2 * int(Nl[r]) * Dpi * Du
        best = np.where(np.asarray(hi > cut, dtype=bool), hi, cut)  # over Du Dl p
        num[r] = Dpsi * int(NP[r].dot(best)) + int(Nl[r]) * int(Npsi[r]) * int(mass[r]) * Du * p
        drow[r] = int(mass[r]) * p
    return num, drow, dglob


def _verify_state_sizes(dev, unit, S, A):
    """Verifier: each state's total exact L1 deviation, repeated on its rows, as ``(size, unit)``."""
    n = dev.sum(axis=1)
    size = np.empty(S * A, dtype=object)
    scale = np.empty(S * A, dtype=object)
    for s in range(S):
        us = [int(unit[s * A + a]) for a in range(A)]
        L = math.lcm(*us)
        tot = sum(int(n[s * A + a]) * (L // us[a]) for a in range(A))
        size[s * A:(s + 1) * A] = tot
        scale[s * A:(s + 1) * A] = L
    return size, scale
