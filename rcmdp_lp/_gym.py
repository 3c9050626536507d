"""Models from Gymnasium toy-text environments (docs/gymnasium.md).

:func:`from_gymnasium` reads the transition table ``env.unwrapped.P`` of a
discrete Gymnasium environment (FrozenLake, CliffWalking, Taxi, ...) and
builds an :class:`RCMDP`: the true table, or a nominal estimated from
experience with the paper's Hoeffding L1 ball, with a constraint cost of the
user's choice. Gymnasium itself is not imported here: the function only
reads the table, so it works with any object that has the same ``P``
layout, and gymnasium stays an optional extra (``pip install -e ".[gym]"``).
"""

from __future__ import annotations

import inspect
import warnings
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ._data import (MAX_DENSE_ENTRIES, UnvisitedPairWarning, _check_delta, _counts_from, _dense_error, _ndim,
                    hoeffding_radius, warn_support_only)
from ._model import RCMDP
from ._validation import as_float_array, check_gamma
from .sets import AmbiguitySet, L1Ball
from .sets.base import check_ambiguity

__all__ = ["from_gymnasium", "gym_table", "GymTable", "MAX_TABLE_ENTRIES", "MAX_DENSE_ENTRIES"]

#: Largest table read (states * actions * outcomes): bounds the work before any arithmetic.
MAX_TABLE_ENTRIES = 50_000_000
# MAX_DENSE_ENTRIES (rcmdp_lp._data, 2**25): most entries S*A*S of the dense arrays the table is read into.


@dataclass(frozen=True)
class GymTable:
    """The transition table of a discrete environment, as arrays.

    Attributes
    ----------
    transitions : ndarray, shape (S, A, S)
        ``P[s, a, s']``: the probability of ``s'`` after ``a`` in ``s``, with every
        terminal state made absorbing (``P[t, a, t] = 1``).
    rewards : ndarray, shape (S, A, S)
        Expected reward of the outcome ``s'`` of ``(s, a)`` (0 where ``P`` is 0 and at terminal states).
    terminal : ndarray of bool, shape (S,)
        States reached by a transition that ends the episode (``terminated``);
        their own rows in ``env.P`` are never used by an episode.
    initial : ndarray, shape (S,) or None
        ``env.unwrapped.initial_state_distrib`` if the environment has one.
    outcomes : tuple
        ``outcomes[s][a]``: the raw outcomes ``(prob, next_state, reward, terminated)`` of ``env.P[s][a]``
        with ``prob > 0``, checked, unmerged (what a callable constraint cost is evaluated on).
    """

    transitions: np.ndarray
    rewards: np.ndarray
    terminal: np.ndarray
    initial: np.ndarray | None
    outcomes: tuple = ()

    @property
    def S(self) -> int:
        return int(self.transitions.shape[0])

    @property
    def A(self) -> int:
        return int(self.transitions.shape[1])


def _table_of(env: Any) -> dict:
    inner = getattr(env, "unwrapped", env)
    P = getattr(inner, "P", None)
    if not isinstance(P, dict) or not P:
        got = type(inner).__name__ + (f" (inside {type(env).__name__})" if inner is not env else "")
        raise ValueError(f"`env` must be a discrete Gymnasium environment whose `unwrapped.P` is a non-empty dict "
                         f"{{s: {{a: [(prob, next_state, reward, terminated), ...]}}}}, got {got}")
    if getattr(inner, "fickle_passenger", False) is True:  # Taxi: a change made inside step(), not in P
        raise ValueError("`env` is a Taxi with fickle_passenger=True: the passenger's destination changes inside "
                         "step(), which `env.unwrapped.P` does not hold, so the model would be the plain Taxi; make "
                         "it with fickle_passenger=False")
    return P


def _is_index(v: Any) -> bool:
    """A Python or numpy integer, not a bool (``True`` would silently be state 1)."""
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _real(v: Any, *, bools: bool = False) -> float | None:
    """``v`` as a float if it is a real number (int, float, numpy real, 0-d real array), else None.

    Text (``'1.0'``), complex numbers, None and, unless ``bools``, booleans are not real numbers here;
    an integer beyond the float range (``10**400``) gives None instead of an ``OverflowError``.
    """
    if isinstance(v, np.ndarray) and v.ndim == 0 and v.dtype.kind in "biuf":
        v = v[()]
    if isinstance(v, (bool, np.bool_)):
        return float(v) if bools else None
    if not isinstance(v, (int, float, np.integer, np.floating)):
        return None
    try:
        return float(v)
    except OverflowError:
        return None


def _check_keys(d: dict, n: int, where: str, what: str) -> None:
    """The keys of ``d`` are exactly the integers ``0..n-1`` (no sorting: keys of mixed types cannot be sorted)."""
    bad = next((k for k in d if not _is_index(k) or not 0 <= k < n), None)
    if bad is not None or len(d) != n:
        got = f"the key {bad!r:.40} ({type(bad).__name__})" if bad is not None else f"{len(d)} keys"
        raise ValueError(f"`{where}` must have the {what} 0..{n - 1} as keys (integers), got {got}")


def _outcome(out: Any, where: str, S: int) -> tuple[float, int, float, bool]:
    """One ``(prob, next_state, reward, terminated)`` outcome, checked; ``where`` names it."""
    if not isinstance(out, (tuple, list)) or len(out) != 4:
        raise ValueError(f"`{where}` must be (prob, next_state, reward, terminated), got {out!r:.80}")
    prob, nxt, rew, term = out
    p, r = _real(prob), _real(rew)
    if p is None or not np.isfinite(p) or p < 0:
        field = f"the probability is {prob!r:.40}"
    elif not _is_index(nxt) or not 0 <= nxt < S:
        field = f"the next state is {nxt!r:.40} ({type(nxt).__name__})"
    elif r is None or not np.isfinite(r):
        field = f"the reward is {rew!r:.40}"
    elif not (isinstance(term, (bool, np.bool_)) or (_is_index(term) and term in (0, 1))):
        field = f"terminated is {term!r:.40} ({type(term).__name__})"
    else:
        return p, int(nxt), r, bool(term)
    raise ValueError(f"`{where}` = {out!r:.80}: expected a probability >= 0, a next state in 0..{S - 1}, a finite "
                     f"reward and a bool terminated (real numbers, an integer state; not text, bools or complex); "
                     f"{field}")


def gym_table(env: Any) -> GymTable:
    """Read ``env.unwrapped.P`` into arrays, terminal states made absorbing (docs/gymnasium.md).

    Parameters
    ----------
    env : gymnasium.Env or object with ``unwrapped.P``
        ``P[s][a]`` is a list of ``(prob, next_state, reward, terminated)``
        for states ``0..S-1`` and actions ``0..A-1`` (the toy-text layout).

    Returns
    -------
    GymTable

    Raises
    ------
    ValueError
        Not that layout: states or actions that are not the integer keys
        ``0..S-1`` and ``0..A-1``, an outcome that is not a 4-tuple, a next
        state that is not an integer (Python or numpy, not a bool) in
        ``0..S-1``, a probability or reward that is not a finite real number
        (text, bools and complex numbers are refused), a probability < 0, a
        ``terminated`` that is not a bool, rows not summing to 1 within 1e-9,
        more than :data:`MAX_TABLE_ENTRIES` outcomes, or ``S*A*S`` more than
        :data:`rcmdp_lp._data.MAX_DENSE_ENTRIES` (2**25: the dense arrays
        are refused before they are allocated).

    Examples
    --------
    >>> from rcmdp_lp._gym import gym_table
    >>> class Two:                      # a two-state chain that ends in state 1
    ...     P = {0: {0: [(1.0, 1, 1.0, True)]}, 1: {0: [(1.0, 1, 0.0, True)]}}
    >>> t = gym_table(Two())
    >>> t.transitions[:, 0].tolist(), t.terminal.tolist(), t.rewards[0, 0].tolist()
    ([[0.0, 1.0], [0.0, 1.0]], [False, True], [0.0, 1.0])
    """
    P = _table_of(env)
    S = len(P)
    _check_keys(P, S, "env.unwrapped.P", "states")
    first = P[0]
    if not isinstance(first, dict) or not first:
        raise ValueError(f"`env.unwrapped.P[0]` must be a non-empty dict {{action: outcomes}}, got {first!r:.60}")
    A = len(first)
    err = _dense_error("env.unwrapped.P", S, A, f"`env.unwrapped.P` has {S:,} states and {A:,} actions")
    if err:  # before the loop over the states and before any (S, A, S) array
        raise ValueError(err)
    entries = 0
    for s in range(S):
        row = P[s]
        if not isinstance(row, dict):
            raise ValueError(f"`env.unwrapped.P[{s}]` must be a dict {{action: outcomes}}, got {type(row).__name__}")
        _check_keys(row, A, f"env.unwrapped.P[{s}]", "actions")
        for a in range(A):
            outs = row[a]
            if not isinstance(outs, (list, tuple)):
                raise ValueError(f"`env.unwrapped.P[{s}][{a}]` must be a list of (prob, next_state, reward, "
                                 f"terminated) outcomes, got {outs!r:.60}")
            entries += len(outs)
        if entries > MAX_TABLE_ENTRIES:
            raise ValueError(f"`env.unwrapped.P` has more than {MAX_TABLE_ENTRIES} outcomes; too large to read")
    T = np.zeros((S, A, S))
    R = np.zeros((S, A, S))
    terminal = np.zeros(S, dtype=bool)
    outcomes = []
    for s in range(S):
        row = []
        for a in range(A):
            kept = []
            for k, out in enumerate(P[s][a]):
                prob, nxt, rew, term = _outcome(out, f"env.unwrapped.P[{s}][{a}][{k}]", S)
                T[s, a, nxt] += prob
                R[s, a, nxt] += prob * rew
                if term and prob > 0:
                    terminal[nxt] = True
                if prob > 0:
                    kept.append((prob, nxt, rew, term))
            row.append(tuple(kept))
        outcomes.append(tuple(row))
    sums = T.sum(axis=2)
    bad = ~(np.abs(sums - 1.0) <= 1e-9)  # also a sum that overflowed
    if bad.any():
        s, a = (int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"`env.unwrapped.P[{s}][{a}]` has probabilities summing to {float(sums[s, a])!r}, expected 1")
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        R = np.where(T > 0, R / np.where(T > 0, T, 1.0), 0.0)
    if not np.isfinite(R).all():
        s, a, s2 = (int(i) for i in np.argwhere(~np.isfinite(R))[0])
        raise ValueError(f"`env.unwrapped.P[{s}][{a}]`: the expected reward of next state {s2} is not a finite "
                         f"float64 (rewards near the float range)")
    T /= sums[:, :, None]
    T[terminal] = 0.0
    T[terminal, :, np.flatnonzero(terminal)] = 1.0
    R[terminal] = 0.0
    init = getattr(getattr(env, "unwrapped", env), "initial_state_distrib", None)
    if init is not None:
        init = as_float_array(init, "env.unwrapped.initial_state_distrib", shape=(S,), nonnegative=True)
    return GymTable(transitions=T, rewards=R, terminal=terminal, initial=init, outcomes=tuple(outcomes))


def _stage_costs(x: Any, table: GymTable, nominal: np.ndarray, gamma: float, name: str) -> np.ndarray:
    """``(S, A)`` costs from None, a state cost ``(S,)``, a pair cost ``(S, A)`` or a callable of the outcome."""
    S, A = table.S, table.A
    if x is None:
        return np.zeros((S, A))
    if callable(x):
        return _outcome_costs(x, table, nominal, name)
    arr = as_float_array(x, name)
    if arr.shape == (S,):
        arr = np.repeat(arr[:, None], A, axis=1)
    elif arr.shape == (S, A):
        arr = arr.copy()
    else:
        raise ValueError(f"`{name}` must be None, a callable, a state cost of shape ({S},) or a pair cost of shape "
                         f"({S}, {A}), got shape {arr.shape}")
    # a terminal state is absorbing: its cost is paid once, at the entry, so it carries (1 - gamma) per step
    arr[table.terminal] *= 1.0 - gamma
    return arr


def _outcome_costs(f: Callable, table: GymTable, nominal: np.ndarray, name: str) -> np.ndarray:
    """``d[s, a] = sum_s' nominal[s, a, s'] E[f | s, a, s']`` for a callable cost of the outcome.

    ``E[f | s, a, s']`` is over the table's raw outcomes with next state ``s'``, each with its own reward and
    ``terminated`` (the probabilities as weights; a single outcome's value as it is), so that a test such as
    ``reward == -100`` sees the environment's reward, not an average of merged outcomes. A next state that
    the nominal reaches but the table does not (an estimated row, a uniform unvisited row) is evaluated with
    reward 0 and ``terminated`` whether the state is terminal.
    """
    S, A = table.S, table.A
    try:
        inspect.signature(f).bind(0, 0, 0, 0.0, False)
    except TypeError as exc:
        raise ValueError(f"`{name}` must be callable as f(s, a, next_state, reward, terminated): {exc}") from None
    except ValueError:  # no signature to read (some builtins): the call below decides
        pass

    def call(s: int, a: int, s2: int, rew: float, term: bool) -> float:
        got = f(s, a, s2, rew, term)
        val = _real(got, bools=True)
        if val is None or not np.isfinite(val):
            raise ValueError(f"`{name}` returned {got!r:.60} for (s, a, s') = ({s}, {a}, {s2}), expected a finite "
                             f"real number")
        return val

    out = np.zeros((S, A))
    for s in np.flatnonzero(~table.terminal):
        s = int(s)
        for a in range(A):
            by: dict[int, list[tuple[float, float]]] = {}
            for prob, s2, rew, term in (table.outcomes[s][a] if table.outcomes else ()):
                by.setdefault(s2, []).append((prob, call(s, a, s2, float(rew), bool(term))))
            for s2 in np.flatnonzero(nominal[s, a] > 0):
                s2 = int(s2)
                vals = by.get(s2)
                if vals is None:
                    cond = call(s, a, s2, 0.0, bool(table.terminal[s2]))
                elif len(vals) == 1:
                    cond = vals[0][1]
                else:
                    cond = sum(p * v for p, v in vals) / sum(p for p, _ in vals)
                out[s, a] += nominal[s, a, s2] * cond
    return out


def _radius(radius: Any, S: int, A: int) -> np.ndarray:
    """``radius``: a number or an ``(S, A)`` array, finite and >= 0, as an ``(S, A)`` array."""
    arr = as_float_array(radius, "radius", nonnegative=True)
    if arr.shape not in ((), (S, A)):
        raise ValueError(f"`radius` must be a number or an array of shape ({S}, {A}) (states, actions), got shape "
                         f"{arr.shape}")
    return np.broadcast_to(arr, (S, A)).copy()


def from_gymnasium(
    env: Any,
    *,
    constraint_costs: Any = None,
    budget: float = 0.0,
    gamma: float = 0.95,
    counts: Any = None,
    radius: Any = None,
    delta: float = 0.9,
    support_only: bool = False,
    ambiguity: AmbiguitySet | None = None,
    initial: Any = None,
) -> RCMDP:
    """An :class:`RCMDP` from a Gymnasium toy-text environment's transition table (docs/gymnasium.md).

    The nominal transitions are either the environment's true table
    (``counts=None``) or estimated from experience (``counts``); every
    terminal state (one reached by a transition with ``terminated=True``)
    is absorbing with zero cost, and its row is known exactly (radius 0).
    Only ``env.unwrapped.P`` is read: wrappers (reward transforms, the time
    limit) are not modelled, and a Taxi with ``fickle_passenger=True``,
    whose change is made inside ``step()``, is refused.

    Parameters
    ----------
    env : gymnasium.Env
        A discrete environment with ``env.unwrapped.P`` (FrozenLake,
        CliffWalking, Taxi, ...); see :func:`gym_table` for what the table
        must hold and its size limits (``S*A*S`` at most
        :data:`rcmdp_lp._data.MAX_DENSE_ENTRIES`, 2**25).
    constraint_costs : None, array_like or callable, optional
        ``None``: zero. An ``(S,)`` array: a state cost, paid at every visit
        of a non-terminal state and once at the entry of a terminal state
        (e.g. 1 on FrozenLake's holes: the constraint value is then the
        discounted probability of falling into a hole, ``E[gamma^tau]``).
        An ``(S, A)`` array: a pair cost (at terminal states paid once, like
        state costs). A callable ``f(s, a, next_state, reward, terminated)``:
        a cost of the outcome, evaluated on each raw outcome of the table
        (its own reward and ``terminated``) and averaged over the nominal
        row (it does not move with the adversary's transitions; prefer a
        state cost for hazards that are states; CliffWalking's cliff is not
        one, docs/gymnasium.md); it must take these five arguments and
        return a finite real number (a bool counts as 0/1; None, text and
        complex numbers are refused).
    budget : float, default 0.0
        ``d0``.
    gamma : float, default 0.95
    counts : array_like, optional
        Experience: counts ``n[s, a, s']`` ``(S, A, S)`` or a sequence of
        ``(s, a, s')`` triples, as for :func:`rcmdp_lp.estimate`. The nominal
        is ``n[s, a] / n_sa`` (uniform where ``n_sa = 0``, with an
        :class:`rcmdp_lp.UnvisitedPairWarning`) and the set the
        paper's Hoeffding L1 ball, ``psi_sa = hoeffding_radius(n_sa, S, A, delta)``.
        Counts out of terminal states are ignored (their rows are known).
    radius : float or array_like (S, A), optional
        A number or an ``(S, A)`` array (any other shape is refused), finite
        and >= 0. Without ``counts``: an L1 ball of this radius around the true table
        (default 0: the table itself). With ``counts`` it replaces the
        Hoeffding radius. Terminal rows get radius 0 either way.
    delta : float, default 0.9
        The paper's confidence parameter of the Hoeffding radius, in ``(0, 1]`` (docs/sets.md).
    support_only : bool, default False
        Passed to the L1 ball. With ``counts`` the support is the data's:
        a next state never seen is excluded, which voids the radius's
        coverage unless every next state of the table was seen (a
        :class:`rcmdp_lp.SupportOnlyWarning` says so; docs/sets.md).
    ambiguity : AmbiguitySet, optional
        Any other set, used as given (then ``radius``, ``delta`` and
        ``support_only`` must be left at their defaults); the caller is
        responsible for terminal rows.
    initial : array_like (S,), optional
        Default: ``env.unwrapped.initial_state_distrib``.

    Returns
    -------
    RCMDP
        Costs ``c[s, a] = -sum_s' P[s, a, s'] r(s, a, s')``, minus the expected
        reward under the nominal (0 at terminal states), the chosen
        constraint costs, ``budget``, ``gamma``, the initial distribution and
        the set.

    Examples
    --------
    >>> class Chain:          # 0 -> 1 (safe, reward 1) or 0 -> 2 (a hazard), both end the episode
    ...     P = {0: {0: [(0.9, 1, 1.0, True), (0.1, 2, 0.0, True)]},
    ...          1: {0: [(1.0, 1, 0.0, True)]}, 2: {0: [(1.0, 2, 0.0, True)]}}
    ...     initial_state_distrib = [1.0, 0.0, 0.0]
    >>> from rcmdp_lp import from_gymnasium, evaluate, robust_evaluate
    >>> m = from_gymnasium(Chain(), constraint_costs=[0.0, 0.0, 1.0], budget=0.1, gamma=0.9, radius=0.2)
    >>> round(evaluate(m, [[1.0]] * 3, which="constraint").value, 12)     # gamma * 0.1
    0.09
    >>> round(robust_evaluate(m, [[1.0]] * 3, which="constraint").value, 12)   # gamma * (0.1 + 0.2 / 2)
    0.18
    """
    table = gym_table(env)
    S, A = table.S, table.A
    g = check_gamma(gamma)
    d_conf = _check_delta(delta)
    if not isinstance(support_only, (bool, np.bool_)):
        raise ValueError(f"`support_only` must be a bool, got {support_only!r:.60}")
    known = np.zeros((S, A), dtype=bool)
    known[table.terminal] = True
    if ambiguity is not None:
        check_ambiguity(ambiguity)
        if radius is not None or support_only or d_conf != 0.9:
            raise ValueError("`ambiguity` is used as given: leave `radius`, `delta` and `support_only` at their "
                             "defaults")
    if counts is None:
        nominal = table.transitions
        psi = np.zeros((S, A)) if radius is None else _radius(radius, S, A)
    else:
        n3 = _counts_from(counts, None, None, name="counts") if _ndim(counts) == 3 else \
            _counts_from(counts, S, A, name="counts")
        if n3.shape != (S, A, S):
            raise ValueError(f"`counts` must have shape ({S}, {A}, {S}) for this environment, got {n3.shape}")
        n3 = n3.copy()
        n3[table.terminal] = 0.0
        n = n3.sum(axis=2)
        with np.errstate(invalid="ignore", divide="ignore"):
            nominal = np.where((n == 0)[:, :, None], 1.0 / S, n3 / np.where(n == 0, 1.0, n)[:, :, None])
        nominal[table.terminal] = table.transitions[table.terminal]
        unvisited = (n == 0) & ~table.terminal[:, None]
        if unvisited.any():  # as rcmdp_lp.estimate warns
            s0, a0 = (int(i) for i in np.argwhere(unvisited)[0])
            what = "a uniform nominal and radius 2 (the whole simplex)" if radius is None else "a uniform nominal"
            warnings.warn(f"{int(unvisited.sum())} of {int((~table.terminal).sum()) * A} non-terminal (s, a) pairs "
                          f"have no samples (first: ({s0}, {a0})); they get {what}", UnvisitedPairWarning, stacklevel=2)
        psi = (np.asarray(hoeffding_radius(n, S, A, d_conf), dtype=np.float64) if radius is None else
               _radius(radius, S, A))
        if support_only:  # the support is the data's, not the table's
            warn_support_only("from_gymnasium")
    psi = np.where(known, 0.0, psi)
    amb = ambiguity if ambiguity is not None else L1Ball(psi, support_only=support_only)
    costs = -(nominal * table.rewards).sum(axis=2)
    costs[table.terminal] = 0.0
    d = _stage_costs(constraint_costs, table, nominal, g, "constraint_costs")
    if initial is None:
        if table.initial is None:
            raise ValueError("`initial` is required: the environment has no `initial_state_distrib`")
        initial = table.initial
    return RCMDP(transitions=nominal, costs=costs, constraint_costs=d, budget=budget, gamma=g, initial=initial,
                 ambiguity=amb)
