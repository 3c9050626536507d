"""The paper's Algorithm 1 as printed (``algorithm="paper"``): its update against a hand computation.

The hand computation (2 states, 2 actions, a 2-step trajectory) follows the
printed backward loop with the four fixes of docs/policy_gradient.md and
nothing else: descent, ``lam >= 0``, gamma^t weights (the argmax adversary is
checked through the sampling kernel).
"""

from __future__ import annotations

import numpy as np
import pytest

from rcmdp_lp import RCMDP, L1Ball, robust_evaluate, worst_case
from rcmdp_pg import PGConfig, train
from rcmdp_pg._paper import _rollout_one, paper_steps, paper_update
from rcmdp_pg._policy import _softmax

C = np.array([[1.0, 2.0], [3.0, 4.0]])
D = np.array([[0.0, 1.0], [1.0, 0.0]])


def test_paper_update_matches_hand_computation():
    # path s0=0 a0=1, s1=1 a1=0; gamma 0.5, d0 0.5, lam 0.2, zeta2 0.1, zeta1 1.
    # t=1: g=3, h=1, theta uses lam 0.2, then lam = 0.2 + (1 - 0.5) = 0.7
    # t=0: g=2+1.5=3.5, h=1+0.5=1.5, theta uses lam 0.7, then lam = 0.7 + (1.5 - 0.5) = 1.7
    # theta[0] -= 0.1 * 1 * (3.5 + 0.7*1.5) * (e_1 - 1/2) ; theta[1] -= 0.1 * 0.5 * (3 + 0.2*1) * (e_0 - 1/2)
    path = (np.array([0, 1]), np.array([1, 0]))
    th, lam, g0, h0 = paper_update(np.zeros((2, 2)), 0.2, path, path, C, D, 0.5, 0.5, 0.1, 1.0)
    np.testing.assert_allclose(th, [[0.2275, -0.2275], [-0.08, 0.08]], rtol=0, atol=1e-15)
    assert lam == pytest.approx(1.7, abs=1e-15) and g0 == 3.5 and h0 == 1.5


def test_paper_update_projects_lambda_and_separates_paths():
    # a large budget drives every lam step negative: lam stays at 0 (fix 2), so only the cost term moves theta
    cost_path = (np.array([0, 1]), np.array([1, 0]))
    con_path = (np.array([1, 1]), np.array([1, 1]))
    th, lam, g0, h0 = paper_update(np.zeros((2, 2)), 0.0, cost_path, con_path, C, D, 0.5, 100.0, 0.1, 1.0)
    assert lam == 0.0
    np.testing.assert_allclose(th, [[0.175, -0.175], [-0.075, 0.075]], atol=1e-15)  # 0.1*3.5/2, 0.1*0.5*3/2
    assert (g0, h0) == (3.5, 0.0)  # h from the constraint path (d[1,1] = 0), g from the cost path


def _model(radius=0.3):
    P = np.array([[[0.7, 0.3], [0.2, 0.8]], [[0.6, 0.4], [0.1, 0.9]]])
    return RCMDP(transitions=P, costs=C, constraint_costs=D, budget=3.0, gamma=0.5, initial=[1.0, 0.0],
                 ambiguity=L1Ball(radius))


def test_train_paper_one_iteration_is_the_update_on_the_worst_case_trajectory():
    m = _model()
    cfg = PGConfig.paper_algorithm1(horizon=6, a=0.3, b=0.2, lam0=0.5)
    r = train(m, variant="robust-constrained", gradient="monte-carlo", config=cfg, iterations=1, rng=7)
    # independent route: robust value iteration for the cost value, then the argmax rows by the LP route
    pi = np.full((2, 2), 0.5)
    v = robust_evaluate(m, pi, method="vi").values
    K, _ = worst_case(m.transitions, v, m.ambiguity, method="lp")
    K = np.asarray(K)
    assert np.all(K @ v >= m.transitions @ v - 1e-12)  # argmax, not argmin (fix 3)
    path = _rollout_one(np.cumsum(K, axis=2), np.cumsum(pi, axis=1), np.cumsum(m.initial), 6,
                        np.random.default_rng(7))
    th, lam, _, _ = paper_update(np.zeros((2, 2)), 0.5, path, path, C, D, 0.5, 3.0, 0.3, 0.2)
    np.testing.assert_allclose(r.theta, th, atol=1e-12)
    assert r.lam == pytest.approx(lam, abs=1e-12)
    assert r.algorithm == "paper" and r.config.normalize is False and r.config.batch_size == 1


def test_train_paper_seeded_and_validated():
    m = _model()
    cfg = PGConfig.paper_algorithm1()
    a = train(m, variant="robust-constrained", gradient="monte-carlo", config=cfg, iterations=20, rng=3)
    b = train(m, variant="robust-constrained", gradient="monte-carlo", config=cfg, iterations=20, rng=3)
    assert np.array_equal(a.theta, b.theta) and a.lam == b.lam
    assert (a.config.a, a.config.b) == paper_steps(m)
    assert np.allclose(_softmax(a.theta), a.policy)
    with pytest.raises(ValueError, match="gradient='monte-carlo'"):
        train(m, variant="robust-constrained", config=cfg, iterations=2)
    with pytest.raises(ValueError, match=r"config.b.*None only"):
        PGConfig(b=None)
