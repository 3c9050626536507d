"""Seeded test domains: the paper's inventory problem, river swim, machine replacement, Garnet and a gridworld.

Each builder returns a :class:`Domain`: the *true* model (an :class:`RCMDP`
with ``ambiguity = L1Ball(0)``), the parameters it was built from (a
JSON-ready dict) and :meth:`Domain.sample`, which draws ``n`` next states per
``(s, a)`` from the true model and returns the estimated RCMDP (empirical
nominal + Hoeffding L1 ball, docs/sets.md), the paper's data setting.

Budgets
-------
Unless ``budget`` is given, every builder uses the same documented rule on the
TRUE model (:func:`midpoint_budget`):

``d0 = (u_min + u_c) / 2``, where ``u_min = min_pi p0 . u^pi`` is the smallest
achievable nominal constraint value and ``u_c`` is the constraint value of the
cost-optimal deterministic policy (policy iteration from action 0, ties kept
at the current action, first minimising action otherwise). When the two
coincide the constraint does not conflict with the objective and the budget
does not bind. Both numbers are recorded in ``params`` (``"u_min"``,
``"u_cost_optimal"``). A study that needs a budget binding for the *robust*
problem chooses its own (issue 6).

References
----------
docs/domains.md (inventory), docs/sets.md (the Hoeffding ball), docs/conventions.md
(conventions: costs are minimised, a reward is entered as a negative cost).
"""

from __future__ import annotations

import copy
import inspect
import json
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from numba import njit as _njit
from scipy.special import ndtr

from ._data import MAX_DENSE_ENTRIES, estimate
from ._errors import ConvergenceError
from ._model import RCMDP, require_dense
from ._sets import L1Ball
from ._validation import as_float_array, as_rng, check_gamma

__all__ = [
    "Domain",
    "inventory",
    "river_swim",
    "machine_replacement",
    "garnet",
    "gridworld",
    "gridworld_rows",
    "GRIDWORLD_MAX_DENSE_SIDE",
    "GRIDWORLD_MAX_SIDE",
    "GRIDWORLD_MAX_RULE_SIDE",
    "MAX_DENSE_ENTRIES",
    "MAX_SAMPLES",
    "midpoint_budget",
    "BUILDERS",
    "make",
]


# ---------------------------------------------------------------------------
# argument checks
# ---------------------------------------------------------------------------
def _check_int(value: Any, name: str, minimum: int, maximum: int | None = None) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"`{name}` must be an integer >= {minimum}, got {value!r}")
    v = int(value)
    if v < minimum or (maximum is not None and v > maximum):
        rng = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"
        raise ValueError(f"`{name}` must be an integer {rng}, got {v if abs(v) < 10**18 else _short(v)}")
    return v


#: Most samples per ``(s, a)`` of :meth:`Domain.sample_counts` (2**53: counts stay exact as float64).
MAX_SAMPLES = 2**53


def _short(v: int) -> str:
    """An integer for a message: with thousands separators, or its number of digits when it is huge."""
    return f"{v:,}" if abs(v) < 10**18 else f"an integer of {len(str(abs(v)))} digits"


def _check_dense(names: str, S: int, A: int, builder: str) -> None:
    """Refuse, before allocating, a dense model of more than :data:`MAX_DENSE_ENTRIES` ``S*A*S`` entries.

    ``names`` is the argument(s) to blame (``"`S`"``), ``builder`` the builder's name and how it sizes S and A.
    """
    entries = S * A * S  # Python ints: no overflow for any size
    if entries > MAX_DENSE_ENTRIES:
        size = f" ({entries * 8 / 2**30:,.1f} GiB)" if entries < 10**18 else ""
        raise ValueError(f"{names} too large for {builder}: S = {_short(S)}, A = {_short(A)} give a dense model of "
                         f"S*A*S = {_short(entries)} float64 entries{size}, more than the limit of "
                         f"{MAX_DENSE_ENTRIES:,} (domains.MAX_DENSE_ENTRIES, 256 MiB per array; docs/domains.md)")


def _check_float(value: Any, name: str, *, positive: bool = False, nonnegative: bool = False) -> float:
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"`{name}` must be a number, got {value!r}")
    return float(as_float_array(value, name, shape=(), positive=positive, nonnegative=nonnegative))


def _check_prob(value: Any, name: str, *, open_low: bool = False, open_high: bool = False) -> float:
    v = _check_float(value, name)
    lo_ok = v > 0.0 if open_low else v >= 0.0
    hi_ok = v < 1.0 if open_high else v <= 1.0
    if not (lo_ok and hi_ok):
        lo = "(0" if open_low else "[0"
        hi = "1)" if open_high else "1]"
        raise ValueError(f"`{name}` must be a probability in {lo}, {hi}, got {v!r}")
    return v


def _check_budget(budget: Any) -> float | None:
    if budget is None:
        return None
    return _check_float(budget, "budget")


# ---------------------------------------------------------------------------
# the Domain result
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Domain:
    """A test domain: the true model, its parameters and a data sampler.

    Attributes
    ----------
    name : str
        The builder's name (``"inventory"``, ``"river_swim"``,
        ``"machine_replacement"``, ``"garnet"``) or a user's label.
    model : RCMDP
        The TRUE model; its ambiguity set is ``L1Ball(0)`` (no uncertainty).
    params : dict
        Every parameter the model was built from, JSON-ready (a deep copy is
        stored; ``json.dumps(domain.params)`` always works). Rebuilding with
        the same parameters (and the same seed, for Garnet) gives the same
        model digest.

    Examples
    --------
    >>> from rcmdp_lp import domains
    >>> d = domains.inventory(8)
    >>> d.name, d.model.S, d.model.A, d.params["gamma"]
    ('inventory', 8, 8, 0.99)
    >>> est = d.sample(100, rng=0)
    >>> est.S, bool(est.radius.min() > 0)
    (8, True)
    """

    name: str
    model: RCMDP
    params: dict

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"`name` must be a non-empty str, got {self.name!r}")
        if not isinstance(self.model, RCMDP):
            raise ValueError(f"`model` must be an RCMDP, got {type(self.model).__name__}")
        if not isinstance(self.params, dict):
            raise ValueError(f"`params` must be a dict, got {type(self.params).__name__}")
        try:
            json.dumps(self.params, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"`params` must be JSON-ready (str keys, finite numbers, lists): {exc}") from None
        object.__setattr__(self, "params", copy.deepcopy(self.params))

    def sample_counts(self, n: int, rng: Any = None) -> np.ndarray:
        """Draw ``n`` next states for every ``(s, a)`` from the true model.

        Parameters
        ----------
        n : int
            Samples per state-action pair, ``1 <= n <=`` :data:`MAX_SAMPLES` (2**53).
        rng : numpy.random.Generator, int or None
            Random source (a seed gives a reproducible draw).

        Returns
        -------
        ndarray of int64, shape (S, A, S)
            ``counts[s, a, s']``; every ``counts[s, a]`` sums to ``n``.

        Notes
        -----
        One vectorised multinomial call over all ``S*A`` rows (the rows are
        renormalised first so that float rounding never trips numpy's
        sum check). The same seed gives identical counts.

        Examples
        --------
        >>> from rcmdp_lp import domains
        >>> c = domains.river_swim().sample_counts(50, rng=1)
        >>> c.shape, int(c.sum(axis=2).min()), int(c.sum(axis=2).max())
        ((6, 2, 6), 50, 50)
        """
        require_dense(self.model, "Domain.sample_counts")
        n = _check_int(n, "n", 1, MAX_SAMPLES)
        gen = as_rng(rng)
        m = self.model
        P = np.asarray(m.transitions, dtype=np.float64).reshape(m.S * m.A, m.S)
        P = P / P.sum(axis=1, keepdims=True)
        counts = gen.multinomial(n, P)
        return np.asarray(counts, dtype=np.int64).reshape(m.S, m.A, m.S)

    def sample(self, n: int, rng: Any = None, *, delta: float = 0.9, support_only: bool = False) -> RCMDP:
        """The RCMDP estimated from ``n`` samples per ``(s, a)`` of the true model.

        Parameters
        ----------
        n : int
            Samples per state-action pair (the paper uses ``n = 100``).
        rng : numpy.random.Generator, int or None
            Random source; the same seed gives an identical model.
        delta : float, default 0.9
            The paper's confidence parameter of :func:`rcmdp_lp.hoeffding_radius`
            (docs/sets.md on its two readings).
        support_only : bool, default False
            Passed to the :class:`L1Ball`.

        Returns
        -------
        RCMDP
            ``transitions = counts / n``,
            ``ambiguity = L1Ball(hoeffding_radius(n, S, A, delta))`` (the same
            radius for every pair); costs, constraint costs, budget, gamma and
            initial distribution are copied from the true model (only the
            transitions are unknown, as in the paper).

        References
        ----------
        The paper, Sections 2 and 5; docs/sets.md and docs/domains.md.

        Examples
        --------
        >>> import numpy as np
        >>> from rcmdp_lp import domains, hoeffding_radius
        >>> d = domains.machine_replacement()
        >>> m = d.sample(100, rng=7)
        >>> bool(np.allclose(m.radius, hoeffding_radius(100, m.S, m.A, 0.9)))
        True
        >>> m == d.sample(100, rng=7)
        True
        """
        counts = self.sample_counts(n, rng)
        m = self.model
        return estimate(
            counts,
            costs=m.costs,
            constraint_costs=m.constraint_costs,
            budget=m.budget,
            gamma=m.gamma,
            initial=m.initial,
            delta=delta,
            support_only=support_only,
        )


# ---------------------------------------------------------------------------
# budget rule: nominal policy iteration on the true model
# ---------------------------------------------------------------------------
#: The budget rule's policy iteration solves with a sparse LU from this many states on, when at most
#: :data:`_SPARSE_PI_DENSITY` of the dense transitions are non-zero (river_swim(2048): 171 dense
#: 2048 x 2048 solves, 31 s; sparse, under a second). Below it the dense solve is kept, so that the
#: budgets of the small study domains stay bit for bit what they were.
_SPARSE_PI_STATES = 1024
_SPARSE_PI_DENSITY = 0.05


class _FixedPolicy:
    """Solves ``(I - gamma P_act) v = c_act`` and forms ``Q = c + gamma P v`` for the budget rule: dense,
    or with a sparse LU for a large model with few non-zero transitions (:data:`_SPARSE_PI_STATES`)."""

    def __init__(self, P: np.ndarray, gamma: float):
        S, A = P.shape[0], P.shape[1]
        self.P, self.gamma, self.S, self.A = P, gamma, S, A
        self.csr = None
        if S >= _SPARSE_PI_STATES and np.count_nonzero(P) <= _SPARSE_PI_DENSITY * P.size:
            from scipy import sparse

            self.csr = sparse.csr_matrix(P.reshape(S * A, S))
            self.eye = sparse.identity(S, format="csc")
        else:
            self.eye = np.eye(S)

    def values(self, c: np.ndarray, act: np.ndarray) -> np.ndarray:
        rows = np.arange(self.S)
        if self.csr is None:
            return np.linalg.solve(self.eye - self.gamma * self.P[rows, act], c[rows, act])
        from scipy.sparse.linalg import splu

        M = (self.eye - self.gamma * self.csr[rows * self.A + act]).tocsc()
        return splu(M).solve(np.ascontiguousarray(c[rows, act]))

    def q(self, c: np.ndarray, v: np.ndarray) -> np.ndarray:
        if self.csr is None:
            return c + self.gamma * (self.P @ v)
        return c + self.gamma * (self.csr @ v).reshape(self.S, self.A)


def _policy_iteration(fp: _FixedPolicy, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic optimal policy (actions (S,)) and values by exact policy iteration.

    Starts from action 0 everywhere; an action is changed only if another one
    improves its Q-value by more than ``1e-12 (F + |Q|)`` (first minimiser;
    relative to the costs' own scale, so the same model in other units takes
    the same steps), so the result is deterministic. ``F = max|c|`` over every
    pair, unless that is more than ``1e3`` times ``max |c|`` over the pairs the
    step compares (the current and the minimising action of every state):
    then the latter, so that an unused action of cost ``1e50`` does not blunt
    the rule (it stopped at action 0, and the inventory's budget moved from
    12.8 to 51.1). No packaged domain has such an action: their budgets are
    those of the rule over every pair.
    """
    S, A = c.shape
    rows = np.arange(S)
    act = np.zeros(S, dtype=np.intp)
    cabs = np.abs(c)
    full = float(np.max(cabs)) if c.size else 0.0
    for _ in range(10 * S * A + 100):
        v = fp.values(c, act)
        Q = fp.q(c, v)
        arg = Q.argmin(axis=1)
        best = Q[rows, arg]
        cur = Q[rows, act]
        used = max(float(np.max(cabs[rows, act])), float(np.max(cabs[rows, arg]))) if c.size else 0.0
        floor = used if 0.0 < used and full > 1e3 * used else full
        improve = cur > best + 1e-12 * (floor + np.abs(best))
        if not improve.any():
            return act, v
        act = np.where(improve, arg, act)
    raise ConvergenceError("policy iteration did not stabilise (budget rule of rcmdp_lp.domains)")


def _midpoint(P: np.ndarray, c: np.ndarray, d: np.ndarray, gamma: float, p0: np.ndarray) -> tuple[float, float, float]:
    """The budget rule on raw arrays (d of shape (S, A)); see :func:`midpoint_budget`."""
    fp = _FixedPolicy(P, gamma)
    _, vd = _policy_iteration(fp, d)
    act_c, _ = _policy_iteration(fp, c)
    u_c_vec = fp.values(d, act_c)
    u_min = float(p0 @ vd)
    u_c = max(float(p0 @ u_c_vec), u_min)  # rounding: u_min is a minimum
    return 0.5 * (u_min + u_c), u_min, u_c


def midpoint_budget(model: RCMDP) -> tuple[float, float, float]:
    """The default budget rule of the domains on a (true) model.

    Parameters
    ----------
    model : RCMDP
        Only its nominal transitions, costs, gamma and ``p0`` are used.

    Returns
    -------
    (budget, u_min, u_c) : tuple of float
        ``u_min = min_pi p0 . u^pi`` (nominal), ``u_c = p0 . u^{pi_c}`` for the
        cost-optimal deterministic policy ``pi_c`` (exact policy iteration from
        action 0, first minimiser on ties) and ``budget = (u_min + u_c) / 2``.
        If the cost-optimal policy is also constraint-optimal the budget
        equals ``u_min`` and does not bind.

    Examples
    --------
    >>> from rcmdp_lp import domains
    >>> b, lo, hi = domains.midpoint_budget(domains.river_swim().model)
    >>> lo <= b <= hi
    True
    """
    require_dense(model, "midpoint_budget")
    if not isinstance(model, RCMDP):
        raise ValueError(f"`model` must be an RCMDP, got {type(model).__name__}")
    return _midpoint(np.asarray(model.transitions), np.asarray(model.costs), np.asarray(model.constraint_costs),
                     model.gamma, np.asarray(model.initial))


def _finish(
    name: str,
    params: dict,
    budget: float | None,
    *,
    transitions: np.ndarray,
    costs: np.ndarray,
    constraint_costs: np.ndarray,
    gamma: float,
    initial: np.ndarray,
) -> Domain:
    """Apply the budget rule if needed (on the builder's own arrays), build the true model once."""
    if budget is None:
        S, A = costs.shape
        d = constraint_costs if constraint_costs.ndim == 2 else np.repeat(constraint_costs[:, None], A, axis=1)
        b, u_min, u_c = _midpoint(transitions, costs, d, gamma, initial)
        params.update(budget=b, budget_rule="midpoint", u_min=u_min, u_cost_optimal=u_c)
    else:
        b = float(budget)
        params.update(budget=b, budget_rule="given")
    model = RCMDP(transitions=transitions, costs=costs, constraint_costs=constraint_costs, budget=b,
                  gamma=gamma, initial=initial, ambiguity=L1Ball(0.0))
    return Domain(name=name, model=model, params=params)


# ---------------------------------------------------------------------------
# inventory (docs/domains.md)
# ---------------------------------------------------------------------------
def _demand(S: int, mean: float, std: float) -> tuple[np.ndarray, np.ndarray]:
    """Discretised demand: ``pmf[k] = P(D = k)`` for k = 0..S-1 and ``surv[k] = P(D > k)``.

    ``P(D=0) = Phi((0.5-mu)/sigma)``, ``P(D=k) = Phi((k+0.5-mu)/sigma) - Phi((k-0.5-mu)/sigma)``
    for k >= 1, ``P(D > k) = Phi((mu-k-0.5)/sigma)``. Upper-tail differences
    are taken on the survival side (``Phi(-x)``) so they keep full relative
    precision.
    """
    k = np.arange(S, dtype=np.float64)
    hi = (k + 0.5 - mean) / std
    lo = (k - 0.5 - mean) / std
    left = ndtr(hi) - ndtr(lo)
    right = ndtr(-lo) - ndtr(-hi)
    pmf = np.where(lo + hi > 0.0, right, left)
    pmf[0] = ndtr(hi[0])
    surv = ndtr(-hi)
    return pmf, surv


def inventory(
    S: int = 20,
    *,
    demand_mean: float | None = None,
    demand_std: float | None = None,
    gamma: float = 0.99,
    budget: float | None = None,
    purchase_cost: float = 2.49,
    holding_cost: float = 0.03,
    sale_price: float = 3.99,
) -> Domain:
    r"""The paper's inventory-management domain, exactly as docs/domains.md.

    Parameters
    ----------
    S : int, default 20
        Number of inventory levels ``s in {0..S-1}`` and of orders
        ``a in {0..S-1}`` (``2 <= S <= 322``: the dense model's ``S**3``
        entries are at most :data:`MAX_DENSE_ENTRIES`).
    demand_mean, demand_std : float, optional
        Mean and standard deviation of the normal demand before rounding;
        default ``S/4`` and ``S/6`` (the demand-shift test of docs/domains.md
        uses means ``{S/6, S/4, S/3}`` x deviations ``{S/8, S/6, S/4}``).
        ``demand_std > 0``.
    gamma : float, default 0.99
        Discount factor (the paper's).
    budget : float, optional
        Budget on the discounted number of stock-outs; default: the midpoint
        rule of :func:`midpoint_budget` on the true model.
    purchase_cost, holding_cost, sale_price : float
        The unit prices 2.49, 0.03 and 3.99 of docs/domains.md.

    Returns
    -------
    Domain
        ``name = "inventory"``; ``model.A = S``.

    Notes
    -----
    - Order clipping: ``a' = min(a, S-1-s)``, post-order stock ``t = s + a'``
      (so orders beyond the capacity act like the largest feasible one).
    - Demand ``D``: Normal(mu, sigma) rounded to integers with the mass below 0
      at 0: ``P(D=0) = Phi((0.5-mu)/sigma)`` and
      ``P(D=k) = Phi((k+0.5-mu)/sigma) - Phi((k-0.5-mu)/sigma)`` for ``k >= 1``.
    - Next state ``s' = max(t - D, 0)`` (lost sales). Every ``D >= t`` gives
      ``s' = 0``, so state 0 gets exactly the tail mass
      ``P(D >= t) = 1 - Phi((t-0.5-mu)/sigma)`` (computed as
      ``Phi((mu-t+0.5)/sigma)``; 1 for ``t = 0``) and ``s' = j >= 1`` gets
      ``P(D = t-j)``. No demand is truncated: each row sums to 1 up to
      rounding (measured <= 2.3e-16 at S = 20 and S = 200).
    - Cost ``c(s,a) = 2.49 a' + 0.03 (s + a') - 3.99 E[min(D, s + a')]``,
      with the expectation taken under the SAME discretised demand,
      ``E[min(D, t)] = sum_{k=0}^{t-1} P(D > k)``, so that the costs are
      consistent with the transitions.
    - Constraint cost ``d(s) = 1[s = 0]`` (a period starting sold out);
      ``p0 = e_0``.

    References
    ----------
    docs/domains.md (prices, demand and start as quoted from Behzadian, Russel and Petrik 2019;
    the rest, which it lists, is ours);
    the paper, Section 4.

    Examples
    --------
    >>> from rcmdp_lp import domains
    >>> d = domains.inventory(8)
    >>> m = d.model
    >>> float(m.transitions[7, 0].sum().round(12))
    1.0
    >>> float(m.costs[3, 4]) == float(m.costs[3, 7])   # both order 8-1-3 = 4 units
    True
    >>> m.constraint_costs[:, 0].tolist() == [1.0] + [0.0] * 7
    True
    """
    S = _check_int(S, "S", 2)
    _check_dense("`S` is", S, S, "inventory (A = S, so S <= 322)")
    mean = S / 4.0 if demand_mean is None else _check_float(demand_mean, "demand_mean")
    std = S / 6.0 if demand_std is None else _check_float(demand_std, "demand_std", positive=True)
    gamma = check_gamma(gamma)
    budget = _check_budget(budget)
    purchase_cost = _check_float(purchase_cost, "purchase_cost")
    holding_cost = _check_float(holding_cost, "holding_cost")
    sale_price = _check_float(sale_price, "sale_price")

    pmf, surv = _demand(S, mean, std)
    s = np.arange(S)
    t = np.minimum(s[:, None] + s[None, :], S - 1)  # post-order stock t[s, a]
    a_eff = t - s[:, None]
    # Q[t, j] = P(s' = j | post-order stock t)
    tt, jj = np.meshgrid(s, s, indexing="ij")
    lag = tt - jj
    Q = np.where((jj >= 1) & (lag >= 0), pmf[np.clip(lag, 0, S - 1)], 0.0)
    Q[:, 0] = np.concatenate(([1.0], surv[: S - 1]))  # P(D >= t) = P(D > t-1)
    P = Q[t]  # (S, A, S)
    exp_sales = np.concatenate(([0.0], np.cumsum(surv[: S - 1])))  # E[min(D, t)], t = 0..S-1
    costs = purchase_cost * a_eff + holding_cost * t - sale_price * exp_sales[t]
    d = (s == 0).astype(np.float64)
    p0 = np.zeros(S)
    p0[0] = 1.0
    params = {
        "S": S,
        "demand_mean": mean,
        "demand_std": std,
        "gamma": gamma,
        "purchase_cost": purchase_cost,
        "holding_cost": holding_cost,
        "sale_price": sale_price,
        "constraint": "d(s) = 1[s = 0] (stock-out)",
        "initial": "e_0",
    }
    return _finish("inventory", params, budget, transitions=P, costs=costs, constraint_costs=d,
                   gamma=gamma, initial=p0)


# ---------------------------------------------------------------------------
# river swim
# ---------------------------------------------------------------------------
def river_swim(
    S: int = 6,
    *,
    p_right: float = 0.3,
    p_stay: float = 0.6,
    small_reward: float = 5.0,
    large_reward: float = 10000.0,
    risky: int = 2,
    gamma: float = 0.95,
    budget: float | None = None,
) -> Domain:
    r"""RiverSwim (Strehl and Littman 2008) with a risk constraint.

    A chain of ``S`` states along a river; state 0 is the downstream (left)
    bank, state ``S-1`` the upstream end. Action 0 ("drift") moves one state
    left deterministically (state 0 stays); action 1 ("swim") fights the
    current.

    Parameters
    ----------
    S : int, default 6
        Number of states (``2 <= S <= 4096``, the dense model's ``2 S**2``
        entries at most :data:`MAX_DENSE_ENTRIES`; the original has 6).
    p_right, p_stay : float, default 0.3 and 0.6
        Swim probabilities in a middle state: move right ``p_right``, stay
        ``p_stay``, swept left ``1 - p_right - p_stay`` (0.1). At the left
        bank the swim moves right w.p. ``p_right`` and stays otherwise (0.7);
        at the upstream end it holds position w.p. ``p_right`` (earning
        ``large_reward``) and is swept back w.p. ``1 - p_right`` (0.7).
    small_reward, large_reward : float, default 5 and 10000
        Reward of drifting at the left bank (``r(0, drift) = 5``) and of a
        successful swim at the upstream end (on the transition
        ``(S-1, swim, S-1)``, expected ``p_right * large_reward``). Entered as
        the negative expected costs ``c(s, a) = -E[r | s, a]`` (docs/conventions.md).
    risky : int, default 2
        Constraint cost ``d(s) = 1[s >= S - risky]``: the discounted time
        spent in the ``risky`` upstream states where the current is strong (a
        risk exposure that conflicts with the large reward). ``1 <= risky <= S-1``.
    gamma : float, default 0.95
        Discount factor (our choice; a parameter).
    budget : float, optional
        Default: the midpoint rule of :func:`midpoint_budget`.

    Returns
    -------
    Domain
        ``name = "river_swim"``, ``A = 2``, ``p0 = e_0`` (start at the left
        bank; pass a different ``initial`` with ``domain.model.replace``).

    Notes
    -----
    The default probabilities 0.3 / 0.6 / 0.1 and the end-state rows
    (0.7 / 0.3 at the left bank, 0.3 / 0.7 at the upstream end) and rewards
    5 / 10000 are those of Strehl and Littman's (2008) RiverSwim figure, as
    used in the robust-MDP experiments of Ho, Petrik and Wiesemann (the
    RiverSwim data file of the CRAAM library of Petrik et al. has exactly
    these numbers). Osband, Russo and Van Roy
    (2013) use a variant (0.35 / 0.6 / 0.05, rewards 5/1000 and 1); pass
    ``p_right=0.35, p_stay=0.6`` to get its middle rows.

    References
    ----------
    A. L. Strehl and M. L. Littman, "An analysis of model-based interval
    estimation for Markov decision processes", J. Comput. Syst. Sci. 74(8),
    2008. C. P. Ho, M. Petrik and W. Wiesemann, "Fast Bellman updates for
    robust MDPs", ICML 2018; "Partial policy iteration for L1-robust Markov
    decision processes", JMLR 22, 2021.

    Examples
    --------
    >>> from rcmdp_lp import domains
    >>> m = domains.river_swim().model
    >>> m.transitions[2, 1, 1:4].round(12).tolist()
    [0.1, 0.6, 0.3]
    >>> float(m.costs[5, 1]), float(m.costs[0, 0])
    (-3000.0, -5.0)
    """
    S = _check_int(S, "S", 2)
    _check_dense("`S` is", S, 2, "river_swim (A = 2, so S <= 4096)")
    p_right = _check_prob(p_right, "p_right", open_low=True, open_high=True)
    p_stay = _check_prob(p_stay, "p_stay")
    if p_right + p_stay > 1.0 + 1e-12:
        raise ValueError(f"`p_right` + `p_stay` must be <= 1, got {p_right} + {p_stay} = {p_right + p_stay}")
    small_reward = _check_float(small_reward, "small_reward")
    large_reward = _check_float(large_reward, "large_reward")
    risky = _check_int(risky, "risky", 1, S - 1)
    gamma = check_gamma(gamma)
    budget = _check_budget(budget)

    p_left = max(0.0, 1.0 - p_right - p_stay)
    s = np.arange(S)
    P = np.zeros((S, 2, S))
    P[s, 0, np.maximum(s - 1, 0)] = 1.0  # drift
    mid = s[1:-1]
    P[mid, 1, mid - 1] = p_left
    P[mid, 1, mid] = p_stay
    P[mid, 1, mid + 1] = p_right
    if p_left == 0.0:
        P[mid, 1, mid] = 1.0 - p_right  # exact row sums
    P[0, 1, 0] = 1.0 - p_right
    P[0, 1, 1] = p_right
    P[S - 1, 1, S - 1] = p_right
    P[S - 1, 1, S - 2] = 1.0 - p_right
    costs = np.zeros((S, 2))
    costs[0, 0] = -small_reward
    costs[S - 1, 1] = -p_right * large_reward
    d = (s >= S - risky).astype(np.float64)
    p0 = np.zeros(S)
    p0[0] = 1.0
    params = {
        "S": S,
        "p_right": p_right,
        "p_stay": p_stay,
        "p_left": p_left,
        "small_reward": small_reward,
        "large_reward": large_reward,
        "risky": risky,
        "gamma": gamma,
        "actions": ["drift", "swim"],
        "constraint": f"d(s) = 1[s >= {S - risky}] (time in strong current)",
        "initial": "e_0",
    }
    return _finish("river_swim", params, budget, transitions=P, costs=costs, constraint_costs=d,
                   gamma=gamma, initial=p0)


# ---------------------------------------------------------------------------
# machine replacement
# ---------------------------------------------------------------------------
def machine_replacement(
    ages: int = 8,
    *,
    worn_cost: float = 20.0,
    repair_cost: float = 2.0,
    hard_repair_cost: float = 10.0,
    gamma: float = 0.8,
    budget: float | None = None,
) -> Domain:
    r"""Machine replacement (Delage and Mannor 2010, Fig. 3) with a downtime constraint.

    States ``0..ages-1`` are the ages of an operating machine (0 = new,
    ``ages-1`` = worn out); state ``ages`` is ``R1`` (a normal repair in
    progress) and ``ages+1`` is ``R2`` (a hard repair). Action 0 = do nothing,
    action 1 = repair.

    Parameters
    ----------
    ages : int, default 8
        Number of operating states (the original has 8, so 10 states);
        ``2 <= ages <= 4094``, the dense model's ``2 (ages + 2)**2``
        entries at most :data:`MAX_DENSE_ENTRIES`.
    worn_cost, repair_cost, hard_repair_cost : float, default 20, 2, 10
        Cost of entering the worn-out age ``ages-1``, ``R1`` and ``R2``.
    gamma : float, default 0.8
        Discount factor (the one of the cited experiments).
    budget : float, optional
        Default: the midpoint rule of :func:`midpoint_budget`.

    Returns
    -------
    Domain
        ``name = "machine_replacement"``, ``S = ages + 2``, ``A = 2``,
        ``p0`` uniform over all states.

    Notes
    -----
    Transitions (Delage and Mannor 2010, Fig. 3):

    - do nothing at age ``i < ages-1``: stay 0.2, age ``i+1`` 0.8; at the
      last age: stay 1. In ``R1``: stay 0.2, back to age 0 (repaired) 0.8.
      In ``R2``: stay 1 (a hard repair needs the repair action).
    - repair at age ``i``: ``R1`` 0.6, ``R2`` 0.1, and the repair fails and
      the machine ages to ``min(i+1, ages-1)`` 0.3. In ``R1``: stay 1. In
      ``R2``: ``R1`` 0.6, stay 0.4.

    Costs are paid on the state entered (``k(ages-1) = 20``, ``k(R1) = 2``,
    ``k(R2) = 10``, 0 otherwise), so ``c(s, a) = sum_s' P[s, a, s'] k(s')``;
    this is the encoding of the CRAAM library's machine-replacement file
    (Petrik et al.; there R1 is index 9 and R2 index 8, here the order is
    R1, R2). The constraint cost ``d(s) = 1[s in {R1, R2}]`` counts the
    discounted periods out of service (downtime): it conflicts with the
    objective, which repairs to avoid the worn-out state. The uniform ``p0``
    is our choice.

    References
    ----------
    E. Delage and S. Mannor, "Percentile optimization for Markov decision
    processes with parameter uncertainty", Operations Research 58(1), 2010,
    Section 6 and Fig. 3. W. Wiesemann, D. Kuhn and B. Rustem, "Robust Markov
    decision processes", Mathematics of Operations Research 38(1), 2013.

    Examples
    --------
    >>> from rcmdp_lp import domains
    >>> m = domains.machine_replacement().model
    >>> m.S, m.A
    (10, 2)
    >>> m.transitions[3, 1, [4, 8, 9]].tolist()
    [0.3, 0.6, 0.1]
    >>> round(float(m.costs[3, 1]), 12)    # 0.6 * 2 + 0.1 * 10
    2.2
    """
    ages = _check_int(ages, "ages", 2)
    _check_dense("`ages` is", ages + 2, 2, "machine_replacement (S = ages + 2, A = 2, so ages <= 4094)")
    worn_cost = _check_float(worn_cost, "worn_cost")
    repair_cost = _check_float(repair_cost, "repair_cost")
    hard_repair_cost = _check_float(hard_repair_cost, "hard_repair_cost")
    gamma = check_gamma(gamma)
    budget = _check_budget(budget)

    S = ages + 2
    R1, R2 = ages, ages + 1
    i = np.arange(ages)
    P = np.zeros((S, 2, S))
    nxt = np.minimum(i + 1, ages - 1)
    P[i[:-1], 0, i[:-1]] = 0.2
    P[i[:-1], 0, i[:-1] + 1] = 0.8
    P[ages - 1, 0, ages - 1] = 1.0
    P[R1, 0, R1] = 0.2
    P[R1, 0, 0] = 0.8
    P[R2, 0, R2] = 1.0
    P[i, 1, nxt] = 0.3
    P[i, 1, R1] = 0.6
    P[i, 1, R2] = 0.1
    P[R1, 1, R1] = 1.0
    P[R2, 1, R1] = 0.6
    P[R2, 1, R2] = 0.4
    k = np.zeros(S)
    k[ages - 1] = worn_cost
    k[R1] = repair_cost
    k[R2] = hard_repair_cost
    costs = P @ k
    d = np.zeros(S)
    d[[R1, R2]] = 1.0
    p0 = np.full(S, 1.0 / S)
    params = {
        "ages": ages,
        "S": S,
        "worn_cost": worn_cost,
        "repair_cost": repair_cost,
        "hard_repair_cost": hard_repair_cost,
        "gamma": gamma,
        "actions": ["do_nothing", "repair"],
        "states": [f"age{j}" for j in range(ages)] + ["R1", "R2"],
        "constraint": "d(s) = 1[s in {R1, R2}] (downtime)",
        "initial": "uniform",
    }
    return _finish("machine_replacement", params, budget, transitions=P, costs=costs, constraint_costs=d,
                   gamma=gamma, initial=p0)


# ---------------------------------------------------------------------------
# Garnet
# ---------------------------------------------------------------------------
def garnet(
    S: int,
    A: int,
    branching: int,
    *,
    rng: Any = None,
    gamma: float = 0.95,
    budget: float | None = None,
) -> Domain:
    r"""A Garnet random RCMDP ("generic average reward non-stationary environment test-bench").

    Parameters
    ----------
    S, A : int
        Numbers of states and actions (``S >= 1``, ``A >= 1``, and
        ``S*A*S <=`` :data:`MAX_DENSE_ENTRIES`, 2**25: the model is dense).
    branching : int
        Number of distinct next states of every ``(s, a)``, ``1 <= branching <= S``.
    rng : numpy.random.Generator, int or None
        Random source. An int seed is recorded in ``params["seed"]``; with
        ``None`` a fresh seed is drawn and recorded, so the model can always
        be rebuilt; with a Generator ``params["seed"]`` is None.
    gamma : float, default 0.95
        Discount factor.
    budget : float, optional
        Default: the midpoint rule of :func:`midpoint_budget`.

    Returns
    -------
    Domain
        ``name = "garnet"``, ``p0`` uniform over the states.

    Notes
    -----
    For every ``(s, a)``, ``branching`` distinct next states are drawn
    uniformly without replacement (the first ``branching`` of a random
    permutation, via ``argpartition`` of uniform keys, all pairs at once) and
    their probabilities are a uniform random point of the simplex (normalised
    standard exponentials, i.e. Dirichlet(1, ..., 1), the law of the gaps of a
    uniform random partition of [0, 1]); they are positive with probability
    1, so every row has exactly ``branching`` nonzeros. Costs ``c(s, a)`` and
    constraint costs ``d(s, a)`` are independent Uniform[0, 1). The draws are
    made in this order: keys, probabilities, costs, constraint costs, so a
    seed fixes the model.

    References
    ----------
    T. Archibald, K. McKinnon and L. Thomas, "On the generation of Markov
    decision processes", J. Oper. Res. Soc. 46, 1995. S. Bhatnagar, R. Sutton,
    M. Ghavamzadeh and M. Lee, "Natural actor-critic algorithms",
    Automatica 45(11), 2009.

    Examples
    --------
    >>> from rcmdp_lp import domains
    >>> d = domains.garnet(10, 3, 2, rng=0)
    >>> sorted(set((d.model.transitions > 0).sum(axis=2).ravel().tolist()))
    [2]
    >>> d.model == domains.garnet(10, 3, 2, rng=0).model
    True
    """
    S = _check_int(S, "S", 1)
    A = _check_int(A, "A", 1)
    _check_dense("`S` and `A` are", S, A, "garnet")
    branching = _check_int(branching, "branching", 1, S)
    gamma = check_gamma(gamma)
    budget = _check_budget(budget)
    if rng is None:
        seed: int | None = int(np.random.SeedSequence().entropy)
        gen = np.random.default_rng(seed)
    elif isinstance(rng, (int, np.integer)) and not isinstance(rng, (bool, np.bool_)):
        seed = int(rng)
        gen = as_rng(seed)
    else:
        seed = None
        gen = as_rng(rng)

    keys = gen.random((S, A, S))
    if branching < S:
        nxt = np.argpartition(keys, branching - 1, axis=2)[:, :, :branching]
    else:
        nxt = np.broadcast_to(np.arange(S), (S, A, S))
    w = gen.standard_exponential((S, A, branching))
    w = w / w.sum(axis=2, keepdims=True)
    P = np.zeros((S, A, S))
    np.put_along_axis(P, nxt, w, axis=2)
    costs = gen.random((S, A))
    d = gen.random((S, A))
    p0 = np.full(S, 1.0 / S)
    params = {"S": S, "A": A, "branching": branching, "gamma": gamma, "seed": seed, "initial": "uniform",
              "costs": "Uniform[0, 1)", "constraint_costs": "Uniform[0, 1)"}
    return _finish("garnet", params, budget, transitions=P, costs=costs, constraint_costs=d,
                   gamma=gamma, initial=p0)


# ---------------------------------------------------------------------------
# registry
# ---------------------------------------------------------------------------
#: The builders by name (for command lines such as ``rcmdp study --domain NAME``).
# ---------------------------------------------------------------------------
# gridworld with hazards and slip
# ---------------------------------------------------------------------------
#: Largest side built with dense (S, A, S) transitions by default (S = 1600: 82 MB); larger grids are sparse.
GRIDWORLD_MAX_DENSE_SIDE = 40
#: Largest side of a gridworld (S = 10**6 states, A = 4, nnz <= 3 S A = 1.2e7).
GRIDWORLD_MAX_SIDE = 1000
#: Largest side for which ``budget=None`` applies the midpoint rule (S ~ 10**5; its value iterations take
#: about 20 s there); larger grids need an explicit ``budget``.
GRIDWORLD_MAX_RULE_SIDE = 316
#: Moves of the four actions (row, column): up, right, down, left.
_MOVES = np.array([[-1, 0], [0, 1], [1, 0], [0, -1]])


def _gridworld_targets(side: int, slip: float) -> tuple[np.ndarray, np.ndarray]:
    """Next states and probabilities ``(S*A, 3)`` of the three moves of every row (vectorised, O(S) memory).

    Column 0 is the intended move (``1 - slip``), columns 1 and 2 the moves
    turned right and left (``slip / 2`` each); a move off the grid stays; the
    goal rows (the last state) go to the goal w.p. 1 (columns 1, 2 carry 0).
    Indices are int32 (``S <= 10**6``).
    """
    S, A = side * side, 4
    s = np.arange(S, dtype=np.int32)
    r, c = s // side, s % side
    T = np.empty((S, A, 3), dtype=np.int32)
    W = np.empty((S, A, 3), dtype=np.float64)
    for a in range(A):                      # 4 actions x 3 directions: array operations over all states
        for k, (d, pr) in enumerate(((a, 1.0 - slip), ((a + 1) % 4, slip / 2), ((a + 3) % 4, slip / 2))):
            nr, nc = r + _MOVES[d, 0], c + _MOVES[d, 1]
            inside = (nr >= 0) & (nr < side) & (nc >= 0) & (nc < side)
            T[:, a, k] = np.where(inside, nr * side + nc, s)
            W[:, a, k] = pr
    T[S - 1] = S - 1
    W[S - 1] = (1.0, 0.0, 0.0)
    return T.reshape(S * A, 3), W.reshape(S * A, 3)


def _gridworld_csr(side: int, slip: float) -> Any:
    """The ``(S*A, S)`` transition rows as a canonical ``scipy.sparse.csr_array``.

    Built from :func:`_gridworld_targets` without a Python loop over states:
    three entries per row, duplicates (two moves that both stay) summed, zero
    entries (``slip`` 0 or 1) removed, indices sorted. At most 3 stored
    entries per row.
    """
    import scipy.sparse as sp

    S, A = side * side, 4
    T, W = _gridworld_targets(side, slip)
    indptr = np.arange(0, 3 * S * A + 1, 3, dtype=np.int64 if 3 * S * A > 2**31 - 1 else np.int32)
    P = sp.csr_array((W.ravel(), T.ravel(), indptr), shape=(S * A, S))
    del T, W
    P.sum_duplicates()                      # sorts the indices of every row, then merges equal ones
    P.eliminate_zeros()
    return P


def gridworld_rows(side: int, slip: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The gridworld's transitions as COO triples ``(rows, cols, probs)`` of the ``(S*A, S)`` matrix.

    Row ``s*A + a``: the intended move w.p. ``1 - slip``, each perpendicular
    move w.p. ``slip / 2``; a move off the grid stays; the goal (the last
    state) is absorbing. Duplicates (two moves that both stay) are to be
    summed. At most 3 distinct next states per row (4 entries before
    merging), so ``nnz <= 3 S A``: the form a sparse model stores.
    """
    S, A = side * side, 4
    s = np.arange(S)
    rc = np.stack([s // side, s % side], axis=1)
    rows, cols, probs = [], [], []
    for a in range(A):
        for d, pr in ((a, 1.0 - slip), ((a + 1) % 4, slip / 2), ((a + 3) % 4, slip / 2)):
            if pr == 0.0:
                continue
            nxt = rc + _MOVES[d]
            inside = (nxt >= 0).all(axis=1) & (nxt < side).all(axis=1)
            t = np.where(inside, nxt[:, 0] * side + nxt[:, 1], s)
            rows.append(s * A + a)
            cols.append(t)
            probs.append(np.full(S, pr))
    rows, cols, probs = np.concatenate(rows), np.concatenate(cols), np.concatenate(probs)
    goal = S - 1
    keep = rows // A != goal
    g_rows = goal * A + np.arange(A)
    rows = np.concatenate([rows[keep], g_rows])
    cols = np.concatenate([cols[keep], np.full(A, goal)])
    probs = np.concatenate([probs[keep], np.ones(A)])
    return rows, cols, probs


@_njit(cache=True)
def _gs_sweeps(indptr, indices, data, c, v, gamma, tol, max_sweeps):  # pragma: no cover - compiled
    """In-place Gauss-Seidel sweeps ``v[s] <- min_a c[s, a] + gamma P[s*A + a] . v``, states in
    decreasing order (the goal is the last state), until a sweep changes ``v`` by at most
    ``tol * max(1, |v|_inf)``. Returns the number of sweeps, or -1 without convergence."""
    S, A = c.shape
    for sweep in range(max_sweeps):
        step = 0.0
        vmax = 1.0
        for s in range(S - 1, -1, -1):
            best = np.inf
            for a in range(A):
                q = c[s, a]
                if q == np.inf:
                    continue
                r = s * A + a
                acc = 0.0
                for k in range(indptr[r], indptr[r + 1]):
                    acc += data[k] * v[indices[k]]
                q += gamma * acc
                if q < best:
                    best = q
            diff = abs(best - v[s])
            if diff > step:
                step = diff
            v[s] = best
            if abs(best) > vmax:
                vmax = abs(best)
        if step <= tol * vmax:
            return sweep + 1
    return -1


def _value_iteration_csr(P: Any, c: np.ndarray, gamma: float) -> np.ndarray:
    """Optimal values ``v`` (S,) of ``min`` on CSR rows, by Gauss-Seidel value iteration to the float floor.

    Entries ``c[s, a] = inf`` exclude an action (a policy's value: every
    other action excluded). Stops when a sweep changes ``v`` by at most
    ``8 eps max(1, |v|_inf)``; Gauss-Seidel sweeps are ``gamma``-contractions
    in the sup norm, so ``|v - v*|_inf <= gamma / (1 - gamma)`` times that.
    """
    v = np.zeros(c.shape[0])
    n = _gs_sweeps(P.indptr, P.indices, P.data, np.ascontiguousarray(c, dtype=np.float64), v, float(gamma),
                   8 * np.finfo(np.float64).eps, 100_000)
    if n < 0:
        raise ConvergenceError("value iteration did not reach the float floor (budget rule of rcmdp_lp.domains)")
    return v


def _midpoint_csr(P: Any, c: np.ndarray, d: np.ndarray, gamma: float, p0: np.ndarray) -> tuple[float, float, float]:
    """The midpoint budget rule on CSR rows (large gridworlds): value iteration instead of policy iteration.

    ``u_min = p0 . v_d`` with ``v_d`` the optimal constraint values (value
    iteration to the float floor); the cost-optimal policy takes, in every
    state, the first action whose converged Q-value is within
    ``1e-9 (1 + |Q|)`` of the minimum; ``u_c`` is its constraint value.
    """
    S, A = c.shape
    vd = _value_iteration_csr(P, d, gamma)
    vc = _value_iteration_csr(P, c, gamma)
    Qc = c + gamma * (P @ vc).reshape(S, A)
    best = Qc.min(axis=1, keepdims=True)
    act_c = np.argmax(Qc <= best + 1e-9 * (1.0 + np.abs(best)), axis=1)
    d_pi = np.where(np.arange(A)[None, :] == act_c[:, None], d, np.inf)
    u_min = float(p0 @ vd)
    u_c = max(float(p0 @ _value_iteration_csr(P, d_pi, gamma)), u_min)
    return 0.5 * (u_min + u_c), u_min, u_c


def gridworld(
    side: int = 10,
    *,
    slip: float = 0.2,
    hazard_density: float = 0.1,
    rng: Any = 0,
    gamma: float = 0.95,
    budget: float | None = None,
    sparse: bool | None = None,
) -> Domain:
    r"""A ``side x side`` gridworld with hazards and slip (the large benchmark domain, up to 10**6 states).

    The agent starts in the top-left corner (state 0) and pays 1 per step
    until it reaches the goal, the bottom-right corner (state ``S - 1``,
    absorbing, cost 0). Actions 0-3 move up, right, down, left; with
    probability ``slip`` the move goes sideways instead (``slip / 2`` each
    way); a move off the grid stays. Hazard cells (drawn at random, never
    the start or the goal) carry the constraint: a state cost
    ``d(s) = 1[s is a hazard]``, paid in the hazard cell, so every step
    that enters a hazard cell (from outside, or by staying on it) is
    charged once, one step after the move. The constraint value is the
    discounted number of steps on hazards (``gamma`` times the discounted
    number of moves onto hazard cells, since the start is safe); as a state
    cost it moves with the adversary's transitions. The short way crosses
    hazards, the safe way is longer.

    Parameters
    ----------
    side : int, default 10
        Grid side, ``2 <= side <=`` :data:`GRIDWORLD_MAX_SIDE` (1000);
        ``S = side**2``, ``A = 4``.
    slip : float, default 0.2
        Probability of a sideways move, in ``[0, 1]``.
    hazard_density : float, default 0.1
        Probability that a cell is a hazard, in ``[0, 1)``.
    rng : numpy.random.Generator, int or None, default 0
        Random source of the hazard layout (recorded in ``params["seed"]``
        for an int; a fresh recorded seed for None).
    gamma : float, default 0.95
    budget : float, optional
        Default: the midpoint rule of :func:`midpoint_budget` (dense models:
        exact policy iteration; sparse models: value iteration to the float
        floor, see Notes). Required for ``side >``
        :data:`GRIDWORLD_MAX_RULE_SIDE` (316, ``S ~ 10**5``), where the rule's
        value iterations would take minutes.
    sparse : bool or None, default None
        The representation of the transitions: None chooses dense for
        ``side <=`` :data:`GRIDWORLD_MAX_DENSE_SIDE` (40, ``S = 1600``) and
        sparse (a ``(S*A, S)`` CSR matrix, docs/sparse.md) above; True or
        False forces it (dense refused above ``side = 40``).

    Returns
    -------
    Domain
        ``name = "gridworld"``; ``params["hazards"]`` lists the hazard
        states (``params["n_hazards"]`` their number, and for sparse models
        ``params["sparse"] = True``).

    Notes
    -----
    Every row has at most 3 distinct next states. The rows are built as a
    CSR matrix by array operations over all states at once (no Python loop
    over states, memory O(S)): 12 bytes per stored entry, about 150 MB at
    ``side = 1000`` (``nnz = 1.2e7``); the dense model is that matrix
    densified, identical to summing the COO triples of
    :func:`gridworld_rows`. The same parameters (and seed) give the same
    model and digest in either representation's own digest (the two
    representations of one model have different digests).

    For sparse models the default budget is the midpoint rule computed by
    value iteration (``u_min``: optimal constraint values; the cost-optimal
    policy: first action within ``1e-9 (1 + |Q|)`` of the minimal converged
    Q-value; ``u_c`` its constraint value by a GMRES solve polished by
    fixed-point sweeps); ``params["budget_rule"]`` is then
    ``"midpoint-vi"``. At exact ties this may pick another cost-optimal
    policy than the dense rule (policy iteration from action 0).

    Examples
    --------
    >>> from rcmdp_lp import domains
    >>> d = domains.gridworld(4, slip=0.2, hazard_density=0.25, rng=1)
    >>> d.model.S, d.model.A, d.model.transitions[0, 1, [0, 1, 4]].round(12).tolist()
    (16, 4, [0.1, 0.8, 0.1])
    >>> bool(d.model.transitions[15, :, 15].min() == 1.0), 0 in d.params["hazards"]
    (True, False)
    """
    side = _check_int(side, "side", 2, GRIDWORLD_MAX_SIDE)
    slip = _check_prob(slip, "slip")
    hazard_density = _check_prob(hazard_density, "hazard_density", open_high=True)
    gamma = check_gamma(gamma)
    budget = _check_budget(budget)
    if sparse is None:
        use_sparse = side > GRIDWORLD_MAX_DENSE_SIDE
    elif isinstance(sparse, (bool, np.bool_)):
        use_sparse = bool(sparse)
    else:
        raise ValueError(f"`sparse` must be None, True or False, got {sparse!r}")
    if budget is None and side > GRIDWORLD_MAX_RULE_SIDE:
        raise ValueError(f"`budget` must be given for side > {GRIDWORLD_MAX_RULE_SIDE} (S > "
                         f"{GRIDWORLD_MAX_RULE_SIDE**2}): the midpoint rule is applied up to that size (its value "
                         f"iterations grow with the grid); got side = {side} and budget = None")
    if not use_sparse and side > GRIDWORLD_MAX_DENSE_SIDE:
        raise ValueError(f"`side` must be <= {GRIDWORLD_MAX_DENSE_SIDE} for dense transitions (sparse=False), "
                         f"got {side} (S = {side * side}); use sparse=None or True")
    seed = None
    if rng is None:
        seed = int(np.random.default_rng().integers(2**63 - 1))
        gen = np.random.default_rng(seed)
    elif isinstance(rng, (int, np.integer)) and not isinstance(rng, (bool, np.bool_)):
        seed = int(rng)
        gen = as_rng(seed)
    else:
        gen = as_rng(rng)
    S, A = side * side, 4
    hazard = gen.random(S) < hazard_density
    hazard[0] = hazard[S - 1] = False
    P = _gridworld_csr(side, slip)
    costs = np.ones((S, A))
    costs[S - 1] = 0.0
    d = hazard.astype(np.float64)
    p0 = np.zeros(S)
    p0[0] = 1.0
    hazards = np.flatnonzero(hazard)
    params = {
        "side": side,
        "S": S,
        "slip": slip,
        "hazard_density": hazard_density,
        "seed": seed,
        "gamma": gamma,
        "hazards": hazards.tolist(),
        "actions": ["up", "right", "down", "left"],
        "constraint": "d(s) = 1 on hazard cells (discounted steps on hazards)",
        "initial": "e_0 (top-left corner); goal: state S - 1 (bottom-right, absorbing)",
    }
    if not use_sparse:
        return _finish("gridworld", params, budget, transitions=P.toarray().reshape(S, A, S), costs=costs,
                       constraint_costs=d, gamma=gamma, initial=p0)
    params.update(sparse=True, n_hazards=int(hazards.size))
    if budget is None:
        b, u_min, u_c = _midpoint_csr(P, costs, np.repeat(d[:, None], A, axis=1), gamma, p0)
        params.update(budget=b, budget_rule="midpoint-vi", u_min=u_min, u_cost_optimal=u_c)
    else:
        b = float(budget)
        params.update(budget=b, budget_rule="given")
    model = RCMDP(transitions=P, costs=costs, constraint_costs=d, budget=b, gamma=gamma, initial=p0,
                  ambiguity=L1Ball(0.0))
    return Domain(name="gridworld", model=model, params=params)


BUILDERS: dict[str, Callable[..., Domain]] = {
    "inventory": inventory,
    "river_swim": river_swim,
    "machine_replacement": machine_replacement,
    "garnet": garnet,
    "gridworld": gridworld,
}


def make(name: str, *args: Any, **kwargs: Any) -> Domain:
    """Build a domain by name: ``make("inventory", 10) == inventory(10)``.

    Parameters
    ----------
    name : str
        One of :data:`BUILDERS` (``"river-swim"`` spellings with hyphens are
        accepted).
    *args, **kwargs
        Passed to the builder.

    Examples
    --------
    >>> from rcmdp_lp import domains
    >>> domains.make("river-swim").name
    'river_swim'
    """
    opts = ", ".join(repr(k) for k in BUILDERS)
    if not isinstance(name, str):
        raise ValueError(f"`name` must be one of {opts} (a str), got {type(name).__name__} {name!r:.60}")
    key = name.replace("-", "_")
    if key not in BUILDERS:
        raise ValueError(f"`name` must be one of {opts}, got {name!r:.60}")
    builder = BUILDERS[key]
    try:  # the arguments are matched before the call: a wrong keyword is a ValueError naming it
        inspect.signature(builder).bind(*args, **kwargs)
    except TypeError as exc:
        raise ValueError(f"bad arguments for domains.make({key!r}, ...): {exc}; the builder's parameters are "
                         f"{key}{inspect.signature(builder)}") from None
    return builder(*args, **kwargs)
