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
   (non-robust / robust x unconstrained / constrained) with the *exact*
   gradient (deterministic and much faster than Monte Carlo at
   ``gamma = 0.99``; docs/policy_gradient.md) and the default hyper-parameters of
   :class:`rcmdp_pg.PGConfig` (``StudyConfig.pg = {}``), whose direction
   ``"auto"`` is the softmax natural gradient (policy mirror descent) for
   the exact gradient: a documented deviation from the paper's plain
   gradient, which at ``gamma = 0.99`` stalls far from the optimum in 3000
   iterations (measured on the default data: robust-unconstrained
   ``vhat = -279.6`` with ``direction="gradient"``, optimum ``-290.46``;
   robust-constrained ``-115.3`` against a certified optimum in
   ``[-257.4, -254.4]``). The paper's
   Monte Carlo Algorithm 1 is available with ``gradient="monte-carlo"``.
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

import csv
import io
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from rcmdp_lp import RCMDP, estimate, evaluate, robust_evaluate
from rcmdp_lp import domains as _domains
from rcmdp_lp._validation import as_rng, check_choice

from ._config import GRADIENTS, VARIANTS, PGConfig, resolve_horizon
from ._train import train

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
    "choose_budget",
    "simulate_returns",
    "posterior_transitions",
    "batch_policy_values",
    "default_config",
]

#: Domain names accepted by :class:`StudyConfig` (``"river-swim"`` spellings are normalised).
DOMAIN_NAMES = ("inventory", "river_swim", "machine_replacement", "garnet")

#: Builder arguments of each domain in the full study and in the quick one.
DOMAIN_DEFAULTS: dict[str, dict[str, Any]] = {
    "inventory": {"S": 20},
    "river_swim": {},
    "machine_replacement": {},
    "garnet": {"S": 20, "A": 4, "branching": 4, "rng": 1},
}
DOMAIN_QUICK: dict[str, dict[str, Any]] = {
    "inventory": {"S": 8},
    "river_swim": {},
    "machine_replacement": {},
    "garnet": {"S": 8, "A": 3, "branching": 3, "rng": 1},
}

#: PGConfig fields of the study: none, i.e. the package defaults of :class:`rcmdp_pg.PGConfig`
#: (module docstring, point 3).
DEFAULT_PG: dict[str, Any] = {}
#: Per-domain replacements of :data:`DEFAULT_PG` (none: every domain uses the package defaults, so the
#: study reports what the toolkit does out of the box, including where the Lagrangian PG stalls).
DOMAIN_PG: dict[str, dict[str, Any]] = {}

LABELS = {
    "nonrobust-unconstrained": "non-robust unconstrained",
    "robust-unconstrained": "robust unconstrained",
    "robust-constrained": "robust constrained",
    "nonrobust-constrained": "non-robust constrained",
}
COLORS = {
    "nonrobust-unconstrained": "#1f77b4",
    "robust-unconstrained": "#ff7f0e",
    "robust-constrained": "#2ca02c",
    "nonrobust-constrained": "#9467bd",
}


def _norm_domain(name: Any) -> str:
    """The canonical (underscore) spelling of a domain name; hyphens are accepted on input."""
    if not isinstance(name, str):
        raise ValueError(f"`domain` must be one of {', '.join(DOMAIN_NAMES)}, got {name!r}")
    key = name.strip().replace("-", "_")
    if key not in DOMAIN_NAMES:
        raise ValueError(f"`domain` must be one of {', '.join(DOMAIN_NAMES)} (hyphens accepted, e.g. "
                         f"river-swim), got {name!r}")
    return key


def _check_domain_kwargs(domain: str, kwargs: dict) -> None:
    """The builder of ``domain`` must accept ``kwargs`` (names only; the builder checks the values)."""
    import inspect

    bad = sorted(str(k) for k in kwargs if not isinstance(k, str))
    if bad:
        raise ValueError(f"`domain_kwargs` keys must be strings, got {bad}")
    sig = inspect.signature(_domains.BUILDERS[domain])
    names = [n for n, p in sig.parameters.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    unknown = sorted(set(kwargs) - set(names))
    if unknown:
        raise ValueError(f"`domain_kwargs` has unknown argument(s) {unknown} for domain {domain}; "
                         f"expected a subset of {names}")
    missing = [n for n, p in sig.parameters.items() if p.default is p.empty and n not in kwargs
               and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    if missing:
        raise ValueError(f"`domain_kwargs` must give {missing} for domain {domain}, got {sorted(kwargs)}")


def _show(v: Any) -> str:
    """``repr(v)``, or its size for integers too long to print."""
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) >= 10**30:
        return f"an integer of {len(str(abs(v))) if abs(v) < 10**4000 else 'more than 4000'} digits"
    text = repr(v)
    return text if len(text) <= 200 else text[:200] + "..."


#: Upper end of the integer settings (numpy's int64 range).
_MAX_INT = 2**63 - 1


def _posint(v: Any, name: str) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 1 <= v <= _MAX_INT:
        raise ValueError(f"`{name}` must be a positive integer below 2**63, got {_show(v)}")
    return int(v)


def _real(v: Any, name: str, lo: float | None = None, hi: float | None = None, *, open_lo: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ValueError(f"`{name}` must be a finite number, got {v!r}")
    try:
        x = float(v)
    except OverflowError:  # an int literal beyond the float range
        raise ValueError(f"`{name}` must be a finite number, got {_show(v)}") from None
    if not math.isfinite(x):
        raise ValueError(f"`{name}` must be a finite number, got {v!r}")
    if lo is not None and (x <= lo if open_lo else x < lo):
        raise ValueError(f"`{name}` must be {'>' if open_lo else '>='} {lo:g}, got {x!r}")
    if hi is not None and x > hi:
        raise ValueError(f"`{name}` must be <= {hi:g}, got {x!r}")
    return x


# ---------------------------------------------------------------------------
# configuration
# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class StudyConfig:
    """Every setting of :func:`run_study`, with the defaults of the full inventory study.

    Attributes
    ----------
    domain : str, default "inventory"
        One of :data:`DOMAIN_NAMES` (hyphens accepted).
    domain_kwargs : dict or None
        Builder arguments (``rcmdp_lp.domains.make(domain, **domain_kwargs)``);
        None: :data:`DOMAIN_DEFAULTS` (inventory ``S = 20``, docs/domains.md).
    n : int, default 100
        Samples per ``(s, a)`` (the paper's ``n_{s,a} = 100``).
    delta : float, default 0.9
        The paper's confidence parameter, used in the Hoeffding formula as
        printed (module docstring, point 1).
    seed : int, default 0
        Seeds the data; the simulation and the posterior use seeds derived
        from it (``SeedSequence([seed, 1])`` and ``[seed, 2]``).
    variants : tuple of str
        The :data:`rcmdp_pg._config.VARIANTS` to train (default all four).
    gradient : {"exact", "monte-carlo"}, default "exact"
    iterations : int, default 3000
    pg : dict
        :class:`rcmdp_pg.PGConfig` fields (default :data:`DEFAULT_PG`;
        :func:`default_config` uses :data:`DOMAIN_PG` where a domain has its
        own); ``budget_margin`` and ``iterations`` are set from this config.
    budget_position : float in (0, 1], default 0.5
        ``d0 = u_lo + budget_position * (u_hi - u_lo)``.
    budget_margin : float, default 0.01
        The constrained variants train against ``d0 - budget_margin * (u_hi - u_lo)``
        so that the last iterate ends strictly feasible (the budget reported
        and certified against is ``d0``).
    episodes : int, default 1000
        Simulated episodes per policy on the true model.
    horizon : int or None
        Episode length ``T``; None: the smallest ``T`` with ``gamma**T <= horizon_tol``.
    horizon_tol : float, default 1e-4
    posterior_models : int, default 200
    prior : float or None
        Dirichlet pseudo-count added to every count (None: ``1/S`` per entry,
        total prior mass 1 per row, the Perks prior).
    shifts : bool, default True
        Run the demand-shift test (inventory only; ignored otherwise).
    reference_time_limit : float, default 60
        Seconds for :func:`rcmdp_lp.reference_optimum` (0 skips it).
    reference_tol : float, default 1e-4
    """

    domain: str = "inventory"
    domain_kwargs: dict | None = None
    n: int = 100
    delta: float = 0.9
    seed: int = 0
    variants: tuple = VARIANTS
    gradient: str = "exact"
    iterations: int = 3000
    pg: dict = field(default_factory=lambda: dict(DEFAULT_PG))
    budget_position: float = 0.5
    budget_margin: float = 0.01
    episodes: int = 1000
    horizon: int | None = None
    horizon_tol: float = 1e-4
    posterior_models: int = 200
    prior: float | None = None
    shifts: bool = True
    reference_time_limit: float = 60.0
    reference_tol: float = 1e-4

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_("domain", _norm_domain(self.domain))
        if self.domain_kwargs is None:
            set_("domain_kwargs", dict(DOMAIN_DEFAULTS[self.domain]))
        elif not isinstance(self.domain_kwargs, dict):
            raise ValueError(f"`domain_kwargs` must be a dict or None, got {type(self.domain_kwargs).__name__}")
        else:
            set_("domain_kwargs", dict(self.domain_kwargs))
        _check_domain_kwargs(self.domain, self.domain_kwargs)
        set_("n", _posint(self.n, "n"))
        set_("delta", _real(self.delta, "delta", 0.0, 1.0, open_lo=True))
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or not 0 <= self.seed <= _MAX_INT:
            raise ValueError(f"`seed` must be a non-negative integer below 2**63, got {_show(self.seed)}")
        set_("seed", int(self.seed))
        if not isinstance(self.variants, (str, list, tuple)):
            raise ValueError(f"`variants` must be a variant name or a list of them, got {self.variants!r}")
        vs = (self.variants,) if isinstance(self.variants, str) else tuple(self.variants)
        if not vs:
            raise ValueError("`variants` must name at least one variant, got an empty sequence")
        for v in vs:
            check_choice(v, "variants", VARIANTS)
        set_("variants", vs)
        check_choice(self.gradient, "gradient", GRADIENTS)
        set_("iterations", _posint(self.iterations, "iterations"))
        if not isinstance(self.pg, dict):
            raise ValueError(f"`pg` must be a dict of PGConfig fields, got {type(self.pg).__name__}")
        set_("pg", dict(self.pg))
        pg_names = [f.name for f in fields(PGConfig)]
        unknown = sorted(str(k) for k in self.pg if k not in pg_names)
        if unknown:
            raise ValueError(f"`pg` has unknown PGConfig field(s) {unknown}; expected a subset of {pg_names}")
        PGConfig(**self.pg)  # validates the values
        set_("budget_position", _real(self.budget_position, "budget_position", 0.0, 1.0, open_lo=True))
        set_("budget_margin", _real(self.budget_margin, "budget_margin", 0.0, 1.0))
        set_("episodes", _posint(self.episodes, "episodes"))
        if self.horizon is not None:
            set_("horizon", _posint(self.horizon, "horizon"))
        set_("horizon_tol", _real(self.horizon_tol, "horizon_tol", 0.0, 1.0, open_lo=True))
        set_("posterior_models", _posint(self.posterior_models, "posterior_models"))
        if self.prior is not None:
            set_("prior", _real(self.prior, "prior", 0.0, open_lo=True))
        if not isinstance(self.shifts, (bool, np.bool_)):
            raise ValueError(f"`shifts` must be a bool, got {self.shifts!r}")
        set_("shifts", bool(self.shifts))
        set_("reference_time_limit", _real(self.reference_time_limit, "reference_time_limit", 0.0))
        set_("reference_tol", _real(self.reference_tol, "reference_tol", 0.0, open_lo=True))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (``variants`` as a list)."""
        d = asdict(self)
        d["variants"] = list(self.variants)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "StudyConfig":
        """Inverse of :meth:`to_dict`; unknown keys raise ValueError."""
        if not isinstance(d, dict):
            raise ValueError(f"`config` must be a dict, got {type(d).__name__}")
        names = {f.name for f in fields(cls)}
        extra = sorted(set(d) - names)
        if extra:
            raise ValueError(f"`config` has unknown field(s) {extra}; expected a subset of {sorted(names)}")
        return cls(**d)

    def replace(self, **kw: Any) -> "StudyConfig":
        """A copy with some fields changed (validated again)."""
        return replace(self, **kw)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, StudyConfig) and self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]

    def resolved_horizon(self, gamma: float) -> int:
        """``horizon`` or the smallest ``T`` with ``gamma**T <= horizon_tol``."""
        return resolve_horizon(self.horizon, self.horizon_tol, gamma)

    def pg_config(self, u_range: float) -> PGConfig:
        """The :class:`PGConfig` used: ``pg`` with ``budget_margin = budget_margin * u_range`` and the iterations."""
        kw = dict(self.pg)
        kw["budget_margin"] = self.budget_margin * max(float(u_range), 0.0)
        kw["iterations"] = self.iterations
        return PGConfig(**kw)


#: The embedded configuration of ``rcmdp demo``: inventory, docs/domains.md.
DEFAULT_CONFIG = StudyConfig()
#: ``rcmdp demo --quick``: S = 8, fewer iterations, a short reference search.
QUICK_CONFIG = StudyConfig(domain_kwargs=dict(DOMAIN_QUICK["inventory"]), iterations=1500,
                           reference_time_limit=5.0)


def default_config(domain: str = "inventory", *, quick: bool = False, **overrides: Any) -> StudyConfig:
    """The study configuration of a domain (full or quick), with overrides.

    Examples
    --------
    >>> from rcmdp_pg.study import default_config
    >>> c = default_config("river-swim", quick=True)
    >>> c.domain, c.iterations
    ('river_swim', 1500)
    """
    d = _norm_domain(domain)
    base = QUICK_CONFIG if quick else DEFAULT_CONFIG
    kw = {"domain": d, "domain_kwargs": dict((DOMAIN_QUICK if quick else DOMAIN_DEFAULTS)[d]),
          "pg": dict(DOMAIN_PG.get(d, DEFAULT_PG))}
    kw.update(overrides)
    return base.replace(**kw)


# ---------------------------------------------------------------------------
# building blocks (public, each validated)
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class BudgetChoice:
    """How the budget ``d0`` was chosen (module docstring, point 2).

    Attributes
    ----------
    d0 : float
        ``u_lo + position * (u_hi - u_lo)``.
    u_lo : float
        ``min_pi uhat^pi(p0)``: the smallest achievable worst-case constraint value.
    u_hi : float
        Worst-case constraint value of the robust-unconstrained optimum
        (deterministic robust policy iteration on the cost).
    position : float
    binds : bool
        ``u_hi > u_lo`` (otherwise the robust cost optimum already meets the
        smallest achievable value and no budget can bind).
    method : str
        ``"robust-pi"``.
    """

    d0: float
    u_lo: float
    u_hi: float
    position: float
    binds: bool
    method: str = "robust-pi"


def choose_budget(model: RCMDP, position: float = 0.5) -> BudgetChoice:
    """A budget that binds for the robust problem: between ``min_pi uhat`` and the robust cost optimum's ``uhat``.

    Parameters
    ----------
    model : RCMDP
        The estimated model (its ambiguity set matters, its budget is ignored).
    position : float in (0, 1], default 0.5

    Returns
    -------
    BudgetChoice

    Examples
    --------
    >>> from rcmdp_lp import domains
    >>> from rcmdp_pg.study import choose_budget
    >>> b = choose_budget(domains.inventory(6).sample(100, rng=0))
    >>> b.u_lo <= b.d0 <= b.u_hi, b.binds
    (True, True)
    """
    if not isinstance(model, RCMDP):
        raise ValueError(f"`model` must be an RCMDP, got {type(model).__name__}")
    position = _real(position, "position", 0.0, 1.0, open_lo=True)
    from rcmdp_lp._reference import solve_robust_mdp

    lo = solve_robust_mdp(model, which="constraint", certified=False)
    hi_pol = solve_robust_mdp(model, which="cost", certified=False).policy
    u_hi = robust_evaluate(model, hi_pol, which="constraint", method="pi").value
    u_lo = float(lo.value)
    u_hi = max(float(u_hi), u_lo)
    return BudgetChoice(d0=u_lo + position * (u_hi - u_lo), u_lo=u_lo, u_hi=u_hi, position=position,
                        binds=bool(u_hi > u_lo * (1 + 1e-12) + 1e-12))


def simulate_returns(
    model: RCMDP,
    policy: Any,
    *,
    episodes: int = 1000,
    horizon: int = 1000,
    rng: Any = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Discounted cost and constraint totals of simulated episodes under the model's nominal kernel.

    ``G = sum_{t<T} gamma^t c(s_t, a_t)`` and ``H = sum_{t<T} gamma^t d(s_t, a_t)``,
    ``s_0 ~ p0``, ``a_t ~ pi(.|s_t)``, ``s_{t+1} ~ P[s_t, a_t]``. All episodes
    advance together (a loop over the ``T`` steps only); each step draws one
    uniform per episode for the action and one for the next state, by
    inverse CDF, so two policies simulated with the same seed share their
    random numbers (common random numbers).

    Parameters
    ----------
    model : RCMDP
        Simulated under ``model.transitions`` (pass the TRUE model).
    policy : array_like, shape (S, A)
    episodes, horizon : int
    rng : Generator, int or None

    Returns
    -------
    (G, H) : two ndarrays of shape (episodes,)
        Truncation: ``|G - G_inf| <= gamma^T / (1 - gamma) * max|c|``.

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import domains, evaluate
    >>> from rcmdp_pg.study import simulate_returns
    >>> m = domains.inventory(6).model
    >>> pi = np.full((6, 6), 1 / 6)
    >>> G, H = simulate_returns(m, pi, episodes=4000, horizon=800, rng=0)
    >>> bool(abs(G.mean() - evaluate(m, pi).value) < 4 * G.std() / np.sqrt(4000) + 0.01)
    True
    """
    from rcmdp_lp._evaluate import check_policy

    if not isinstance(model, RCMDP):
        raise ValueError(f"`model` must be an RCMDP, got {type(model).__name__}")
    pi = check_policy(policy, model)
    B = _posint(episodes, "episodes")
    T = _posint(horizon, "horizon")
    gen = as_rng(rng)
    S = model.S
    Pcdf = np.cumsum(np.asarray(model.transitions), axis=2)
    pcdf = np.cumsum(pi, axis=1)
    p0cdf = np.cumsum(np.asarray(model.initial))
    c, d, g = np.asarray(model.costs), np.asarray(model.constraint_costs), model.gamma
    s = np.minimum(np.searchsorted(p0cdf, gen.random(B), side="right"), S - 1)
    G = np.zeros(B)
    H = np.zeros(B)
    disc = 1.0
    for _ in range(T):
        u = gen.random((2, B))
        a = np.minimum((pcdf[s] <= u[0][:, None]).sum(axis=1), pi.shape[1] - 1)
        G += disc * c[s, a]
        H += disc * d[s, a]
        s = np.minimum((Pcdf[s, a] <= u[1][:, None]).sum(axis=1), S - 1)
        disc *= g
    return G, H


def posterior_transitions(counts: Any, *, prior: float, models: int, rng: Any = None) -> np.ndarray:
    """Plausible transition models from the posterior ``Dirichlet(counts[s, a] + prior)`` of every row.

    Parameters
    ----------
    counts : array_like, shape (S, A, S)
        Observed next-state counts (non-negative).
    prior : float
        Pseudo-count added to every entry (> 0).
    models : int
        Number of models drawn.
    rng : Generator, int or None

    Returns
    -------
    ndarray, shape (models, S, A, S)
        Independent rows, each on the simplex (normalised Gamma draws).

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_pg.study import posterior_transitions
    >>> P = posterior_transitions(np.full((2, 1, 2), 50), prior=0.5, models=3, rng=0)
    >>> P.shape, bool(np.allclose(P.sum(axis=-1), 1))
    ((3, 2, 1, 2), True)
    """
    from rcmdp_lp._validation import as_float_array

    cnt = as_float_array(counts, "counts", ndim=3, nonnegative=True)
    if cnt.shape[0] != cnt.shape[2]:
        raise ValueError(f"`counts` must have shape (S, A, S), got {cnt.shape}")
    prior = _real(prior, "prior", 0.0, open_lo=True)
    M = _posint(models, "models")
    gen = as_rng(rng)
    X = gen.standard_gamma(np.broadcast_to(cnt + prior, (M,) + cnt.shape))
    X /= X.sum(axis=-1, keepdims=True)
    return X


def batch_policy_values(P: np.ndarray, c: np.ndarray, pi: np.ndarray, gamma: float, p0: np.ndarray) -> np.ndarray:
    """``p0 . v`` for a batch of kernels: ``(I - gamma P^pi_m) v_m = c^pi`` for each ``m`` (one batched solve).

    Parameters
    ----------
    P : ndarray, shape (M, S, A, S)
    c, pi : ndarray, shape (S, A)
    gamma : float
    p0 : ndarray, shape (S,)

    Returns
    -------
    ndarray, shape (M,)

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_pg.study import batch_policy_values
    >>> P = np.ones((1, 2, 1, 2)) / 2
    >>> batch_policy_values(P, np.array([[1.0], [1.0]]), np.ones((2, 1)), 0.5, np.array([1.0, 0.0])).tolist()
    [2.0]
    """
    P = np.asarray(P, dtype=np.float64)
    Ppi = np.einsum("msat,sa->mst", P, pi)
    S = P.shape[1]
    cpi = (pi * c).sum(axis=1)
    M = np.eye(S)[None] - gamma * Ppi
    v = np.linalg.solve(M, np.broadcast_to(cpi, (P.shape[0], S))[..., None])[..., 0]
    return v @ p0


# ---------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------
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


#: Table columns: (CSV key, markdown header, function of (VariantReport, StudyResult)).
_COLUMNS: list[tuple[str, str, Callable[[VariantReport], Any]]] = [
    ("variant", "variant", lambda r: r.variant),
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
    ("posterior_meets", "posterior models meeting d0", lambda r: r.posterior_meets),
    ("posterior_constraint_mean", "posterior mean constraint", lambda r: r.posterior_constraint_mean),
    ("shifts_meeting", "demand shifts meeting d0", lambda r: r.shifts_meeting),
    ("shifts_mean_return", "mean return over shifts", lambda r: r.shifts_mean_return),
    ("lam", "lambda", lambda r: r.lam),
]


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
        ``pg_robust_cost`` / ``pg_gap_to_lower`` for the robust-constrained
        policy; ``status = "skipped"`` when not run.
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
            if r.variant == variant:
                return r
        raise ValueError(f"`variant` must be one of {[r.variant for r in self.variants]}, got {variant!r}")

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
            cells = [LABELS.get(r.variant, r.variant)] + [_fmt(fn(r)) for _, _, fn in _COLUMNS[1:]]
            lines.append("| " + " | ".join(cells) + " |")
        b, ref = self.budget, self.reference
        cap = (f"Domain {self.config.domain} ({_params_short(self.domain_params)}), n = {self.config.n} samples per "
               f"(s, a), delta = {self.config.delta} (paper's formula), L1 radius {self.radius:.4f}, "
               f"gamma = {self.domain_params.get('gamma')}. Budget d0 = {b.d0:.4f} (midpoint-rule position "
               f"{b.position} between min_pi uhat = {b.u_lo:.4f} and the robust-unconstrained optimum's "
               f"uhat = {b.u_hi:.4f}). Returns are -(discounted cost); constraint values are discounted "
               f"constraint costs. Simulation: {self.simulation['episodes']} episodes of "
               f"T = {self.simulation['horizon']} steps (truncation <= {self.simulation['truncation_bound']:.2g}).")
        if ref.get("status") != "skipped":
            cap += (f" Reference bracket of the RCMDP optimum (worst-case cost): [{ref['lower']:.4f}, "
                    f"{ref['upper']:.4f}] ({ref['status']})")
            if "pg_robust_cost" in ref:
                cap += f"; robust-constrained PG: {ref['pg_robust_cost']:.4f}"
            if "policy_true_return" in ref:
                cap += (f"; the reference's certified policy has true-model return {ref['policy_true_return']:.4f} "
                        f"and worst-case constraint {ref['policy_worst_case_constraint']:.4f} "
                        f"({ref['policy_verdict']} d0)")
            cap += "."
        return "\n".join(lines) + "\n\n" + cap + "\n"

    def short_table_markdown(self) -> str:
        """The terminal summary of ``rcmdp demo`` / ``rcmdp study``: six columns and a two-line caption.

        Per variant: the exact return on the true model, the worst-case return,
        the worst-case constraint value, the certified verdict against ``d0``
        and the fraction of posterior models meeting ``d0``. The full table
        (:meth:`table_markdown`, 16 columns) is written to the output directory.
        """
        cols = [("variant", lambda r: LABELS.get(r.variant, r.variant)),
                ("return, true (exact)", lambda r: _fmt(-r.true_cost)),
                ("return, worst case", lambda r: _fmt(-r.robust_cost)),
                ("constraint, worst case", lambda r: _fmt(r.robust_constraint)),
                ("certified vs d0", lambda r: r.verdict),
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
        (relative tolerance ``tol``).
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

        for rep in self.variants:
            pi = load_policy(self.files[f"policy:{rep.variant}"], est)
            row = rows.get(rep.variant)
            if row is None:
                fails.append(f"{rep.variant}: missing from the CSV")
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
                if not abs(got - v) <= tol * max(1.0, abs(v)):
                    fails.append(f"{rep.variant}: {k} table {got!r} vs recomputed {v!r}")
            key = f"certificate:{rep.variant}"
            if key in self.files and verify is not None:
                cert = Certificate.from_json(Path(self.files[key]).read_text())
                if not verify(est, cert):
                    fails.append(f"{rep.variant}: saved constraint certificate does not verify")
                if cert.verdict != row["verdict"]:
                    fails.append(f"{rep.variant}: verdict {row['verdict']!r} vs certificate {cert.verdict!r}")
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


# ---------------------------------------------------------------------------
# progress reporting
# ---------------------------------------------------------------------------
class _Progress:
    """tqdm bar on a terminal, plain lines otherwise; silent when disabled.

    In the plain-lines mode (stderr not a terminal) every finished stage is a
    line ``[k/total] <seconds>s <what was done>``, the notes of a running
    stage (training iterations, the reference bracket) are lines
    ``[k/total] <seconds>s ... <note>`` at most every
    :data:`rcmdp_lp._cli_progress.PROGRESS_EVERY` seconds, and a
    :class:`rcmdp_lp._cli_progress.Heartbeat` adds ``still working: <stage>``
    whenever a stage is silent that long (e.g. drawing the figures).
    """

    def __init__(self, total: int, mode: Any, desc: str, every: float | None = None):
        from rcmdp_lp._cli_progress import PROGRESS_EVERY, Heartbeat, is_terminal

        self.bar = None
        self.beat = None
        self.done = 0
        self.total = total
        self.t0 = time.perf_counter()
        self.stream = sys.stderr
        self.current = ""
        self.emit = mode if callable(mode) and not isinstance(mode, (bool, np.bool_)) else None
        if self.emit is not None:
            self.mode = "callback"
        elif mode is False:
            self.mode = "off"
        else:  # None / True: a bar on a terminal, plain lines otherwise
            self.mode = "bar" if is_terminal(self.stream) else "lines"
        if self.mode == "bar":
            try:
                import shutil

                from tqdm import tqdm

                # a pty of size 0 x 0 (e.g. under `script`) would make tqdm hide the bar: fall back to 100 x 24
                cols, rows = shutil.get_terminal_size((100, 24))
                self.bar = tqdm(total=total, desc=desc, unit="step", leave=True, file=self.stream,
                                ncols=cols if cols >= 40 else 100, nrows=rows if rows >= 2 else 24,
                                mininterval=0.2)
            except ImportError:  # pragma: no cover - tqdm is a dependency
                self.mode = "lines"
        if self.mode == "lines":
            self.beat = Heartbeat(self.stream, every=PROGRESS_EVERY if every is None else every, label=desc,
                                  prefix=self._prefix)

    def _prefix(self) -> str:
        return f"[{self.done}/{self.total}] {time.perf_counter() - self.t0:7.1f}s"

    def begin(self, text: str) -> None:
        """Name the stage now running (the heartbeat's ``still working: <text>``)."""
        self.current = text
        if self.beat is not None:
            self.beat.set(f"{text} (step {self.done + 1}/{self.total})")

    def note(self, text: str) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(text, refresh=True)
        elif self.beat is not None:
            self.beat.set(text)
            if self.beat.due():
                self.beat.write(f"{self._prefix()} ... {text}")

    def step(self, text: str) -> None:
        self.done += 1
        if self.bar is not None:
            self.bar.set_postfix_str(text, refresh=False)
            self.bar.update(1)
        elif self.emit is not None:
            self.emit(f"[{self.done}/{self.total}] {text}")
        elif self.beat is not None:
            self.beat.write(f"{self._prefix()} {text}")
            self.beat.set(f"step {self.done + 1}/{self.total}" if self.done < self.total else "finishing")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        if self.beat is not None:
            self.beat.stop()


# ---------------------------------------------------------------------------
# the study
# ---------------------------------------------------------------------------
_SHIFT_FRACTIONS = ((1 / 6, 1 / 8), (1 / 6, 1 / 6), (1 / 6, 1 / 4), (1 / 4, 1 / 8), (1 / 4, 1 / 6), (1 / 4, 1 / 4),
                    (1 / 3, 1 / 8), (1 / 3, 1 / 6), (1 / 3, 1 / 4))


def _shift_models(cfg: StudyConfig, d0: float) -> list[tuple[float, float, RCMDP]]:
    S = int(cfg.domain_kwargs.get("S", 20))
    rest = {k: v for k, v in cfg.domain_kwargs.items() if k not in ("S", "demand_mean", "demand_std", "budget")}
    out = []
    for fm, fs in _SHIFT_FRACTIONS:
        dom = _domains.inventory(S, demand_mean=S * fm, demand_std=S * fs, budget=d0, **rest)
        out.append((S * fm, S * fs, dom.model))
    return out


def run_study(
    config: StudyConfig | None = None,
    *,
    out_dir: Any = None,
    progress: Any = None,
) -> StudyResult:
    """Run the study (module docstring): data, budget, four trained variants, evaluations, outputs.

    Parameters
    ----------
    config : StudyConfig, optional
        Default :data:`DEFAULT_CONFIG` (inventory, S = 20, n = 100,
        delta = 0.9, gamma = 0.99, 1000 episodes, 200 posterior models).
    out_dir : path, optional
        Directory for the outputs (created); None writes nothing.
    progress : None, bool or callable
        None / True: a tqdm bar when stderr is a terminal, plain lines
        otherwise; False: silent; a callable receives one line per stage.

    Returns
    -------
    StudyResult

    References
    ----------
    The paper, Section 4; docs/sets.md, docs/certificates.md, docs/reference.md, docs/policy_gradient.md and docs/domains.md.

    Examples
    --------
    >>> from rcmdp_pg.study import run_study, QUICK_CONFIG
    >>> r = run_study(QUICK_CONFIG.replace(iterations=200, episodes=200, posterior_models=20,
    ...               reference_time_limit=0, shifts=False), progress=False)
    >>> [v.variant for v in r.variants][:2]
    ['nonrobust-unconstrained', 'robust-unconstrained']
    """
    if config is None:
        config = DEFAULT_CONFIG
    if not isinstance(config, StudyConfig):
        raise ValueError(f"`config` must be a StudyConfig or None, got {type(config).__name__}")
    if progress is not None and not isinstance(progress, (bool, np.bool_)) and not callable(progress):
        raise ValueError(f"`progress` must be None, a bool or a callable, got {type(progress).__name__}")
    out = None
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
    cfg = config
    shifts_on = cfg.shifts and cfg.domain == "inventory"
    nvar = len(cfg.variants)
    total = 1 + 2 * nvar + int(shifts_on) + 1 + int(cfg.reference_time_limit > 0) + (2 if out else 0)
    prog = _Progress(total, progress, f"rcmdp study {cfg.domain}")
    timings: dict[str, float] = {}
    t_start = time.perf_counter()
    try:
        result = _run(cfg, out, prog, timings, shifts_on)
    finally:
        prog.close()
    result = replace(result, seconds=time.perf_counter() - t_start)
    if out is not None:
        _write_json(result)
    return result


def _stage(timings: dict, name: str, t0: float) -> float:
    t = time.perf_counter()
    timings[name] = timings.get(name, 0.0) + (t - t0)
    return t


def study_data(cfg: StudyConfig) -> tuple[Any, np.ndarray, RCMDP, RCMDP, BudgetChoice]:
    """The data of a study run: ``(domain, counts, estimated model, true model, budget)``.

    Draws ``cfg.n`` samples per (s, a) with seed ``cfg.seed``, estimates the
    nominal model and its Hoeffding L1 ball, and sets the binding budget of
    :func:`choose_budget` on both the estimated and the true model. Shared
    by :func:`run_study` and the sweep, so their numbers agree.
    """
    dom = _domains.make(cfg.domain, **cfg.domain_kwargs)
    true = dom.model
    counts = dom.sample_counts(cfg.n, rng=cfg.seed)
    est0 = estimate(counts, costs=true.costs, constraint_costs=true.constraint_costs, budget=true.budget,
                    gamma=true.gamma, initial=true.initial, delta=cfg.delta)
    budget = choose_budget(est0, cfg.budget_position)
    return dom, counts, est0.replace(budget=budget.d0), true.replace(budget=budget.d0), budget


def _run(cfg: StudyConfig, out: Path | None, prog: _Progress, timings: dict, shifts_on: bool) -> StudyResult:
    t = time.perf_counter()
    prog.begin(f"drawing n={cfg.n} samples per (s, a) and choosing the budget")
    dom, counts, est, true_b, budget = study_data(cfg)
    true = dom.model
    t = _stage(timings, "data+budget", t)
    prog.step(f"data: n={cfg.n} per (s,a), radius {float(est.radius.max()):.4f}; d0 = {budget.d0:.4f}")

    pgc = cfg.pg_config(budget.u_hi - budget.u_lo)
    trained = {}
    for v in cfg.variants:
        every = max(1, cfg.iterations // 20)

        def cb(k: int, rec: dict, v=v) -> None:
            if (k + 1) % every == 0:
                prog.note(f"{v}: it {k + 1}/{cfg.iterations}")

        prog.begin(f"training {v} ({cfg.iterations} iterations)")
        res = train(est, variant=v, gradient=cfg.gradient, config=pgc, rng=cfg.seed, callback=cb)
        trained[v] = res
        t = _stage(timings, "training", t)
        prog.step(f"trained {v} ({res.seconds:.1f}s, lam = {res.lam:.4g})")

    horizon = cfg.resolved_horizon(true.gamma)
    cmax = float(np.max(np.abs(true.costs)))
    trunc = true.gamma**horizon / (1.0 - true.gamma) * cmax
    sim_seed = int(np.random.SeedSequence([cfg.seed, 1]).generate_state(1)[0])
    post_seed = int(np.random.SeedSequence([cfg.seed, 2]).generate_state(1)[0])
    prior = cfg.prior if cfg.prior is not None else 1.0 / true.S
    certify = _certify_fn()

    sims: dict[str, np.ndarray] = {}
    evals: dict[str, dict[str, Any]] = {}
    certs: dict[str, Any] = {}
    for v in cfg.variants:
        pi = trained[v].policy
        prog.begin(f"evaluating and certifying {v}, simulating {cfg.episodes} episodes")
        e = {
            "nominal_cost": evaluate(est, pi).value,
            "true_cost": evaluate(true_b, pi).value,
            "robust_cost": robust_evaluate(est, pi, method="pi").value,
            "nominal_constraint": evaluate(est, pi, which="constraint").value,
            "true_constraint": evaluate(true_b, pi, which="constraint").value,
            "robust_constraint": robust_evaluate(est, pi, which="constraint", method="pi").value,
        }
        if certify is not None:
            cc = certify(est, pi, which="constraint")
            ck = certify(est, pi, which="cost")
            certs[v] = cc
            e["constraint_bracket"] = (float(cc.lower), float(cc.upper))
            e["cost_bracket"] = (float(ck.lower), float(ck.upper))
            e["verdict"] = cc.verdict
        else:
            e["constraint_bracket"] = (math.nan, math.nan)
            e["cost_bracket"] = (math.nan, math.nan)
            e["verdict"] = "unavailable"
        t = _stage(timings, "exact+certificates", t)
        G, H = simulate_returns(true_b, pi, episodes=cfg.episodes, horizon=horizon, rng=sim_seed)
        sims[v] = -G
        e["sim_mean"] = float(-G.mean())
        e["sim_std"] = float(G.std(ddof=1)) if G.size > 1 else 0.0
        e["sim_se"] = e["sim_std"] / math.sqrt(G.size)
        e["sim_constraint_mean"] = float(H.mean())
        evals[v] = e
        t = _stage(timings, "simulation", t)
        prog.step(f"evaluated {v}: verdict {e['verdict']}, return {e['sim_mean']:.2f} +- {e['sim_se']:.2f}")

    shift_rows: dict[str, list[dict]] = {v: [] for v in cfg.variants}
    if shifts_on:
        prog.begin("evaluating the 9 demand shifts")
        for mean, std, m in _shift_models(cfg, budget.d0):
            for v in cfg.variants:
                pi = trained[v].policy
                tc, td = evaluate(m, pi).value, evaluate(m, pi, which="constraint").value
                shift_rows[v].append({"mean": mean, "std": std, "true_cost": tc, "true_constraint": td,
                                      "meets": bool(td <= budget.d0)})
        t = _stage(timings, "shifts", t)
        prog.step("demand shifts: 9 true models")

    prog.begin(f"evaluating {cfg.posterior_models} posterior models")
    Ppost = posterior_transitions(counts, prior=prior, models=cfg.posterior_models, rng=post_seed)
    post: dict[str, dict[str, Any]] = {}
    post_vals: dict[str, np.ndarray] = {}
    for v in cfg.variants:
        pi = trained[v].policy
        ud = batch_policy_values(Ppost, np.asarray(true.constraint_costs), pi, true.gamma, np.asarray(true.initial))
        uc = batch_policy_values(Ppost, np.asarray(true.costs), pi, true.gamma, np.asarray(true.initial))
        post_vals[v] = ud
        post[v] = {"posterior_meets": float(np.mean(ud <= budget.d0)), "posterior_constraint_mean": float(ud.mean()),
                   "posterior_constraint_q05": float(np.quantile(ud, 0.05)),
                   "posterior_constraint_q95": float(np.quantile(ud, 0.95)), "posterior_cost_mean": float(uc.mean())}
    t = _stage(timings, "posterior", t)
    prog.step(f"posterior: {cfg.posterior_models} models, prior {prior:.4g} per entry")

    reports = tuple(
        VariantReport(variant=v, policy=np.asarray(trained[v].policy), lam=float(trained[v].lam),
                      train_seconds=float(trained[v].seconds), train_status=trained[v].status,
                      shifts=tuple(shift_rows[v]), **evals[v],
                      meets_float=bool(evals[v]["robust_constraint"] <= budget.d0),
                      **post[v])
        for v in cfg.variants
    )

    reference: dict[str, Any] = {"status": "skipped"}
    if cfg.reference_time_limit > 0:
        from rcmdp_lp import reference_optimum

        def rp(p: Any) -> None:
            prog.note(f"reference: [{p.lower:.4g}, {p.upper:.4g}] boxes {p.boxes}")

        prog.begin(f"reference bracket search (time limit {cfg.reference_time_limit:g} s)")
        ref = reference_optimum(est, time_limit=cfg.reference_time_limit, tol=cfg.reference_tol, progress=rp)
        reference = {"lower": float(ref.lower), "upper": float(ref.upper), "gap": float(ref.gap),
                     "status": ref.status, "method": ref.method, "boxes": int(ref.boxes),
                     "seconds": float(ref.seconds), "lam": float(ref.lam),
                     "lagrangian_lower": float(ref.lagrangian_lower)}
        if "robust-constrained" in trained:
            rc = next(r for r in reports if r.variant == "robust-constrained")
            reference["pg_robust_cost"] = rc.robust_cost
            reference["pg_gap_to_lower"] = rc.robust_cost - float(ref.lower)
            reference["pg_gap_to_upper"] = rc.robust_cost - float(ref.upper)
            reference["pg_within_bracket"] = bool(ref.lower - 1e-9 <= rc.robust_cost <= ref.upper + 1e-9)
        if ref.policy is not None and math.isfinite(ref.upper):
            rp_pi = np.asarray(ref.policy)
            reference["policy"] = rp_pi.tolist()
            reference["policy_true_return"] = -evaluate(true_b, rp_pi).value
            reference["policy_nominal_return"] = -evaluate(est, rp_pi).value
            reference["policy_true_constraint"] = evaluate(true_b, rp_pi, which="constraint").value
            reference["policy_worst_case_constraint"] = robust_evaluate(est, rp_pi, which="constraint",
                                                                        method="pi").value
            cert = getattr(ref, "certificate", None)
            reference["policy_verdict"] = getattr(cert, "verdict", "unavailable")
        t = _stage(timings, "reference", t)
        prog.step(f"reference bracket [{ref.lower:.4f}, {ref.upper:.4f}] ({ref.status})")

    simulation = {"episodes": cfg.episodes, "horizon": horizon, "truncation_bound": trunc, "seed": sim_seed,
                  "max_abs_cost": cmax, "common_random_numbers": True}
    result = StudyResult(
        config=cfg, domain_params=dom.params, budget=budget, radius=float(np.max(est.radius)), variants=reports,
        reference=reference, simulation=simulation, claims=tuple(_claims(reports, budget)), files={},
        timings=timings, seconds=0.0,
        method=f"rcmdp_pg.train(gradient={cfg.gradient!r}) + exact evaluation (adversary PI) + rcmdp_lp.certify",
    )
    result = replace(result, simulation={**simulation, "posterior_prior": prior, "posterior_seed": post_seed})
    if out is not None:
        prog.begin(f"writing tables, policies, models and certificates to {out}")
        files = _write_outputs(result, out, est, true_b, certs, sims, post_vals, trained)
        result = replace(result, files=files)
        t = _stage(timings, "outputs", t)
        prog.step("tables and policies written")
        prog.begin("drawing the figures")
        _write_figures(result, sims, post_vals)
        t = _stage(timings, "figures", t)
        prog.step(f"figures written to {out}")
    return result


def _claims(reports: tuple, budget: BudgetChoice) -> list[Claim]:
    r = {x.variant: x for x in reports}
    out = []
    nu, ru, rc = r.get("nonrobust-unconstrained"), r.get("robust-unconstrained"), r.get("robust-constrained")
    if nu and ru and rc:
        a, b, c = -nu.true_cost, -ru.true_cost, -rc.true_cost
        holds = a > b and a > c
        gaps = [100 * (a - x) / abs(a) for x in (b, c)]
        slight = "; both gaps are slight (<= 10%)" if max(gaps) <= 10 else (
            "; the direction holds but a gap above 10% is not 'slight'" if holds else "")
        out.append(Claim(
            "nonrobust_higher_return",
            "the non-robust unconstrained policy has a (slightly) higher expected return on the true model than "
            "the robust policies",
            bool(holds),
            f"exact expected returns on the true model: non-robust unconstrained {a:.3f}, robust unconstrained "
            f"{b:.3f} ({100 * (a - b) / abs(a):.1f}% lower), robust constrained {c:.3f} "
            f"({100 * (a - c) / abs(a):.1f}% lower); simulated {nu.sim_mean:.2f}, {ru.sim_mean:.2f}, "
            f"{rc.sim_mean:.2f} (s.e. {nu.sim_se:.2f}, {ru.sim_se:.2f}, {rc.sim_se:.2f}){slight}"))
    if ru and rc:
        b, c = -ru.true_cost, -rc.true_cost
        out.append(Claim(
            "robust_constrained_beats_robust_unconstrained",
            "the robust-constrained policy has a higher expected return than the robust-unconstrained one",
            bool(c > b),
            f"exact expected returns on the true model: robust constrained {c:.3f}, robust unconstrained {b:.3f}; "
            f"worst-case returns {-rc.robust_cost:.3f} and {-ru.robust_cost:.3f}"))
    if rc:
        out.append(Claim(
            "robust_constrained_meets_budget",
            "the robust-constrained policy meets the budget in the worst case",
            rc.verdict == "meets",
            f"certified worst-case constraint value in [{rc.constraint_bracket[0]:.6g}, "
            f"{rc.constraint_bracket[1]:.6g}] vs d0 = {budget.d0:.6g}: {rc.verdict}; true-model value "
            f"{rc.true_constraint:.4g}; posterior models meeting d0: {100 * rc.posterior_meets:.1f}%"))
    return out


# ---------------------------------------------------------------------------
# outputs
# ---------------------------------------------------------------------------
def _atomic_text(path: Path, text: str) -> None:
    from rcmdp_lp._io import atomic_write_text

    atomic_write_text(path, text)


def _write_outputs(result: StudyResult, out: Path, est: RCMDP, true: RCMDP, certs: dict, sims: dict,
                   post_vals: dict, trained: dict) -> dict[str, str]:
    from rcmdp_lp import save_model, save_policy
    from rcmdp_lp._io import atomic_write_bytes

    name = result.config.domain
    files: dict[str, str] = {}
    pol_dir = out / f"{name}_policies"
    pol_dir.mkdir(exist_ok=True)
    for rep in result.variants:
        p = pol_dir / f"{rep.variant}.json"
        save_policy(rep.policy, p)
        files[f"policy:{rep.variant}"] = str(p)
        trained[rep.variant].save(pol_dir / f"{rep.variant}.pgresult.npz")
        files[f"pgresult:{rep.variant}"] = str(pol_dir / f"{rep.variant}.pgresult.npz")
        if rep.variant in certs:
            c = pol_dir / f"{rep.variant}.certificate.json"
            _atomic_text(c, certs[rep.variant].to_json())
            files[f"certificate:{rep.variant}"] = str(c)
    me, mt = out / f"{name}_model_estimated.json", out / f"{name}_model_true.json"
    save_model(est, me, description=f"{name}: estimated from n={result.config.n} samples per (s,a), "
               f"seed {result.config.seed}, Hoeffding L1 ball delta={result.config.delta}, "
               "budget d0 chosen by the study")
    save_model(true, mt, description=f"{name}: the true model, budget d0 of the study")
    files["model_estimated"], files["model_true"] = str(me), str(mt)
    buf = io.BytesIO()
    np.savez(buf, **{f"returns_{k}": v for k, v in sims.items()},
             **{f"posterior_constraint_{k}": v for k, v in post_vals.items()})
    atomic_write_bytes(out / f"{name}_samples.npz", buf.getvalue())
    files["samples"] = str(out / f"{name}_samples.npz")
    files["table_csv"] = str(out / f"{name}_table.csv")
    files["table_md"] = str(out / f"{name}_table.md")
    files["figure_returns"] = str(out / f"{name}_returns.png")
    files["figure_constraints"] = str(out / f"{name}_constraints.png")
    files["json"] = str(out / f"{name}_study.json")
    result = replace(result, files=files)
    _atomic_text(Path(files["table_csv"]), result.table_csv())
    _atomic_text(Path(files["table_md"]), result.table_markdown() + "\n" + result.claims_markdown())
    return files


def _jsonable(x: Any) -> Any:
    """Strict-JSON copy: NaN / inf floats become None (e.g. the shift columns of non-inventory domains)."""
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _write_json(result: StudyResult) -> None:
    _atomic_text(Path(result.files["json"]), json.dumps(_jsonable(result.to_dict()), indent=1, allow_nan=False) + "\n")


def _png_bytes(fig: Any) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    return buf.getvalue()


def _write_figures(result: StudyResult, sims: dict, post_vals: dict) -> None:
    """Two PNGs (Agg canvas, no global backend change): return distributions and constraint values vs d0."""
    from matplotlib.figure import Figure

    from rcmdp_lp._io import atomic_write_bytes

    reps = result.variants
    name = result.config.domain
    n = len(reps)
    ncol = 2 if n > 1 else 1
    nrow = int(math.ceil(n / ncol))
    fig = Figure(figsize=(5.2 * ncol, 3.2 * nrow))
    allv = np.concatenate([sims[r.variant] for r in reps])
    lo, hi = np.quantile(allv, [0.001, 0.999])
    pad = 0.03 * (hi - lo + 1e-12)
    bins = np.linspace(lo - pad, hi + pad, 50)
    axes = fig.subplots(nrow, ncol, squeeze=False, sharex=True)
    for i, r in enumerate(reps):
        ax = axes[i // ncol][i % ncol]
        x = sims[r.variant]
        ax.hist(np.clip(x, bins[0], bins[-1]), bins=bins, color=COLORS.get(r.variant, "grey"), alpha=0.8)
        ax.axvline(r.sim_mean, color="k", lw=1.5, label=f"simulated mean {r.sim_mean:.1f}")
        ax.axvline(-r.true_cost, color="k", lw=1, ls="--", label=f"exact expected {-r.true_cost:.1f}")
        ax.axvline(-r.robust_cost, color="red", lw=1, ls=":", label=f"worst-case value {-r.robust_cost:.1f}")
        ax.set_title(f"{LABELS.get(r.variant, r.variant)} ({r.verdict} d0)", fontsize=10)
        ax.legend(fontsize=7, loc="best")
        ax.set_ylabel("episodes")
    for j in range(n, nrow * ncol):
        axes[j // ncol][j % ncol].set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("discounted return on the true model")
    fig.suptitle(f"{name}: return distributions, {result.simulation['episodes']} episodes, "
                 f"T = {result.simulation['horizon']}, n = {result.config.n}, delta = {result.config.delta}",
                 fontsize=11)
    atomic_write_bytes(Path(result.files["figure_returns"]), _png_bytes(fig))

    fig = Figure(figsize=(max(6.0, 1.9 * n + 2), 4.2))
    ax = fig.subplots()
    xs = np.arange(n)
    pv = [post_vals[r.variant] for r in reps]
    ax.boxplot(pv, positions=xs, widths=0.35, showfliers=True, flierprops={"markersize": 2},
               medianprops={"color": "grey"})
    off = 0.25
    ax.scatter(xs - off, [r.nominal_constraint for r in reps], marker="s", color="tab:blue", label="nominal", zorder=3)
    ax.scatter(xs + off, [r.true_constraint for r in reps], marker="o", color="k", label="true model", zorder=3)
    ax.scatter(xs, [r.robust_constraint for r in reps], marker="v", s=60, color="red",
               label="worst case (certified)", zorder=3)
    if any(r.shifts for r in reps):
        for i, r in enumerate(reps):
            ys = [s["true_constraint"] for s in r.shifts]
            ax.scatter(np.full(len(ys), xs[i] + 1.6 * off), ys, marker=".", color="tab:purple", s=14,
                       label="demand shifts" if i == 0 else None, zorder=2)
    ax.axhline(result.budget.d0, color="tab:green", lw=1.5, ls="--", label=f"budget d0 = {result.budget.d0:.3g}")
    ax.set_xticks(xs)
    ax.set_xticklabels([LABELS.get(r.variant, r.variant).replace(" ", "\n", 1) for r in reps], fontsize=8)
    ax.set_ylabel("discounted constraint cost")
    ax.set_title(f"{name}: constraint values vs d0 (boxes: {result.config.posterior_models} posterior models)",
                 fontsize=10)
    ax.legend(fontsize=7, loc="best")
    atomic_write_bytes(Path(result.files["figure_constraints"]), _png_bytes(fig))
