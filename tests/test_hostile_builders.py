"""Hostile inputs to the model builders: from_gymnasium / gym_table, estimate / hoeffding_radius, domains.

Each test is a regression of a defect found by an attack review: every bad input is a ValueError that
names the argument or element, and sizes that would allocate huge arrays are refused before allocating.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

import rcmdp_lp as r
from rcmdp_lp import _data, domains, estimate, from_gymnasium, hoeffding_radius
from rcmdp_lp._gym import gym_table


class _Env:
    def __init__(self, P, initial=None):
        self.P = P
        if initial is not None:
            self.initial_state_distrib = initial


def _one(out):
    """A two-state table whose P[0][0][0] is ``out`` (state 1 absorbing)."""
    return _Env({0: {0: [out]}, 1: {0: [(1.0, 1, 0.0, False)]}}, initial=[1.0, 0.0])


def _ok():
    return _one((1.0, 1, 0.0, False))


# ---------------------------------------------------------------------------
# 1. from_gymnasium: next states, probabilities, rewards, terminated
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("nxt", [1.9, 0.7, "1", True, float("inf"), float("nan"), None, 1.0])
def test_gym_next_state_must_be_an_integer(nxt):
    with pytest.raises(ValueError, match=r"`env\.unwrapped\.P\[0\]\[0\]\[0\]` = .*the next state is"):
        from_gymnasium(_one((1.0, nxt, 0.0, False)))


@pytest.mark.parametrize("prob", ["1.0", True, 1 + 0j, 10**400, float("inf"), -1.0, None])
def test_gym_probability_must_be_a_finite_real(prob):
    with pytest.raises(ValueError, match=r"`env\.unwrapped\.P\[0\]\[0\]\[0\]` = .*the probability is"):
        gym_table(_one((prob, 1, 0.0, False)))


@pytest.mark.parametrize("rew", ["0", False, 1j, 10**400, float("nan")])
def test_gym_reward_must_be_a_finite_real(rew):
    with pytest.raises(ValueError, match=r"`env\.unwrapped\.P\[0\]\[0\]\[0\]` = .*the reward is"):
        gym_table(_one((1.0, 1, rew, False)))


def test_gym_terminated_must_be_a_bool():
    with pytest.raises(ValueError, match=r"P\[0\]\[0\]\[0\]` = .*terminated is array"):
        gym_table(_one((1.0, 1, 0.0, np.array([True, False]))))
    with pytest.raises(ValueError, match=r"terminated is 'yes'"):
        gym_table(_one((1.0, 1, 0.0, "yes")))


def test_gym_numpy_scalars_are_accepted():
    t = gym_table(_one((np.float32(1.0), np.int64(1), np.float64(2.0), np.bool_(True))))
    assert t.transitions[0, 0].tolist() == [0.0, 1.0] and t.rewards[0, 0, 1] == 2.0 and t.terminal[1]


# ---------------------------------------------------------------------------
# 2. from_gymnasium: table layout, sizes, costs, radius
# ---------------------------------------------------------------------------
def test_gym_dense_size_is_refused_before_allocating():
    P = {s: {0: [(1.0, (s + 1) % 100_000, 0.0, False)]} for s in range(100_000)}
    t = time.perf_counter()
    with pytest.raises(ValueError, match=r"`env\.unwrapped\.P` has 100,000 states .*more than the limit of "
                                         r"33,554,432 \(rcmdp_lp\._data\.MAX_DENSE_ENTRIES"):
        from_gymnasium(_Env(P))
    assert time.perf_counter() - t < 1.0


def test_gym_mixed_key_types():
    out = [(1.0, 0, 0.0, False)]
    with pytest.raises(ValueError, match=r"`env\.unwrapped\.P` must have the states 0\.\.1 as keys .*got the key 'a'"):
        gym_table(_Env({0: {0: out}, "a": {0: out}}))
    with pytest.raises(ValueError, match=r"`env\.unwrapped\.P\[0\]` must have the actions 0\.\.1 .*got the key 'a'"):
        gym_table(_Env({0: {0: out, "a": out}}))
    with pytest.raises(ValueError, match=r"`env\.unwrapped\.P\[1\]` must have the actions 0\.\.0 .*key 1\.5"):
        gym_table(_Env({0: {0: out}, 1: {1.5: out}}))
    with pytest.raises(ValueError, match=r"`env\.unwrapped\.P` must have the states 0\.\.1 .*got the key True"):
        gym_table(_Env({0: {0: out}, True: {0: out}}))


@pytest.mark.parametrize("row", [5, None, "abc"])
def test_gym_outcome_list_must_be_a_list(row):
    with pytest.raises(ValueError, match=r"`env\.unwrapped\.P\[0\]\[0\]` must be a list of \(prob, next_state"):
        gym_table(_Env({0: {0: row}}))


def test_gym_constraint_costs_of_a_wrong_kind():
    with pytest.raises(ValueError, match=r"`constraint_costs` must be a numeric array, got an entry \{\}"):
        from_gymnasium(_ok(), constraint_costs={})
    with pytest.raises(ValueError, match=r"`constraint_costs` must be None, a callable, a state cost of shape "
                                         r"\(2,\) or a pair cost of shape \(2, 1\), got shape \(3,\)"):
        from_gymnasium(_ok(), constraint_costs=[0.0, 1.0, 2.0])


@pytest.mark.parametrize("ret", [1j, None, 10**400, "1", float("inf")])
def test_gym_constraint_callable_must_return_a_finite_real(ret):
    with pytest.raises(ValueError, match=r"`constraint_costs` returned .* for \(s, a, s'\) = \(0, 0, 1\), "
                                         r"expected a finite real number"):
        from_gymnasium(_ok(), constraint_costs=lambda s, a, s2, rew, term: ret)


def test_gym_constraint_callable_with_the_wrong_arity():
    with pytest.raises(ValueError, match=r"`constraint_costs` must be callable as f\(s, a, next_state, reward, "
                                         r"terminated\): too many positional arguments"):
        from_gymnasium(_ok(), constraint_costs=lambda s: 0.0)
    with pytest.raises(TypeError, match="unsupported operand"):  # raised inside the callable: as it is
        from_gymnasium(_ok(), constraint_costs=lambda s, a, s2, rew, term: rew + "x")
    m = from_gymnasium(_ok(), constraint_costs=lambda s, a, s2, rew, term: s2 == 1)  # a bool is 0/1
    assert m.constraint_costs[0, 0] == 1.0


def test_gym_radius_shape_and_delta():
    with pytest.raises(ValueError, match=r"`radius` must be a number or an array of shape \(2, 1\) "
                                         r"\(states, actions\), got shape \(3,\)"):
        from_gymnasium(_ok(), radius=[0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match=r"`radius` must be a number or an array of shape \(2, 1\)"):
        from_gymnasium(_ok(), counts=np.ones((2, 1, 2)), radius=[0.1, 0.2, 0.3])
    assert from_gymnasium(_ok(), radius=np.full((2, 1), 0.1)).radius[0, 0] == 0.1
    with pytest.raises(ValueError, match=r"`delta` must be a number in \(0, 1\]"):
        from_gymnasium(_ok(), delta=np.array([0.5, 0.6]))
    with pytest.raises(ValueError, match=r"`support_only` must be a bool"):
        from_gymnasium(_ok(), support_only=np.array([1, 0]))
    with pytest.raises(ValueError, match=r"`gamma` must be a number in \[0, 1\)"):
        from_gymnasium(_ok(), gamma=True)


def test_gym_docstring_example_is_self_contained():
    import doctest

    import rcmdp_lp._gym as mod

    res = doctest.testmod(mod, extraglobs={"from_gymnasium": None, "gym_table": None})  # the names come
    assert res.failed == 0 and res.attempted >= 9                                       # from the imports


# ---------------------------------------------------------------------------
# 3.-4. estimate and hoeffding_radius
# ---------------------------------------------------------------------------
_KW1 = dict(costs=[[1.0], [0.0]], constraint_costs=[0.0, 1.0], budget=3.0, gamma=0.9, initial=[1.0, 0.0])


def test_estimate_refuses_complex_and_text_counts():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # before: a ComplexWarning and the real part used
        with pytest.raises(ValueError, match=r"`data` must be .*`data` must be real, got a complex array"):
            estimate(np.array([[[8 + 5j, 2]], [[5, 5]]]), **_KW1)
        with pytest.raises(ValueError, match=r"`data` must be .*`data` must be real, got a complex array"):
            estimate([[[8, 2]], [[5, 1j]]], **_KW1)
        with pytest.raises(ValueError, match=r"`data` must be .*`data` must be a numeric array, got dtype <U"):
            estimate([[["8", 2]], [[5, 5]]], **_KW1)
        with pytest.raises(ValueError, match=r"`data` must be .*`data` must be real, got a complex array"):
            estimate([(0, 0, 1j)], S=2, A=1, **_KW1)


def _big_kw(S, A):
    return dict(costs=np.zeros((S, A)), constraint_costs=np.zeros((S, A)), budget=0.0, gamma=0.9,
                initial=np.r_[1.0, np.zeros(S - 1)])


def test_estimate_dense_size_refused_or_sparse_before_allocating():
    S, A = 100_000, 2
    kw = _big_kw(S, A)
    t = time.perf_counter()
    with pytest.raises(ValueError, match=r"`data` with sparse=False: a dense \(S, A, S\) array with S = 100,000, "
                                         r"A = 2 would hold 20,000,000,000 float64 entries .*more than the limit "
                                         r"of 33,554,432"):
        estimate([[0, 0, 1]], S=S, A=A, sparse=False, **kw)
    for sparse in (None, True):  # auto takes the sparse form (dense is refused); its uniform rows are too many
        with pytest.raises(ValueError, match=r"`data` has 1 \(s, a, s'\) triples for 200,000 \(s, a\) pairs: "
                                             r"at least 199,999 pairs have no samples"):
            estimate([[0, 0, 1]], S=S, A=A, sparse=sparse, **kw)
    assert time.perf_counter() - t < 1.5


def test_estimate_auto_rule_goes_sparse_when_dense_exceeds_the_limit(monkeypatch):
    monkeypatch.setattr(_data, "MAX_DENSE_ENTRIES", 7)  # 2 x 1 x 2 = 4 entries fit, 3 x 1 x 3 = 9 do not
    counts = np.array([[[1, 1, 0]], [[0, 2, 0]], [[0, 0, 3]]])  # dense rows (not sparse by the density rule)
    kw = dict(costs=np.zeros((3, 1)), constraint_costs=np.zeros(3), budget=1.0, gamma=0.9, initial=[1.0, 0, 0])
    assert estimate(counts, **kw).is_sparse
    triples = [(0, 0, 0), (0, 0, 1), (1, 0, 1), (2, 0, 2)]
    assert estimate(triples, S=3, A=1, **kw).is_sparse
    with pytest.raises(ValueError, match=r"`data` with sparse=False: .*more than the limit of 7"):
        estimate(counts, sparse=False, **kw)
    with pytest.raises(ValueError, match=r"`data` with sparse=False: .*more than the limit of 7"):
        estimate(triples, S=3, A=1, sparse=False, **kw)
    assert not estimate(counts[:2, :, :2], **{**kw, "costs": np.zeros((2, 1)), "constraint_costs": np.zeros(2),
                                              "initial": [1.0, 0.0]}).is_sparse


def test_estimate_huge_S_and_A_and_wrapping_indices():
    kw = _big_kw(2, 1)
    with pytest.raises(ValueError, match=r"`S` must be an integer from 1 to 10,000,000 .*got 1,000,000,000,000"):
        estimate([[0, 0, 1]], S=10**12, A=10**12, sparse=True, **kw)
    with pytest.raises(ValueError, match=r"`data\[0\]` has s = 1e\+20, expected < 2"):
        estimate([[1e20, 0, 0]], S=2, A=1, **kw)
    with pytest.raises(ValueError, match=r"`data\[0\]` has s' = 9.2233720368547758e\+18, expected < 2"):
        estimate([[0, 0, 2.0**63]], S=2, A=1, sparse=True, **kw)


def test_hoeffding_radius_huge_sizes():
    with pytest.raises(ValueError, match=r"`S` must be an integer from 1 to 10,000,000 .*an integer of 301 digits"):
        hoeffding_radius(5, 10**300, 1, 0.9)
    with pytest.raises(ValueError, match=r"`A` must be an integer from 1 to 10,000,000"):
        hoeffding_radius(5, 2, 10**7 + 1, 0.9)
    with pytest.raises(ValueError, match=r"`delta` must be a number in \(0, 1\], got '0.5'"):
        hoeffding_radius(5, 2, 1, "0.5")
    assert np.isfinite(hoeffding_radius(5, 10**7, 1, 0.9))


# ---------------------------------------------------------------------------
# 5. domains: size bounds, sample_counts, make
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("build, match", [
    (lambda: domains.inventory(5000), r"`S` is too large for inventory \(A = S, so S <= 322\): S = 5,000"),
    (lambda: domains.inventory(10**6), r"`S` is too large for inventory"),
    (lambda: domains.inventory(10**400), r"`S` is too large for inventory .*S = an integer of 401 digits"),
    (lambda: domains.inventory(323), r"S\*A\*S = 33,698,267 float64 entries .*limit of 33,554,432"),
    (lambda: domains.river_swim(S=10**7), r"`S` is too large for river_swim \(A = 2, so S <= 4096\)"),
    (lambda: domains.river_swim(S=4097, budget=0.0), r"`S` is too large for river_swim"),
    (lambda: domains.machine_replacement(ages=10**6), r"`ages` is too large for machine_replacement"),
    (lambda: domains.machine_replacement(ages=4095, budget=0.0), r"`ages` is too large .*ages <= 4094"),
    (lambda: domains.garnet(S=10**5, A=10, branching=2, rng=0), r"`S` and `A` are too large for garnet"),
    (lambda: domains.garnet(S=1, A=10**9, branching=1, rng=0), r"`S` and `A` are too large for garnet: S = 1, "
                                                                r"A = 1,000,000,000 .*7\.5 GiB"),
])
def test_domain_sizes_are_refused_before_allocating(build, match):
    t = time.perf_counter()
    with pytest.raises(ValueError, match=match):
        build()
    assert time.perf_counter() - t < 0.5


def test_domain_sizes_at_the_limit_still_build():
    assert domains.river_swim(S=4096, budget=0.0).model.S == 4096
    assert domains.garnet(S=40, A=3, branching=2, rng=0).model.S == 40  # the study's sizes are far inside
    assert domains.MAX_DENSE_ENTRIES == r._data.MAX_DENSE_ENTRIES == 2**25


def test_domain_sample_counts_bounds_n():
    d = domains.river_swim()
    with pytest.raises(ValueError, match=r"`n` must be an integer in \[1, 9007199254740992\], got an integer "
                                         r"of 31 digits"):
        d.sample_counts(10**30)
    with pytest.raises(ValueError, match=r"`n` must be an integer in \[1, 9007199254740992\]"):
        d.sample(2**53 + 1)
    c = d.sample_counts(2**53, rng=0)
    assert int(c.sum(axis=2).min()) == 2**53


def test_domain_make_bad_name_and_arguments():
    with pytest.raises(ValueError, match=r"bad arguments for domains\.make\('inventory', \.\.\.\): got an "
                                         r"unexpected keyword argument 'foo'"):
        domains.make("inventory", foo=1)
    with pytest.raises(ValueError, match=r"bad arguments for domains\.make\('garnet'.*missing"):
        domains.make("garnet", 4)
    with pytest.raises(ValueError, match=r"`name` must be one of 'inventory', .* \(a str\), got list"):
        domains.make(["inventory"])
    with pytest.raises(ValueError, match=r"`name` must be one of .*got 'nope'"):
        domains.make("nope")
    assert domains.make("river-swim", 5).model.S == 5
