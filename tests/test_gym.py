"""from_gymnasium: the table, terminal states, the hazard semantics (Monte Carlo), experience, the README example."""

from __future__ import annotations

import contextlib
import io
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

import rcmdp_lp as r
from rcmdp_lp._gym import gym_table

gym = pytest.importorskip("gymnasium")
README = Path(__file__).resolve().parents[1] / "README.md"


class _Table:
    """A table-only environment (no gymnasium needed): P as given."""

    def __init__(self, P, initial=None):
        self.P = P
        if initial is not None:
            self.initial_state_distrib = initial


def _chain():
    # 0 -> 1 (reward 1, ends) w.p. 0.9, 0 -> 2 (a hazard, ends) w.p. 0.1; 0 -> 0 under action 1 (reward 0)
    return _Table({0: {0: [(0.9, 1, 1.0, True), (0.1, 2, 0.0, True)], 1: [(1.0, 0, 0.0, False)]},
                   1: {0: [(1.0, 1, 0.0, True)], 1: [(1.0, 1, 0.0, True)]},
                   2: {0: [(1.0, 0, 5.0, False)], 1: [(1.0, 2, 0.0, True)]}}, initial=[1.0, 0.0, 0.0])


def test_table_terminal_states_absorb_and_rewards_are_per_outcome():
    t = gym_table(_chain())
    assert t.terminal.tolist() == [False, True, True]
    # state 2's own row in P (to state 0, reward 5) is never used by an episode: it is made absorbing
    assert t.transitions[2].tolist() == [[0.0, 0.0, 1.0]] * 2 and t.rewards[2].max() == 0.0
    assert t.transitions[0, 0].tolist() == [0.0, 0.9, 0.1] and t.rewards[0, 0].tolist() == [0.0, 1.0, 0.0]
    m = r.from_gymnasium(_chain(), constraint_costs=[0.0, 0.0, 1.0], gamma=0.9, budget=0.1)
    assert m.costs[0].tolist() == [-0.9, 0.0] and np.all(m.costs[1:] == 0.0)
    # the hazard is paid once on entering: E[gamma^tau] = 0.9 * 0.1 for "take action 0 at once"
    assert abs(r.evaluate(m, [[1.0, 0.0]] * 3, which="constraint").value - 0.09) < 1e-15
    assert np.all(m.radius == 0.0)


def test_table_errors_name_the_entry():
    with pytest.raises(ValueError, match=r"`env` must be a discrete Gymnasium environment"):
        r.from_gymnasium(object())
    with pytest.raises(ValueError, match=r"P\[0\]\[0\]` has probabilities summing to 0.9"):
        gym_table(_Table({0: {0: [(0.9, 0, 0.0, False)]}}))
    with pytest.raises(ValueError, match=r"P\[0\]\[0\]\[0\]` = .*expected a probability >= 0, a next state in 0..0"):
        gym_table(_Table({0: {0: [(1.0, 3, 0.0, False)]}}))
    with pytest.raises(ValueError, match=r"must be \(prob, next_state, reward, terminated\)"):
        gym_table(_Table({0: {0: [(1.0,)]}}))
    with pytest.raises(ValueError, match=r"`initial` is required"):
        r.from_gymnasium(_Table({0: {0: [(1.0, 0, 0.0, False)]}}))
    with pytest.raises(ValueError, match=r"`ambiguity` is used as given"):
        r.from_gymnasium(_chain(), ambiguity=r.L1Ball(0.1), radius=0.2)
    with pytest.raises(ValueError, match=r"`counts` must have shape \(3, 2, 3\)"):
        r.from_gymnasium(_chain(), counts=np.zeros((2, 2, 2)))
    with pytest.raises(ValueError, match=r"`constraint_costs` returned nan"):
        r.from_gymnasium(_chain(), constraint_costs=lambda s, a, s2, rew, term: float("nan"))


def _frozen(size="4x4"):
    return gym.make("FrozenLake-v1", map_name=size, is_slippery=True)


def test_frozenlake_values_match_monte_carlo_of_the_environment():
    """Independent route: run the environment itself and compare E[sum gamma^t r] and E[gamma^tau_hole]."""
    env, g = _frozen(), 0.9
    S, A = env.observation_space.n, env.action_space.n
    holes = (env.unwrapped.desc.ravel() == b"H").astype(float)
    m = r.from_gymnasium(env, constraint_costs=holes, gamma=g)
    pi = np.full((S, A), 1.0 / A)
    ret_model = -r.evaluate(m, pi).value
    haz_model = r.evaluate(m, pi, which="constraint").value
    rng = np.random.default_rng(1)
    rets, hazs = [], []
    env.reset(seed=2)
    for _ in range(3000):
        s, _ = env.reset()
        ret, haz, t, done = 0.0, 0.0, 0, False
        while not done:
            s, rew, term, trunc, _ = env.step(int(rng.integers(A)))
            t += 1
            ret += g ** (t - 1) * rew
            if term and holes[s]:
                haz = g**t
            done = term or trunc
        rets.append(ret)
        hazs.append(haz)
    for model_val, sample in ((ret_model, rets), (haz_model, hazs)):
        se = np.std(sample) / np.sqrt(len(sample))
        # 100 steps truncate the episode; gamma^100 < 3e-5 bounds what the model counts beyond it
        assert abs(np.mean(sample) - model_val) < 4 * se + 3e-5, (np.mean(sample), model_val, se)


def _make_latest(name: str, versions: tuple[str, ...]):
    """The newest registered version of a toy-text environment (Gymnasium 1.x: Taxi-v4, CliffWalking-v1).

    ``versions`` are the ones known to work; a newer registered ``name-vN`` is taken first. An environment
    with none registered fails the test rather than skipping it.
    """
    found = sorted((int(k.rsplit("-v", 1)[1]), k) for k in gym.registry
                   if k.rsplit("-v", 1)[0] == name and k.rsplit("-v", 1)[-1].isdigit())
    assert found, f"no {name} registered in this Gymnasium (known: {versions})"
    return gym.make(found[-1][1])


def _monte_carlo(env, g, hazard, episodes, steps, seed):
    rng = np.random.default_rng(seed)
    A = env.action_space.n
    rets, hazs = [], []
    env.reset(seed=seed)
    for _ in range(episodes):
        s, _ = env.reset()
        ret, haz = 0.0, 0.0
        for t in range(steps):
            s2, rew, term, trunc, _ = env.step(int(rng.integers(A)))
            ret += g**t * rew
            haz += g**t * hazard(rew)
            if term or trunc:
                break
        rets.append(ret)
        hazs.append(haz)
    return np.array(rets), np.array(hazs)


@pytest.mark.parametrize("name, versions, hazard_reward", [("CliffWalking", ("v1", "v0"), -100.0),
                                                           ("Taxi", ("v4", "v3"), -10.0)])
def test_cliffwalking_and_taxi_values_match_monte_carlo_of_the_environment(name, versions, hazard_reward):
    """The other two toy-text tables: the model's value of the uniform policy against the environment's own runs.

    The hazard is an outcome cost (stepping off the cliff; an illegal pick-up or drop-off of Taxi, both
    reward -100 / -10), so the callable route of ``constraint_costs`` is exercised on real tables.
    """
    env, g = _make_latest(name, versions), 0.9
    S, A = env.observation_space.n, env.action_space.n
    m = r.from_gymnasium(env, constraint_costs=lambda s, a, s2, rew, term: float(rew == hazard_reward), gamma=g)
    assert (m.S, m.A) == (S, A)
    pi = np.full((S, A), 1.0 / A)
    ret_model = -r.evaluate(m, pi).value
    haz_model = r.evaluate(m, pi, which="constraint").value
    assert haz_model > 0.01                    # the hazard is reachable: the comparison can fail
    steps = 100
    rets, hazs = _monte_carlo(env, g, lambda rew: float(rew == hazard_reward), 1000, steps, seed=3)
    # each run stops after `steps`; what the model counts beyond is at most max|reward| gamma^steps / (1 - gamma)
    tail = g**steps / (1 - g)
    for model_val, sample, scale in ((ret_model, rets, 100.0), (haz_model, hazs, 1.0)):
        se = np.std(sample) / np.sqrt(len(sample))
        assert abs(np.mean(sample) - model_val) < 4 * se + scale * tail, (name, np.mean(sample), model_val, se)


def test_transition_costs_are_the_state_costs_one_step_earlier():
    """A callable cost of the outcome (1 on stepping into a hole) is the state cost without the step's discount."""
    env, g = _frozen(), 0.9
    holes = (env.unwrapped.desc.ravel() == b"H").astype(float)
    S, A = env.observation_space.n, env.action_space.n
    pi = np.random.default_rng(0).dirichlet(np.ones(A), size=S)
    state = r.from_gymnasium(env, constraint_costs=holes, gamma=g)
    outcome = r.from_gymnasium(env, constraint_costs=lambda s, a, s2, rew, term: float(holes[s2]), gamma=g)
    a = r.evaluate(state, pi, which="constraint").value
    b = r.evaluate(outcome, pi, which="constraint").value
    assert abs(a - g * b) < 1e-12 * max(1.0, abs(a))


def test_experience_route_estimates_the_table_and_knows_terminal_rows():
    env = _frozen()
    t = gym_table(env)
    S, A = t.S, t.A
    counts = np.round(t.transitions * 3000)                     # exact multiples of the table's thirds
    counts[t.terminal] = 7.0                                   # counts out of terminal states are ignored
    m = r.from_gymnasium(env, counts=counts, constraint_costs=np.zeros(S), delta=0.1)
    assert np.abs(m.transitions - t.transitions).max() < 1e-3
    n = counts.sum(axis=2)
    expected = np.where(t.terminal[:, None], 0.0, r.hoeffding_radius(n, S, A, 0.1))
    assert np.array_equal(m.radius, expected)
    # the robust hazard is at least the nominal one, and with radius 0 they agree
    holes = (env.unwrapped.desc.ravel() == b"H").astype(float)
    pi = np.full((S, A), 1.0 / A)
    rob = r.from_gymnasium(env, counts=counts, constraint_costs=holes, gamma=0.9)
    nom = r.from_gymnasium(env, counts=counts, constraint_costs=holes, gamma=0.9, radius=0.0)
    u_rob = r.robust_evaluate(rob, pi, which="constraint").value
    u_nom = r.robust_evaluate(nom, pi, which="constraint").value
    assert u_rob > u_nom and abs(u_nom - r.evaluate(nom, pi, which="constraint").value) < 1e-12


def _readme_block() -> str:
    text = README.read_text()
    return re.search(r"## Gymnasium environments.*?```python\n(.*?)```", text, re.S).group(1)


def _run(block: str) -> tuple[list[str], dict]:
    out, ns = io.StringIO(), {}
    with contextlib.redirect_stdout(out):
        exec(compile(block, "README gymnasium example", "exec"), ns)
    return out.getvalue().splitlines(), ns


def test_readme_example_verdict_agrees_with_robust_evaluation():
    """The README's block with 300 episodes (fast): the certificate, verify and robust_evaluate agree."""
    block = _readme_block()
    assert "range(1000)" in block
    with pytest.warns(r.UnvisitedPairWarning, match=r"non-terminal \(s, a\) pairs have no samples"):
        lines, ns = _run(block.replace("range(1000)", "range(300)"))
    model, policy, cert = ns["model"], ns["policy"], ns["cert"]
    u = r.robust_evaluate(model, policy, which="constraint").value
    assert cert.verdict == ("meets" if u <= model.budget else "violates")
    rep = r.verify_report(model, cert)
    assert rep.valid and rep.proves_budget == (cert.verdict == "meets")
    assert lines[0].startswith(cert.verdict)


@pytest.mark.slow
def test_readme_example_prints_what_the_readme_says():
    with pytest.warns(r.UnvisitedPairWarning, match=r"^123 of 212 non-terminal \(s, a\) pairs have no samples"):
        lines, _ = _run(_readme_block())
    assert lines[0] == ("violates proves uhat(p0) > 0.3 = d0, the model's budget: the budget is VIOLATED "
                        "(0.566172215492 <= uhat(p0) <= 0.566172215494)")  # rounded outwards
    assert lines[1] == "true-model hazard 0.0424"


def test_support_only_with_counts_warns_and_around_the_table_does_not():
    """helper-70: with counts, support_only=True keeps the adversary on the data's support, which voids the
    Hoeffding radius's coverage; from_gymnasium now warns. Around the true table the support is the table's."""
    env = gym.make("FrozenLake-v1", is_slippery=True)
    holes = (env.unwrapped.desc.ravel() == b"H").astype(float)
    S, A = env.observation_space.n, env.action_space.n
    counts = np.ones((S, A, S))
    with pytest.warns(r.SupportOnlyWarning, match=r"from_gymnasium\(support_only=True\)"):
        r.from_gymnasium(env, counts=counts, constraint_costs=holes, support_only=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error", r.SupportOnlyWarning)
        r.from_gymnasium(env, constraint_costs=holes, support_only=True, radius=0.1)
        r.from_gymnasium(env, counts=counts, constraint_costs=holes)


def _per_outcome_value(P, f, pi, g, S, A):
    """The discounted value of an outcome cost ``f`` from each state, computed from the raw table (an
    independent route: every outcome with its own reward; terminal outcomes end the episode)."""
    M, e = np.zeros((S, S)), np.zeros(S)
    for s in range(S):
        for a in range(A):
            for p, s2, rew, term in P[s][a]:
                e[s] += pi[s, a] * p * f(s, a, s2, rew, term)
                if not term:
                    M[s, s2] += pi[s, a] * p
    return np.linalg.solve(np.eye(S) - g * M, e)


def test_a_callable_sees_each_raw_outcome_not_the_merged_reward():
    """Regression (differential review): the callable got the reward of a next state after merging,
    ``sum p r / sum p``: a single -100 came back as -99.99999999999999 and outcomes sharing a next state as
    their average (-50.5), so ``reward == -100`` never fired on CliffWalkingSlippery (model hazard 0 against
    1.42). Here a table where two outcomes of one pair reach the same state with rewards -100 and -1."""
    third = 1.0 / 3.0
    t = _Table({0: {0: [(third, 1, -100.0, False), (third, 1, -1.0, False), (third, 0, -1.0, False)],
                    1: [(1.0, 1, -1.0, False)]},
                1: {0: [(third, 0, -100.0, False), (2 * third, 2, 0.0, True)], 1: [(1.0, 2, 1.0, True)]},
                2: {0: [(1.0, 2, 0.0, True)], 1: [(1.0, 2, 0.0, True)]}}, initial=[1.0, 0.0, 0.0])
    fall = lambda s, a, s2, rew, term: float(rew == -100)  # noqa: E731
    m = r.from_gymnasium(t, constraint_costs=fall, gamma=0.9)
    assert m.constraint_costs[0, 0] == third and m.constraint_costs[1, 0] == third, m.constraint_costs
    pi = np.array([[0.5, 0.5], [0.7, 0.3], [1.0, 0.0]])
    want = _per_outcome_value(t.P, fall, pi, 0.9, 3, 2)[0]
    assert abs(r.evaluate(m, pi, which="constraint").value - want) <= 1e-12, want


def test_cliffwalking_slippery_fall_is_costed_by_its_own_reward():
    """The same on the real table (Gymnasium >= 1.2 registers CliffWalkingSlippery-v1): the model's fall
    hazard of the uniform policy equals the per-outcome value from the table (1.4232 at gamma 0.9)."""
    try:
        env = gym.make("CliffWalkingSlippery-v1")
    except gym.error.Error:
        pytest.skip("CliffWalkingSlippery-v1 is not registered in this Gymnasium")
    S, A, g = env.observation_space.n, env.action_space.n, 0.9
    fall = lambda s, a, s2, rew, term: float(rew == -100)  # noqa: E731
    m = r.from_gymnasium(env, constraint_costs=fall, gamma=g)
    pi = np.full((S, A), 1.0 / A)
    got = r.evaluate(m, pi, which="constraint").value
    init = np.asarray(env.unwrapped.initial_state_distrib)
    want = float(init @ _per_outcome_value(env.unwrapped.P, fall, pi, g, S, A))
    assert got > 1.0 and abs(got - want) <= 1e-10 * want, (got, want)


def test_what_the_table_does_not_hold_is_refused_or_warned():
    """Regression (differential review): a fickle Taxi was modelled as the plain one (its change is inside
    step(), not in P); unvisited pairs of `counts` got the whole simplex without the warning `estimate`
    gives; a non-table environment was named by its wrapper."""
    with pytest.raises(ValueError, match="fickle_passenger=True"):
        r.from_gymnasium(gym.make("Taxi-v4", fickle_passenger=True))
    with pytest.raises(ValueError, match=r"got CartPoleEnv \(inside TimeLimit\)"):
        r.from_gymnasium(gym.make("CartPole-v1"))
    env = _frozen()
    with pytest.warns(r.UnvisitedPairWarning,
                      match=r"non-terminal \(s, a\) pairs have no samples"):
        m = r.from_gymnasium(env, counts=[(0, 0, 4), (0, 0, 0)], gamma=0.9)
    assert m.radius[1, 0] == 2.0 and m.radius[0, 0] == r.hoeffding_radius(2, m.S, m.A, 0.9)
