"""The budget rule: :func:`choose_budget` puts ``d0`` between the smallest achievable and the unconstrained value."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rcmdp_lp import RCMDP, evaluate, robust_evaluate

from ._common import _real

__all__ = ["BudgetChoice", "choose_budget", "nominal_range", "budget_grid", "MAX_POSITIONS"]

#: Most budget positions of a budget sweep (:func:`budget_grid`, ``rcmdp sweep --budget --positions``): every
#: position is several training runs per seed and domain.
MAX_POSITIONS = 1000


@dataclass(frozen=True)
class BudgetChoice:
    """How the budget ``d0`` was chosen (module docstring, point 2).

    Attributes
    ----------
    d0 : float
        ``u_lo + position * (u_hi - u_lo)``.
    u_lo : float
        ``min_pi uhat^pi(p0)``: the smallest achievable worst-case constraint value.
    u_hi : float
        Worst-case constraint value of the robust-unconstrained optimum
        (deterministic robust policy iteration on the cost).
    position : float
    binds : bool
        ``u_hi > u_lo`` (otherwise the robust cost optimum already meets the
        smallest achievable value and no budget can bind).
    method : str
        ``"robust-pi"``.
    nominal_d0, nominal_lo, nominal_hi : float
        The same rule on the NOMINAL scale, for the non-robust constrained
        baseline: ``nominal_lo = min_pi u^pi(p0)`` under the nominal kernel
        (policy iteration), ``nominal_hi`` the nominal constraint value of the
        nominal cost optimum, ``nominal_d0 = nominal_lo + position (nominal_hi -
        nominal_lo)``. The baseline trains against ``nominal_d0`` so that its
        constraint binds on its own scale (nan when not computed).
    """

    d0: float
    u_lo: float
    u_hi: float
    position: float
    binds: bool
    method: str = "robust-pi"
    nominal_d0: float = math.nan
    nominal_lo: float = math.nan
    nominal_hi: float = math.nan


def choose_budget(model: RCMDP, position: float = 0.5) -> BudgetChoice:
    """A budget that binds for the robust problem: between ``min_pi uhat`` and the robust cost optimum's ``uhat``.

    Parameters
    ----------
    model : RCMDP
        The estimated model (its ambiguity set matters, its budget is ignored).
    position : float in (0, 1], default 0.5

    Returns
    -------
    BudgetChoice

    Examples
    --------
    >>> from rcmdp_lp import domains
    >>> from rcmdp_pg.study import choose_budget
    >>> b = choose_budget(domains.inventory(6).sample(100, rng=0))
    >>> b.u_lo <= b.d0 <= b.u_hi, b.binds
    (True, True)
    """
    if not isinstance(model, RCMDP):
        raise ValueError(f"`model` must be an RCMDP, got {type(model).__name__}")
    position = _real(position, "position", 0.0, 1.0, open_lo=True)
    from rcmdp_lp._firstorder import _data_scale
    from rcmdp_lp._reference import solve_robust_mdp

    lo = solve_robust_mdp(model, which="constraint", certified=False)
    hi_pol = solve_robust_mdp(model, which="cost", certified=False).policy
    u_hi = robust_evaluate(model, hi_pol, which="constraint", method="pi").value
    u_lo = float(lo.value)
    u_hi = max(float(u_hi), u_lo)
    n_lo, n_hi = nominal_range(model)
    v_d = _data_scale(np.asarray(model.constraint_costs), model.gamma)  # the constraint's value scale
    return BudgetChoice(d0=u_lo + position * (u_hi - u_lo), u_lo=u_lo, u_hi=u_hi, position=position,
                        binds=bool(u_hi - u_lo > 1e-12 * (abs(u_lo) + abs(u_hi) + v_d)),
                        nominal_d0=n_lo + position * (n_hi - n_lo),
                        nominal_lo=n_lo, nominal_hi=n_hi)


def nominal_range(model: RCMDP) -> tuple[float, float]:
    """``(min_pi u^pi(p0), u^{pi_c}(p0))`` under the nominal kernel, ``pi_c`` the nominal cost optimum.

    Examples
    --------
    >>> from rcmdp_lp import domains
    >>> lo, hi = nominal_range(domains.inventory(6).sample(100, rng=0))
    >>> bool(lo <= hi)
    True
    """
    from rcmdp_lp import solve_mdp

    n_lo = float(solve_mdp(model, which="constraint").value)
    pol = np.asarray(solve_mdp(model, which="cost").policy)
    n_hi = max(float(evaluate(model, pol, which="constraint").value), n_lo)
    return n_lo, n_hi


def budget_grid(positions: int = 9) -> tuple[float, ...]:
    """Budget positions of a sweep: ``j / (positions - 1)`` for ``j = 1..positions-1``, and 0.02 in place of 0.

    ``2 <= positions <=`` :data:`MAX_POSITIONS` (1000).

    Position 0 (``d0 = min_pi uhat``) admits only the constraint's minimisers,
    a target of measure zero that no float policy meets with a certificate;
    0.02 is the closest position kept. Position 1 is the robust-unconstrained
    optimum's ``uhat`` (the constraint no longer binds).

    Examples
    --------
    >>> budget_grid(9)
    (0.02, 0.125, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875, 1.0)
    """
    if isinstance(positions, (bool, np.bool_)) or not isinstance(positions, (int, np.integer)) \
            or not 2 <= positions <= MAX_POSITIONS:
        raise ValueError(f"`positions` must be an integer >= 2 and <= {MAX_POSITIONS:,}, got {positions!r:.60}")
    n = int(positions)
    return (0.02,) + tuple(float(j / (n - 1)) for j in range(1, n))
