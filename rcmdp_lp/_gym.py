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

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ._data import _counts_from, hoeffding_radius
from ._model import RCMDP
from ._validation import as_float_array
from .sets import AmbiguitySet, L1Ball
from .sets.base import check_ambiguity

__all__ = ["from_gymnasium", "gym_table", "GymTable"]

#: Largest table read (states * actions * outcomes): bounds the work before any arithmetic.
MAX_TABLE_ENTRIES = 50_000_000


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
    """

    transitions: np.ndarray
    rewards: np.ndarray
    terminal: np.ndarray
    initial: np.ndarray | None

    @property
    def S(self) -> int:
        return int(self.transitions.shape[0])

    @property
    def A(self) -> int:
        return int(self.transitions.shape[1])


def _table_of(env: Any) -> dict:
    P = getattr(getattr(env, "unwrapped", env), "P", None)
    if not isinstance(P, dict) or not P:
        raise ValueError(f"`env` must be a discrete Gymnasium environment whose `unwrapped.P` is a non-empty dict "
                         f"{{s: {{a: [(prob, next_state, reward, terminated), ...]}}}}, got {type(env).__name__}")
    return P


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
        Not that layout: missing states or actions, indices out of range,
        negative or non-finite probabilities, rows not summing to 1 within
        1e-9, or more than :data:`MAX_TABLE_ENTRIES` entries.

    Examples
    --------
    >>> class Two:                      # a two-state chain that ends in state 1
    ...     P = {0: {0: [(1.0, 1, 1.0, True)]}, 1: {0: [(1.0, 1, 0.0, True)]}}
    >>> t = gym_table(Two())
    >>> t.transitions[:, 0].tolist(), t.terminal.tolist(), t.rewards[0, 0].tolist()
    ([[0.0, 1.0], [0.0, 1.0]], [False, True], [0.0, 1.0])
    """
    P = _table_of(env)
    S = len(P)
    if sorted(P) != list(range(S)):
        raise ValueError(f"`env.unwrapped.P` must have the states 0..{S - 1} as keys, got {sorted(P)[:5]}...")
    first = P[0]
    if not isinstance(first, dict) or not first:
        raise ValueError("`env.unwrapped.P[0]` must be a non-empty dict {action: outcomes}")
    A = len(first)
    entries = 0
    for s in range(S):
        row = P[s]
        if not isinstance(row, dict) or sorted(row) != list(range(A)):
            raise ValueError(f"`env.unwrapped.P[{s}]` must have the actions 0..{A - 1} as keys")
        for a in range(A):
            entries += len(row[a])
        if entries > MAX_TABLE_ENTRIES:
            raise ValueError(f"`env.unwrapped.P` has more than {MAX_TABLE_ENTRIES} outcomes; too large to read")
    T = np.zeros((S, A, S))
    R = np.zeros((S, A, S))
    terminal = np.zeros(S, dtype=bool)
    for s in range(S):
        for a in range(A):
            for k, out in enumerate(P[s][a]):
                try:
                    prob, nxt, rew, term = out[0], out[1], out[2], out[3]
                    prob, rew, nxt = float(prob), float(rew), int(nxt)
                except (TypeError, ValueError, IndexError):
                    raise ValueError(f"`env.unwrapped.P[{s}][{a}][{k}]` must be (prob, next_state, reward, "
                                     f"terminated), got {out!r}") from None
                if not (np.isfinite(prob) and prob >= 0 and np.isfinite(rew)) or not 0 <= nxt < S:
                    raise ValueError(f"`env.unwrapped.P[{s}][{a}][{k}]` = {out!r}: expected a probability >= 0, "
                                     f"a next state in 0..{S - 1} and a finite reward")
                T[s, a, nxt] += prob
                R[s, a, nxt] += prob * rew
                if bool(term) and prob > 0:
                    terminal[nxt] = True
    sums = T.sum(axis=2)
    bad = np.abs(sums - 1.0) > 1e-9
    if bad.any():
        s, a = (int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"`env.unwrapped.P[{s}][{a}]` has probabilities summing to {float(sums[s, a])!r}, expected 1")
    with np.errstate(invalid="ignore", divide="ignore"):
        R = np.where(T > 0, R / np.where(T > 0, T, 1.0), 0.0)
    T /= sums[:, :, None]
    T[terminal] = 0.0
    T[terminal, :, np.flatnonzero(terminal)] = 1.0
    R[terminal] = 0.0
    init = getattr(getattr(env, "unwrapped", env), "initial_state_distrib", None)
    if init is not None:
        init = as_float_array(init, "env.unwrapped.initial_state_distrib", shape=(S,), nonnegative=True)
    return GymTable(transitions=T, rewards=R, terminal=terminal, initial=init)


def _stage_costs(x: Any, table: GymTable, nominal: np.ndarray, gamma: float, name: str) -> np.ndarray:
    """``(S, A)`` costs from None, a state cost ``(S,)``, a pair cost ``(S, A)`` or a callable of the outcome."""
    S, A = table.S, table.A
    if x is None:
        return np.zeros((S, A))
    if callable(x):
        f: Callable = x
        out = np.zeros((S, A))
        for s in np.flatnonzero(~table.terminal):
            for a in range(A):
                for s2 in np.flatnonzero(nominal[s, a] > 0):
                    val = float(f(int(s), int(a), int(s2), float(table.rewards[s, a, s2]), bool(table.terminal[s2])))
                    if not np.isfinite(val):
                        raise ValueError(f"`{name}` returned {val!r} for (s, a, s') = ({s}, {a}, {s2}), expected a "
                                         f"finite number")
                    out[s, a] += nominal[s, a, s2] * val
        return out
    arr = np.asarray(x, dtype=np.float64) if not isinstance(x, np.ndarray) else x
    if arr.shape == (S,):
        arr = np.repeat(as_float_array(x, name, shape=(S,))[:, None], A, axis=1)
    else:
        arr = as_float_array(x, name, shape=(S, A)).copy()
    # a terminal state is absorbing: its cost is paid once, at the entry, so it carries (1 - gamma) per step
    arr[table.terminal] *= 1.0 - gamma
    return arr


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

    Parameters
    ----------
    env : gymnasium.Env
        A discrete environment with ``env.unwrapped.P`` (FrozenLake,
        CliffWalking, Taxi, ...); see :func:`gym_table`.
    constraint_costs : None, array_like or callable, optional
        ``None``: zero. An ``(S,)`` array: a state cost, paid at every visit
        of a non-terminal state and once at the entry of a terminal state
        (e.g. 1 on FrozenLake's holes: the constraint value is then the
        discounted probability of falling into a hole, ``E[gamma^tau]``).
        An ``(S, A)`` array: a pair cost (at terminal states paid once, like
        state costs). A callable ``f(s, a, next_state, reward, terminated)``:
        a cost of the outcome, averaged over the nominal row (it does not
        move with the adversary's transitions; prefer a state cost for
        hazards).
    budget : float, default 0.0
        ``d0``.
    gamma : float, default 0.95
    counts : array_like, optional
        Experience: counts ``n[s, a, s']`` ``(S, A, S)`` or a sequence of
        ``(s, a, s')`` triples, as for :func:`rcmdp_lp.estimate`. The nominal
        is ``n[s, a] / n_sa`` (uniform where ``n_sa = 0``) and the set the
        paper's Hoeffding L1 ball, ``psi_sa = hoeffding_radius(n_sa, S, A, delta)``.
        Counts out of terminal states are ignored (their rows are known).
    radius : float or array_like (S, A), optional
        Without ``counts``: an L1 ball of this radius around the true table
        (default 0: the table itself). With ``counts`` it replaces the
        Hoeffding radius. Terminal rows get radius 0 either way.
    delta : float, default 0.9
        The paper's confidence parameter of the Hoeffding radius (docs/sets.md).
    support_only : bool, default False
        Passed to the L1 ball.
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
    >>> m = from_gymnasium(Chain(), constraint_costs=[0.0, 0.0, 1.0], budget=0.1, gamma=0.9, radius=0.2)
    >>> from rcmdp_lp import evaluate, robust_evaluate
    >>> round(evaluate(m, [[1.0]] * 3, which="constraint").value, 12)     # gamma * 0.1
    0.09
    >>> round(robust_evaluate(m, [[1.0]] * 3, which="constraint").value, 12)   # gamma * (0.1 + 0.2 / 2)
    0.18
    """
    table = gym_table(env)
    S, A = table.S, table.A
    g = float(as_float_array(gamma, "gamma", shape=()))
    if not 0.0 <= g < 1.0:
        raise ValueError(f"`gamma` must be in [0, 1), got {gamma!r}")
    known = np.zeros((S, A), dtype=bool)
    known[table.terminal] = True
    if ambiguity is not None:
        check_ambiguity(ambiguity)
        if radius is not None or support_only or delta != 0.9:
            raise ValueError("`ambiguity` is used as given: leave `radius`, `delta` and `support_only` at their "
                             "defaults")
    if counts is None:
        nominal = table.transitions
        psi = np.zeros((S, A)) if radius is None else np.broadcast_to(
            as_float_array(radius, "radius", nonnegative=True), (S, A)).copy()
    else:
        n3 = _counts_from(counts, None, None, name="counts") if np.ndim(counts) == 3 else \
            _counts_from(counts, S, A, name="counts")
        if n3.shape != (S, A, S):
            raise ValueError(f"`counts` must have shape ({S}, {A}, {S}) for this environment, got {n3.shape}")
        n3 = n3.copy()
        n3[table.terminal] = 0.0
        n = n3.sum(axis=2)
        with np.errstate(invalid="ignore", divide="ignore"):
            nominal = np.where((n == 0)[:, :, None], 1.0 / S, n3 / np.where(n == 0, 1.0, n)[:, :, None])
        nominal[table.terminal] = table.transitions[table.terminal]
        psi = (np.asarray(hoeffding_radius(n, S, A, delta), dtype=np.float64) if radius is None else
               np.broadcast_to(as_float_array(radius, "radius", nonnegative=True), (S, A)).copy())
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
