"""The budget rule: :func:`choose_budget` puts ``d0`` between the smallest achievable and the unconstrained value."""

from __future__ import annotations

from dataclasses import dataclass

from rcmdp_lp import RCMDP, robust_evaluate

from ._common import _real

__all__ = ["BudgetChoice", "choose_budget"]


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
    """

    d0: float
    u_lo: float
    u_hi: float
    position: float
    binds: bool
    method: str = "robust-pi"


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
    from rcmdp_lp._reference import solve_robust_mdp

    lo = solve_robust_mdp(model, which="constraint", certified=False)
    hi_pol = solve_robust_mdp(model, which="cost", certified=False).policy
    u_hi = robust_evaluate(model, hi_pol, which="constraint", method="pi").value
    u_lo = float(lo.value)
    u_hi = max(float(u_hi), u_lo)
    return BudgetChoice(d0=u_lo + position * (u_hi - u_lo), u_lo=u_lo, u_hi=u_hi, position=position,
                        binds=bool(u_hi > u_lo * (1 + 1e-12) + 1e-12))
