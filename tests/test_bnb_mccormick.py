"""The two-kernel McCormick box bound (rcmdp_lp._bnb_mccormick) and its exact re-derivation (docs/reference.md).

Independent routes: brute force over a grid of policies inside the box, each
evaluated by exact adversary policy iteration (``robust_evaluate``); the
bound, float or exact, must not exceed the best grid policy that meets the
budget, it must be exact at a point box, and the exact re-derivation of a
certificate must agree with the float value it was made from. A certificate
whose ranges and multipliers are perturbed must still give a valid (smaller
or equal) bound: the dual formula holds for any multipliers.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rcmdp_lp import robust_evaluate
from rcmdp_lp._bnb_mccormick import (MC_KERNEL, ExactMcCormick, mc_dim, mccormick_bound, mccormick_box,
                                     occupancy_ranges, reference_kernels)
from rcmdp_lp._mdp import occupancy, robust_values

from strategies import binding_instance


def _grid_optimum(m, lo, hi, n=7):
    """min vhat over the feasible policies of a grid inside the box (A = 2: one coordinate per state)."""
    axes = [np.linspace(lo[s, 0], hi[s, 0], n) for s in range(m.S)]
    best = np.inf
    for xs in itertools.product(*axes):
        pi = np.array([[x, 1.0 - x] for x in xs])
        if np.any(pi[:, 1] < lo[:, 1] - 1e-12) or np.any(pi[:, 1] > hi[:, 1] + 1e-12):
            continue
        if float(m.initial @ robust_values(m, m.constraint_costs, pi)[0]) <= m.budget:
            best = min(best, float(m.initial @ robust_values(m, m.costs, pi)[0]))
    return best


@settings(max_examples=8)
@given(seed=st.integers(0, 10_000), w=st.sampled_from([0.05, 0.15, 0.4]), frac=st.sampled_from([0.3, 0.6]))
def test_bound_is_below_every_feasible_policy_of_the_box(seed, w, frac):
    m = binding_instance(seed, S=2, A=2, frac=frac)
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, 1, m.S)
    centre = np.column_stack([x, 1 - x])
    lo, hi = np.clip(centre - w, 0, 1), np.clip(centre + w, 0, 1)
    b = mccormick_bound(m, lo, hi, centre).bound
    opt = _grid_optimum(m, lo, hi)
    scale = float(np.abs(m.costs).max()) / (1 - m.gamma)
    assert b <= opt + 1e-9 * scale, f"seed {seed}, w {w}: McCormick {b} above the grid optimum {opt}"


@settings(max_examples=8)
@given(seed=st.integers(0, 10_000))
def test_exact_at_a_point_box(seed):
    m = binding_instance(seed, S=3, A=2, frac=0.9)
    rng = np.random.default_rng(seed)
    pi = rng.dirichlet(np.ones(2), size=3)
    v = robust_evaluate(m, pi).value
    u = robust_evaluate(m, pi, which="constraint").value
    b = mccormick_bound(m, pi.copy(), pi.copy(), pi).bound
    if u <= m.budget - 1e-9:
        assert abs(b - v) <= 1e-6 * (1 + abs(v)), f"seed {seed}: point-box bound {b} != vhat {v}"
    else:  # the only policy violates the budget under its own worst kernel: the LP is infeasible, and the
        # bound gives nothing (-inf: no certificate of infeasibility; the search keeps its other bound)
        assert b == -np.inf or b >= v - 1e-6 * (1 + abs(v)), f"seed {seed}: {b} vs vhat {v}, uhat {u} > d0"


def test_occupancy_ranges_contain_every_box_policy():
    m = binding_instance(3, S=3, A=2)
    rng = np.random.default_rng(0)
    centre = rng.dirichlet(np.ones(2), size=3)
    lo, hi = np.clip(centre - 0.2, 0, 1), np.clip(centre + 0.2, 0, 1)
    _, K = robust_values(m, m.costs, centre)
    Xlo, Xhi, _, _ = occupancy_ranges(m, K, lo, hi)
    for _ in range(200):
        t = rng.uniform(0, 1, 3)
        x = lo[:, 0] + t * (hi[:, 0] - lo[:, 0])
        pi = np.column_stack([x, 1 - x])
        if np.any(pi[:, 1] < lo[:, 1] - 1e-12) or np.any(pi[:, 1] > hi[:, 1] + 1e-12):
            continue
        X = occupancy(m, K, pi)
        assert np.all(X >= Xlo - 1e-9) and np.all(X <= Xhi + 1e-9), (X, Xlo, Xhi)


@pytest.mark.slow
def test_separate_kernels_beat_the_shared_bound_on_the_inventory():
    """The measurement of docs/reference.md: a box of half-width 0.03 around the inventory's epigraph policy."""
    from rcmdp_lp._epigraph import epigraph_solve
    from rcmdp_lp._mdp import full_box
    from rcmdp_lp._reference import _Lagrangian, default_lam_max
    from rcmdp_pg.study import StudyConfig, study_data

    _, _, m, _, _ = study_data(StudyConfig(domain="inventory"))
    pi = epigraph_solve(m, rng=0, time_limit=60, certify=False).policy
    lo, hi = np.clip(pi - 0.03, 0, 1), np.clip(pi + 0.03, 0, 1)
    lmax = default_lam_max(m, *full_box(m.S, m.A))[0]
    shared = _Lagrangian(m, lo, hi).grid_search(lmax, 15, 20, 1e-10 * (1 + lmax)).bound
    mc = mccormick_bound(m, lo, hi, pi).bound
    v = robust_evaluate(m, pi).value
    assert shared < v - 0.5, (shared, v)  # the shared adversary loses at least 0.5 here
    assert mc > shared + 0.5 and mc <= v + 1e-6, (mc, shared, v)


def _box(m, seed, w):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, 1, m.S)
    centre = np.column_stack([x, 1 - x])
    return centre, np.clip(centre - w, 0, 1), np.clip(centre + w, 0, 1)


@settings(max_examples=6)
@given(seed=st.integers(0, 10_000), w=st.sampled_from([0.05, 0.15, 0.4]))
def test_exact_rederivation_agrees_with_the_float_bound_and_stays_below_the_grid(seed, w):
    m = binding_instance(seed, S=2, A=2, frac=0.5)
    centre, lo, hi = _box(m, seed, w)
    b = mccormick_bound(m, lo, hi, centre)
    if b.data is None:  # the LP is infeasible: no certificate
        return
    e = ExactMcCormick(m).bound(lo, hi, b.data)
    scale = float(np.abs(m.costs).max()) / (1 - m.gamma)
    assert e is not None and abs(float(e) - b.bound) <= 1e-8 * scale, f"seed {seed}, w {w}: exact {e} float {b.bound}"
    opt = _grid_optimum(m, lo, hi)
    assert float(e) <= opt + 1e-12 * scale, f"seed {seed}, w {w}: exact McCormick {float(e)} above the grid {opt}"


@settings(max_examples=6)
@given(seed=st.integers(0, 10_000), noise=st.sampled_from([1e-3, 0.1, 3.0]))
def test_a_perturbed_certificate_still_proves_a_valid_bound(seed, noise):
    """Any ranges' values and any multipliers (mu >= 0) give a valid bound: perturb them all."""
    m = binding_instance(seed, S=2, A=2, frac=0.5)
    centre, lo, hi = _box(m, seed, 0.3)
    b = mccormick_bound(m, lo, hi, centre)
    if b.data is None:
        return
    rng = np.random.default_rng(seed)
    data = b.data.copy()
    S = m.S
    data[2 * S:] += noise * rng.normal(size=data.size - 2 * S) * (1 + np.abs(data[2 * S:]))
    tail = data[2 * S + 4 * S * S + 5 * S:]
    tail[:] = np.abs(tail)  # inequality multipliers stay >= 0
    e = ExactMcCormick(m).bound(lo, hi, data)
    opt = _grid_optimum(m, lo, hi)
    assert e is None or float(e) <= opt + 1e-12 * (1 + abs(opt)), f"seed {seed}, noise {noise}: {float(e)} > {opt}"


def test_exact_checker_refuses_malformed_certificates_and_finds_empty_boxes():
    m = binding_instance(5, S=2, A=2, frac=0.5)
    centre, lo, hi = _box(m, 5, 0.2)
    b = mccormick_bound(m, lo, hi, centre)
    X = ExactMcCormick(m)
    bad = b.data.copy()
    bad[-1] = -1.0  # the budget row's multiplier below 0
    with pytest.raises(ValueError, match="multipliers must be >= 0"):
        X.bound(lo, hi, bad)
    with pytest.raises(ValueError, match="mc_dim"):
        X.bound(lo, hi, b.data[:-1])
    empty_hi = hi.copy()
    empty_hi[0] = 0.4  # sum hi < 1 at state 0: no policy
    assert X.bound(lo, np.minimum(empty_hi, hi), b.data) is None
    from rcmdp_lp import SRectL1Ball

    with pytest.raises(ValueError, match="row-wise set"):
        ExactMcCormick(m.replace(ambiguity=SRectL1Ball(0.2)))


def _mc_tree(m, seed):
    """A three-node tree: the root (its exact Lagrangian certificate) split at state 0, each child bounded
    by a McCormick certificate."""
    from rcmdp_lp._bnb import child_boxes
    from rcmdp_lp._bnb_proof import ProofBuilder
    from rcmdp_lp._mdp import full_box
    from rcmdp_lp._reference import _Lagrangian, default_lam_max

    lo, hi = full_box(m.S, m.A)
    lmax = default_lam_max(m, lo, hi)[0]
    e = _Lagrangian(m, lo, hi).grid_search(lmax, 15, 20, 1e-10 * (1 + lmax))
    B = ProofBuilder(m.S, m.A)
    r = B.node(lo, hi)
    B.certificate(r, r, -1, e.lam, e.sol.values)
    B.set_split(r, 0, 0, 0.5)
    kern = reference_kernels(m, e.sol.policy)
    bounds = []
    for clo, chi, side in child_boxes(lo, hi, 0, 0, 0.5):
        i = B.node(clo, chi, r, side)
        b = mccormick_box(m, clo, chi, kern)
        B.mc_certificate(i, i, b.data)
        bounds.append(b.bound)
    return B.build(), bounds


def test_a_tree_of_mccormick_certificates_is_replayed_and_tampering_is_refused():
    import dataclasses

    from rcmdp_lp._bnb import _proof_checkers
    from rcmdp_lp._bnb_proof import verify_lower_proof

    m = binding_instance(11, S=2, A=2, frac=0.5)
    proof, bounds = _mc_tree(m, 11)
    assert proof.mc_data.shape == (2, mc_dim(m.S, m.A)) and list(proof.cert_kernel) == [-1, MC_KERNEL, MC_KERNEL]
    got = verify_lower_proof(m, proof, _proof_checkers(m))
    scale = float(np.abs(m.costs).max()) / (1 - m.gamma)
    assert np.isfinite(got) and abs(got - max(min(bounds), got)) <= 1e-8 * scale, (got, bounds)
    # the McCormick rows removed, or pointing nowhere, or a multiplier below 0: nothing is proven
    for bad in (dataclasses.replace(proof, cert_mc=None, mc_data=None),
                dataclasses.replace(proof, cert_mc=np.array([-1, 0, 5])),
                dataclasses.replace(proof, cert_mc=np.array([-1, -1, 1])),
                dataclasses.replace(proof, mc_data=np.where(np.arange(mc_dim(m.S, m.A)) == mc_dim(m.S, m.A) - 1,
                                                            -1.0, proof.mc_data))):
        assert verify_lower_proof(m, bad, _proof_checkers(m)) == -np.inf, bad


def test_reference_optimum_with_mccormick_checks_and_round_trips(tmp_path):
    from rcmdp_lp import load_reference, reference_optimum, save_reference

    m = binding_instance(2, S=3, A=2, frac=0.4)
    with pytest.raises(ValueError, match="`mccormick` must be a bool or None"):
        reference_optimum(m, time_limit=1, mccormick="yes")
    r = reference_optimum(m, time_limit=4, mccormick=True, tol=1e-9)
    assert r.check(m), r
    pf = r.lower_proof
    if r.method == "lagrangian+mccormick+bnb" and pf is not None and pf.mc_data is not None:
        assert pf.mc_data.shape[0] == int(np.sum(pf.cert_kernel == MC_KERNEL))
    save_reference(r, tmp_path / "r.npz")
    r2 = load_reference(tmp_path / "r.npz", model=m)
    assert r2.check(m)
    off = reference_optimum(m, time_limit=4, mccormick=False, tol=1e-9)
    assert off.method != "lagrangian+mccormick+bnb"
    assert r.lower <= off.upper + 1e-9 and off.lower <= r.upper + 1e-9  # the two brackets overlap


@pytest.mark.slow  # about 6-7 minutes: the goal on the study's inventory
def test_inventory_bracket_closes_to_a_quarter_percent_in_five_minutes():
    """Issue 10's goal: the study's inventory bracket within 0.25% (relative to |upper|) from a 300 s search,
    the lower end proven by the exact pass and re-proven by check(); the switch must have turned on."""
    from rcmdp_lp import reference_optimum
    from rcmdp_pg.study import StudyConfig, study_data

    _, _, m, _, _ = study_data(StudyConfig(domain="inventory"))
    r = reference_optimum(m, time_limit=300)
    rel = r.gap / abs(r.upper)
    assert r.method == "lagrangian+mccormick+bnb" and r.lower_check.startswith("exact"), r
    assert rel <= 0.0025, f"relative gap {100 * rel:.4f}% > 0.25%: [{r.lower}, {r.upper}]"
    assert r.check(m), r


def test_cli_mccormick_and_exact_worker_flags(tmp_path, capsys, monkeypatch):
    """``rcmdp solve --mccormick on|off|auto`` reaches ``reference_optimum(mccormick=True|False|None)``: the JSON's
    solver names the McCormick bound exactly when it was on; ``--exact-worker`` reaches ``exact_worker``; both
    are refused outside ``--method rcmdp``."""
    import json

    from rcmdp_lp import cli, save_model

    m = binding_instance(2, S=3, A=2, frac=0.4)  # open after the heuristics at --tol 1e-9: the switch matters
    mf = save_model(m, tmp_path / "m.json")
    solvers = {}
    for flag in ("on", "off"):
        code = cli.main(["solve", str(mf), "--json", "--time-limit", "1", "--tol", "1e-9", "--mccormick", flag])
        out = json.loads(capsys.readouterr().out)
        assert code in (0, 1), (flag, code, out)
        solvers[flag] = out["solver"]
    assert solvers == {"on": "lagrangian+mccormick+bnb", "off": "lagrangian+bnb"}, solvers
    assert cli.main(["solve", str(mf), "--method", "mdp", "--mccormick", "on"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--mccormick needs --method rcmdp" in err[0], err
    assert cli.main(["solve", str(mf), "--mccormick", "maybe"]) == 2
    assert "--mccormick" in capsys.readouterr().err
    assert cli.main(["solve", str(mf), "--method", "robust", "--exact-worker", "off"]) == 2
    assert "--exact-worker needs --method rcmdp" in capsys.readouterr().err

    from rcmdp_lp import _bnb

    seen = []
    real = _bnb.reference_optimum

    def spy(*a, **k):
        seen.append((k.get("exact_worker"), k.get("mccormick")))
        return real(*a, **k)

    monkeypatch.setattr(_bnb, "reference_optimum", spy)
    for flags in ((), ("--exact-worker", "on"), ("--exact-worker", "off", "--mccormick", "off"),
                  ("--exact-worker", "auto")):
        assert cli.main(["solve", str(mf), "--json", "--time-limit", "1", *flags]) in (0, 1)
        capsys.readouterr()
    assert seen == [(None, None), (True, None), (False, False), (None, None)], seen


def test_cli_solve_exit_0_only_for_a_certified_closed_bracket(tmp_path, capsys, monkeypatch):
    """``rcmdp solve`` exits 0 only for status "optimal": an "optimal_uncertified" bracket (sparse rows of a set
    without sparse certificates) exits 1, and the note on an unwritten --out names why (not "infeasible")."""
    import dataclasses
    import json

    from rcmdp_lp import _bnb, cli, save_model

    m = binding_instance(3, S=3, A=2, frac=0.4)
    mf = save_model(m, tmp_path / "m.json")
    real = _bnb.reference_optimum
    assert cli.main(["solve", str(mf), "--json", "--time-limit", "5"]) == 0
    assert json.loads(capsys.readouterr().out)["status"] == "optimal"
    monkeypatch.setattr(_bnb, "reference_optimum",
                        lambda *a, **k: dataclasses.replace(real(*a, **k), status="optimal_uncertified"))
    assert cli.main(["solve", str(mf), "--json", "--time-limit", "5"]) == 1
    capsys.readouterr()
    monkeypatch.setattr(_bnb, "reference_optimum",
                        lambda *a, **k: dataclasses.replace(real(*a, **k), status="no_feasible_policy", policy=None))
    assert cli.main(["solve", str(mf), "--time-limit", "5", "--out", str(tmp_path / "p.json")]) == 1
    out = capsys.readouterr().out
    assert "no certified-feasible policy was found" in out and "infeasible" not in out.split("no policy written")[1], out


def test_a_proof_held_in_complex_or_object_arrays_proves_nothing():
    """Regression: ``Reference.check`` used to cast complex ``cert_values``, ``cert_lam`` and ``mc_data`` to
    real (dropping the imaginary part) and accept, so the object checked was not the object held."""
    import dataclasses
    import warnings

    from rcmdp_lp import reference_optimum

    m = binding_instance(2, S=3, A=2, frac=0.4)
    r = reference_optimum(m, time_limit=8, mccormick=True, tol=1e-9)
    pf = r.lower_proof
    assert r.check(m) and pf is not None and pf.mc_data is not None, r
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing may be cast on the way (a ComplexWarning would be)
        for name in ("lo", "hi", "split", "cert_lam", "cert_values", "mc_data"):
            held = getattr(pf, name)
            for bad in (held.astype(complex) + 1j, held.astype(object)):
                assert not dataclasses.replace(r, lower_proof=dataclasses.replace(pf, **{name: bad})).check(m), name
        for name in ("parent", "cert", "cert_node", "cert_kernel", "cert_mc"):
            held = getattr(pf, name)
            assert not dataclasses.replace(r, lower_proof=dataclasses.replace(pf, **{name: held.astype(float)})).check(m), name
