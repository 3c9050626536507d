"""The certified RCMDP bracket `reference_optimum` and the `rcmdp solve` command (issue 4, items 5-7).

The independent route here is a dense grid over policies evaluated by a
batched robust value iteration written in this file (its own L1 greedy,
vectorised over all grid policies), sharing no code with the library.
"""

from __future__ import annotations

import itertools
import json
import subprocess
import sys

import numpy as np
import pytest

from rcmdp_lp import (
    RCMDP,
    BnBProgress,
    L1Ball,
    evaluate,
    reference_optimum,
    save_model,
    solve_cmdp,
    solve_mdp,
    solve_robust_mdp,
)
from rcmdp_lp.cli import main


# ---------------------------------------------------------------------------
# independent grid evaluation
# ---------------------------------------------------------------------------
def batched_l1_worst(P: np.ndarray, V: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """Row-wise ``argmax {p . V_r : ||p - P_r||_1 <= psi_r}`` for rows with their own value vectors."""
    R, S = P.shape
    r = np.arange(R)
    order = np.argsort(V, axis=1, kind="stable")
    istar = order[:, -1]
    p = P.copy()
    eps = np.minimum(psi / 2.0, 1.0 - p[r, istar])
    p[r, istar] += eps
    remaining = eps.copy()
    for k in range(S - 1):  # remove mass from the lowest values first
        j = order[:, k]
        take = np.minimum(p[r, j], remaining)
        p[r, j] -= take
        remaining -= take
    return p


def grid_robust_values(model: RCMDP, pis: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Robust values at p0 of N policies ``pis`` (N, S, A) by batched robust value iteration (to ~1e-12)."""
    N = pis.shape[0]
    S, A, g = model.S, model.A, model.gamma
    P = np.broadcast_to(model.transitions, (N, S, A, S)).reshape(-1, S)
    psi = np.broadcast_to(model.radius, (N, S, A)).reshape(-1)
    v = np.zeros((N, S))
    for _ in range(20_000):
        V = np.broadcast_to(v[:, None, None, :], (N, S, A, S)).reshape(-1, S)
        K = batched_l1_worst(P, V, psi).reshape(N, S, A, S)
        q = c[None] + g * np.einsum("nsat,nt->nsa", K, v)
        Tv = (pis * q).sum(axis=2)
        if np.max(np.abs(Tv - v)) <= 1e-12 * (1 - g):
            return Tv @ model.initial
        v = Tv
    raise AssertionError("grid robust VI did not converge")


def grid_best(model: RCMDP, n: int) -> tuple[float, np.ndarray]:
    """Best robust cost over the grid {0, 1/(n-1), ..., 1}^S of two-action policies that meet the budget."""
    S = model.S
    g = np.linspace(0.0, 1.0, n)
    first = np.array(list(itertools.product(g, repeat=S)))  # (N, S)
    pis = np.stack([first, 1.0 - first], axis=2)
    u = grid_robust_values(model, pis, model.constraint_costs)
    v = grid_robust_values(model, pis, model.costs)
    ok = u <= model.budget
    assert ok.any(), "no grid policy meets the budget"
    i = int(np.argmin(np.where(ok, v, np.inf)))
    return float(v[i]), pis[i]


def instance(seed: int, S: int = 3, A: int = 2, radius: float = 0.3, frac: float = 0.5, gamma: float = 0.9) -> RCMDP:
    """A random RCMDP whose budget lies between min_pi uhat (frac=0) and uhat of the robust cost optimum (frac=1)."""
    rng = np.random.default_rng(seed)
    m = RCMDP(transitions=rng.dirichlet(np.ones(S), size=(S, A)), costs=rng.uniform(0, 1, (S, A)),
              constraint_costs=rng.uniform(0, 1, (S, A)), budget=0.0, gamma=gamma,
              initial=rng.dirichlet(np.ones(S)), ambiguity=L1Ball(radius))
    umin = solve_robust_mdp(m, which="constraint", certified=False).value
    pi0 = solve_robust_mdp(m, certified=False).policy
    u0 = grid_robust_values(m, pi0[None], m.constraint_costs)[0]
    return m.replace(budget=umin + frac * (u0 - umin))


def check_bracket(m: RCMDP, r, tol: float, n_grid: int) -> None:
    best, best_pi = grid_best(m, n_grid)
    info = (m.to_dict(), r.lower, r.upper, best, best_pi[:, 0].tolist())
    assert r.status == "optimal" and r.gap <= tol, info
    # the grid's best feasible value is an upper bound on OPT >= lower
    assert r.lower <= best + 1e-9, info
    # upper <= OPT + tol <= grid best + tol (the gap closed)
    assert r.upper <= best + tol + 1e-9, info
    # the returned policy: feasible and worth at most `upper` (independent evaluation)
    u = grid_robust_values(m, r.policy[None], m.constraint_costs)[0]
    v = grid_robust_values(m, r.policy[None], m.costs)[0]
    assert u <= m.budget + 1e-10 and v <= r.upper + 1e-10, (info, u, v)
    assert r.certificate.verdict == "meets" and float(r.cost_certificate.upper) <= r.upper


# ---------------------------------------------------------------------------
# the bracket on tiny instances (S <= 3, A = 2)
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, pytest.param(2, marks=pytest.mark.slow), pytest.param(3, marks=pytest.mark.slow)])
def test_bracket_contains_grid_optimum_S3(seed):
    m = instance(seed)
    # these close in a few hundred boxes (1-5 s on an idle core); the limit only guards a loaded machine
    r = reference_optimum(m, time_limit=120, tol=1e-3)
    check_bracket(m, r, 1e-3, 21)


@pytest.mark.parametrize("seed", [1, pytest.param(4, marks=pytest.mark.slow)])
def test_bracket_contains_grid_optimum_S2(seed):
    m = instance(seed, S=2, radius=0.4, frac=0.4)
    r = reference_optimum(m, time_limit=120, tol=1e-3)
    check_bracket(m, r, 1e-3, 101)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(10))
def test_bracket_closes_within_60s_S3(seed):
    m = instance(seed, frac=[0.2, 0.5, 0.8][seed % 3])
    r = reference_optimum(m, time_limit=60, tol=1e-3)
    check_bracket(m, r, 1e-3, 41)


# ---------------------------------------------------------------------------
# special cases with known answers
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_radius_zero_equals_cmdp(seed):
    rng = np.random.default_rng(100 + seed)
    S, A = 4, 3
    m = RCMDP(transitions=rng.dirichlet(np.ones(S), size=(S, A)), costs=rng.uniform(0, 1, (S, A)),
              constraint_costs=rng.uniform(0, 1, (S, A)), budget=0.0, gamma=0.9, initial=rng.dirichlet(np.ones(S)))
    lo = solve_mdp(m, which="constraint").value
    hi = evaluate(m, solve_mdp(m).policy, which="constraint").value
    m = m.replace(budget=lo + 0.5 * (hi - lo))
    c = solve_cmdp(m)
    r = reference_optimum(m, time_limit=120, tol=1e-6)
    assert r.status == "optimal", (r.lower, r.upper, c.value)
    assert abs(r.lower - c.value) <= 1e-6 and abs(r.upper - c.value) <= 1e-6, (r.lower, r.upper, c.value)
    assert evaluate(m, r.policy, which="constraint").value <= m.budget


@pytest.mark.parametrize("seed", [0, 5])
def test_nonbinding_budget_equals_robust_mdp(seed):
    m = instance(seed, S=4, A=3, radius=0.2, frac=1.0)
    m = m.replace(budget=m.budget + 0.1)
    rob = solve_robust_mdp(m)
    r = reference_optimum(m, time_limit=10, tol=1e-6)
    assert r.status == "optimal" and r.boxes == 1 and r.method == "lagrangian", r
    assert abs(r.upper - rob.value) <= 1e-9 and abs(r.lower - rob.value) <= 1e-9, (r.lower, r.upper, rob.value)
    assert r.lam == 0.0
    assert float(rob.certificate.upper) == float(r.cost_certificate.upper)


def test_infeasible_budget():
    m = instance(1)
    umin = solve_robust_mdp(m, which="constraint", certified=False).value
    r = reference_optimum(m.replace(budget=umin - 1e-3), time_limit=5)
    assert r.status == "infeasible" and r.lower == np.inf and r.upper == np.inf and r.gap == 0.0
    assert abs(r.min_constraint - umin) <= 1e-12 and r.certificate.verdict == "violates"
    # just feasible: min uhat itself is a budget that can be met (by the uhat-minimiser)
    r2 = reference_optimum(m.replace(budget=umin), time_limit=1, tol=1e-3)
    assert r2.status != "infeasible"


def test_certificates_verify_and_progress_is_monotone():
    from rcmdp_lp._verify import verify

    m = instance(3)
    seen: list[BnBProgress] = []
    r = reference_optimum(m, time_limit=120, tol=1e-3, progress=seen.append, progress_every=0.01)
    assert verify(m, r.certificate) and verify(m, r.cost_certificate)
    assert r.certificate.which == "constraint" and r.cost_certificate.which == "cost"
    assert r.upper >= float(r.cost_certificate.upper) >= r.upper_float - 1e-12
    assert seen and seen[-1].lower == r.lower and seen[-1].boxes == r.boxes
    lows = [p.lower for p in seen[:-1]]
    assert all(b >= a - 1e-12 for a, b in zip(lows, lows[1:])), lows
    assert all(p.lower <= p.upper for p in seen)


def test_time_limit_is_respected():
    m = instance(7, S=6, A=3, radius=0.3)
    # the first call after installing compiles the numba kernels (~20 s in a fresh venv, documented):
    # warm up on another instance, then time the search itself
    reference_optimum(instance(8, S=6, A=3, radius=0.3), time_limit=0.5, tol=1e-9)
    r = reference_optimum(m, time_limit=0.5, tol=1e-9)
    assert r.status == "time_limit" and r.lower <= r.upper and r.open_boxes > 0, r
    assert r.seconds <= 0.5 + 10, r.seconds  # one box and the final certification may overrun
    r0 = reference_optimum(m, time_limit=5, tol=1e-9, branch=False)
    assert r0.boxes == 1 and r0.status == "incomplete" and r0.lower == r0.lagrangian_lower


def test_errors():
    m = instance(0)
    with pytest.raises(ValueError, match="`model` must be an RCMDP, got str"):
        reference_optimum("m.json")
    with pytest.raises(ValueError, match=r"`time_limit` is -1.0, expected > 0"):
        reference_optimum(m, time_limit=-1.0)
    with pytest.raises(ValueError, match=r"`tol` is 0.0, expected > 0"):
        reference_optimum(m, tol=0.0)
    with pytest.raises(ValueError, match="`progress` must be callable or None, got int"):
        reference_optimum(m, progress=3)
    with pytest.raises(ValueError, match="`branch` must be a bool"):
        reference_optimum(m, branch=1)


# ---------------------------------------------------------------------------
# CLI: rcmdp solve
# ---------------------------------------------------------------------------
@pytest.fixture
def model_file(tmp_path):
    P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.0, 1.0]]])
    m = RCMDP(transitions=P, costs=[[1.0, 2.0], [0.0, 0.5]], constraint_costs=[0.0, 1.0], budget=5.0, gamma=0.9,
              initial=[1.0, 0.0], ambiguity=L1Ball(0.2))
    return m, save_model(m, tmp_path / "m.json")


@pytest.mark.parametrize("args, method", [(["--time-limit", "5"], "mdp"), (["--tol", "1e-3"], "robust"),
                                          (["--time-limit", "2"], "cmdp"), (["--which", "constraint"], "rcmdp"),
                                          (["--which", "cost"], "cmdp")])
def test_cli_solve_refuses_an_option_that_does_not_apply(model_file, capsys, args, method):
    """Regression (new-user review): `--time-limit` with `--method mdp` and `--which` with `rcmdp` were
    accepted and silently ignored (exit 0); like `--mccormick`, they are refused with one line, exit 2."""
    _, path = model_file
    code = main(["solve", str(path), "--method", method, *args])
    err = capsys.readouterr().err.splitlines()
    need = "rcmdp" if args[0] != "--which" else "mdp or robust"
    assert code == 2 and err == [f"rcmdp: error: {args[0]} needs --method {need}, got --method {method}"], err


def test_cli_solve_cmdp_prints_the_policys_own_constraint_value(tmp_path, capsys):
    """Regression (new-user review): with a constraint that costs nothing the text printed the LP's d . x,
    -3.7e-11 on machine replacement; it now prints the returned policy's value (a linear solve), and the
    JSON has both. On the budget the text says by how much the LP's tolerance exceeds it, if it does."""
    P = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.0, 1.0]]])
    for d, budget in (([[0.0, 0.0], [0.0, 0.0]], 1.0), ([[0.0, 1.0], [0.0, 1.0]], 1.0)):
        m = RCMDP(transitions=P, costs=[[1.0, 2.0], [0.0, 0.5]], constraint_costs=d, budget=budget, gamma=0.9,
                  initial=[1.0, 0.0], ambiguity=L1Ball(0.2))
        path = save_model(m, tmp_path / "m.json")
        assert main(["solve", str(path), "--method", "cmdp", "--json"]) == 0
        doc = json.loads(capsys.readouterr().out)
        exact = evaluate(m, np.array(doc["policy"]), which="constraint").value
        assert doc["policy_constraint"] == exact and abs(doc["constraint_value"] - exact) <= 1e-7, doc
        assert main(["solve", str(path), "--method", "cmdp"]) == 0
        text = capsys.readouterr().out
        if not np.any(m.constraint_costs):
            assert exact == 0.0 and "the policy's nominal constraint 0 <= d0 = 1.0," in text, text
        elif exact <= budget:
            assert f"the policy's nominal constraint {exact:.12g} <= d0 = 1.0," in text, text
        else:  # on the budget, above it by the solver's tolerance
            assert exact - budget <= 1e-7 and (f"the policy's nominal constraint {exact:.12g} = d0 + "
                                               f"{exact - budget:.2g} (the solver's tolerance), d0 = 1.0,") in text, text


@pytest.mark.parametrize("method", ["mdp", "cmdp", "robust", "rcmdp"])
def test_cli_solve_json(model_file, tmp_path, capsys, method):
    m, path = model_file
    out = tmp_path / f"pi_{method}.csv"
    tol = ["--tol", "1e-2"] if method == "rcmdp" else []
    code = main(["solve", str(path), "--method", method, "--json", *tol, "--out", str(out)])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0 and doc["status"] == "optimal" and doc["exit_code"] == 0, doc
    from rcmdp_lp import load_policy

    pi = load_policy(out, m)
    assert np.array_equal(pi, np.array(doc["policy"]))
    expect = {"mdp": solve_mdp(m).value, "cmdp": solve_cmdp(m).value, "robust": solve_robust_mdp(m).value}
    if method in expect:
        assert abs(doc["value"] - expect[method]) <= 1e-6, doc
    else:
        assert doc["lower"] <= doc["upper"] <= doc["lower"] + 1e-2 and doc["certified"], doc


def test_cli_solve_text_infeasible_and_bad_input(model_file, tmp_path, capsys):
    m, _ = model_file
    bad = save_model(m.replace(budget=1.0), tmp_path / "inf.json")
    code = main(["solve", str(bad), "--out", str(tmp_path / "x.json")])
    cap = capsys.readouterr()
    assert code == 1 and "INFEASIBLE" in cap.out and "no policy written" in cap.out, cap.out
    assert not (tmp_path / "x.json").exists()
    code = main(["solve", str(bad), "--method", "cmdp"])
    assert code == 1 and "nominal CMDP INFEASIBLE" in capsys.readouterr().out
    code = main(["solve", str(tmp_path / "missing.json")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "missing.json" in err, err
    code = main(["solve", str(bad), "--method", "lp"])
    err = capsys.readouterr().err
    assert code == 2 and "invalid choice" in err and err.count("\n") == 1, err
    code = main(["solve", str(bad), "--time-limit", "0"])
    assert code == 2 and "expected a positive number" in capsys.readouterr().err


def test_cli_solve_progress_lines_subprocess(model_file):
    _, path = model_file
    proc = subprocess.run([sys.executable, "-m", "rcmdp_lp.cli", "solve", str(path), "--tol", "1e-2"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "bracket" in proc.stdout and "status     optimal" in proc.stdout, proc.stdout
    # not a tty: plain progress lines (no carriage returns), the last one is the final report
    assert "\r" not in proc.stderr and proc.stderr.strip().splitlines()[-1].startswith("rcmdp solve:"), proc.stderr


def test_progress_line_overwrites_on_a_tty_and_prints_lines_otherwise():
    import io

    from rcmdp_lp._cli_solve import _ProgressLine

    class TTY(io.StringIO):
        def isatty(self):
            return True

    tty, plain = TTY(), io.StringIO()
    for stream in (tty, plain):
        p = _ProgressLine(stream)
        p(BnBProgress(1.0, float("inf"), float("inf"), 3, 4, 0.5))
        p(BnBProgress(1.5, 2.0, 0.5, 5, 6, 1.0))
        p.close()
    out = tty.getvalue()
    assert out.count("\r") == 2 and out.count("\n") == 1 and out.endswith("\n"), repr(out)
    assert "upper inf" in out and "gap 0.5" in out and "boxes 5 (6 open)" in out, repr(out)
    lines = plain.getvalue().splitlines()
    assert len(lines) == 2 and "\r" not in plain.getvalue() and lines[1].startswith("rcmdp solve:"), lines


@pytest.mark.slow  # about 9-10 s (default suite budget)
def test_candidates_tighten_upper_and_infeasible_ones_are_ignored():
    # a caller's policy (e.g. a solver under test) joins the incumbents: with the search stopped at the root,
    # the upper end can only come from the mixture search or the candidate.
    m = instance(0, S=3)
    best, best_pi = grid_best(m, 21)
    r0 = reference_optimum(m, time_limit=5, branch=False)
    r1 = reference_optimum(m, time_limit=5, branch=False, candidates=[best_pi])
    u_best = grid_robust_values(m, best_pi[None], m.constraint_costs)[0]
    assert u_best <= m.budget
    assert r1.upper <= min(r0.upper, best) + 1e-9, (r0.upper, r1.upper, best)
    assert r1.certificate.verdict == "meets" and r1.lower == pytest.approx(r0.lower, abs=1e-9)
    # an infeasible candidate with a tempting cost is not taken
    greedy = solve_robust_mdp(m, certified=False).policy  # the cost optimum breaks the (binding) budget
    r2 = reference_optimum(m, time_limit=5, branch=False, candidates=[greedy])
    assert r2.upper == pytest.approx(r0.upper, abs=1e-12)
    with pytest.raises(ValueError, match=r"`candidates\[0\]` must have shape \(3, 2\), got shape \(2, 2\)"):
        reference_optimum(m, candidates=[np.full((2, 2), 0.5)])
    with pytest.raises(ValueError, match=r"`candidates` must be a sequence of \(S, A\) policies"):
        reference_optimum(m, candidates=best_pi)


def test_a_refuted_on_budget_candidate_is_repaired_by_a_strictly_feasible_mixture():
    """Re-review: one state, two actions, d0 exactly at the 50/50 mixture (choose_budget's midpoint). The
    mixture on the budget is a candidate whose exact certificate refutes it (d0 is a rounding below its uhat);
    the search stopped on its float value and certified only the pure cheap-constraint action: [0.2875,
    0.4097], "incomplete". The repair certifies the largest strictly feasible mixture beside it. Independent
    route: the closed form, vhat = (1 - t) c0 + t c1 over (1 - gamma) at the largest feasible t."""
    from rcmdp_lp import certify
    from rcmdp_pg.study.budget import choose_budget

    m = RCMDP(transitions=np.ones((1, 2, 1)), costs=[[0.04097352, 0.01652764]],
              constraint_costs=[[0.81327024, 0.91275558]], budget=1e9, gamma=0.9, initial=[1.0],
              ambiguity=L1Ball(0.3))
    m = m.replace(budget=choose_budget(m, 0.5).d0)
    c, d = np.asarray(m.costs)[0], np.asarray(m.constraint_costs)[0]
    t = (m.budget * (1 - m.gamma) - d[0]) / (d[1] - d[0])  # the mixture on the budget, about 0.5
    opt = ((1 - t) * c[0] + t * c[1]) / (1 - m.gamma)
    r = reference_optimum(m, time_limit=10)
    assert r.status == "optimal" and r.check(m), r
    assert r.lower <= opt + 1e-12 and r.upper - opt <= 1e-6 * opt, (r.lower, r.upper, opt)
    assert certify(m, r.policy).verdict == "meets"
