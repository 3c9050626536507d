"""reference_optimum on s-rectangular L1 models (docs/reference.md, "s-rectangular sets").

The bracket is checked against brute force: a grid over randomised policies
(two or three states, two actions), each evaluated by a batched robust value
iteration written here (its own fractional knapsack per state, independent of
the package's kernels), the grid's best feasible policies confirmed by
``robust_evaluate``. The exact lower end is checked to reject bounds that are
too high: inflated float values, inflated leaf claims, and a kernel outside
the set.
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
import time
from fractions import Fraction

import numpy as np
import pytest
from pathlib import Path

import rcmdp_lp as r
from rcmdp_lp import cli
from rcmdp_lp._bnb import _Rec, _exact_lower
from rcmdp_lp._bnb_exact import ExactBoxChecker
from rcmdp_lp._mdp import box_pi, full_box, lagrange_costs
from rcmdp_lp.sets.srect_l1 import srect_box_kernel


def _batched_values(m: r.RCMDP, pols: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Robust values ``(N, S)`` of ``N`` policies ``(N, S, A)`` by batched adversary policy iteration.

    The adversary's response to values ``v`` at state ``s`` is the joint
    fractional knapsack: segments ``(a, j)`` of length ``2 pbar_aj`` (budget)
    and gain ``pi_a (max v - v_j) / 2`` per unit, best first, until ``r_s``
    is spent; the moved mass goes to ``argmax v`` (no ``support_only`` here).
    Each step solves ``(I - gamma P^pi_K) v = c^pi`` exactly (batched
    ``numpy.linalg.solve``) and stops when the values stop changing.
    """
    P, g = m.transitions, m.gamma
    S, A = m.S, m.A
    rad = m.ambiguity.state_radius(S)
    N = pols.shape[0]
    cpi = (pols * c[None]).sum(axis=2)
    length = np.broadcast_to((2.0 * P).reshape(1, S, A * S), (N, S, A * S))
    v = np.linalg.solve(np.eye(S)[None] - g * np.einsum("nsa,saj->nsj", pols, P), cpi[:, :, None])[:, :, 0]
    for _ in range(100):
        best = np.argmax(v, axis=1)
        gain = pols[:, :, :, None] * (v.max(axis=1)[:, None, None, None] - v[:, None, None, :]) / 2.0
        gain = gain.reshape(N, S, A * S)
        idx = np.argsort(-gain, axis=2, kind="stable")
        ls = np.take_along_axis(length, idx, axis=2)
        take = np.clip(rad[None, :, None] - (np.cumsum(ls, axis=2) - ls), 0.0, ls)
        moved = np.empty_like(take)
        np.put_along_axis(moved, idx, take / 2.0, axis=2)
        moved = moved.reshape(N, S, A, S)
        moved[np.arange(N), :, :, best] = 0.0  # moving mass from the best entry to itself does nothing
        K = P[None] - moved
        K[np.arange(N), :, :, best] += moved.sum(axis=3)
        new = np.linalg.solve(np.eye(S)[None] - g * np.einsum("nsa,nsaj->nsj", pols, K), cpi[:, :, None])[:, :, 0]
        if np.max(np.abs(new - v)) <= 1e-13 * (1.0 + np.max(np.abs(new))):
            return new
        v = new
    raise AssertionError("adversary policy iteration did not converge")


def _tiny(seed: int, S: int, quantile: float = 0.4) -> r.RCMDP:
    rng = np.random.default_rng(seed)
    A = 2
    P = rng.dirichlet(np.ones(S), size=(S, A))
    m = r.RCMDP(transitions=P, costs=rng.uniform(1, 2, (S, A)), constraint_costs=rng.random((S, A)), budget=0.0,
                gamma=0.9, initial=np.ones(S) / S, ambiguity=r.SRectL1Ball(rng.choice([0.2, 0.4, 0.8], size=S)))
    grid = _grid(S, np.linspace(0, 1, 11))
    u = m.initial @ _batched_values(m, grid, m.constraint_costs).T
    return m.replace(budget=float(np.quantile(u, quantile)))


def _grid(S: int, ticks: np.ndarray) -> np.ndarray:
    t = np.array(list(itertools.product(ticks, repeat=S)))  # (N, S): pi(0 | s)
    return np.stack([t, 1.0 - t], axis=2)


def _brute_force(m: r.RCMDP, steps: int | None = None, zooms: int = 4) -> tuple[float, np.ndarray]:
    """``min vhat`` over feasible grid policies (a zooming grid around the best), confirmed by robust_evaluate."""
    S = m.S
    steps = steps or (41 if S == 2 else 21)
    lo, hi = np.zeros(S), np.ones(S)
    best = (np.inf, None)
    for _ in range(zooms):
        ticks = [np.linspace(lo[s], hi[s], steps) for s in range(S)]
        t = np.array(list(itertools.product(*ticks)))
        pols = np.stack([t, 1.0 - t], axis=2)
        u = _batched_values(m, pols, m.constraint_costs) @ m.initial
        v = _batched_values(m, pols, m.costs) @ m.initial
        feas = u <= m.budget - 1e-12 * (1 + abs(m.budget))
        if not feas.any():
            break
        k = int(np.argmin(np.where(feas, v, np.inf)))
        if v[k] < best[0]:
            best = (float(v[k]), pols[k])
        w = (hi - lo) / (steps - 1) * 2
        lo, hi = np.clip(t[k] - w, 0, 1), np.clip(t[k] + w, 0, 1)
    val, pi = best
    # the grid's optimum, confirmed by the package's exact s-rectangular robust evaluation
    e_u = r.robust_evaluate(m, pi, which="constraint").value
    e_v = r.robust_evaluate(m, pi).value
    assert abs(e_v - val) <= 1e-9 * (1 + abs(val)), (e_v, val)
    assert e_u <= m.budget + 1e-9 * (1 + abs(m.budget)), (e_u, m.budget)
    return e_v, pi


#: (seed, S): instances that need branching (their Lagrangian root bound is not tight); the default suite runs
#: two, the slow ones six more (validation/results/srect_reference.md has their brackets and times)
CASES = [(7, 2), (13, 2)]
SLOW_CASES = [(10, 2), (12, 2), (8, 3), (2, 3), (5, 3), (7, 3)]


@pytest.mark.parametrize("seed,S", CASES + [pytest.param(*c, marks=pytest.mark.slow) for c in SLOW_CASES])
def test_bracket_contains_brute_force_optimum_and_closes(seed, S):
    m = _tiny(seed, S)
    opt, pi_bf = _brute_force(m)
    slow = (seed, S) in SLOW_CASES  # 7-25 s each at load 6-8 (validation/results/srect_reference.md)
    t0 = time.perf_counter()
    # tol 1e-4 relative (it was 8e-4, and the bound below then asked more than the search promised: seed 8,
    # S = 3 stopped 1.2e-4 above brute force, within its tol; at 1e-4 the eight cases close in 0.1-4.3 s)
    ref = r.reference_optimum(m, time_limit=40.0 if slow else 20.0, tol=1e-4 * abs(opt))
    seconds = time.perf_counter() - t0
    msg = f"seed={seed} S={S} bracket=[{ref.lower!r}, {ref.upper!r}] brute force={opt!r} {ref.status} " \
          f"{ref.lower_check} boxes={ref.boxes} {seconds:.1f}s"
    assert ref.lower_check in ("exact-bnb", "exact-root"), msg
    assert ref.certificate.verdict == "meets" and r.verify(m, ref.certificate), msg
    assert r.verify(m, ref.cost_certificate), msg
    # the bracket holds the optimum: lower <= OPT <= the best feasible grid policy's value
    assert ref.lower <= opt + 1e-12 * abs(opt), msg
    # and the search's policy is not worse than brute force by more than 1e-5 (a tenth of its tol: measured at
    # most 1.5e-6 above, mostly below: the grid's spacing is coarser than the search's answer)
    assert ref.upper <= opt + 1e-5 * abs(opt), msg
    # it closes: gap <= 1e-3 relative, within a few seconds
    assert ref.gap <= 1e-3 * abs(ref.upper), msg
    assert seconds < (60.0 if slow else 15.0), msg


def test_exact_check_rejects_too_high_bounds():
    """Inflated float values, inflated leaf claims and a kernel outside the set never raise the proven lower end."""
    m = _tiny(7, 2)
    opt, _ = _brute_force(m)  # an upper bound on OPT (a feasible policy's value)
    S, A = m.S, m.A
    lo, hi = full_box(S, A)
    X = ExactBoxChecker(m)
    for lam in (0.0, 0.5, 2.0):
        sol = box_pi(m, lagrange_costs(m, lam), lo, hi)
        honest = X.lagrangian_bound(lo, hi, lam, sol.values)
        assert float(honest) <= opt, (lam, float(honest), opt)
        assert float(honest) >= m.initial @ sol.values - lam * m.budget - 1e-8  # tight at the float solution
        # values claimed one unit too high: the exact residual takes the unit back
        inflated = X.lagrangian_bound(lo, hi, lam, sol.values + 1.0)
        assert float(inflated) <= float(honest) + 1e-8, (lam, float(inflated), float(honest))
        # the kernel the bound uses is exactly inside the set: rows stay nonnegative, the budget holds
        moves = srect_box_kernel(X.X, m, lagrange_costs(m, lam), lo, hi, sol.values)
        NP = X.X.NP
        tot = NP.sum(axis=1)
        rad = [Fraction(x) for x in m.ambiguity.state_radius(S)]
        for s in range(S):
            used = Fraction(0)
            for a in range(A):
                istar, mv = moves[s * A + a]
                for i, q in mv.items():
                    assert i != istar and 0 <= q <= Fraction(int(NP[s * A + a, i]), int(tot[s * A + a]))
                    used += 2 * q
            assert used <= rad[s], (s, used, rad[s])
    # a leaf whose float claim is far too high: the exact pass re-derives it from its values
    sol = box_pi(m, m.costs, lo, hi)
    cert = (lo, hi, 0.0, sol.values + 5.0)
    root = _Rec(opt - 10.0, (lo, hi, 0.0, sol.values), lo, hi)
    root.kids = [_Rec(opt + 5.0, cert, lo, hi, 0)]  # one leaf covering the whole box, with the inflated claim
    lower, root_f, how = _exact_lower(m, opt + 5.0, opt - 10.0, root, 30.0)
    assert how == "exact-bnb" and lower <= opt, (lower, opt, how)
    # a kernel OUTSIDE the set (every row its own L1 ball of the whole state budget) gives a "bound" above OPT:
    # this is what the in-set kernel prevents
    row_wise = m.replace(ambiguity=r.L1Ball(np.repeat(m.ambiguity.state_radius(S)[:, None], A, axis=1)))
    Xr = ExactBoxChecker(row_wise)
    lam_hi = 0.0
    bad = Xr.lagrangian_bound(lo, hi, lam_hi, box_pi(row_wise, row_wise.costs, lo, hi).values)
    good = X.lagrangian_bound(lo, hi, lam_hi, sol.values)
    assert float(bad) > float(good) + 1e-3 and float(good) <= opt, (float(bad), float(good), opt)


def test_support_only_bracket_is_valid():
    rng = np.random.default_rng(11)
    S, A = 2, 2
    P = rng.dirichlet(np.ones(S + 1), size=(S, A))[:, :, :S]
    P[0, 0, 1] = 0.0
    P /= P.sum(axis=2, keepdims=True)
    m = r.RCMDP(transitions=P, costs=rng.uniform(1, 2, (S, A)), constraint_costs=rng.random((S, A)), budget=0.0,
                gamma=0.9, initial=np.ones(S) / S, ambiguity=r.SRectL1Ball([0.5, 0.3], support_only=True))
    pols = _grid(S, np.linspace(0, 1, 41))
    us = np.array([r.robust_evaluate(m, q, which="constraint").value for q in pols[::7]])
    m = m.replace(budget=float(np.quantile(us, 0.5)))
    vals = [r.robust_evaluate(m, q).value for q, u in zip(pols[::7], us) if u <= m.budget]
    ref = r.reference_optimum(m, time_limit=10.0, tol=1e-4)
    msg = f"bracket=[{ref.lower!r}, {ref.upper!r}] grid min={min(vals)!r} {ref.status} {ref.lower_check}"
    assert ref.lower_check.startswith("exact") and ref.lower <= min(vals) + 1e-12, msg
    assert r.verify(m, ref.certificate) and ref.certificate.verdict == "meets", msg


def test_cli_solve_rcmdp_on_srect_model(tmp_path, capsys):
    """``rcmdp solve --method rcmdp`` (the reference bracket) on an s-rectangular model file."""
    m = _tiny(1, 2)
    path = tmp_path / "m.json"
    r.save_model(m, path)
    code = cli.main(["solve", str(path), "--method", "rcmdp", "--time-limit", "10", "--tol", "1e-3", "--json",
                     "--out", str(tmp_path / "pi.json")])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["status"] == "optimal" and out["certified"], out
    opt, _ = _brute_force(m, steps=21, zooms=2)
    assert out["lower"] <= opt + 1e-12 and out["upper"] >= out["lower"], (out, opt)
    pi = r.load_policy(tmp_path / "pi.json")
    assert r.robust_evaluate(m, pi, which="constraint").value <= m.budget + 1e-12
    assert r.robust_evaluate(m, pi).value <= out["upper"] + 1e-12


@pytest.mark.slow
def test_cli_solve_json_stdout_is_clean_in_a_fresh_process(tmp_path):
    """In a fresh process stdout is the JSON alone: HiGHS's banner (printed once per process, at the first
    solver construction) must not reach it."""
    m = _tiny(1, 2)
    path = tmp_path / "m.json"
    r.save_model(m, path)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(r.__file__).parents[1]),
                                                       os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, "-m", "rcmdp_lp", "solve", str(path), "--method", "rcmdp", "--time-limit",
                           "10", "--tol", "1e-3", "--json"], capture_output=True, text=True, env=env, timeout=300)
    out = json.loads(proc.stdout)
    assert proc.returncode == 0 and out["status"] == "optimal" and out["certified"], (out, proc.stderr)
