"""The compiled reached-state search (rcmdp_lp._reach) against a brute-force transitive closure.

``ok()`` of every solution measures its tolerances over the states its policy reaches, so a search that
misses a state could pass a wrong answer, and one that adds states only loosens the tolerance. The search
replaced a scipy graph search over ``P^pi`` (1.7 ms at ``S = 200``, ``A = 5``: half of a
``solve_robust_mdp`` there); it must give the same set, dense and CSR.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, strategies as st
from scipy import sparse

from rcmdp_lp._reach import reached_states

from strategies import policies, prob_rows


def closure(K: np.ndarray, pi: np.ndarray, p0: np.ndarray) -> np.ndarray:
    """Brute force: the boolean adjacency of ``P^pi`` (an edge where some used action has a nonzero), closed
    under ``S`` steps."""
    adj = ((pi[:, :, None] > 0) & (K != 0)).any(axis=1)
    reach = p0 > 0
    for _ in range(K.shape[0]):
        reach = reach | (reach.astype(int) @ adj.astype(int) > 0)
    return reach


@st.composite
def instances(draw):
    S, A = draw(st.integers(1, 9)), draw(st.integers(1, 3))
    K = draw(prob_rows((S, A, S), zeros=True))
    pi = draw(policies(S, A))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    p0 = np.zeros(S)
    p0[rng.integers(0, S, size=draw(st.integers(1, max(S // 2, 1))))] = 1.0
    return K, pi, p0 / p0.sum()


@given(instances())
def test_the_search_is_the_transitive_closure(inst):
    K, pi, p0 = inst
    want = closure(K, pi, p0)
    got_dense = reached_states(K, pi, p0)
    got_csr = reached_states(sparse.csr_array(K.reshape(-1, K.shape[0])), pi, p0)
    assert np.array_equal(got_dense, want) and np.array_equal(got_csr, want), (K, pi, p0, want, got_dense, got_csr)


def test_an_unused_action_and_an_unreachable_state_are_not_reached():
    """Action 1 leads to state 2, but the policy never takes it; state 3 leads to 0 but nothing leads to 3."""
    K = np.zeros((4, 2, 4))
    K[0, 0, 1] = K[1, 0, 0] = K[2, 0, 2] = K[3, 0, 0] = 1.0
    K[:, 1, 2] = 1.0
    pi = np.array([[1.0, 0.0]] * 4)
    p0 = np.array([1.0, 0.0, 0.0, 0.0])
    assert reached_states(K, pi, p0).tolist() == [True, True, False, False]
    pi[1] = [0.5, 0.5]
    assert reached_states(K, pi, p0).tolist() == [True, True, True, False]
