"""The study layer's rounding tolerances are relative to the data (re-review of the absolute floors' removal).

Each helper is checked at its edges: a budget at 0, negative budgets, infinite ends, units scaled by powers
of two (independent route: the same decision on the unscaled data).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rcmdp_lp import RCMDP, L1Ball
from rcmdp_pg.study._common import _meets_rounding
from rcmdp_pg.study.budget import choose_budget
from rcmdp_pg.study.run import _within_bracket


def test_meets_rounding_edges():
    # a rounding above the budget is met, a real excess is not, in any units and for negative budgets
    for k in (1.0, 2.0 ** -40, 2.0 ** 30):
        for b in (3.0, -3.0):
            assert _meets_rounding((b + 1e-14 * abs(b)) * k, b * k)
            assert not _meets_rounding((b + 1e-6 * abs(b)) * k, b * k)
    # the old rule, budget (1 + 1e-9) + 1e-9, moved the threshold the wrong way for a negative budget
    assert not _meets_rounding(-1.0 + 1e-8, -1.0)
    # a budget at 0: the constraint's other values give the rounding its size ...
    assert _meets_rounding(1e-17, 0.0, 0.5, 2.0) and not _meets_rounding(1e-6, 0.0, 0.5, 2.0)
    # ... and without them only an exact 0 meets it
    assert _meets_rounding(0.0, 0.0) and not _meets_rounding(1e-17, 0.0)
    # an infinite budget is met by every number; non-finite scales are ignored; NaN never meets
    assert _meets_rounding(5.0, math.inf) and _meets_rounding(1e300, math.inf)
    assert _meets_rounding(1e-17, 0.0, math.inf, 1.0) and not _meets_rounding(math.nan, 1.0)


def _model(scale_c=1.0):
    rng = np.random.default_rng(0)
    S, A = 3, 2
    return RCMDP(transitions=rng.dirichlet(np.ones(S), size=(S, A)), costs=rng.random((S, A)) * scale_c,
                 constraint_costs=rng.random((S, A)), budget=1.0, gamma=0.9, initial=np.ones(S) / S,
                 ambiguity=L1Ball(0.3))


def test_within_bracket_edges():
    m = _model()
    assert _within_bracket(5.0, (5.0, 6.0), m) and _within_bracket(6.0 + 1e-12, (5.0, 6.0), m)
    assert not _within_bracket(6.0 + 1e-6, (5.0, 6.0), m) and not _within_bracket(5.0 - 1e-6, (5.0, 6.0), m)
    # no feasible policy found (upper = inf): a value below the proven lower end is still outside
    assert not _within_bracket(3.0, (5.0, math.inf), m) and _within_bracket(7.0, (5.0, math.inf), m)
    # a bracket at 0: the data's scale sizes the rounding, in any units
    for k in (1.0, 2.0 ** -40, 2.0 ** 30):
        mk = _model(k)
        assert _within_bracket(1e-14 * k, (0.0, 0.0), mk) and not _within_bracket(1e-5 * k, (0.0, 0.0), mk)


@pytest.mark.parametrize("k, shift", [(2.0 ** -40, 0.0), (2.0 ** 30, 0.0), (1.0, -5.0)])
def test_binds_is_unit_free(k, shift):
    m = _model()
    base = choose_budget(m)
    mk = m.replace(constraint_costs=np.asarray(m.constraint_costs) * k + shift)
    other = choose_budget(mk)
    assert base.binds and other.binds == base.binds, (k, shift, other)
    const = m.replace(constraint_costs=np.full((3, 2), 0.7 * k))  # every policy has the same uhat
    assert not choose_budget(const).binds


def test_clearly_above_is_a_tie_within_rounding_in_any_units():
    """Regression (scientific review): Garnet's claim 1 "held" because the non-robust unconstrained return
    2.831044963822787 was below the robust one's ...799 by 1.2e-14 the other way round, the same policy to
    2e-13; a strict ``>`` decided the claim on rounding noise. Within ``1e-9 (|a| + |b|)`` it is a tie, and a
    tie is not "higher", in any units and for negative returns."""
    from rcmdp_pg.study._common import _clearly_above

    for k in (1.0, 2.0 ** -40, 2.0 ** 30):
        for a in (2.831044963822799, -2.831044963822799):
            tie = a - 1.2e-14 * math.copysign(1.0, a)
            assert not _clearly_above(a * k, tie * k) and not _clearly_above(tie * k, a * k)
            assert _clearly_above((a + 1e-6 * abs(a)) * k, a * k)  # a real difference is one
    assert _clearly_above(3.0, 1.0, 2.0) and not _clearly_above(3.0, 1.0, 3.0)  # above every other
    assert not _clearly_above(math.nan, 1.0) and not _clearly_above(1.0, math.nan)
    assert not _clearly_above(0.0, 0.0)


def test_claims_count_a_tie_as_not_higher():
    """The three places that judge the paper's claims 1 and 2 (the study's claims, the budget sweep's shares,
    the seed sweep's rows) use the same tie rule: the evidence names the tie."""
    from types import SimpleNamespace

    from rcmdp_pg._sweep import SweepResult
    from rcmdp_pg.study.reports import _claims

    ret = 2.831044963822799

    def rep(row, variant, r, alg="lagrangian"):
        return SimpleNamespace(row=row, variant=variant, algorithm=alg, true_cost=-r, sim_mean=r, sim_se=0.0,
                               robust_cost=-r, verdict="meets", constraint_bracket=(1.0, 1.0),
                               true_constraint=1.0, posterior_meets=1.0, edge_meets=1.0)

    reports = (rep("nonrobust-unconstrained", "nonrobust-unconstrained", ret - 1.2e-14),
               rep("robust-unconstrained", "robust-unconstrained", ret),
               rep("robust-constrained", "robust-constrained", ret * (1 - 1e-15), "epigraph"))
    by = {c.name: c for c in _claims(reports, SimpleNamespace(d0=1.0))}
    c1, c2 = by["nonrobust_higher_return"], by["robust_constrained_beats_robust_unconstrained"]
    assert not c1.holds and "(a tie)" in c1.evidence, c1
    assert not c2.holds and "(a tie)" in c2.evidence, c2
    # one clear difference: holds, no tie named
    reports2 = reports[:1] + (rep("robust-unconstrained", "robust-unconstrained", ret - 1.0),) + reports[2:]
    by2 = {c.name: c for c in _claims(reports2, SimpleNamespace(d0=1.0))}
    assert by2["robust_constrained_beats_robust_unconstrained"].holds
    assert "(a tie)" not in by2["robust_constrained_beats_robust_unconstrained"].evidence

    def rec(variant, r):
        return {"spec": {"domain": "garnet", "seed": 0, "variant": variant}, "true_cost": -r, "verdict": "meets"}

    sr = SweepResult(records=(rec("nonrobust-unconstrained", ret - 1.2e-14), rec("robust-unconstrained", ret),
                              rec("robust-constrained", ret)),
                     computed=(), skipped=(), backend="serial", out_dir=".", seconds=0.0)
    (row,) = sr.claims_rows()
    assert not row["nonrobust_higher_return"] and not row["rc_beats_ru"], row
