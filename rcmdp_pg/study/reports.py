"""Results of a study: :class:`VariantReport`, :class:`Claim`, :class:`StudyResult` (tables, JSON, self-check) and the claims."""

from __future__ import annotations

import csv
import io
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Callable

import numpy as np

from rcmdp_lp import evaluate, robust_evaluate

from ._common import LABELS, _clearly_above, _meets_rounding
from .budget import BudgetChoice
from .config import StudyConfig

__all__ = ["VariantReport", "Claim", "StudyResult"]


@dataclass(frozen=True)
class VariantReport:
    """Every number measured for one trained policy (costs; a return is ``-cost``).

    Attributes
    ----------
    variant : str
    policy : ndarray, shape (S, A)
    lam : float
        Final multiplier of the training (0 for unconstrained variants).
    train_seconds : float
    train_status : str
    nominal_cost, true_cost, robust_cost : float
        ``v^pi(p0)`` under the estimated nominal, the TRUE model, and the
        worst case over the ambiguity set (adversary policy iteration).
    nominal_constraint, true_constraint, robust_constraint : float
        The same for the constraint cost.
    cost_bracket : tuple of float
        Certified ``[lower, upper]`` of ``robust_cost`` (``certify(which="cost")``).
    constraint_bracket : tuple of float
        Certified ``[lower, upper]`` of ``robust_constraint``.
    verdict : str
        Certified ``"meets"`` / ``"violates"`` of ``uhat^pi(p0) <= d0``;
        ``"unavailable"`` if the certificate module is missing.
    meets_float : bool
        ``robust_constraint <= d0`` in float.
    sim_mean, sim_std, sim_se : float
        Mean, standard deviation and standard error of the simulated discounted
        RETURNS (``-G``) on the true model.
    sim_constraint_mean : float
        Mean simulated discounted constraint total.
    posterior_meets : float
        Fraction of posterior models with ``v^pi_K(d)(p0) <= d0``.
    posterior_constraint_mean, posterior_constraint_q05, posterior_constraint_q95 : float
    posterior_cost_mean : float
    shifts : tuple of dict
        Inventory only: per demand shift ``mean``, ``std``, ``true_cost``,
        ``true_constraint``, ``meets``.
    name : str
        The row's name: the variant for the default rows,
        ``"<variant>@<algorithm>"`` for the comparison rows (empty: the variant).
    algorithm : str
        The training algorithm (``"epigraph"``, ``"lagrangian"``, ``"paper"``,
        ``"paper-separate"``).
    train_budget : float
        The ``d0`` the row trained against (the nominal-scale budget for the
        non-robust constrained baseline).
    optimality : dict
        Robust-constrained rows: :func:`rcmdp_pg.check_optimality` against the
        reference bracket: ``ok``, ``feasible``, ``stationary``, ``vhat_upper``
        (certified upper bound of ``vhat``), ``gap`` (relative gap of
        ``vhat_upper`` to the bracket's lower end), ``failures``.
    edge_meets, edge_others_meets, edge_random_meets : float
        Fractions of the edge-of-the-set models (:func:`edge_transitions`:
        all of them; the worst cases of every trained row; the random extreme
        points) under which the policy's constraint value meets ``d0``.
    edge_constraint_max : float
        The largest constraint value over the edge models.
    d0 : float
        The study's (robust) budget.
    """

    variant: str
    policy: np.ndarray
    lam: float
    train_seconds: float
    train_status: str
    nominal_cost: float
    true_cost: float
    robust_cost: float
    nominal_constraint: float
    true_constraint: float
    robust_constraint: float
    cost_bracket: tuple
    constraint_bracket: tuple
    verdict: str
    meets_float: bool
    sim_mean: float
    sim_std: float
    sim_se: float
    sim_constraint_mean: float
    posterior_meets: float
    posterior_constraint_mean: float
    posterior_constraint_q05: float
    posterior_constraint_q95: float
    posterior_cost_mean: float
    shifts: tuple = ()
    name: str = ""
    algorithm: str = ""
    train_budget: float = math.nan
    optimality: dict = field(default_factory=dict)
    edge_meets: float = math.nan
    edge_others_meets: float = math.nan
    edge_random_meets: float = math.nan
    edge_constraint_max: float = math.nan
    d0: float = math.nan

    @property
    def row(self) -> str:
        """The row's name (``name``, or the variant when empty)."""
        return self.name or self.variant

    @property
    def label(self) -> str:
        """Human-readable row label."""
        from .config import ALGORITHM_LABELS

        base = LABELS.get(self.variant, self.variant)
        if "@" in self.row:
            return f"{base}, {ALGORITHM_LABELS.get(self.algorithm, self.algorithm)}"
        return base

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["policy"] = np.asarray(self.policy).tolist()
        d["cost_bracket"] = list(self.cost_bracket)
        d["constraint_bracket"] = list(self.constraint_bracket)
        d["shifts"] = [dict(s) for s in self.shifts]
        return d

    @property
    def shifts_meeting(self) -> float:
        """Fraction of the demand shifts under which the true constraint value meets ``d0`` (nan if none)."""
        return float(np.mean([s["meets"] for s in self.shifts])) if self.shifts else math.nan

    @property
    def shifts_mean_return(self) -> float:
        """Mean over the demand shifts of the exact expected return ``-true_cost`` (nan if none)."""
        return float(np.mean([-s["true_cost"] for s in self.shifts])) if self.shifts else math.nan


@dataclass(frozen=True)
class Claim:
    """One of the paper's claims, measured: ``holds`` and the numbers behind it."""

    name: str
    statement: str
    holds: bool
    evidence: str
    algorithm: str = ""


#: Table columns: (CSV key, markdown header, function of (VariantReport, StudyResult)).
_COLUMNS: list[tuple[str, str, Callable[[VariantReport], Any]]] = [
    ("variant", "variant", lambda r: r.row),
    ("algorithm", "algorithm", lambda r: r.algorithm),
    ("sim_return_mean", "return, true model (simulated mean)", lambda r: r.sim_mean),
    ("sim_return_se", "s.e.", lambda r: r.sim_se),
    ("true_return", "return, true model (exact)", lambda r: -r.true_cost),
    ("nominal_return", "return, nominal", lambda r: -r.nominal_cost),
    ("worst_case_return", "return, worst case", lambda r: -r.robust_cost),
    ("nominal_constraint", "constraint, nominal", lambda r: r.nominal_constraint),
    ("true_constraint", "constraint, true", lambda r: r.true_constraint),
    ("worst_case_constraint", "constraint, worst case", lambda r: r.robust_constraint),
    ("certified_constraint_upper", "certified upper bound", lambda r: r.constraint_bracket[1]),
    ("verdict", "certified verdict vs d0", lambda r: r.verdict),
    ("certified_worst_case_cost_upper", "certified worst-case cost (upper)", lambda r: r.cost_bracket[1]),
    ("gap_to_reference", "gap to reference lower end", lambda r: _gap(r.optimality)),
    ("optimality_ok", "optimality test", lambda r: _opt_word(r.optimality)),
    ("posterior_meets", "posterior models meeting d0", lambda r: r.posterior_meets),
    ("edge_meets", "edge models meeting d0", lambda r: r.edge_meets),
    ("edge_random_meets", "random extreme points meeting d0", lambda r: r.edge_random_meets),
    ("true_meets", "true model meets d0", lambda r: bool(r.true_constraint <= r.d0)),
    ("train_budget", "budget trained against", lambda r: r.train_budget),
    ("nominal_meets_train_budget", "nominal value meets it", lambda r: "n/a" if not math.isfinite(r.train_budget)
     else _meets_rounding(r.nominal_constraint, r.train_budget, r.robust_constraint, r.true_constraint)),
    ("posterior_constraint_mean", "posterior mean constraint", lambda r: r.posterior_constraint_mean),
    ("shifts_meeting", "demand shifts meeting d0", lambda r: r.shifts_meeting),
    ("shifts_mean_return", "mean return over shifts", lambda r: r.shifts_mean_return),
    ("lam", "lambda", lambda r: r.lam),
]


def _gap(o: dict) -> float:
    g = o.get("gap")
    return math.nan if g is None else float(g)


def _opt_word(o: dict) -> str:
    if not o:
        return "n/a"
    return "passes" if o.get("ok") else "fails"


def _fmt(x: Any) -> str:
    if isinstance(x, str):
        return x
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    x = float(x)
    if math.isnan(x):
        return "n/a"
    if abs(x) >= 100:
        return f"{x:.1f}"
    return f"{x:.3f}" if abs(x) >= 0.1 or x == 0 else f"{x:.3g}"


@dataclass(frozen=True, eq=False)
class StudyResult:
    """The outcome of :func:`run_study` (every number is also in the JSON file).

    Attributes
    ----------
    config : StudyConfig
    domain_params : dict
        The builder's parameters of the true model.
    budget : BudgetChoice
    radius : float
        The Hoeffding L1 radius of every row.
    variants : tuple of VariantReport
    reference : dict
        ``lower``, ``upper``, ``gap``, ``status``, ``method``, ``seconds`` of
        :func:`rcmdp_lp.reference_optimum` on the estimated model with budget
        ``d0`` (a bracket on ``min vhat s.t. uhat <= d0``), and
        ``pg_robust_cost`` / ``pg_gap_to_lower`` / ``pg_algorithm`` for the
        robust-constrained row's policy (the row named ``robust-constrained``,
        trained by ``pg_algorithm``); ``status = "skipped"`` when not run.
    simulation : dict
        ``episodes``, ``horizon``, ``truncation_bound``, ``seed``.
    claims : tuple of Claim
    files : dict of str to str
        Output paths by role (empty when ``out_dir`` was None).
    timings : dict of str to float
        Seconds per stage.
    seconds : float
    method : str
        How the numbers were obtained.
    """

    config: StudyConfig
    domain_params: dict
    budget: BudgetChoice
    radius: float
    variants: tuple
    reference: dict
    simulation: dict
    claims: tuple
    files: dict
    timings: dict
    seconds: float
    method: str

    def report(self, variant: str) -> VariantReport:
        """The :class:`VariantReport` of ``variant``."""
        for r in self.variants:
            if r.row == variant:
                return r
        for r in self.variants:
            if r.variant == variant:
                return r
        raise ValueError(f"`variant` must be one of {[r.row for r in self.variants]}, got {variant!r}")

    def table_rows(self) -> list[dict[str, Any]]:
        """One dict per variant with the table's columns (full precision)."""
        return [{k: fn(r) for k, _, fn in _COLUMNS} for r in self.variants]

    def table_csv(self) -> str:
        """The table as CSV (``repr`` floats: they round-trip exactly)."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow([k for k, _, _ in _COLUMNS])
        for row in self.table_rows():
            w.writerow([v if isinstance(v, str) else repr(float(v)) for v in row.values()])
        return buf.getvalue()

    def table_markdown(self) -> str:
        """The table as GitHub markdown, with a caption line giving ``d0`` and the reference bracket."""
        heads = [h for _, h, _ in _COLUMNS]
        lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
        for r in self.variants:
            cells = [r.label] + [_fmt(fn(r)) for _, _, fn in _COLUMNS[1:]]
            lines.append("| " + " | ".join(cells) + " |")
        b, ref = self.budget, self.reference
        cap = (f"Domain {self.config.domain} ({_params_short(self.domain_params)}), n = {self.config.n} samples per "
               f"(s, a), delta = {self.config.delta} (paper's formula), L1 radius {self.radius:.4f}, "
               f"gamma = {self.domain_params.get('gamma')}. Budget d0 = {b.d0:.4f} (midpoint-rule position "
               f"{b.position} between min_pi uhat = {b.u_lo:.4f} and the robust-unconstrained optimum's "
               f"uhat = {b.u_hi:.4f}); the non-robust constrained baseline trains against the same rule on the nominal "
               f"scale, {b.nominal_d0:.4f} (between {b.nominal_lo:.4f} and {b.nominal_hi:.4f}). Returns are -(discounted cost); constraint values are discounted "
               f"constraint costs. Simulation: {self.simulation['episodes']} episodes of "
               f"T = {self.simulation['horizon']} steps (truncation <= {self.simulation['truncation_bound']:.2g}).")
        if ref.get("status") != "skipped":
            cap += (f" Reference bracket of the RCMDP optimum (worst-case cost): [{ref['lower']:.4f}, "
                    f"{ref['upper']:.4f}] ({ref['status']})")
            if "pg_robust_cost" in ref:
                who = f"robust-constrained row ({ref['pg_algorithm']})" if "pg_algorithm" in ref else "robust-constrained row"
                cap += f"; {who}: {ref['pg_robust_cost']:.4f}"
            if "policy_true_return" in ref:
                cap += (f"; the reference's certified policy has true-model return {ref['policy_true_return']:.4f} "
                        f"and worst-case constraint {ref['policy_worst_case_constraint']:.4f} "
                        f"({ref['policy_verdict']} d0)")
            cap += "."
        return "\n".join(lines) + "\n\n" + cap + "\n"

    def short_table_markdown(self) -> str:
        """The terminal summary of ``rcmdp demo`` / ``rcmdp study``: nine columns and a two-line caption.

        Per row: the variant, its algorithm, the exact return on the true model,
        the worst-case return, the worst-case constraint value, the certified
        verdict against ``d0``, the gap to the reference, the optimality test
        and the fraction of posterior models meeting ``d0``. The full table
        (:meth:`table_markdown`, 25 columns) is written to the output directory.
        """
        cols = [("variant", lambda r: r.label),
                ("algorithm", lambda r: r.algorithm),
                ("return, true (exact)", lambda r: _fmt(-r.true_cost)),
                ("return, worst case", lambda r: _fmt(-r.robust_cost)),
                ("constraint, worst case", lambda r: _fmt(r.robust_constraint)),
                ("certified vs d0", lambda r: r.verdict),
                ("gap to reference", lambda r: "n/a" if math.isnan(_gap(r.optimality))
                 else f"{100 * _gap(r.optimality):.3g}%"),
                ("optimality test", lambda r: _opt_word(r.optimality)),
                ("posterior meeting d0", lambda r: f"{100 * r.posterior_meets:.0f}%")]
        lines = ["| " + " | ".join(h for h, _ in cols) + " |", "|" + "---|" * len(cols)]
        for r in self.variants:
            lines.append("| " + " | ".join(fn(r) for _, fn in cols) + " |")
        b, ref = self.budget, self.reference
        cap = (f"{self.config.domain} ({_params_short(self.domain_params)}), n = {self.config.n}, "
               f"L1 radius {self.radius:.4f}, budget d0 = {b.d0:.4f}.")
        if ref.get("status") != "skipped":
            cap += (f" Reference bracket of the optimum (worst-case cost): [{ref['lower']:.4f}, {ref['upper']:.4f}] "
                    f"({ref['status']}).")
        return "\n".join(lines) + "\n\n" + cap + "\n"

    def claims_markdown(self, evidence: bool = True) -> str:
        """The paper's claims as a markdown list: holds / does not hold, with the evidence (``evidence=True``)."""
        out = []
        for c in self.claims:
            tail = f" ({c.evidence})" if evidence else ""
            out.append(f"- **{'holds' if c.holds else 'does NOT hold'}**: {c.statement}{tail}")
        return "\n".join(out) + "\n"

    def to_dict(self) -> dict[str, Any]:
        """Every number, JSON-ready."""
        return {
            "format": "rcmdp-study-v1",
            "config": self.config.to_dict(),
            "domain_params": self.domain_params,
            "budget": asdict(self.budget),
            "radius": self.radius,
            "variants": [r.to_dict() for r in self.variants],
            "table": self.table_rows(),
            "reference": self.reference,
            "simulation": self.simulation,
            "claims": [asdict(c) for c in self.claims],
            "files": self.files,
            "timings": self.timings,
            "seconds": self.seconds,
            "method": self.method,
        }

    def check(self, tol: float = 1e-9) -> list[str]:
        """Recompute the exact table numbers from the saved files; returns the discrepancies (empty: all agree).

        Reloads the saved policies and models (``files``), recomputes the
        nominal, true and worst-case values with :func:`rcmdp_lp.evaluate` /
        :func:`rcmdp_lp.robust_evaluate`, re-reads the CSV, and verifies the
        saved constraint certificates with :func:`rcmdp_lp.verify`
        (tolerance ``tol`` relative to the larger of ``|value|`` and a
        thousandth of the value scale ``(max - min) / (1 - gamma)`` of its cost).
        """
        from rcmdp_lp import load_model, load_policy

        if not self.files:
            return ["no files were written (out_dir=None)"]
        fails: list[str] = []
        est = load_model(self.files["model_estimated"])
        true = load_model(self.files["model_true"])
        rows = {r["variant"]: r for r in csv.DictReader(io.StringIO(Path(self.files["table_csv"]).read_text()))}
        verify = _verify_fn()
        from rcmdp_lp._certify import Certificate
        from rcmdp_lp._firstorder import value_floor

        floor = {"c": value_floor(est), "d": value_floor(est, est.constraint_costs)}

        for rep in self.variants:
            pi = load_policy(self.files[f"policy:{rep.row}"], est)
            row = rows.get(rep.row)
            if row is None:
                fails.append(f"{rep.row}: missing from the CSV")
                continue
            checks = {
                "nominal_return": -evaluate(est, pi).value,
                "true_return": -evaluate(true, pi).value,
                "worst_case_return": -robust_evaluate(est, pi, method="pi").value,
                "nominal_constraint": evaluate(est, pi, which="constraint").value,
                "true_constraint": evaluate(true, pi, which="constraint").value,
                "worst_case_constraint": robust_evaluate(est, pi, which="constraint", method="pi").value,
            }
            for k, v in checks.items():
                got = float(row[k])
                if not abs(got - v) <= tol * max(abs(v), floor["d" if k.endswith("constraint") else "c"]):
                    fails.append(f"{rep.row}: {k} table {got!r} vs recomputed {v!r}")
            key = f"certificate:{rep.row}"
            if key in self.files and verify is not None:
                cert = Certificate.from_json(Path(self.files[key]).read_text())
                if not verify(est, cert):
                    fails.append(f"{rep.row}: saved constraint certificate does not verify")
                if cert.verdict != row["verdict"]:
                    fails.append(f"{rep.row}: verdict {row['verdict']!r} vs certificate {cert.verdict!r}")
        return fails


def _params_short(p: dict) -> str:
    keys = [k for k in ("S", "A", "ages", "branching", "demand_mean", "demand_std", "seed") if k in p]
    return ", ".join(f"{k} = {p[k]:.4g}" if isinstance(p[k], float) else f"{k} = {p[k]}" for k in keys)


def _certify_fn():
    try:
        from rcmdp_lp import certify
    except ImportError:
        return None
    return certify


def _verify_fn():
    try:
        from rcmdp_lp import verify
    except ImportError:
        return None
    return verify


def _claims(reports: tuple, budget: BudgetChoice) -> list[Claim]:
    """The paper's three claims, evaluated for every robust-constrained row (one per algorithm).

    The default row's claims keep the plain names; a comparison row's claims
    are named ``<claim>[<algorithm>]``.
    """
    r = {x.row: x for x in reports}
    nu, ru = r.get("nonrobust-unconstrained"), r.get("robust-unconstrained")
    out: list[Claim] = []
    for rc in (x for x in reports if x.variant == "robust-constrained"):
        tag = "" if rc.row == "robust-constrained" else f"[{rc.algorithm}]"
        who = f"the robust-constrained policy ({rc.algorithm})"
        if nu and ru:
            a, b, c = -nu.true_cost, -ru.true_cost, -rc.true_cost
            holds = _clearly_above(a, b, c)
            gaps = [100 * (a - x) / abs(a) for x in (b, c)]
            slight = "; both gaps are slight (<= 10%)" if max(gaps) <= 10 else (
                "; the direction holds but a gap above 10% is not 'slight'" if holds else "")
            if not _clearly_above(a, b) and not _clearly_above(b, a):
                slight += "; the non-robust and robust unconstrained returns are equal to rounding (a tie)"
            out.append(Claim(
                "nonrobust_higher_return" + tag,
                f"the non-robust unconstrained policy has a (slightly) higher expected return on the true model than "
                f"the robust-unconstrained policy and {who}",
                bool(holds),
                f"exact expected returns on the true model: non-robust unconstrained {a:.3f}, robust unconstrained "
                f"{b:.3f} ({100 * (a - b) / abs(a):.1f}% lower), robust constrained {c:.3f} "
                f"({100 * (a - c) / abs(a):.1f}% lower); simulated {nu.sim_mean:.2f}, {ru.sim_mean:.2f}, "
                f"{rc.sim_mean:.2f} (s.e. {nu.sim_se:.2f}, {ru.sim_se:.2f}, {rc.sim_se:.2f}){slight}", rc.algorithm))
        if ru:
            b, c = -ru.true_cost, -rc.true_cost
            out.append(Claim(
                "robust_constrained_beats_robust_unconstrained" + tag,
                f"{who} has a higher expected return than the robust-unconstrained one",
                bool(_clearly_above(c, b)),
                f"exact expected returns on the true model: robust constrained {c:.3f}, robust unconstrained "
                f"{b:.3f}; worst-case returns {-rc.robust_cost:.3f} and {-ru.robust_cost:.3f}"
                + ("" if _clearly_above(c, b) or _clearly_above(b, c) else "; equal to rounding (a tie)"), rc.algorithm))
        out.append(Claim(
            "robust_constrained_meets_budget" + tag,
            f"{who} meets the budget in the worst case",
            rc.verdict == "meets",
            f"certified worst-case constraint value in [{rc.constraint_bracket[0]:.6g}, "
            f"{rc.constraint_bracket[1]:.6g}] vs d0 = {budget.d0:.6g}: {rc.verdict}; true-model value "
            f"{rc.true_constraint:.4g}; posterior models meeting d0: {100 * rc.posterior_meets:.1f}%; edge-of-set "
            f"models meeting d0: {100 * rc.edge_meets:.1f}%", rc.algorithm))
    return out
