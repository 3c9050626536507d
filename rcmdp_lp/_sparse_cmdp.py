"""The nominal occupancy LP of :func:`rcmdp_lp.solve_cmdp` for sparse models (docs/reference.md).

The flow-conservation constraints ``sum_a x(s', a) - gamma sum_{s,a} P(s'|s,a)
x(s, a) = p0(s')`` are one sparse matrix ``M = E - gamma P^T`` ``(S, S*A)``
built from the CSR rows (``nnz(P) + S*A`` entries; never a dense
``(S*A, S)`` array), and HiGHS (``scipy.optimize.linprog(method="highs")``)
solves the LP in the same scaled units as the dense route: ``y = (1 - gamma)
x``, costs shifted by their midpoints and scaled to ``[-1, 1]``. The
policy's values are computed by sparse solves
(:func:`rcmdp_lp._sparse_float.sparse_values`) and the Lagrangian lower bound
by the dense route's :func:`rcmdp_lp._reference._lagrangian_lower` (policy
iteration on the CSR rows, the Bellman residual and the float rounding
subtracted).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from scipy import sparse
from scipy.optimize import linprog

from ._errors import SolverError
from ._sparse_float import sparse_values

__all__ = ["flow_matrix_csr", "solve_cmdp_sparse"]


def flow_matrix_csr(P: Any, S: int, A: int, gamma: float) -> sparse.csr_array:
    """``M (S, S*A)``, ``(M x)[s'] = sum_a x[s', a] - gamma sum_{s,a} P[s*A+a, s'] x[s*A+a]``, from CSR rows ``P``."""
    P = sparse.csr_array(P)
    E = sparse.csr_array((np.ones(S * A), np.arange(S * A), np.arange(S + 1) * A), shape=(S, S * A))
    return (E - gamma * P.T).tocsr()


def _policy_from_occupancy(x: np.ndarray) -> np.ndarray:
    occ = x.sum(axis=1)
    zero = occ <= 1e-10 * max(occ.sum(), 1e-300)
    pi = np.where(zero[:, None], 1.0 / x.shape[1], x / np.where(zero, 1.0, occ)[:, None])
    pi = np.where(pi <= 1e-9, 0.0, pi)
    return pi / pi.sum(axis=1, keepdims=True)


def solve_cmdp_sparse(model: Any) -> Any:
    """:func:`rcmdp_lp.solve_cmdp` for a model with sparse transitions (module docstring)."""
    from ._reference import CMDPSolution, _lp_units

    t0 = time.perf_counter()
    S, A, g = model.S, model.A, model.gamma
    P = model.rows_csr()
    M = flow_matrix_csr(P, S, A, g)
    cf, df, d0, c_mid, c_half, d_mid, d_half, cost_scale, constraint_scale, cs, rhs = _lp_units(model)
    ds = (df - d_mid) / d_half if d_half > 0 else np.zeros_like(df)
    what = f"the sparse occupancy LP (S={S}, A={A}, nnz={P.nnz})"

    def lp(obj: np.ndarray, budget: float | None):
        kw: dict[str, Any] = {}
        if budget is not None:
            kw = dict(A_ub=sparse.csr_array(ds.reshape(1, -1)), b_ub=np.array([budget]))
        return linprog(obj, A_eq=M, b_eq=rhs, bounds=(0, None), method="highs", **kw)

    if d_half > 0:
        b = float(np.clip(((1.0 - g) * d0 - d_mid) / d_half, -2.0, 2.0))
        feasible = True
    else:
        b = None
        feasible = d_mid <= (1.0 - g) * d0 + 1e-12 * max(abs(d_mid), (1.0 - g) * abs(d0))
    res = lp(cs, b) if feasible else None
    if res is not None and res.status == 2 and b is not None:  # infeasible, or at the boundary: min d.y decides
        r2 = lp(ds, None)
        if r2.status != 0:
            raise SolverError(f"HiGHS returned status {r2.status} ({r2.message}) on the constraint-minimising "
                              f"occupancy LP, expected optimal")
        if float(r2.fun) <= b + 1e-9:
            res = lp(cs, max(b, float(r2.fun)))
        else:
            res, feasible = r2, False
    if res is None:  # constant d above the budget
        res, feasible = lp(np.zeros(S * A), None), False
    if res.status != 0:
        raise SolverError(f"HiGHS returned status {res.status} ({res.message}) on {what}, expected optimal")
    yv = np.clip(np.asarray(res.x, dtype=np.float64), 0.0, None)
    xv = (yv / (1.0 - g)).reshape(S, A)
    pi = _policy_from_occupancy(xv)
    vd, _ = sparse_values(P, pi, model.constraint_costs, g)
    flow_res = float(np.max(np.abs(M @ xv.reshape(-1) - model.initial)))
    cval = (d_mid + d_half * float(ds @ yv)) / (1.0 - g) if d_half > 0 else d_mid / (1.0 - g)
    if not feasible:
        return CMDPSolution(
            value=math.inf, values=np.full(S, math.inf), policy=pi, occupancy=xv, multiplier=math.nan,
            status="infeasible", method="occupancy-lp/highs-sparse", constraint_value=float(cval),
            min_constraint=float(cval), flow_residual=flow_res, seconds=time.perf_counter() - t0,
            policy_value=math.inf, policy_constraint=float(model.initial @ vd), lower=math.nan,
            cost_scale=cost_scale, constraint_scale=constraint_scale, budget=d0)
    v, _ = sparse_values(P, pi, model.costs, g)
    mu = 0.0
    if b is not None and c_half > 0:
        mu = max(-float(res.ineqlin.marginals[0]), 0.0) * c_half / d_half
    value = (c_mid + c_half * float(cs @ yv)) / (1.0 - g) if c_half > 0 else c_mid / (1.0 - g)
    from ._reference import _lagrangian_lower as shared_lower  # shifted d, rounding subtracted (one definition)
    from ._reference import paid_scales

    lower = shared_lower(model, mu)
    ok_cs, ok_ds = paid_scales(model, pi)  # ok()'s scales
    return CMDPSolution(
        value=float(value), values=v, policy=pi, occupancy=xv, multiplier=mu, status="optimal",
        method="occupancy-lp/highs-sparse", constraint_value=float(cval), min_constraint=None,
        flow_residual=flow_res, seconds=time.perf_counter() - t0, policy_value=float(model.initial @ v),
        policy_constraint=float(model.initial @ vd), lower=float(lower),
        cost_scale=ok_cs, constraint_scale=ok_ds, budget=d0)
