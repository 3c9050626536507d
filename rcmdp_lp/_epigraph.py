"""The epigraph form of the robust constrained MDP, solved by bisection and a preconditioned prox-linear method.

Problem: ``OPT = min_pi vhat^pi(p0)`` subject to ``uhat^pi(p0) <= d0``
(worst-case discounted cost and constraint, each under its own worst-case
kernel). For a threshold ``b`` the epigraph subproblem is

``Delta(b) = min_pi F_b(pi)``,  ``F_b(pi) = max{ vhat^pi(p0) - b, uhat^pi(p0) - d0 }``.

``Delta`` is non-increasing and 1-Lipschitz in ``b`` and ``OPT = min {b :
Delta(b) <= 0}`` (Kitamura et al., ICLR 2025, arXiv 2408.16286), so OPT is
found by bisection on ``b`` between a certified lower bound (the best
shared-adversary Lagrangian bound) and the value of a feasible policy.

The inner problem is a minimum of the maximum of two robust values over
the product of simplices. Each is solved here by a *preconditioned
prox-linear* step (direct parametrisation, one step)::

    pi' = argmin_{pi' in simplex^S}  max_i [ f_i + <g_i, pi' - pi> ]  +  1/(2 eta) sum_s m(s) ||pi'_s - pi_s||^2

with ``f_1 = vhat - b``, ``f_2 = uhat - d0``, ``g_i(s, a) = d_i(s) A_i(s, a)``
the Danskin gradient of term ``i`` under its own worst-case kernel ``K_i``
(occupancy ``d_i`` of ``K_i``, advantage ``A_i = Q_i - V_i``) and the
preconditioner ``m(s) = max(d_1(s), d_2(s))``. By duality the step is
``pi'(w) = Proj(pi - eta (w g_1 + (1 - w) g_2) / m)`` (row-wise Euclidean
projection onto the simplex) for the weight ``w in [0, 1]`` maximising a
concave one-dimensional dual (golden section): a step that lowers both
terms when both are active, the min-norm-like mixture of the two
gradients; and, divided by the occupancy, a policy-iteration-like step at
every state, so rarely visited states are not frozen when ``gamma`` is near
1. ``eta`` is adapted by backtracking on the exact ``F_b``.

A threshold ``b`` is decided as

- ``"feasible"``: an iterate with ``F_b <= 0`` was found (``uhat <= d0``
  and ``vhat <= b``): the upper end becomes its ``vhat`` (<= b);
- ``"infeasible-proven"``: ``b`` is below the certified lower bound;
- ``"infeasible-local"``: the inner solve stalled at a point where even the
  first-order model over the whole simplex cannot reach ``F_b <= 0``
  (``min_{pi'} max_i [f_i + <g_i, pi' - pi>] > 0``, a Fritz John point up to
  tolerance): the lower end is raised, on local evidence only (the
  problem is not convex; a feasible policy found later with ``vhat`` below
  such a threshold refutes it, and the lower end falls back to the largest
  threshold still below the upper end);
- ``"undecided"``: otherwise (iteration or time budget exhausted while
  still improving). The solver restarts from other policies (the
  incumbent, the constraint minimiser, a random policy); if still
  undecided the lower end is NOT raised and the next threshold backs off
  towards the upper end. Undecided steps are reported.

See docs/epigraph.md.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from scipy import sparse
from scipy.sparse import linalg as splinalg

from ._adversary import policy_matrix_csr, pow2_unit
from ._errors import SolverError
from ._epigraph_kernels import _prox_dual_nb, warm_up
from ._firstorder import value_floor
from ._mdp import box_pi, full_box, occupancy, robust_values
from ._model import RCMDP
from ._validation import as_float_array, as_rng

__all__ = ["EpigraphSolution", "EpigraphStep", "epigraph_solve", "InnerResult", "inner_solve", "epigraph_gradient"]

DECISIONS = ("feasible", "infeasible-proven", "infeasible-local", "undecided")


# ---------------------------------------------------------------------------
# small unvalidated kernels
# ---------------------------------------------------------------------------
def project_simplex(Y: np.ndarray) -> np.ndarray:
    """Row-wise Euclidean projection onto the probability simplex (sort-based, exact up to rounding)."""
    S, A = Y.shape
    U = -np.sort(-Y, axis=1)
    css = np.cumsum(U, axis=1) - 1.0
    ind = np.arange(1, A + 1)
    cond = U - css / ind > 0
    rho = cond.sum(axis=1)  # >= 1 always
    theta = css[np.arange(S), rho - 1] / rho
    X = np.maximum(Y - theta[:, None], 0.0)
    # renormalise the rounding of the sum
    return X / X.sum(axis=1, keepdims=True)


@dataclass
class _Term:
    """Value, kernel, occupancy and advantage of one robust term at one policy (internal)."""

    value: float
    V: np.ndarray
    K: np.ndarray
    d: np.ndarray
    adv: np.ndarray

    @property
    def grad(self) -> np.ndarray:
        return self.d[:, None] * self.adv


class _Evaluator:
    """Robust values of both terms with warm-started adversaries (internal)."""

    def __init__(self, model: RCMDP, robust: bool):
        self.model = model
        # radius 0 is the nominal model, except for a scenario set (rectangularity "none"), which has none
        self.robust = robust and (model.ambiguity.rectangularity == "none" or bool(np.any(model.radius > 0)))
        self.K = {"cost": None, "constraint": None}
        self.evaluations = 0

    def values(self, pi: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
        """``(vhat, uhat, Kc, Kd)`` (exact adversary policy iteration, warm-started)."""
        m = self.model
        out = []
        for which, c in (("cost", m.costs), ("constraint", m.constraint_costs)):
            v, K = robust_values(m, c, pi, self.K[which], robust=self.robust)
            self.K[which] = K
            out.append((float(m.initial @ v), v, K))
        self.evaluations += 1
        return out[0][0], out[1][0], out[0][2], out[1][2]

    def terms(self, pi: np.ndarray, Kc: np.ndarray, Kd: np.ndarray, vhat: float, uhat: float) -> tuple[_Term, _Term]:
        m = self.model
        g = m.gamma
        res = []
        for c, K, val in ((m.costs, Kc, vhat), (m.constraint_costs, Kd, uhat)):
            if sparse.issparse(K):
                V, d, Q = _sparse_solves(m, K, pi, c)
            else:
                M = np.eye(m.S) - g * np.matmul(pi[:, None, :], K)[:, 0, :]
                V = np.linalg.solve(M, (pi * c).sum(axis=1))
                d = np.linalg.solve(M.T, m.initial)
                Q = c + g * (K @ V)
            res.append(_Term(val, V, K, d, Q - V[:, None]))
        return res[0], res[1]


def epigraph_gradient(model: RCMDP, policy: np.ndarray, b: float, *, robust: bool = True) -> dict:
    """Exact Danskin (sub)gradients of the two terms of ``F_b`` in the direct parametrisation (unvalidated).

    Returns a dict with ``F``, ``f`` (the two terms ``vhat - b``, ``uhat - d0``),
    ``grads`` (two ``(S, A)`` arrays ``d_i(s) A_i(s, a)``), ``active`` (index of
    the larger term) and ``grad`` (the gradient of the active term).
    ``d/dpi(s, a) v^pi_K(p0) = d_K(s) Q_K(s, a)``; ``Q - V`` is used, which
    differs by a per-state constant, i.e. has the same projection onto the
    tangent space of the simplex.
    """
    ev = _Evaluator(model, robust)
    pi = np.asarray(policy, dtype=np.float64)
    vh, uh, Kc, Kd = ev.values(pi)
    t1, t2 = ev.terms(pi, Kc, Kd, vh, uh)
    f = (vh - b, uh - model.budget)
    act = 0 if f[0] >= f[1] else 1
    grads = (t1.grad, t2.grad)
    return {"F": max(f), "f": f, "grads": grads, "active": act, "grad": grads[act], "vhat": vh, "uhat": uh}


def _piece(model: RCMDP, pi: np.ndarray, K: np.ndarray, c: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """``(v^pi_K(p0), d_K, g_K)`` of one kernel: value, occupancy and direct-parametrisation gradient ``d_K(s) A_K(s, a)``."""
    if sparse.issparse(K):
        V, d, Q = _sparse_solves(model, K, pi, c)
        return float(model.initial @ V), d, d[:, None] * (Q - V[:, None])
    g = model.gamma
    M = np.eye(model.S) - g * np.matmul(pi[:, None, :], K)[:, 0, :]
    V = np.linalg.solve(M, (pi * c).sum(axis=1))
    d = np.linalg.solve(M.T, model.initial)
    Q = c + g * (K @ V)
    return float(model.initial @ V), d, d[:, None] * (Q - V[:, None])


def _sparse_solves(model: RCMDP, K: Any, pi: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(V, d, Q)`` for CSR rows ``K`` ``(S*A, S)``: one sparse LU of ``M = I - gamma P^pi_K`` serves both solves.

    ``V = M^{-1} c^pi`` and the occupancy ``d = M^{-T} p0`` (SuperLU, COLAMD
    ordering; ``trans="T"`` for the transpose), each with one step of
    iterative refinement on its true residual (as
    :func:`rcmdp_lp._adversary.sparse_policy_values`); ``Q = c + gamma K V``
    ``(S, A)``. docs/epigraph.md, "Sparse models".
    """
    S, A = pi.shape
    g = model.gamma
    M = sparse.csr_array(sparse.identity(S, format="csr") - g * policy_matrix_csr(K, pi))
    lu = splinalg.splu(M.tocsc(), permc_spec="COLAMD")
    cpi = (pi * c).sum(axis=1)
    V = lu.solve(cpi)
    V = V + lu.solve(cpi - M @ V)
    p0 = np.asarray(model.initial, dtype=np.float64)
    d = lu.solve(p0, trans="T")
    d = d + lu.solve(p0 - M.T @ d, trans="T")
    Q = c + g * (K @ V).reshape(S, A)
    return V, d, Q


def _prox_dual(a: np.ndarray, G: np.ndarray, pi: np.ndarray, m: np.ndarray, eta: float, lam0: np.ndarray,
               F: float, floor: float, iters: int = 200) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The prox-linear step over a bundle of linear pieces, by its concave dual (accelerated projected ascent).

    Pieces ``j``: ``a_j + <G_j, P - pi>``. Primal:
    ``min_P max_j [a_j + <G_j, P - pi>] + sum_s m(s) ||P_s - pi_s||^2 / (2 eta)`` over the simplices;
    dual: ``max_{lam in simplex} phi(lam)`` with ``P(lam) = Proj(pi - eta sum_j lam_j G_j / m)`` and
    ``d phi / d lam_j = a_j + <G_j, P(lam) - pi>``. Every dual value is a lower bound on the primal
    minimum and every primal point an upper bound; the iteration (compiled) stops when the
    primal-dual gap is below half the predicted decrease ``F - dual`` (or when
    ``dual >= F - floor``: no decrease is possible, a stationary point of the model). Returns
    ``(P, lam, primal, dual)`` (best of each).
    """
    # the step in units where the gradients are of order 1: dividing a, G, F and the floor by a power of two k
    # and multiplying eta by it is exact and leaves P unchanged, and G . G cannot overflow (costs near 1e160)
    gmax = float(np.max(np.abs(G))) if G.size else 0.0
    k = pow2_unit(gmax)
    a, G, F, floor, eta = a / k, G / k, F / k, floor / k, eta * k
    Gm = G / np.sqrt(m)[None, :, None]
    H = np.einsum("isa,jsa->ij", Gm, Gm)
    L = eta * float(np.linalg.eigvalsh(H)[-1]) + 1e-300
    P, lam, prim, dual = _prox_dual_nb(np.ascontiguousarray(a), np.ascontiguousarray(G), np.ascontiguousarray(pi),
                                       np.ascontiguousarray(m), float(eta), np.ascontiguousarray(lam0, dtype=np.float64),
                                       float(F), float(floor), L, int(iters))
    return P, lam, float(prim) * k, float(dual) * k


@dataclass
class InnerResult:
    """Outcome of one inner solve of ``Delta(b)`` (internal, reported in the trace).

    ``policy`` is the iterate with the smallest ``F_b``; ``best_feasible`` the
    iterate with ``uhat <= d0`` (float) and the smallest ``vhat`` met on the
    way (or None), with its ``(vhat, uhat)``. ``gap`` is the decrease the
    bundle model predicts for the last step tried (``<= floor``: stationary).
    """

    policy: np.ndarray
    F: float
    vhat: float
    uhat: float
    gap: float
    iterations: int
    stalled: bool
    best_feasible: np.ndarray | None
    best_feasible_values: tuple[float, float] | None
    eta: float
    interrupted: bool = False


def _equal(K: Any, J: Any) -> bool:
    """Exact equality of two kernels, dense ``(S, A, S)`` or canonical CSR ``(S*A, S)``."""
    if sparse.issparse(K) or sparse.issparse(J):
        if not (sparse.issparse(K) and sparse.issparse(J)) or K.shape != J.shape or K.nnz != J.nnz:
            return False
        return (np.array_equal(K.indptr, J.indptr) and np.array_equal(K.indices, J.indices)
                and np.array_equal(K.data, J.data))
    return np.array_equal(K, J)


def _same(K: Any, Ks: list) -> bool:
    return any(_equal(K, J) for J in Ks)


def inner_solve(
    model: RCMDP, b: float, pi0: np.ndarray, *, iters: int = 300, robust: bool = True, eta0: float | None = None,
    d0: float | None = None, kappa: float = 1.0, deadline: float = math.inf, stop_at_zero: bool = True,
    evaluator: _Evaluator | None = None, bundle_size: int = 6, stat_rtol: float = 1e-3,
    on_iteration: Callable[[dict], Any] | None = None,
) -> InnerResult:
    """Minimise ``F_b(pi) = max{vhat - b, kappa (uhat - d0)}`` from ``pi0`` by a preconditioned proximal bundle method.

    The model of each term is the maximum of the linearisations of
    ``v^pi_K`` over a bundle of kernels ``K`` (the worst case at the current
    policy plus those found at rejected trial points): a robust value is a
    maximum over kernels, and where the worst case is not unique one
    Danskin gradient underestimates the directional derivative, so a
    rejected step adds the trial point's worst kernels (a null step). The
    step is the prox-linear step of :func:`_prox_dual` with the occupancy
    preconditioner ``m(s) = max_j d_j(s)``; ``eta`` doubles after a
    serious step and halves after a null step that adds no kernel.

    Stops at ``F_b <= 0`` (``stop_at_zero``), after ``iters`` iterations, at
    ``deadline`` or when stalled: the model predicts a decrease below the
    fraction ``stat_rtol`` of ``|F_b|`` (at the current step length and at
    a 1000 times longer one) or ``eta`` underflows (``stalled = True``: an
    approximate Fritz John point of the bundle model).
    """
    ev = evaluator if evaluator is not None else _Evaluator(model, robust)
    d0 = model.budget if d0 is None else d0
    m_ = model
    pi = np.array(pi0, dtype=np.float64)
    vh, uh, Kc, Kd = ev.values(pi)
    F = max(vh - b, kappa * (uh - d0))
    # the floor of every test: rounding of the numbers at hand, never below a thousandth of the data's own
    # value scale (not 1: the same model in other units must take the same steps)
    scale = value_floor(model) + abs(b) + kappa * abs(d0) + abs(vh) + kappa * abs(uh)
    floor = 1e-12 * scale
    best_feas = pi.copy() if uh <= d0 else None
    best_feas_vals = (vh, uh) if uh <= d0 else None
    eta = eta0
    stalled = False
    gap = math.inf
    it = 0
    bc, bd = [Kc.copy()], [Kd.copy()]
    lam = None
    interrupted = False
    while it < iters and time.perf_counter() < deadline:
        if stop_at_zero and F <= 0.0:
            break
        it += 1
        accepted = False
        for _ in range(60):
            pcs = [_piece(m_, pi, K, m_.costs) for K in bc]
            pds = [_piece(m_, pi, K, m_.constraint_costs) for K in bd]
            a = np.array([p[0] - b for p in pcs] + [kappa * (p[0] - d0) for p in pds])
            G = np.stack([p[2] for p in pcs] + [kappa * p[2] for p in pds])
            occ = np.max(np.stack([p[1] for p in pcs + pds]), axis=0)
            mpre = np.maximum(occ, 1e-12 * float(occ.max()))
            if eta is None:
                spread = float(np.max(np.ptp(G / mpre[None, :, None], axis=2)))
                eta = 1.0 / max(spread, 1e-300)
            if lam is None or lam.shape[0] != a.shape[0]:
                lam = np.zeros(a.shape[0])
                lam[int(np.argmax(a))] = 1.0
            tol_stat = max(floor, stat_rtol * abs(F))
            P, lam, prim, dual = _prox_dual(a, G, pi, mpre, eta, lam, F, tol_stat)
            D = P - pi
            pred = float(np.max(a + np.tensordot(G, D, axes=([1, 2], [0, 1]))))
            gap = F - pred
            if dual >= F - tol_stat:
                # confirm with a 1000 times longer step: the model's decrease, not the step length, is small
                _, _, _, dual_long = _prox_dual(a, G, pi, mpre, 1e3 * eta, lam, F, tol_stat)
                if dual_long >= F - tol_stat:
                    stalled = True  # (almost) no step of this model decreases F: a stationary point of the model
                    break
            if gap <= floor:
                eta *= 0.5  # the dual did not resolve the step: shorter steps are easier
                continue
            vn, un, Kcn, Kdn = ev.values(P)
            Fn = max(vn - b, kappa * (un - d0))
            if Fn <= F - 1e-4 * gap:
                pi, vh, uh, Kc, Kd, F = P, vn, un, Kcn, Kdn, Fn
                eta = min(2.0 * eta, 1e300)
                accepted = True
                # the new worst cases lead the bundle; keep a few old kernels (still near-worst nearby)
                bc = [Kc.copy()] + [K for K in bc if not _equal(K, Kc)][: bundle_size - 1]
                bd = [Kd.copy()] + [K for K in bd if not _equal(K, Kd)][: bundle_size - 1]
                lam = None
                break
            added = False
            full = False
            # a full bundle drops its oldest added kernel, never the first: the worst case at the current
            # policy, whose linearisation is exact there; cycling through a full bundle shortens the step
            if not _same(Kcn, bc) and bundle_size > 1:
                full = full or len(bc) >= bundle_size
                bc = [bc[0]] + (bc[1:] + [Kcn.copy()])[1 - bundle_size:]
                added = True
            if not _same(Kdn, bd) and bundle_size > 1:
                full = full or len(bd) >= bundle_size
                bd = [bd[0]] + (bd[1:] + [Kdn.copy()])[1 - bundle_size:]
                added = True
            if not added or full:
                eta *= 0.5
            lam = None
            if eta < 1e-300:
                break
        if uh <= d0 and (best_feas_vals is None or vh < best_feas_vals[0]):
            best_feas, best_feas_vals = pi.copy(), (vh, uh)
        if on_iteration is not None and on_iteration(
                {"b": b, "F": F, "vhat": vh, "uhat": uh, "gap": gap, "accepted": accepted, "policy": pi}):
            interrupted = True
            break
        if not accepted:
            stalled = True
            break
    return InnerResult(policy=pi, F=F, vhat=vh, uhat=uh, gap=gap, iterations=it, stalled=stalled,
                       best_feasible=best_feas, best_feasible_values=best_feas_vals, eta=eta if eta else 1.0,
                       interrupted=interrupted)


# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class EpigraphStep:
    """One bisection step: the threshold ``b``, what the inner solve found, and the decision.

    Attributes
    ----------
    b : float
        The threshold tried.
    decision : {"feasible", "infeasible-proven", "infeasible-local", "undecided"}
        See the module docstring.
    F : float
        Smallest ``F_b`` found (an upper bound on ``Delta(b)``, up to the float
        evaluation).
    gap : float
        The decrease of ``F_b`` that the bundle model predicted for the last
        step tried at the final iterate (below the rounding level: a
        stationary point of the model, the local evidence of
        ``"infeasible-local"``).
    vhat, uhat : float
        Robust values of the inner solve's final iterate.
    iterations : int
        Inner iterations (all restarts).
    restarts : int
        Restarts from other policies after an undecided first solve.
    b_lo, b_hi : float
        The bracket after this step.
    seconds : float
        Time since the start of :func:`epigraph_solve`.
    """

    b: float
    decision: str
    F: float
    gap: float
    vhat: float
    uhat: float
    iterations: int
    restarts: int
    b_lo: float
    b_hi: float
    seconds: float


@dataclass(frozen=True, eq=False)
class EpigraphSolution:
    """Result of :func:`epigraph_solve`.

    Attributes
    ----------
    policy : ndarray, shape (S, A)
        The returned policy: the best feasible policy found (certified when
        ``certified`` is True), else the policy with the smallest constraint value.
    vhat, uhat : float
        Its robust cost and constraint values ``vhat^pi(p0)``, ``uhat^pi(p0)``
        (``rcmdp_lp.robust_evaluate``; nominal values when ``robust`` is False).
    feasible : bool
        ``uhat <= d0`` proven by ``rcmdp_lp.certify`` (verdict ``"meets"``) when
        ``certified``; the float comparison otherwise.
    certified : bool
        Whether :func:`rcmdp_lp.certify` was run on ``policy``.
    certificate : Certificate or None
        The constraint certificate of ``policy`` (robust variant only).
    b_lo, b_hi : float
        Final bisection bracket: ``b_hi = vhat`` of the returned policy
        (when feasible); ``b_lo`` the largest threshold below ``b_hi`` declared
        infeasible (proven or local) or the starting lower bound (a threshold
        declared infeasible on local evidence and then beaten by a feasible
        policy is dropped).
    lower_bound : float
        The certified lower bound on OPT used (the best shared-adversary
        Lagrangian bound, or the caller's ``b_lo``): ``lower_bound <= OPT`` is
        proven (up to float rounding) when ``lower_source`` is "lagrangian";
        ``b_lo >= lower_bound`` rests on local evidence where steps are
        "infeasible-local".
    lower_source : {"lagrangian", "given", "robust-mdp"}
    gap : float
        ``b_hi - b_lo`` (bisection gap); ``proven_gap = vhat - lower_bound``.
    proven_gap : float
    status : {"converged", "max-bisections", "max-iterations", "time-limit", "undecided", "infeasible", "no-certified-feasible", "stopped"}
        ``"converged"``: ``b_hi - b_lo <= rtol * max(V / 1000, |b_hi|)`` with no
        undecided step; ``"undecided"``: the bracket closed only on the
        undecided side or some step stayed undecided; ``"infeasible"``:
        ``min_pi uhat > d0`` is proven (by the deflated robust optimum of the
        constraint), no feasible policy exists; ``"no-certified-feasible"``:
        not proven infeasible, but no policy found could be certified (a
        budget equal to ``min_pi uhat`` up to rounding).
    trace : tuple of EpigraphStep
    undecided : int
        Number of undecided steps.
    robust : bool
        Robust values (True) or the nominal model (False).
    iterations : int
        Inner iterations in total.
    evaluations : int
        Robust evaluations (both terms) in total.
    seconds : float
    method : str
        How it was obtained.
    """

    policy: np.ndarray
    vhat: float
    uhat: float
    feasible: bool
    certified: bool
    certificate: Any
    b_lo: float
    b_hi: float
    lower_bound: float
    lower_source: str
    gap: float
    proven_gap: float
    status: str
    trace: tuple
    undecided: int
    robust: bool
    iterations: int
    evaluations: int
    seconds: float
    method: str = "epigraph-bisection+preconditioned-prox-linear"
    budget: float = field(default=math.nan)

    def check(self, model: RCMDP, *, rtol: float = 1e-9) -> bool:
        """Re-derive the claims from ``model``: the values of ``policy``, its feasibility (certificate) and the bracket.

        True when ``robust_evaluate`` reproduces ``vhat`` / ``uhat`` within
        ``rtol`` of their scale (``|value| + max|cost| / (1 - gamma)``, so the
        same in any units), ``feasible`` agrees with a fresh
        :func:`rcmdp_lp.certify` (robust) or the nominal value (nominal), and
        ``lower_bound <= b_lo <= b_hi``.
        """
        from ._certify import certify
        from ._evaluate import evaluate, robust_evaluate

        pi = self.policy
        if self.robust:
            vh = robust_evaluate(model, pi, which="cost").value
            uh = robust_evaluate(model, pi, which="constraint").value
        else:
            vh = evaluate(model, pi, which="cost").value
            uh = evaluate(model, pi, which="constraint").value
        g = model.gamma  # tolerances relative to each value's own scale (|value| + max|cost| / (1 - gamma))
        sc = abs(vh) + float(np.max(np.abs(model.costs))) / (1.0 - g)
        sd = abs(uh) + float(np.max(np.abs(model.constraint_costs))) / (1.0 - g)
        ok = abs(vh - self.vhat) <= rtol * sc and abs(uh - self.uhat) <= rtol * sd
        if self.robust and self.certified:
            ok = ok and ((certify(model, pi).verdict == "meets") == self.feasible)
        elif not self.robust:
            ok = ok and ((uh <= model.budget) == self.feasible)
        if self.feasible:
            ok = ok and self.lower_bound <= self.b_lo + 1e-12 * sc and self.b_lo <= self.b_hi
        return bool(ok)

    def __repr__(self) -> str:
        return (f"EpigraphSolution(status={self.status!r}, vhat={self.vhat:.8g}, uhat={self.uhat:.8g}, "
                f"feasible={self.feasible}, bracket=[{self.b_lo:.8g}, {self.b_hi:.8g}], "
                f"lower_bound={self.lower_bound:.8g}, undecided={self.undecided})")


# ---------------------------------------------------------------------------
def _nominal(model: RCMDP) -> RCMDP:
    from ._sets import L1Ball

    return model.replace(ambiguity=L1Ball(0.0))


def _mix_to_budget(ev: _Evaluator, pi_feas: np.ndarray, pi_other: np.ndarray, d0: float, steps: int = 40):
    """Largest ``t`` (bisection) with ``uhat((1-t) pi_feas + t pi_other) <= d0``; returns ``(pi, vhat, uhat)``."""
    lo, hi = 0.0, 1.0
    vh, uh, _, _ = ev.values(pi_feas)
    best = (pi_feas, vh, uh)
    v1, u1, _, _ = ev.values(pi_other)
    if u1 <= d0:
        return (pi_other, v1, u1) if v1 < vh else best
    for _ in range(steps):
        t = 0.5 * (lo + hi)
        p = (1.0 - t) * pi_feas + t * pi_other
        v, u, _, _ = ev.values(p)
        if u <= d0:
            lo = t
            if v < best[1]:
                best = (p, v, u)
        else:
            hi = t
    return best


def _constraint_phase(work: RCMDP, ev: "_Evaluator", pi_d: np.ndarray, d0_in: float, gen: Any, deadline: float,
                      starts: int = 4, iters: int = 300) -> tuple[np.ndarray, float, float]:
    """A policy with ``uhat <= d0_in`` for a non-rectangular (scenario) set, when ``pi_d`` has none: ``(pi, vhat, uhat)``.

    Over a scenario set ``uhat`` is a maximum over kernels, not a robust MDP's value, so the policy that
    minimises the rectangular surrogate (``pi_d``) need not minimise it, and a budget above ``min uhat`` can
    be missed (a regression of the 2026-12-17 cross-check: a two-state model whose feasible policies fill
    0.2% of the policy space, found by neither the epigraph solver nor ``reference_optimum``). Inner solves
    of ``F_b`` at a threshold above every policy's cost (so ``F_b = uhat - d0`` until ``uhat <= d0``) from
    ``pi_d``, the uniform policy and Dirichlet(1) draws; the first that reaches the budget is returned,
    else the smallest ``uhat`` met (``pi_d`` if none is smaller).
    """
    S, A = work.S, work.A
    # above every policy's vhat (at most max c / (1 - gamma)) by the costs' own scale: the same steps in any units
    b_big = (float(np.max(work.costs)) + float(np.max(np.abs(work.costs)))) / (1.0 - work.gamma)
    best = (pi_d, *ev.values(pi_d)[:2])
    tries = [pi_d, np.full((S, A), 1.0 / A)] + [gen.dirichlet(np.ones(A), size=S) for _ in range(max(starts - 2, 0))]
    for start in tries:
        if time.perf_counter() >= deadline:
            break
        r = inner_solve(work, b_big, start, iters=iters, d0=d0_in, evaluator=ev, deadline=deadline)
        cand = [(r.policy, r.vhat, r.uhat)]
        if r.best_feasible is not None:
            cand.append((r.best_feasible, *r.best_feasible_values))
        for pi, v, u in cand:
            if u < best[2]:
                best = (np.array(pi), float(v), float(u))
        if best[2] <= d0_in:
            break
    return best


def _certify_feasible(model: RCMDP, pi: np.ndarray, pi_safe: np.ndarray, robust: bool):
    """Certify ``pi``; on failure mix towards ``pi_safe`` until certified. Returns ``(pi, certificate, meets)``."""
    from ._certify import certify
    from ._evaluate import evaluate

    if not robust:
        u = evaluate(model, pi, which="constraint").value
        t = 1e-9
        while u > model.budget and t <= 1.0:
            p = (1.0 - t) * pi + t * pi_safe
            pi_try = p / p.sum(axis=1, keepdims=True)
            u = evaluate(model, pi_try, which="constraint").value
            if u <= model.budget:
                pi = pi_try
            t *= 10.0
        return pi, None, bool(u <= model.budget)
    cert = certify(model, pi)
    t = 1e-9
    while cert.verdict != "meets" and t <= 1.0:
        p = (1.0 - t) * pi + t * pi_safe
        p = p / p.sum(axis=1, keepdims=True)
        cert = certify(model, p)
        t *= 10.0
    # the certificate speaks of its own float weights (certify normalises rows off by rounding): return those
    return np.array(cert.policy, dtype=np.float64), cert, cert.verdict == "meets"


def _polish_step(work: RCMDP, ev: "_Evaluator", pi: np.ndarray, v: float, d0_in: float,
                 tol: float = 1e-6) -> tuple[np.ndarray, float, float] | None:
    """One first-order step from the incumbent ``pi`` (floats): ``(policy, vhat, uhat)`` or ``None``.

    The stationarity LP of :func:`rcmdp_lp._firstorder.first_order` at ``pi`` (each term's kernel pieces,
    the budget ``d0_in``); if it predicts a decrease above ``tol`` (relative to the value scale), the steps
    ``pi + s D``, ``s = 1, 1/2, ..., 2**-39``, are screened and the largest one that meets ``d0_in`` and
    lowers ``vhat`` by more than ``tol`` times the scale is returned.
    """
    from ._firstorder import first_order, value_scale

    g = work.gamma
    vc, Kc = robust_values(work, work.costs, pi, None)
    vd, Kd = robust_values(work, work.constraint_costs, pi, None)
    V, U = float(work.initial @ vc), float(work.initial @ vd)
    if U > d0_in:
        return None
    reached = np.zeros(work.S, dtype=bool)
    for K in (Kc, Kd):
        o = occupancy(work, K, pi)
        reached |= o > 1e-12 * max(float(np.max(o)), np.finfo(float).tiny)
    Vc = value_scale(work.costs, g, pi, reached)
    Vu = value_scale(work.constraint_costs, g, pi, reached, abs(float(d0_in)))
    fo = first_order(work, pi, (V, Kc, vc, Vc), (U, Kd, vd, Vu), max((d0_in - U) / Vu, 0.0), tol)
    if fo.decrease <= tol:
        return None
    for k in range(40):
        q = np.clip(pi + 2.0**-k * fo.direction, 0.0, None)
        q /= q.sum(axis=1, keepdims=True)
        vq, uq, _, _ = ev.values(q)
        if uq <= d0_in and vq < v - tol * Vc:
            return q, float(vq), float(uq)
    return None


def epigraph_solve(
    model: RCMDP,
    *,
    b_lo: float | None = None,
    b_hi: float | None = None,
    time_limit: float | None = None,
    max_bisections: int = 40,
    inner_iters: int = 300,
    warm: Any = None,
    rng: Any = None,
    progress: Callable[[EpigraphStep], Any] | None = None,
    robust: bool = True,
    rtol: float = 1e-6,
    restarts: int = 3,
    certify: bool = True,
    max_iterations: int | None = None,
    kappa: float | None = None,
    on_iteration: Callable[[dict], Any] | None = None,
    polish: int = 3,
) -> EpigraphSolution:
    """Robust constrained optimum by the epigraph form: bisection on ``b`` with exact-gradient inner solves.

    Solves ``min_pi vhat^pi(p0)`` s.t. ``uhat^pi(p0) <= d0`` through
    ``Delta(b) = min_pi max{vhat^pi(p0) - b, uhat^pi(p0) - d0}``: ``OPT`` is the
    smallest ``b`` with ``Delta(b) <= 0`` (Kitamura et al., ICLR 2025). Each
    ``Delta(b)`` is minimised by preconditioned prox-linear steps on the
    direct parametrisation with each term's own exact worst-case kernel
    (module docstring; docs/epigraph.md), warm-started from the previous
    solve. The returned policy is certified feasible by
    :func:`rcmdp_lp.certify` (verdict "meets") and its objective is its
    robust value. Sparse models (CSR rows) work with the sets that have
    worst cases on sparse rows: one sparse LU per linear piece gives its
    values and occupancy (docs/epigraph.md, "Sparse models").

    Parameters
    ----------
    model : RCMDP
    b_lo : float, optional
        A lower bound on OPT, trusted (``lower_source = "given"``). Default:
        :func:`rcmdp_lp.best_lagrangian_bound` (proven).
    b_hi : float, optional
        An upper end for the first threshold; the upper end of the bracket
        itself is always the ``vhat`` of a feasible policy found.
    time_limit : float, optional
        Seconds (> 0) for the whole search (the final certification and the one-time
        compilation of the compiled kernels, see ``_epigraph_kernels.warm_up``, excepted).
    max_bisections : int, default 40
        Bisection steps (>= 1).
    inner_iters : int, default 300
        Inner iterations per threshold (>= 1); restarts get twice as many.
    warm : array_like (S, A), EpigraphSolution or None
        A starting policy (an incumbent when feasible).
    rng : numpy Generator, int or None
        Seeds the random restart policies (the only randomness): the same
        seed gives the same result.
    progress : callable, optional
        ``progress(step)`` after every bisection step (an :class:`EpigraphStep`);
        a truthy return stops the search (status "stopped").
    robust : bool, default True
        False: the nominal constrained MDP (values under the nominal kernel).
    rtol : float, default 1e-6
        Stop when ``b_hi - b_lo <= rtol * max(V / 1000, |b_hi|)``, with
        ``V = (max c - min c) / (1 - gamma)`` the costs' value scale (so the
        same model in other units takes the same steps).
    restarts : int, default 3
        Restarts when a threshold is undecided (>= 0): from the incumbent, the
        constraint minimiser, then random policies (Dirichlet(1) rows, from ``rng``).
    certify : bool, default True
        Certify the returned policy (robust only) and back off towards the
        constraint minimiser until certified. A sparse model whose set has no
        sparse certificates (``LInfBall``, ``WeightedL1Ball``; docs/sparse.md)
        is solved uncertified: ``certified`` is False and ``feasible`` comes
        from the float robust evaluation.
    max_iterations : int, optional
        Budget of inner iterations over the whole search (status
        "max-iterations" when it runs out).
    kappa : float, optional
        Scale of the constraint term, ``F_b = max{vhat - b, kappa (uhat - d0)}``
        (> 0): any positive scale has the same sign of ``Delta(b)``, hence the
        same bisection; it only conditions the inner problem. Default: the
        ratio of the two value scales ``V_c / V_d``, ``V = (max c - min c) /
        (1 - gamma)``, which puts both terms in the costs' units, so the same
        model in other units (of either cost) takes the same steps.
    on_iteration : callable, optional
        ``on_iteration(record)`` after every inner iteration, with ``record`` a
        dict (``b``, ``F``, ``vhat``, ``uhat``, ``gap``, ``accepted``,
        ``policy``); a truthy return stops the search (status "stopped").
    polish : int, default 3
        First-order polish rounds (>= 0) once the bisection has converged:
        the stationarity LP of :func:`rcmdp_pg.check_optimality` at the
        incumbent (each term's kernel pieces, :mod:`rcmdp_lp._firstorder`)
        and a backtracking line search along its direction; a feasible step
        that lowers ``vhat`` by more than ``1e-6`` of the value scale becomes
        the incumbent, refutes the thresholds refuted on local evidence above
        it, and the bisection resumes from it (docs/epigraph.md, "Polish").

    Returns
    -------
    EpigraphSolution

    References
    ----------
    Kitamura, Kozuno, Kumagai, Hoshino, Hosoe, Kasaura, Matsubara,
    "Near-optimal policy identification in robust constrained Markov
    decision processes via epigraph form", ICLR 2025 (arXiv 2408.16286);
    docs/epigraph.md.

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import RCMDP, L1Ball
    >>> from rcmdp_lp._epigraph import epigraph_solve
    >>> P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.1, 0.9]]])
    >>> m = RCMDP(transitions=P, costs=[[1.0, 2.0], [3.0, 0.5]], constraint_costs=[[0.0, 1.0], [1.0, 0.0]],
    ...           budget=4.0, gamma=0.9, initial=[1.0, 0.0], ambiguity=L1Ball(0.2))
    >>> sol = epigraph_solve(m, rng=0)
    >>> sol.feasible, sol.status in ("converged", "max-bisections"), sol.b_lo <= sol.vhat
    (True, True, True)
    """
    from ._evaluate import check_policy, evaluate, robust_evaluate

    if not isinstance(model, RCMDP):
        raise ValueError(f"`model` must be an RCMDP, got {type(model).__name__}")
    if model.is_sparse:  # CSR rows: the set must have sparse worst cases (docs/sparse.md)
        model.ambiguity.check_sparse("epigraph_solve")
    if not isinstance(robust, (bool, np.bool_)):
        raise ValueError(f"`robust` must be a bool, got {robust!r}")
    robust = bool(robust)
    for name, val in (("max_bisections", max_bisections), ("inner_iters", inner_iters)):
        if isinstance(val, (bool, np.bool_)) or not isinstance(val, (int, np.integer)) or val < 1:
            raise ValueError(f"`{name}` must be a positive integer, got {val!r}")
    if isinstance(restarts, (bool, np.bool_)) or not isinstance(restarts, (int, np.integer)) or restarts < 0:
        raise ValueError(f"`restarts` must be a non-negative integer, got {restarts!r}")
    if time_limit is not None:
        time_limit = float(as_float_array(time_limit, "time_limit", shape=(), positive=True))
    rtol = float(as_float_array(rtol, "rtol", shape=(), positive=True))
    given_lo = None if b_lo is None else float(as_float_array(b_lo, "b_lo", shape=()))
    given_hi = None if b_hi is None else float(as_float_array(b_hi, "b_hi", shape=()))
    if given_lo is not None and given_hi is not None and given_hi < given_lo:
        raise ValueError(f"`b_hi` must be >= `b_lo` = {given_lo!r}, got {given_hi!r}")
    for name, fn in (("progress", progress), ("on_iteration", on_iteration)):
        if fn is not None and not callable(fn):
            raise ValueError(f"`{name}` must be callable or None, got {type(fn).__name__}")
    if max_iterations is not None and (isinstance(max_iterations, (bool, np.bool_))
                                       or not isinstance(max_iterations, (int, np.integer)) or max_iterations < 1):
        raise ValueError(f"`max_iterations` must be a positive integer or None, got {max_iterations!r}")
    if kappa is None:
        from ._firstorder import model_scale

        kappa = model_scale(np.asarray(model.costs), model.gamma) / model_scale(
            np.asarray(model.constraint_costs), model.gamma)
        if not 0.0 < kappa < math.inf:  # value scales beyond the float range's ratio: the old default
            kappa = 1.0
    kappa = float(as_float_array(kappa, "kappa", shape=(), positive=True))
    if isinstance(polish, (bool, np.bool_)) or not isinstance(polish, (int, np.integer)) or polish < 0:
        raise ValueError(f"`polish` must be a non-negative integer, got {polish!r}")
    warm_pi = None
    if warm is not None:
        warm_pi = check_policy(warm.policy if isinstance(warm, EpigraphSolution) else warm, model, "warm")
    gen = as_rng(rng)

    from ._sparse_cert import certifiable

    certify = bool(certify) and certifiable(model)  # sparse rows of a set without sparse certificates: uncertified
    warm_up()  # the one-time compilation is not charged to time_limit
    t0 = time.perf_counter()
    deadline = math.inf if time_limit is None else t0 + time_limit
    work = model if robust else _nominal(model)
    S, A = model.S, model.A
    d0 = model.budget
    ev = _Evaluator(work, True)
    lo_box, hi_box = full_box(S, A)

    # --- the constraint minimiser: feasibility and a safe policy --------------
    sol_d = box_pi(work, work.constraint_costs, lo_box, hi_box)
    pi_d = sol_d.policy
    from ._reference import budget_margin, feasibility_tol

    ftol = feasibility_tol(model, (sol_d,))  # blind to a constraint pair far out (constraint_scale)
    margin = budget_margin(model, (sol_d,))  # float feasibility margin for the incumbents, so that certify succeeds
    vfloor = value_floor(model, sols=(sol_d,))  # the bisection's stopping scale where |b| is near 0 (docstring, rtol)
    d0_in = d0 - margin
    vd, ud, _, _ = ev.values(pi_d)
    if d0_in < ud <= d0:
        # the budget is min uhat itself, within the margin (d0 = min uhat; a constraint cost that is zero with
        # d0 = 0): the feasible policies are the constraint's minimisers, which may be many (with a zero
        # constraint cost, every policy). Bisect with the float budget; the certificate decides (finish()
        # mixes towards pi_d until one is certified)
        d0_in = d0

    def finish(pi, status, trace, lower, source, b_lo_, undecided, iters):
        nonlocal_pi = pi
        cert = None
        if certify and ud <= d0:
            nonlocal_pi, cert, meets = _certify_feasible(model, pi, pi_d, robust)
        else:
            meets = None
        if robust:
            vh = robust_evaluate(model, nonlocal_pi, which="cost").value
            uh = robust_evaluate(model, nonlocal_pi, which="constraint").value
        else:
            vh = evaluate(model, nonlocal_pi, which="cost").value
            uh = evaluate(model, nonlocal_pi, which="constraint").value
        feas = bool(meets) if meets is not None else bool(uh <= d0)
        bh = vh if feas else math.inf
        return EpigraphSolution(
            policy=nonlocal_pi, vhat=float(vh), uhat=float(uh), feasible=feas,
            certified=bool(certify and robust and cert is not None), certificate=cert,
            b_lo=float(min(b_lo_, bh)), b_hi=float(bh), lower_bound=float(lower), lower_source=source,
            gap=float(bh - b_lo_), proven_gap=float(vh - lower) if feas else math.inf, status=status,
            trace=tuple(trace), undecided=int(undecided), robust=robust, iterations=int(iters),
            evaluations=int(ev.evaluations), seconds=time.perf_counter() - t0, budget=float(d0),
        )

    if sol_d.lower(work) > d0 + ftol:
        return finish(pi_d, "infeasible", [], math.inf, "robust-mdp", math.inf, 0, 0)
    if ud > d0 - margin and work.ambiguity.rectangularity == "none":  # after the cheap infeasibility test
        pi_d, vd, ud = _constraint_phase(work, ev, pi_d, d0 - margin, gen, deadline)
        d0_in = d0 if d0 - margin < ud <= d0 else d0 - margin  # the budget rule above, for the new pi_d

    # --- lower bound ----------------------------------------------------------
    if given_lo is not None:
        lower, source = given_lo, "given"
    else:
        from ._reference import best_lagrangian_bound

        lb = best_lagrangian_bound(work)
        lower, source = float(lb.value), "lagrangian"
        lag_pi = lb.policy
    if given_lo is not None:
        sol0 = box_pi(work, work.costs, lo_box, hi_box)
        lag_pi = sol0.policy

    # --- incumbent ------------------------------------------------------------
    inc_pi, inc_v, inc_u = _mix_to_budget(ev, pi_d, lag_pi, d0_in) if ud <= d0_in else (pi_d, vd, ud)
    if warm_pi is not None:
        vw, uw, _, _ = ev.values(warm_pi)
        if uw <= d0_in and vw < inc_v:
            inc_pi, inc_v, inc_u = warm_pi.copy(), vw, uw
        elif uw > d0_in and ud <= d0_in:
            p, v, u = _mix_to_budget(ev, pi_d, warm_pi, d0_in)
            if v < inc_v:
                inc_pi, inc_v, inc_u = p, v, u
    if ud > d0_in:
        # the float budget is below min uhat (by less than ftol): only pi_d (or a policy as good) can be feasible
        out = finish(pi_d, "converged", [], lower, source, lower, 0, 0)
        return out if out.feasible else dataclasses.replace(out, status="no-certified-feasible")

    blo = lower
    bhi = inc_v
    trace: list[EpigraphStep] = []
    starts = [inc_pi] if warm_pi is None else [warm_pi, inc_pi]
    # the first inner solve starts from the Lagrangian minimiser (the lower bound's policy: low cost, the
    # constraint over budget, so F_b's constraint term has an informative gradient) unless warm-started;
    # the incumbent (a mixture with the constraint minimiser) may sit on a plateau vhat ~ 1 / (1 - gamma)
    cur = starts[0] if warm_pi is not None else lag_pi
    # the known points a stall is compared with: a stall with F_b above one of theirs is no local minimum
    # worth a refutation (a start on a plateau, e.g. a warm start that never heads for the goal), so the
    # solve is retried from that point first
    vl, ul = (ev.values(lag_pi)[:2]) if lag_pi is not None else (math.inf, math.inf)
    n_undec = 0
    undec_at = -math.inf  # the largest undecided threshold: later thresholds stay above it
    local_at: list[float] = []  # thresholds declared infeasible (proven or local), and undecided ones
    undec_list: list[float] = []
    total_it = 0
    status = "max-bisections"
    eta = None
    first = True
    stopped = False
    polish_left, n_steps = int(polish), 0
    while True:
        for step in range(int(max_bisections) - n_steps):
            n_steps += 1
            if bhi - blo <= rtol * max(vfloor, abs(bhi)):
                status = "converged" if n_undec == 0 else "undecided"
                break
            if time.perf_counter() >= deadline:
                status = "time-limit"
                break
            if max_iterations is not None and total_it >= max_iterations:
                status = "max-iterations"
                break
            lo_eff = max(blo, undec_at)
            b = 0.5 * (lo_eff + bhi)
            if first and given_hi is not None and lo_eff < given_hi < bhi:
                b = given_hi
            first = False
            if bhi - lo_eff <= rtol * max(vfloor, abs(bhi)):
                status = "undecided"
                break
            if b < lower:
                decision, res, nrest, its = "infeasible-proven", None, 0, 0
            else:
                tries = [cur, inc_pi, pi_d] + [gen.dirichlet(np.ones(A), size=S) for _ in range(max(restarts - 2, 0))]
                tries = tries[: 1 + restarts]
                known = [(lag_pi, vl, ul), (inc_pi, inc_v, inc_u), (pi_d, vd, ud)]
                retried: list[int] = []
                res = None
                nrest = 0
                its = 0
                decision = "undecided"
                j = -1
                while j + 1 < len(tries):
                    j += 1
                    start = tries[j]
                    n_it = inner_iters * (1 if j == 0 else 2)
                    if max_iterations is not None:
                        n_it = min(n_it, max_iterations - total_it - its)
                    if n_it < 1:
                        break
                    r = inner_solve(work, b, start, iters=n_it, d0=d0_in, kappa=kappa,
                                    deadline=deadline, eta0=eta, evaluator=ev, on_iteration=on_iteration)
                    its += r.iterations
                    if r.interrupted:
                        stopped = True
                    nrest = j
                    if res is None or r.F < res.F:
                        res = r
                    if r.best_feasible is not None and r.best_feasible_values[0] < inc_v:
                        inc_pi, (inc_v, inc_u) = r.best_feasible.copy(), r.best_feasible_values
                    if r.F <= 0.0:
                        decision = "feasible"
                        break
                    if stopped:
                        break
                    if r.stalled and r.F > 0.0:
                        # a stall counts as local evidence only if no known point has a smaller F_b (the inner
                        # solver's own F_b, kappa included: both terms in the costs' units)
                        def f_b(vk: float, uk: float) -> float:
                            return max(vk - b, kappa * (uk - d0_in))

                        better = [k for k, (pk, vk, uk) in enumerate(known) if pk is not None and k not in retried
                                  and f_b(vk, uk) < r.F - 1e-12 * (vfloor + abs(r.F))]
                        if better and time.perf_counter() < deadline:
                            k = min(better, key=lambda k: f_b(known[k][1], known[k][2]))
                            retried.append(k)
                            tries.insert(j + 1, known[k][0])
                            continue
                        decision = "infeasible-local"
                        break
                    if time.perf_counter() >= deadline:
                        break
                if res is not None:
                    eta = res.eta
                    cur = res.policy
            total_it += its
            if decision == "feasible":
                bhi = min(bhi, inc_v)
            elif decision in ("infeasible-local", "infeasible-proven"):
                blo = max(blo, b)
                local_at.append(b)
            else:
                n_undec += 1
                undec_at = max(undec_at, b)
                undec_list.append(b)
            bhi = min(bhi, inc_v)
            if blo > bhi or undec_at >= bhi:
                # a feasible policy with vhat below thresholds declared infeasible on local evidence (a stall
                # on a plateau) refutes them: the bracket keeps only the thresholds below the new upper end
                blo = max([lower] + [t for t in local_at if t < bhi])
                undec_at = max([-math.inf] + [t for t in undec_list if t < bhi])
            rec = EpigraphStep(
                b=float(b), decision=decision, F=float(res.F) if res else math.nan,
                gap=float(res.gap) if res else math.nan, vhat=float(res.vhat) if res else math.nan,
                uhat=float(res.uhat) if res else math.nan, iterations=int(its), restarts=int(nrest),
                b_lo=float(blo), b_hi=float(bhi), seconds=time.perf_counter() - t0,
            )
            trace.append(rec)
            if stopped or (progress is not None and progress(rec)):
                status = "stopped"
                break
        else:
            if bhi - blo <= rtol * max(vfloor, abs(bhi)):
                status = "converged" if n_undec == 0 else "undecided"
        if (polish_left <= 0 or stopped or status not in ("converged", "undecided", "max-bisections")
                or time.perf_counter() >= deadline):
            break
        polish_left -= 1
        try:
            step_ = _polish_step(work, ev, inc_pi, inc_v, d0_in)
        except SolverError:  # the polish is a heuristic on a certified incumbent: its LP's failure ends it
            step_ = None
        if step_ is None:
            break
        # a feasible policy below the incumbent: it refutes the thresholds refuted on local evidence above it
        inc_pi, inc_v, inc_u = step_
        cur, bhi = inc_pi, inc_v
        blo = max([lower] + [t for t in local_at if t < bhi])
        undec_at = max([-math.inf] + [t for t in undec_list if t < bhi])
        status = "max-bisections"
    out = finish(inc_pi, status, trace, lower, source, blo, n_undec, total_it)
    return out if out.feasible else dataclasses.replace(out, status="no-certified-feasible")
