"""The paper's inventory study, end to end, and the same study on the other domains (issue 6).

The paper (Section 4, "Empirical Study") trains three variants of its policy
gradient on inventory management from ``n = 100`` samples per state-action
pair, with ``delta = 0.9`` and ``gamma = 0.99``, and shows the distribution
of returns. It gives neither the figure's data nor the domain's parameters;
docs/domains.md fixes the domain. :func:`run_study` reproduces the study and
strengthens it with the exact tools of :mod:`rcmdp_lp`:

1. **Data.** ``n`` next states per ``(s, a)`` are drawn from the TRUE model
   (``Domain.sample_counts``); the nominal model is the empirical frequencies
   and the ambiguity set the Hoeffding L1 ball of docs/sets.md,
   ``psi = sqrt(2/n * log(S A 2^S / delta))`` with ``delta = 0.9`` put in the
   formula exactly as printed in the paper. Under the usual reading of a
   Hoeffding bound ``delta`` is the failure probability, so ``delta = 0.9``
   is a *smaller* ball than a 90 percent confidence set (which would use
   0.1); we follow the paper's formula (``StudyConfig.delta`` changes it).
2. **Budget.** ``d0`` must bind for the robust problem:
   ``d0 = u_lo + position * (u_hi - u_lo)`` with
   ``u_lo = min_pi uhat^pi(p0)`` (robust policy iteration on the constraint
   cost, :func:`rcmdp_lp.solve_robust_mdp`) and ``u_hi`` the worst-case
   constraint value of the robust-unconstrained optimum (robust policy
   iteration on the cost); ``position = 0.5`` (the midpoint) by default.
3. **Training.** The four variants of :func:`rcmdp_pg.train`
   (non-robust / robust x unconstrained / constrained), and the comparison
   rows of the robust-constrained one (``StudyConfig.compare``), with the *exact*
   gradient (deterministic and much faster than Monte Carlo at
   ``gamma = 0.99``; docs/policy_gradient.md) and the default hyper-parameters of
   :class:`rcmdp_pg.PGConfig` (``StudyConfig.pg = {}``), whose direction
   ``"auto"`` is the softmax natural gradient (policy mirror descent) for
   the exact gradient: a documented deviation from the paper's plain
   gradient, which at ``gamma = 0.99`` stalls far from the optimum in 3000
   iterations (measured on the default data: robust-unconstrained
   ``vhat = -279.6`` with ``direction="gradient"``, optimum ``-290.46``).
   The constrained variants are trained by the epigraph solver (the default
   ``algorithm="auto"``); the paper's Algorithm 1 as printed is the
   comparison row ``robust-constrained@paper`` (``algorithm="paper"``, Monte
   Carlo, the library's step constants).
4. **Evaluation** of every policy: (a) the distribution of discounted
   returns (``return = -discounted cost``) on the TRUE model over
   ``episodes`` simulated episodes of length ``T`` (truncation error at most
   ``gamma^T / (1 - gamma) * max|c|``, recorded), with common random numbers
   across the policies; (b) exact nominal, true and worst-case values of the
   cost and of the constraint, and the certified verdict
   ``uhat^pi(p0) <= d0`` (:func:`rcmdp_lp.certify`); (c) inventory only: the
   nine demand shifts of docs/domains.md (exact values under the shifted
   true models); (d) the fraction of ``posterior_models`` plausible models,
   drawn from the posterior ``Dirichlet(counts + prior)`` of every row, under
   which the policy meets ``d0`` (exact values per model); (e) the certified
   reference bracket of the RCMDP optimum (:func:`rcmdp_lp.reference_optimum`).
5. **Outputs** (``out_dir``, every file name prefixed by the domain): the
   return figure, the constraint figure, the table (markdown and CSV), the
   saved policies, the estimated and true models, the certificates, the raw
   simulated returns (``.npz``) and a JSON of all numbers.

References
----------
The paper, Section 4 (and Sections 2-3 for the model and Algorithm 1);
docs/sets.md, docs/certificates.md, docs/reference.md, docs/policy_gradient.md and docs/domains.md.
"""

from __future__ import annotations

from ._common import COLORS, DEFAULT_PG, DOMAIN_DEFAULTS, DOMAIN_NAMES, DOMAIN_PG, DOMAIN_QUICK, LABELS
from .budget import BudgetChoice, budget_grid, choose_budget, nominal_range
from .budget_sweep import BudgetSweepResult, budget_sweep, budget_sweep_specs
from .config import ALGORITHM_LABELS, COMPARE_ALGORITHMS, DEFAULT_CONFIG, QUICK_CONFIG, StudyConfig, default_config
from .outputs import _jsonable
from .posterior import edge_transitions, posterior_transitions
from .progress import _Progress
from .reports import Claim, StudyResult, VariantReport, _certify_fn, _fmt, _verify_fn
from .run import run_study, study_data
from .simulation import batch_policy_values, simulate_returns
from .stats import mean_ci, wilson_ci

__all__ = [
    "StudyConfig",
    "StudyResult",
    "VariantReport",
    "BudgetChoice",
    "Claim",
    "DEFAULT_CONFIG",
    "QUICK_CONFIG",
    "DOMAIN_NAMES",
    "run_study",
    "study_data",
    "choose_budget",
    "simulate_returns",
    "posterior_transitions",
    "batch_policy_values",
    "default_config",
    "COMPARE_ALGORITHMS",
    "budget_grid",
    "nominal_range",
    "edge_transitions",
    "mean_ci",
    "wilson_ci",
    "budget_sweep",
    "budget_sweep_specs",
    "BudgetSweepResult",
]
