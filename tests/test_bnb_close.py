"""Closing the reference bracket (issue 10, item 3): exact lower end, branching, incumbents.

Independent routes: the batched robust value iteration of ``tests/test_bnb.py``
(its own L1 greedy, no library code) for every value a bound is compared
with; exact ``Fraction`` membership tests for box coverage.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import rcmdp_lp._epigraph as epigraph_mod
from rcmdp_lp import reference_optimum
from rcmdp_lp._bnb import _Search
from rcmdp_lp._bnb_exact import ExactBoxChecker
from rcmdp_lp._mdp import box_pi, full_box, lagrange_costs
from rcmdp_lp._reference import _Lagrangian

from test_bnb import grid_robust_values, instance


def random_box(rng: np.random.Generator, S: int, A: int, width: float) -> tuple[np.ndarray, np.ndarray]:
    """A box around a random policy, widths up to ``width`` (rows feasible: sum lo <= 1 <= sum hi)."""
    pi = rng.dirichlet(np.ones(A), size=S)
    lo = np.clip(pi - width * rng.random((S, A)), 0.0, 1.0)
    hi = np.clip(pi + width * rng.random((S, A)), 0.0, 1.0)
    return lo, hi


def policies_in_box(rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, n: int) -> np.ndarray:
    """``n`` policies of the box: mixtures of the box's greedy-fill vertices for random costs."""
    from rcmdp_lp._mdp import greedy_fill

    out = []
    for _ in range(n):
        k = 3
        w = rng.dirichlet(np.ones(k))
        out.append(sum(wi * greedy_fill(rng.normal(size=lo.shape), lo, hi) for wi in w))
    return np.array(out)


# ---------------------------------------------------------------------------
# exact lower bounds of one box
# ---------------------------------------------------------------------------
@settings(max_examples=12)
@given(seed=st.integers(0, 2**31 - 1), width=st.sampled_from([0.05, 0.3, 1.0]), lam=st.sampled_from([0.0, 0.7, 3.0]))
def test_exact_box_bound_is_below_every_policy_and_tight_at_the_minimiser(seed, width, lam):
    rng = np.random.default_rng(seed)
    m = instance(int(rng.integers(0, 1000)), S=3, A=3, radius=float(rng.choice([0.0, 0.2, 0.6])))
    lo, hi = random_box(rng, m.S, m.A, width)
    sol = box_pi(m, lagrange_costs(m, lam), lo, hi)
    X = ExactBoxChecker(m)
    exact = X.lagrangian_bound(lo, hi, lam, sol.values)
    assert exact is not None
    exact_f = float(exact)
    # (1) below max_K v^pi_K(c + lam d) - lam d0 for policies of the box (independent robust VI, to 1e-12)
    pis = policies_in_box(rng, lo, hi, 20)
    vals = grid_robust_values(m, np.concatenate([pis, sol.policy[None]]), lagrange_costs(m, lam)) - lam * m.budget
    assert exact_f <= vals.min() + 1e-9 * (1.0 + abs(vals.min())), (exact_f, vals.min())
    # (2) tight: the box minimiser's own value is at most a float residual above the exact bound
    scale = 1.0 + np.max(np.abs(sol.values)) + lam * abs(m.budget)
    assert vals[-1] - exact_f <= 1e-8 * scale, (vals[-1], exact_f)
    # (3) the float bound of the search and the exact one agree to rounding
    L = _Lagrangian(m, lo, hi, warm=(sol.policy, sol.kernel))
    assert abs(L(lam) - exact_f) <= 1e-8 * scale


def test_exact_infeasibility_check_both_ways():
    m = instance(5, S=3, A=2)
    lo, hi = full_box(m.S, m.A)
    lo[0] = [0.6, 0.0]
    hi[0] = [1.0, 0.4]
    sd = box_pi(m, m.constraint_costs, lo, hi)
    umin = float(grid_robust_values(m, sd.policy[None], m.constraint_costs)[0])
    below = ExactBoxChecker(m.replace(budget=umin - 1e-6))
    above = ExactBoxChecker(m.replace(budget=umin + 1e-6))
    assert below.infeasible(lo, hi, sd.values)
    assert not above.infeasible(lo, hi, sd.values)


def test_exact_check_reports_an_empty_box():
    m = instance(1)
    lo, hi = full_box(m.S, m.A)
    lo[1] = [0.6, 0.6]  # sum lo > 1: no policy
    v = np.zeros(m.S)
    assert ExactBoxChecker(m).lagrangian_bound(lo, hi, 0.5, v) is None
    assert ExactBoxChecker(m).infeasible(lo, hi, v)


# ---------------------------------------------------------------------------
# branching: the two children cover the parent exactly
# ---------------------------------------------------------------------------
def _member(pi: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    return all(Fraction(float(lo[i])) <= Fraction(float(pi[i])) <= Fraction(float(hi[i])) for i in np.ndindex(pi.shape))


@pytest.mark.parametrize("branching", ["disagreement", "width"])
@settings(max_examples=15)
@given(seed=st.integers(0, 2**31 - 1))
def test_split_children_cover_the_parent_exactly(branching, seed):
    rng = np.random.default_rng(seed)
    m = instance(int(rng.integers(0, 1000)), S=3, A=3)
    lo, hi = random_box(rng, m.S, m.A, float(rng.choice([0.1, 0.5, 1.0])))
    search = _Search(m, 1e-6, branching)
    search.lam_ref = 1.0
    L = _Lagrangian(m, lo, hi)
    L.local_search(0.5, 5.0, 3, 3)
    search.upper_search(L, box_pi(m, m.constraint_costs, lo, hi))
    kids = search.split(L, lo, hi)
    assert 1 <= len(kids) <= 2
    # vertices and mixtures of the parent, plus points on the cut: each is in some child
    pis = policies_in_box(rng, lo, hi, 40)
    for pi in pis:
        if _member(pi, lo, hi):
            assert any(_member(pi, clo, chi) for clo, chi, _ in kids), (pi, lo, hi, kids)
    # and each child lies inside the parent
    for clo, chi, side in kids:
        assert np.all(clo >= lo) and np.all(chi <= hi) and np.all(clo <= chi)
    # the cut the kept proof records: side 0 holds pi_sa <= mid, side 1 pi_sa >= mid
    s_, a_, mid = search.last_cut
    for clo, chi, side in kids:
        assert (chi[s_, a_] >= mid) if side == 0 else (clo[s_, a_] <= mid), (side, clo[s_, a_], chi[s_, a_], mid)


def test_disagreement_branching_needs_fewer_boxes():
    """Measured on these instances: 19 vs 59 and 19 vs 53 boxes (disagreement vs the width rule)."""
    for seed in (2, 3):
        m = instance(seed)
        kw = dict(time_limit=60, tol=1e-3, epigraph=False, polish=False)
        new = reference_optimum(m, branching="disagreement", **kw)
        old = reference_optimum(m, branching="width", **kw)
        assert new.status == old.status == "optimal"
        assert new.boxes < old.boxes, (seed, new.boxes, old.boxes)
        assert new.lower <= old.upper + 1e-12 and old.lower <= new.upper + 1e-12


# ---------------------------------------------------------------------------
# the whole bracket: exact lower end, incumbents
# ---------------------------------------------------------------------------
def test_lower_end_is_exact_and_below_the_grid_optimum():
    m = instance(0)
    r = reference_optimum(m, time_limit=60, tol=1e-3)
    assert r.status == "optimal" and r.lower_check == "exact-bnb", (r.status, r.lower_check)
    # the grid's best feasible value (independent robust VI on an 11^3 grid) is an upper bound on OPT
    from test_bnb import grid_best

    best, _ = grid_best(m, 11)
    assert r.lower <= best + 1e-12 and r.upper >= r.lower
    assert r.lagrangian_lower <= r.lower


def test_exact_root_fallback_when_time_is_short():
    """Too little time to recompute every leaf: the lower end falls back to the exact root bound."""
    m = instance(7, S=6, A=3, radius=0.3)
    r = reference_optimum(m, time_limit=2, tol=1e-9, exact_time=1e-9, epigraph=False, polish=False)
    assert r.lower_check == "exact-root" and r.lower == r.lagrangian_lower
    r2 = reference_optimum(m, time_limit=2, tol=1e-9, exact_lower=False, epigraph=False, polish=False)
    assert r2.lower_check == "float"
    assert abs(r.lagrangian_lower - r2.lagrangian_lower) <= 1e-9 * (1 + abs(r2.lagrangian_lower))


def _leaves(rec):
    """The leaf records (open, closed and pruned boxes) of a search tree."""
    out, todo = [], [rec]
    while todo:
        x = todo.pop()
        if x.kids is None:
            out.append(x)
        else:
            todo.extend(x.kids)
    return out


def test_exact_pass_keeps_the_parents_bound_for_a_prune_it_cannot_prove():
    """A pruned box whose infeasibility does not hold exactly is covered by its parent's bound, not dropped."""
    import rcmdp_lp._bnb as bnb

    m = instance(0)
    lo, hi = full_box(m.S, m.A)
    lam = 0.0
    root = bnb._Rec(0.0, (lo, hi, lam, box_pi(m, lagrange_costs(m, lam), lo, hi).values), lo, hi)
    lo_a, hi_a = lo.copy(), hi.copy()
    hi_a[0, 0] = 0.5
    lo_b, hi_b = lo.copy(), hi.copy()
    lo_b[0, 0] = 0.5
    a = bnb._Rec(0.0, (lo_a, hi_a, lam, box_pi(m, lagrange_costs(m, lam), lo_a, hi_a).values), lo_a, hi_a, 0)
    b = bnb._Rec(0.0, root.cert, lo_b, hi_b, 1)
    b.prune = (lo_b, hi_b, box_pi(m, m.constraint_costs, lo_b, hi_b).values)  # a false claim: B holds feasible policies
    root.kids = [a, b]
    X = ExactBoxChecker(m)
    assert not X.infeasible(*b.prune)
    root_x = float(X.lagrangian_bound(*root.cert))
    a_x = float(X.lagrangian_bound(*a.cert))
    assert a_x > root_x + 1e-6, (a_x, root_x)  # dropping B would claim A's higher bound for the whole space
    lower, root_f, how = bnb._exact_lower(m, a_x, root_x - 1.0, root, 30.0)
    assert how == "exact-bnb" and lower == root_f and abs(root_f - root_x) <= 1e-12 * (1 + abs(root_x)), (
        lower, root_f, how, a_x)


@pytest.mark.parametrize("args", [dict(seed=0), dict(seed=7, S=6, A=3, radius=0.3)])
def test_exact_pass_is_anytime_and_matches_the_leaf_route(monkeypatch, args):
    """The exact pass replays the tree: capped part-way it proves a bound between the exact root bound and the
    full pass's, non-decreasing in the number of checks; complete, it is at least the old route's bound (every
    leaf re-derived exactly, every prune re-proven) and below a certified-feasible value (regression: a long run
    whose exact pass did not fit used to fall back to the root bound, however far the search had got)."""
    import rcmdp_lp._bnb as bnb

    m = instance(**args)
    seen = {}
    orig = bnb._exact_lower

    def spy(*a, **k):  # k: the exact pass's second process (``pre``), when it ran
        seen["args"] = a
        return orig(*a, **k)

    monkeypatch.setattr(bnb, "_exact_lower", spy)
    for time_limit in (2.0, 6.0, 18.0):  # a loaded machine (CI) may bound few boxes in 2 s: give the search longer
        ref = reference_optimum(m, time_limit=time_limit, tol=1e-9, epigraph=False, polish=False, exact_time=60)
        mm, lower_f, root_lb, root, _ = seen["args"]
        full, root_x, how = orig(mm, lower_f, root_lb, root, 60.0)
        if full > root_x + 1e-3:
            break
    msg = (f"{args} ref=[{ref.lower!r}, {ref.upper!r}] float lower {lower_f!r} root {root_x!r} full {full!r} {how}, "
           f"{ref.boxes} boxes in {time_limit} s")
    assert how == "exact-bnb" and ref.lower_check == "exact-bnb" and ref.lower == full, msg
    assert root_x <= full <= ref.upper and full >= lower_f - 1e-9 * (1 + abs(lower_f)), msg
    assert full > root_x + 1e-3, msg  # the search raised the bound: the cap below has something to show
    # the old route: the smallest exact leaf bound, every prune re-proven (an independent reading of the tree)
    X = ExactBoxChecker(mm)
    XM = None
    leaf_bounds = []
    for leaf in _leaves(root):
        if leaf.prune is not None:
            assert X.infeasible(*leaf.prune), msg
            continue
        if leaf.cert[2] is bnb.MC:  # a McCormick certificate (the search's mccormick switch was on)
            from rcmdp_lp._bnb_mccormick import ExactMcCormick

            XM = XM or ExactMcCormick(mm)
            b = XM.bound(leaf.cert[0], leaf.cert[1], leaf.cert[3])
        else:
            b = X.lagrangian_bound(*leaf.cert)
        leaf_bounds.append(float("inf") if b is None else float(b))
    old = max(min(leaf_bounds), root_x)
    assert full >= old - 1e-12 * (1 + abs(old)), (msg, old)
    # capped, the pass replays the tree instead (the cap stands for a short exact_time); the replay's bounds
    # carry a parent's bound down to its children, so they may exceed the leaf route's by rounding only
    slack = 1e-9 * (1 + abs(full))
    prev, partial = root_x, 0
    for k in (1, 2, 3, 5, 10, 30, 100, 300):
        monkeypatch.setattr(bnb, "_EXACT_MAX_CHECKS", k)
        lo_k, root_k, how_k = orig(mm, lower_f, root_lb, root, 60.0)
        # non-decreasing up to rounding: a McCormick child's exact bound can lie a rounding below its parent's
        # (the float ranges and the exact ones differ in the last bits), which the replay carries and the
        # leaf route does not
        assert root_k == root_x and prev - slack <= lo_k <= full + slack, (msg, k, lo_k, how_k)
        assert how_k in ("exact-root", "exact-partial", "exact-bnb"), (msg, k, how_k)
        if how_k == "exact-root":
            assert lo_k == root_x, (msg, k, lo_k)
        partial += how_k == "exact-partial" and root_x < lo_k < full - slack
        prev = lo_k
    assert partial >= 2, (msg, partial)


@pytest.mark.slow  # about 9-10 s (default suite budget)
def test_epigraph_policy_becomes_the_incumbent(monkeypatch):
    """A policy handed back by the epigraph solver is certified and used.

    The search has grown stronger: it reached 2.34380 in 1.5 s on this instance, as good as the policy the
    test hands back, and the test's premise failed (on the code of the start of 2026-12-18 too). It now hands
    back a 10 s search's policy (2.343799) and gives the searches 0.3 s, in which one without it ends near
    2.357 (measured 2.3572 at 0.4 s, 2.4112 at 0.2 s).

    The 10 s search's policy lies on the budget, and in one slow run (2026-12-18, load 2) its float uhat was
    a rounding above d0, so the search refused it as "not float-feasible" and the test failed; it is moved a
    ten-thousandth towards the constraint's minimiser first, strictly inside the budget (its cost rises by
    about 1e-5, far less than the 0.013 the test needs)."""
    from rcmdp_lp import robust_evaluate, solve_robust_mdp

    m = instance(7, S=6, A=3, radius=0.3)
    good = reference_optimum(m, time_limit=10, tol=1e-12, epigraph=False, exact_worker=False).policy
    safe = solve_robust_mdp(m, which="constraint", certified=False).policy
    good = 0.9999 * good + 0.0001 * safe
    assert robust_evaluate(m, good, which="constraint").value < m.budget  # strictly feasible in floats
    v_good = float(grid_robust_values(m, good[None], m.costs)[0])
    kw = dict(time_limit=0.3, tol=1e-12, epigraph_time=0.15, polish=False)
    without = reference_optimum(m, epigraph=False, **kw)
    assert v_good < without.upper - 1e-6, (v_good, without.upper)  # the instance is a real test
    calls = []

    class Fake:
        policy = good
        status = "converged"
        vhat = v_good

    def fake(model, **kw_):
        calls.append(kw_)
        return Fake()

    monkeypatch.setattr(epigraph_mod, "epigraph_solve", fake)
    r = reference_optimum(m, **kw)
    assert calls and calls[0]["time_limit"] == 0.15 and calls[0]["certify"] is False
    assert r.epigraph.startswith("converged") and r.upper_source == "epigraph"
    assert r.upper <= v_good + 1e-9 * (1 + abs(v_good)), (r.upper, v_good)
    assert r.certificate.verdict == "meets"


def test_a_failing_epigraph_solver_leaves_a_valid_bracket(monkeypatch):
    m = instance(7, S=6, A=3, radius=0.3)

    def broken(model, **kw):
        raise RuntimeError("boom")

    monkeypatch.setattr(epigraph_mod, "epigraph_solve", broken)
    r = reference_optimum(m, time_limit=2, tol=1e-12, epigraph_time=0.5)
    assert r.epigraph == "failed (RuntimeError)"
    assert r.lower <= r.upper and r.certificate.verdict == "meets"


@settings(max_examples=10)
@given(seed=st.integers(0, 2**31 - 1))
def test_polish_stays_feasible_and_never_worsens(seed):
    rng = np.random.default_rng(seed)
    m = instance(int(rng.integers(0, 1000)), S=4, A=3, radius=float(rng.choice([0.0, 0.3])), frac=0.5)
    search = _Search(m, 1e-6)
    F = box_pi(m, m.constraint_costs, *full_box(m.S, m.A)).policy  # the uhat minimiser: feasible
    pi = search.polish(F, deadline=float("inf"), max_iter=30)
    u, v = (grid_robust_values(m, np.stack([F, pi]), c) for c in (m.constraint_costs, m.costs))
    assert u[1] <= m.budget + 1e-10 * (1 + abs(m.budget)), (u, m.budget)
    assert v[1] <= v[0] + 1e-10 * (1 + abs(v[0])), v
    assert np.allclose(pi.sum(axis=1), 1.0) and pi.min() >= 0.0


def test_errors():
    m = instance(0)
    with pytest.raises(ValueError, match="`branching` must be one of 'disagreement', 'width', got 'best'"):
        reference_optimum(m, branching="best")
    with pytest.raises(ValueError, match="`epigraph` must be a bool, got 'yes'"):
        reference_optimum(m, epigraph="yes")
    with pytest.raises(ValueError, match="`polish` must be a bool"):
        reference_optimum(m, polish=1)
    with pytest.raises(ValueError, match="`exact_lower` must be a bool"):
        reference_optimum(m, exact_lower=None)
    with pytest.raises(ValueError, match="epigraph_time"):
        reference_optimum(m, epigraph_time=-1.0)
    with pytest.raises(ValueError, match="exact_time"):
        reference_optimum(m, exact_time=0.0)


# ---------------------------------------------------------------------------
# the study's inventory (long)
# ---------------------------------------------------------------------------
@pytest.mark.slow
def test_inventory_study_bracket_300s():
    """The study's inventory S = 20 (seed 0): a valid, exactly checked bracket within 300 s that meets the goal.

    Goal (issue 10): relative gap <= 0.25% within 5 minutes. Measured 2026-12-18: 0.170% (lower end
    -256.777905, "exact-bnb", 300.6 s wall at load 2.6); 0.159% in the session before. Until then this test
    guarded the older measured level (0.5%), not the goal.
    """
    from rcmdp_pg.study import StudyConfig, study_data
    from rcmdp_lp import robust_evaluate

    _, _, m, _, _ = study_data(StudyConfig())
    r = reference_optimum(m, time_limit=300)
    # every one of the three is an exact proof of the lower end returned ("exact-partial": the exact pass's
    # frontier when its time ran out, measured at 300 s on the study's model since 2026-12-17)
    assert r.certificate.verdict == "meets" and r.lower_check in ("exact-bnb", "exact-root", "exact-partial")
    assert r.gap / abs(r.upper) <= 0.0025, (r.lower, r.upper, r.gap / abs(r.upper))
    u = robust_evaluate(m, r.policy, which="constraint").value
    assert u <= m.budget + 1e-9 * abs(m.budget)


@pytest.mark.parametrize("seed", [0, 3])
def test_compact_warm_start_rebuilds_the_kernel_bit_for_bit(seed):
    """Open boxes keep their parent's values, not its kernels (memory); the rebuilt kernel is the same array."""
    import rcmdp_lp._bnb as bnb
    from rcmdp_lp import SRectL1Ball

    m = instance(seed, S=5, A=3)
    rng = np.random.default_rng(seed)
    lo, hi = random_box(rng, m.S, m.A, 0.3)
    for c in (m.costs, m.constraint_costs, lagrange_costs(m, 1.7)):
        sol = box_pi(m, c, lo, hi)
        w = bnb._warm(m, sol)
        assert w[1] is None and w[2] is sol.values
        assert np.array_equal(bnb._warm_kernel(m, w), sol.kernel)
    ms = m.replace(ambiguity=SRectL1Ball(np.full(m.S, 0.3)))
    sol = box_pi(ms, ms.costs, lo, hi)
    w = bnb._warm(ms, sol)
    assert w[1] is sol.kernel and bnb._warm_kernel(ms, w) is sol.kernel  # s-rectangular: the kernel is kept
