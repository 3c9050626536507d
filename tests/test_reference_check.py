"""``Reference.check`` and incumbents on the budget's boundary (``reference_optimum``; docs/reference.md).

Independent routes: ``rcmdp_lp.verify`` / ``certify`` for the certificates,
``solve_robust_mdp`` (robust policy iteration on the cost alone) for the
optimum of instances whose constraint cannot bind, and tampered copies of
real results for the checks that must fail.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from scipy import sparse

from rcmdp_lp import RCMDP, L1Ball, ScenarioSet, SRectL1Ball, certify, reference_optimum, solve_robust_mdp

from test_bnb import instance


def _sparse(m: RCMDP) -> RCMDP:
    return m.replace(transitions=sparse.csr_array(np.asarray(m.transitions).reshape(m.S * m.A, m.S)))


def _scenario(m: RCMDP, seed: int) -> RCMDP:
    rng = np.random.default_rng(seed)
    other = rng.dirichlet(np.ones(m.S), size=(m.S, m.A))
    return m.replace(ambiguity=ScenarioSet([np.asarray(m.transitions), other]))


ROUTES = {
    "dense": (lambda: instance(1), {}),
    "dense-float-lower": (lambda: instance(1), {"exact_lower": False}),
    "root-only": (lambda: instance(2), {"branch": False}),
    "sparse": (lambda: _sparse(instance(3)), {"branch": False}),
    "scenario": (lambda: _scenario(instance(4), 4), {}),
    "s-rectangular": (lambda: instance(5).replace(ambiguity=SRectL1Ball(0.3)), {}),
    "infeasible": (lambda: instance(6).replace(budget=-1.0), {}),
}


@pytest.mark.parametrize("route", list(ROUTES))
def test_check_holds_on_every_route(route):
    make, kw = ROUTES[route]
    m = make()
    ref = reference_optimum(m, time_limit=10, **kw)
    assert ref.check(m), (route, ref)
    if route == "infeasible":
        assert ref.status == "infeasible"
    else:
        assert ref.policy is not None and ref.lower <= ref.upper, (route, ref)
        assert ref.root_values is None if route == "scenario" else ref.root_values.shape == (m.S,)


def test_check_fails_on_tampered_results():
    m = instance(1)
    ref = reference_optimum(m, time_limit=10)
    assert ref.check(m) and ref.lower_check.startswith("exact"), ref
    up = math.nextafter(ref.upper, math.inf)
    bad = {
        "lower above upper": dataclasses.replace(ref, lower=up, gap=ref.upper - up),
        "root bound not the exact one": dataclasses.replace(
            ref, lagrangian_lower=math.nextafter(ref.lagrangian_lower, math.inf)),
        # scaled, so that the values prove a different bound (a uniform shift need not: below)
        "root certificate edited": dataclasses.replace(ref, root_values=ref.root_values * 0.999),
        "root certificate zeroed": dataclasses.replace(ref, root_values=0.0 * ref.root_values),
        "upper below the cost certificate": dataclasses.replace(
            ref, upper=math.nextafter(float(ref.cost_certificate.upper), -math.inf)),
        "another policy": dataclasses.replace(ref, policy=np.full((m.S, m.A), 1.0 / m.A)),
        "gap not upper - lower": dataclasses.replace(ref, gap=ref.gap + 1.0),
        "uncertified": dataclasses.replace(ref, status="optimal_uncertified"),
        "no certificate": dataclasses.replace(ref, certificate=None),
    }
    for name, r in bad.items():
        assert not r.check(m), name
    # the model's own budget: a certificate for d0 does not prove a smaller one
    assert not ref.check(m.replace(budget=ref.certificate.lower * 0.5)), "another d0"
    # The check is about what the values prove, not their bits: with a positive residual r = max(v - T v),
    # the deflated bound v(p0) - r / (1 - gamma) is unchanged by v + k (T(v + k) = T v + gamma k), so a
    # shifted certificate proves the same root bound and must still check when it does. (This instance's
    # residual is positive in some environments and not in others: the shift's verdict must follow the
    # exact re-derivation either way.)
    from rcmdp_lp._bnb import full_box
    from rcmdp_lp._bnb_exact import ExactBoxChecker, round_down

    shifted = ref.root_values + 1e-3
    same = round_down(ExactBoxChecker(m).lagrangian_bound(*full_box(m.S, m.A), ref.lam, shifted)) == ref.lagrangian_lower
    assert dataclasses.replace(ref, root_values=shifted).check(m) == same


def test_check_fails_on_tampering_that_keeps_the_bracket_consistent():
    """Regression (differential review): tampered results whose lower <= upper and gap still held passed.

    Each copy below keeps ``gap == upper - lower``; before the fix ``check`` accepted all of them, although
    their lower ends are far above the optimum (at most the genuine ``upper``).
    """
    m = instance(1)
    ref = reference_optimum(m, time_limit=10)
    assert ref.check(m) and ref.policy is not None, ref
    big = ref.upper + 10.0
    bad = {
        "upper and lower raised together": dataclasses.replace(ref, upper=big, lower=big, gap=0.0),
        "root certificate dropped (dense L1)": dataclasses.replace(
            ref, root_values=None, lagrangian_lower=ref.upper, lower=ref.upper, gap=0.0),
        "relabelled exact-root, lower above the root bound": dataclasses.replace(
            ref, lower_check="exact-root", lower=ref.upper, gap=0.0),
        "relabelled float, root bound raised": dataclasses.replace(
            ref, lower_check="float", lagrangian_lower=ref.upper, lower=ref.upper, gap=0.0),
        "unknown lower_check": dataclasses.replace(ref, lower_check="proven"),
        "no policy, a lower end no policy can reach": dataclasses.replace(
            ref, policy=None, certificate=None, cost_certificate=None, upper=math.inf, lower=1e300,
            gap=math.inf, status="no_feasible_policy"),
        "no policy, lower end inf without the infeasible status": dataclasses.replace(
            ref, policy=None, certificate=None, cost_certificate=None, upper=math.inf, lower=math.inf,
            gap=math.nan, status="no_feasible_policy"),
    }
    for name, r in bad.items():
        assert not r.check(m), name
    # a genuine no-policy result keeps its finite lower end: dropping the policy alone still checks
    assert dataclasses.replace(ref, policy=None, certificate=None, cost_certificate=None, upper=math.inf,
                               gap=math.inf, status="no_feasible_policy").check(m)


@pytest.mark.parametrize("kind", ["dense", "sparse", "scenario"])
def test_zero_constraint_with_zero_budget_is_feasible(kind):
    """Regression: with ``uhat = 0 = d0`` for every policy, the search's float margin found no incumbent and
    the reference returned "no_feasible_policy" (upper inf) although every policy is certified feasible."""
    rng = np.random.default_rng(11)
    S, A = 3, 2
    m = RCMDP(transitions=rng.dirichlet(np.ones(S), size=(S, A)), costs=rng.uniform(0, 1, (S, A)),
              constraint_costs=np.zeros((S, A)), budget=0.0, gamma=0.9, initial=np.ones(S) / S,
              ambiguity=L1Ball(0.3))
    if kind == "sparse":
        m = _sparse(m)
    if kind == "scenario":
        m = _scenario(m, 11)
    ref = reference_optimum(m, time_limit=5, branch=kind != "sparse")
    assert ref.policy is not None and certify(m, ref.policy).verdict == "meets", ref
    assert ref.check(m) and ref.status == "optimal", ref
    if kind != "scenario":  # the constraint cannot bind: OPT is the robust cost optimum (robust policy iteration)
        opt = solve_robust_mdp(m, certified=False).value
        assert abs(ref.upper - opt) <= 1e-9 * (1 + abs(opt)), (ref, opt)
        assert ref.lower <= opt + 1e-12 * (1 + abs(opt)), (ref, opt)


def test_budget_at_min_uhat_uses_the_certified_minimiser():
    """Regression: ``d0 = min_pi uhat`` (what ``choose_budget`` gives for a budget that does not bind) left the
    constraint's minimiser out of the incumbents, so the reference said "no_feasible_policy" even when that
    policy is certified to meet d0."""
    met = 0
    for seed in range(8):
        m = instance(seed, frac=0.0)
        pi_d = solve_robust_mdp(m, which="constraint", certified=False).policy
        if certify(m, pi_d).verdict != "meets":  # its exact uhat is above the float d0 by rounding
            continue
        met += 1
        ref = reference_optimum(m, time_limit=5)
        assert ref.policy is not None and ref.status != "no_feasible_policy", (seed, ref)
        assert certify(m, ref.policy).verdict == "meets" and ref.check(m), (seed, ref)
    assert met >= 1, "no seed had a certified-feasible constraint minimiser: the test checked nothing"


# --- the kept proof of a branch-and-bound lower end (rcmdp_lp._bnb_proof) -----------------------------------

BRANCHING_ROUTES = {
    "dense": (lambda: instance(1), {}),
    "s-rectangular": (lambda: instance(5).replace(ambiguity=SRectL1Ball(0.3)), {}),
    "scenario": (lambda: _scenario(instance(2), 2), {"tol": 1e-6}),
}


@pytest.fixture(scope="module", params=sorted(BRANCHING_ROUTES))
def branched(request):
    make, kw = BRANCHING_ROUTES[request.param]
    m = make()
    ref = reference_optimum(m, time_limit=10, **kw)
    return request.param, m, ref


def _proven(m, proof):
    from rcmdp_lp._bnb import _proof_checkers
    from rcmdp_lp._bnb_proof import verify_lower_proof

    return verify_lower_proof(m, proof, _proof_checkers(m))


def test_kept_proof_re_derives_the_raised_lower_end(branched):
    """The tree kept with the result re-derives the lower end on its own, exactly (not the search's cache)."""
    name, m, ref = branched
    assert ref.lower_check == "exact-bnb" and ref.lower > ref.lagrangian_lower, (name, ref)
    p = ref.lower_proof
    assert p is not None and p.nodes > 1 and np.any(np.isfinite(p.split[:, 2])), (name, p)
    full = _proven(m, p)
    assert full >= ref.lower, name
    assert ref.check(m) and ref.check(m, tree=False), name
    # with a target the replay stops once the frontier reaches it; above what the tree proves it fails
    from rcmdp_lp._bnb import _proof_checkers
    from rcmdp_lp._bnb_proof import verify_lower_proof

    assert ref.lower <= verify_lower_proof(m, p, _proof_checkers(m), ref.lower) <= full, name
    assert verify_lower_proof(m, p, _proof_checkers(m), math.nextafter(full, math.inf)) <= full, name
    assert not dataclasses.replace(ref, lower=math.nextafter(full, math.inf), gap=ref.upper - math.nextafter(
        full, math.inf)).check(m) or full >= ref.upper, name
    # the proof re-derives for this model: the same tree under a higher budget proves no more than the
    # search on that model could, and the result of another model fails its own upper-end checks anyway
    assert _proven(m.replace(budget=m.budget + 1.0), p) <= _proven(m, p) + 1e-12, name


def _tampered(p, **changes):
    import dataclasses

    return dataclasses.replace(p, **{k: np.array(v) for k, v in changes.items()})


def test_a_relabelled_or_forged_lower_end_fails_the_check(branched):
    """Review finding: an "exact-root" result relabelled "exact-bnb" with lower = upper passed check(); and
    every way of breaking the kept tree must be caught (each fails on the verifier, not on luck)."""
    name, m, ref = branched
    p = ref.lower_proof
    # the lower end raised to the upper end without a proof, or with this proof (which proves less)
    forged = dataclasses.replace(ref, lower=ref.upper, gap=0.0)
    assert not forged.check(m), name
    assert not dataclasses.replace(forged, lower_proof=None).check(m), name
    assert forged.check(m, tree=False), name  # tree=False does not look: the documented limit
    # a child dropped: its side of the split is neither held nor empty
    internal = int(np.nonzero(np.isfinite(p.split[:, 2]))[0][0])
    kid = int(np.nonzero(p.parent == internal)[0][0])
    keep = np.ones(p.nodes, dtype=bool)
    keep[kid] = False
    # renumber: drop the node and its subtree (a subtree hanging from a removed node is removed too)
    for i in range(p.nodes):
        if p.parent[i] >= 0 and not keep[p.parent[i]]:
            keep[i] = False
    new_index = np.cumsum(keep) - 1
    parent = np.where(p.parent[keep] >= 0, new_index[np.maximum(p.parent[keep], 0)], -1)
    cert_node = np.where(keep[p.cert_node], new_index[p.cert_node], 0)
    dropped = _tampered(p, lo=p.lo[keep], hi=p.hi[keep], parent=parent, side=p.side[keep], split=p.split[keep],
                        cert=p.cert[keep], pruned=p.pruned[keep], cert_node=cert_node)
    assert _proven(m, dropped) == -math.inf, name
    # a child narrowed at the split state: it no longer holds its side
    s, a = int(p.split[internal, 0]), int(p.split[internal, 1])
    lo = p.lo.copy()
    other = (a + 1) % m.A
    lo[kid, s, other] = min(p.hi[kid, s, other], lo[kid, s, other] + 0.25 * (p.hi[kid, s, other] - lo[kid, s, other]) + 1e-3)
    assert _proven(m, _tampered(p, lo=lo)) == -math.inf, name
    # the split moved (the children no longer meet at the cut)
    split = p.split.copy()
    split[internal, 2] = split[internal, 2] + (0.1 if p.side[kid] == 0 else -0.1)
    assert _proven(m, _tampered(p, split=split)) == -math.inf, name
    # the root not the box of all policies
    hi = p.hi.copy()
    hi[0, 0, 0] = 0.5
    assert _proven(m, _tampered(p, hi=hi)) == -math.inf, name
    # a certificate about a box that is not an ancestor's
    leaf = int(np.nonzero(~np.isin(np.arange(p.nodes), p.parent))[0][-1])
    sib = [i for i in range(p.nodes) if i != leaf and p.parent[i] == p.parent[leaf]]
    if sib:
        cert_node = p.cert_node.copy()
        cert_node[p.cert[leaf]] = sib[0]
        cert = p.cert.copy()
        if np.sum(p.cert == p.cert[leaf]) == 1:
            assert _proven(m, _tampered(p, cert_node=cert_node, cert=cert)) == -math.inf, name
    # a negative multiplier
    lam = p.cert_lam.copy()
    j = int(np.nonzero(np.isfinite(lam))[0][0])
    lam[j] = -1.0
    assert _proven(m, _tampered(p, cert_lam=lam)) == -math.inf, name
    # values that prove less: the claimed lower end is no longer re-derived
    vals = p.cert_values - 1.0
    assert _proven(m, _tampered(p, cert_values=vals)) < ref.lower, name
    assert not dataclasses.replace(ref, lower_proof=_tampered(p, cert_values=vals)).check(m), name


def test_status_must_agree_with_the_gap_and_tol():
    m = instance(1)
    ref = reference_optimum(m, time_limit=0.05, epigraph=False, polish=False, tol=1e-9)
    assert ref.check(m) and ref.tol == 1e-9, ref
    if ref.status != "optimal":
        assert not dataclasses.replace(ref, status="optimal").check(m)
    closed = reference_optimum(m, time_limit=10)
    assert closed.status == "optimal" and closed.check(m)
    assert not dataclasses.replace(closed, status="time_limit").check(m)
    assert not dataclasses.replace(closed, tol=closed.gap / 2).check(m) or closed.gap == 0


def test_kept_proof_counts_a_false_prune_with_its_parents_bound():
    """A box marked pruned that holds feasible policies keeps its parent's bound in the re-derivation, and a
    box that the split leaves uncovered is not allowed (hand-built trees, ProofBuilder)."""
    from rcmdp_lp._bnb_exact import ExactBoxChecker, round_down
    from rcmdp_lp._bnb_proof import ProofBuilder
    from rcmdp_lp._mdp import box_pi, full_box
    from rcmdp_lp._reference import lagrange_costs

    m = instance(0)
    lo, hi = full_box(m.S, m.A)
    lam = 0.0
    lo_a, hi_a, lo_b, hi_b = lo.copy(), hi.copy(), lo.copy(), hi.copy()
    hi_a[0, 0], lo_b[0, 0] = 0.5, 0.5
    lo_a[0, 1] = 0.5 - 1e-15  # tightened: pi_01 = 1 - pi_00 >= 1/2 on side 0 (relaxed by ulps, as the search does)
    hi_b[0, 1] = 0.5 + 1e-15
    X = ExactBoxChecker(m)
    v_root = box_pi(m, lagrange_costs(m, lam), lo, hi).values
    v_a = box_pi(m, lagrange_costs(m, lam), lo_a, hi_a).values
    v_b = box_pi(m, m.constraint_costs, lo_b, hi_b).values
    assert not X.infeasible(lo_b, hi_b, v_b)  # the prune below is a false claim
    root_x = round_down(X.lagrangian_bound(lo, hi, lam, v_root))
    a_x = round_down(X.lagrangian_bound(lo_a, hi_a, lam, v_a))
    assert a_x > root_x + 1e-6, (a_x, root_x)

    def tree(prune_b: bool, b_lo=lo_b):
        B = ProofBuilder(m.S, m.A)
        r = B.node(lo, hi)
        B.certificate(r, r, -1, lam, v_root)
        B.set_split(r, 0, 0, 0.5)
        a = B.node(lo_a, hi_a, r, 0)
        B.certificate(a, a, -1, lam, v_a)
        b = B.node(b_lo, hi_b, r, 1)
        if prune_b:
            B.certificate(b, b, -1, float("nan"), v_b, prune=True)
        return B.build()

    assert _proven(m, tree(True)) == root_x  # the false prune keeps the root's bound: a_x is not claimed
    assert _proven(m, tree(False)) == root_x  # b inherits the root's bound
    narrowed = lo_b.copy()
    narrowed[0, 0] = 0.6  # side 1 is pi_00 >= 0.5: policies with pi_00 in [0.5, 0.6) are in no child
    assert _proven(m, tree(False, narrowed)) == -math.inf


def test_scenario_and_float_lower_ends_cannot_be_forged():
    """Review defects: a scenario result's lagrangian_lower was trusted as given (no root certificate kept),
    and a "float" lower end above the root was not checked at all. Both now rest on the kept tree."""
    # scenario: the root's certificate is the tree's root; raising lower and lagrangian_lower together fails
    m = _scenario(instance(2), 2)
    ref = reference_optimum(m, time_limit=10, tol=1e-6)
    assert ref.check(m) and ref.lower_proof is not None
    for how in ("exact-root", "exact-bnb", "float"):
        forged = dataclasses.replace(ref, lower=ref.upper, lagrangian_lower=ref.upper, gap=0.0, lower_check=how)
        assert not forged.check(m), how
    assert not dataclasses.replace(ref, lower_proof=None).check(m)
    # tree=False skips only the replay above the root: a scenario set's root certificate (the tree's root)
    # is re-derived either way (attack review of reference files: a forged root passed with tree=False)
    assert not dataclasses.replace(ref, lower_proof=None).check(m, tree=False)
    assert ref.check(m, tree=False)
    # float: the same raised lower end, relabelled "float", and a policy-less claim of infeasibility-like size
    m = instance(1)
    ref = reference_optimum(m, time_limit=10)
    assert ref.check(m) and ref.lower > ref.lagrangian_lower
    forged = dataclasses.replace(ref, lower=ref.upper, gap=0.0, lower_check="float")
    assert not forged.check(m)
    top = float(np.max(m.costs)) / (1 - m.gamma)
    none = dataclasses.replace(ref, policy=None, certificate=None, cost_certificate=None, upper=math.inf,
                               gap=math.inf, status="time_limit", lower=top, lower_check="float")
    assert not none.check(m)
    # a genuine float lower end (exact_lower=False) keeps its tree and checks
    flt = reference_optimum(m, time_limit=10, exact_lower=False)
    assert flt.lower_check == "float" and flt.lower > flt.lagrangian_lower and flt.lower_proof is not None
    assert flt.check(m)


def _zero_min_constraint(seed: int) -> RCMDP:
    """Action 0 has constraint cost 0 everywhere, so the constraint's minimiser has constant values and the
    adversary returns the nominal rows themselves (the path that wrote over them)."""
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.ones(3), size=(3, 2))
    return RCMDP(transitions=P, costs=rng.uniform(0, 1, (3, 2)), constraint_costs=[[0.0, 1.0]] * 3, budget=3.0,
                 gamma=0.8, initial=[1.0, 0.0, 0.0], ambiguity=L1Ball(0.3))


def test_an_unpickled_model_is_read_only_and_not_changed_by_a_solve():
    """Review defect: pickle (and joblib workers) gave the model writeable arrays, and reference_optimum wrote
    worst-case rows over its nominal transitions: the result certified the drifted model. Unpickling now
    re-freezes every array, and box_pi never writes into memory the model's rows share."""
    import copy
    import pickle

    m0 = _zero_min_constraint(3)
    for m in (pickle.loads(pickle.dumps(m0)), copy.deepcopy(m0)):
        ref = reference_optimum(m, time_limit=10)
        assert np.array_equal(m.transitions, m0.transitions) and m.digest() == m0.digest()  # (failed when pickled)
        assert ref.check(m0) and ref.status == "optimal", ref
        for a in (m.transitions, m.costs, m.constraint_costs, m.initial, m.ambiguity.radius):
            assert not a.flags.writeable
    sc = pickle.loads(pickle.dumps(_scenario(instance(2), 2)))
    assert not sc.ambiguity.kernels.flags.writeable
    # the second line of defence: an unpickled model whose rows are made writeable again (as they came out of
    # pickle before) is not written over either (box_pi tests memory, not identity)
    m = pickle.loads(pickle.dumps(_zero_min_constraint(4)))
    m.transitions.setflags(write=True)
    before = m.transitions.copy()
    ref = reference_optimum(m, time_limit=10)
    assert np.array_equal(m.transitions, before), np.max(np.abs(m.transitions - before))


def test_an_infeasible_status_needs_a_proof_that_no_policy_meets_d0():
    """Review defect: status "infeasible" passed check() with any "violates" certificate (of any policy, or
    of a feasible one at a lower threshold). It now needs the certificate about the model's own d0 and the
    kept proof that min_pi uhat > d0 (the uhat-minimiser's values, re-derived exactly)."""
    m = instance(1)
    ref = reference_optimum(m, time_limit=10)
    assert ref.status == "optimal" and ref.check(m)
    bad_pi = np.array(next(pi for pi in itertools.product(*[np.eye(m.A)] * m.S)))
    cb = certify(m, bad_pi, which="constraint", threshold=str(float(m.budget) * 0.0 - 1.0))
    # a policy that really violates the model's own d0 (its certificate is valid and about d0)
    viol = next(c for c in (certify(m, np.array(pi), which="constraint")
                            for pi in itertools.product(*[np.eye(m.A)] * m.S)) if c.verdict == "violates")
    for policy, cert in ((cb.policy, cb), (None, cb), (viol.policy, viol)):
        forged = dataclasses.replace(ref, status="infeasible", lower=math.inf, upper=math.inf, gap=0.0,
                                     policy=policy, certificate=cert, cost_certificate=None)
        assert not forged.check(m)
    # genuine infeasible results, every route: the proof re-derives, and weaker values do not
    cases = {
        "dense": instance(6).replace(budget=-1.0),
        "s-rectangular": instance(5).replace(ambiguity=SRectL1Ball(0.3), budget=-1.0),
        "scenario": _scenario(instance(4), 4).replace(budget=-1.0),
        "sparse": _sparse(instance(3)).replace(budget=-1.0),
    }
    for name, mi in cases.items():
        r = reference_optimum(mi, time_limit=10, branch=False)
        assert r.status == "infeasible" and r.lower_proof is not None and r.check(mi), (name, r)
        weak = dataclasses.replace(r.lower_proof, cert_values=r.lower_proof.cert_values - 1e6)
        assert not dataclasses.replace(r, lower_proof=weak).check(mi), name
        assert not dataclasses.replace(r, lower_proof=None).check(mi), name
        # the same "infeasible" claim for a budget that some policy meets
        assert not r.check(mi.replace(budget=1e6)), name


def test_status_and_tol_must_be_documented_values():
    m = instance(1)
    ref = reference_optimum(m, time_limit=10)
    assert ref.check(m)
    assert not dataclasses.replace(ref, status="certainly-optimal").check(m)
    for t in (math.nan, math.inf, -1.0, 0.0):
        assert not dataclasses.replace(ref, tol=t).check(m), t
