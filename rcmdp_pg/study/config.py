"""The study's configuration: :class:`StudyConfig`, the embedded defaults and :func:`default_config`."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np

from rcmdp_lp._validation import check_choice

from rcmdp_lp._validation import check_gamma

from .._config import GRADIENTS, VARIANTS, PGConfig, check_fields, resolve_horizon
from .._train import MAX_BATCH_STEPS, MAX_ITERATIONS
from ._common import (DEFAULT_PG, DOMAIN_DEFAULTS, DOMAIN_PG, DOMAIN_QUICK, _MAX_INT, _check_domain_kwargs,
                      _norm_domain, _posint, _real, _show)

__all__ = ["StudyConfig", "DEFAULT_CONFIG", "QUICK_CONFIG", "default_config", "COMPARE_ALGORITHMS", "ALGORITHM_LABELS",
           "TrainSpec", "train_specs", "build_domain", "domain_shape", "MAX_DOMAIN_ENTRIES", "MAX_HORIZON",
           "MAX_SIMULATED_STEPS", "MAX_STEP_ENTRIES", "MAX_MODEL_STACK_ENTRIES"]

# ---------------------------------------------------------------------------
# size limits of a study run (docs/study.md, "Limits"), checked by StudyConfig before any work
#: Most entries ``S x A x S`` of the study's (dense) domain: 2**24, 128 MiB as float64 (inventory ``S <= 256``).
MAX_DOMAIN_ENTRIES = 1 << 24
#: Longest simulated episode ``T`` (``horizon``, or the one ``horizon_tol`` and the domain's ``gamma`` give):
#: the simulation loops over the ``T`` steps.
MAX_HORIZON = 10**6
#: Most simulated steps per policy, ``episodes x T``.
MAX_SIMULATED_STEPS = 10**8
#: Most entries of the arrays of one simulated step, ``episodes x max(S, A)`` (2**27: 1 GiB as float64).
MAX_STEP_ENTRIES = 1 << 27
#: Most entries of a stack of models (the posterior draws, the edge of the set), ``models x S x A x S``
#: (2**28: 2 GiB as float64).
MAX_MODEL_STACK_ENTRIES = 1 << 28

#: Per domain: its size arguments with their smallest values, and ``(S, A)`` from them.
_SHAPES = {
    "inventory": ({"S": 2}, lambda k: (k["S"], k["S"])),
    "river_swim": ({"S": 2}, lambda k: (k["S"], 2)),
    "machine_replacement": ({"ages": 2}, lambda k: (k["ages"] + 2, 2)),
    "garnet": ({"S": 1, "A": 1, "branching": 1}, lambda k: (k["S"], k["A"])),
    "gridworld": ({"side": 2}, lambda k: (k["side"] ** 2, 4)),
}


def _builder_default(domain: str, name: str) -> Any:
    import inspect

    from rcmdp_lp import domains as _domains

    p = inspect.signature(_domains.BUILDERS[domain]).parameters.get(name)
    return None if p is None or p.default is p.empty else p.default


def domain_shape(domain: str, kwargs: dict) -> tuple[int, int, float]:
    """``(S, A, gamma)`` of ``domains.make(domain, **kwargs)``, from the arguments alone (nothing is built).

    The size arguments (``S``, ``A``, ``branching``, ``ages``, ``side``) must be
    integers at least the builder's minimum and the dense kernel at most
    :data:`MAX_DOMAIN_ENTRIES` entries ``S x A x S``; ``gamma`` must be in
    ``[0, 1)``. Every problem is a ``ValueError`` naming ``domain_kwargs``.

    Examples
    --------
    >>> domain_shape("inventory", {"S": 8})
    (8, 8, 0.99)
    """
    mins, shape = _SHAPES[domain]
    vals: dict[str, int] = {}
    for name, lo in mins.items():
        v = kwargs.get(name, _builder_default(domain, name))
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or not lo <= v <= MAX_DOMAIN_ENTRIES:
            raise ValueError(f"`domain_kwargs.{name}` of domain {domain} must be an integer from {lo} to "
                             f"{MAX_DOMAIN_ENTRIES:,}, got {_show(v)}")
        vals[name] = int(v)
    S, A = shape(vals)
    if S * A * S > MAX_DOMAIN_ENTRIES:
        raise ValueError(f"`domain_kwargs` {_show(dict(kwargs))} give domain {domain} S = {S:,} states and A = {A:,} "
                         f"actions: S x A x S = {S * A * S:,} transition entries, more than the study's limit of "
                         f"{MAX_DOMAIN_ENTRIES:,}")
    gamma = check_gamma(kwargs.get("gamma", _builder_default(domain, "gamma")), "domain_kwargs.gamma")
    return S, A, gamma


def build_domain(domain: str, kwargs: dict) -> Any:
    """``rcmdp_lp.domains.make(domain, **kwargs)``; a problem with the arguments is a ``ValueError`` naming them.

    The builder's own errors (``TypeError``, ``OverflowError``, ``MemoryError`` as well as ``ValueError``)
    become one ``ValueError`` starting with ``domain_kwargs``.
    """
    from rcmdp_lp import domains as _domains

    try:
        return _domains.make(domain, **kwargs)
    except (TypeError, ValueError, OverflowError, MemoryError) as exc:
        raise ValueError(f"`domain_kwargs` {_show(dict(kwargs))} of domain {domain}: {exc}") from None

#: Algorithms of the comparison rows of the robust-constrained variant (``StudyConfig.compare``).
COMPARE_ALGORITHMS = ("epigraph", "lagrangian", "paper", "paper-separate")
#: Row labels of the algorithms.
ALGORITHM_LABELS = {
    "epigraph": "epigraph (library default)",
    "lagrangian": "Lagrangian (library defaults)",
    "paper": "paper Algorithm 1 as printed, library step constants",
    "paper-separate": "Algorithm 1, separate worst cases, library step constants",
}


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
        The Lagrangian rows of the constrained variants train against
        ``d0 - budget_margin * (u_hi - u_lo)`` so that the last iterate ends
        strictly feasible (the budget reported and certified against is
        ``d0``). The epigraph rows (which certify their final policy) and
        the paper's rows (the printed method has no margin) use ``d0``.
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
    reference_tol : float, optional
        Absolute gap of :func:`rcmdp_lp.reference_optimum` (default None: its
        own default, ``1e-5`` relative to the root bracket's ends).
    compare : tuple of str, default ("lagrangian", "paper", "paper-separate")
        Further rows of the robust-constrained variant, one per algorithm of
        :data:`COMPARE_ALGORITHMS` (the default row uses ``pg``'s algorithm,
        i.e. the epigraph solver): ``"lagrangian"`` (the library's Lagrangian
        defaults, exact gradient), ``"paper"`` (Algorithm 1 as printed,
        :meth:`rcmdp_pg.PGConfig.paper_algorithm1`, Monte Carlo, shared worst
        case) and ``"paper-separate"`` (the same with separate worst cases);
        ``"epigraph"`` adds an explicit epigraph row. Empty: none.
    edge_models : int, default 50
        Random extreme points of the ambiguity set for the edge-of-the-set
        test (:func:`rcmdp_pg.study.edge_transitions`), besides the worst
        cases of every trained policy.

    Limits
    ------
    Checked on construction, so ``rcmdp study --show-config`` already
    refuses a run that would not fit (docs/study.md, "Limits"); each is a
    ``ValueError`` naming the field:

    - the domain: its size arguments are integers and ``S x A x S <=``
      :data:`MAX_DOMAIN_ENTRIES` (2**24); ``domain_kwargs.gamma`` in ``[0, 1)``;
    - ``iterations <=`` :data:`rcmdp_pg._train.MAX_ITERATIONS` (10**7);
    - the simulation: ``T <=`` :data:`MAX_HORIZON` (10**6) with ``T`` the
      resolved horizon, ``episodes x T <=`` :data:`MAX_SIMULATED_STEPS`
      (10**8) and ``episodes x max(S, A) <=`` :data:`MAX_STEP_ENTRIES` (2**27);
    - the model stacks: ``posterior_models x S A S`` and
      ``(edge_models + 2 x rows) x S A S <=`` :data:`MAX_MODEL_STACK_ENTRIES`
      (2**28);
    - Monte Carlo training (``gradient="monte-carlo"``, the paper's rows):
      ``batch_size x horizon <=`` :data:`rcmdp_pg._train.MAX_BATCH_STEPS`;
    - an unknown field name is a ``ValueError`` too (not Python's ``TypeError``).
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
    reference_tol: float | None = None
    compare: tuple = ("lagrangian", "paper", "paper-separate")
    edge_models: int = 50

    def __new__(cls, *args: Any, **kwargs: Any) -> "StudyConfig":
        check_fields(cls, args, kwargs, "config")  # a misspelt keyword: ValueError, not TypeError
        return super().__new__(cls)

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
        if self.iterations > MAX_ITERATIONS:
            raise ValueError(f"`iterations` must be at most {MAX_ITERATIONS:,} (rcmdp_pg.train's limit), "
                             f"got {self.iterations:,}")
        if not isinstance(self.pg, dict):
            raise ValueError(f"`pg` must be a dict of PGConfig fields, got {type(self.pg).__name__}")
        set_("pg", dict(self.pg))
        pg_names = [f.name for f in fields(PGConfig)]
        unknown = sorted(str(k) for k in self.pg if k not in pg_names)
        if unknown:
            raise ValueError(f"`pg` has unknown PGConfig field(s) {unknown}; expected a subset of {pg_names}")
        try:
            pgc = PGConfig(**self.pg)  # validates the values
        except ValueError as exc:
            raise ValueError(f"`pg`: {exc}") from None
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
        if self.reference_tol is not None:
            set_("reference_tol", _real(self.reference_tol, "reference_tol", 0.0, open_lo=True))
        if not isinstance(self.compare, (str, list, tuple)):
            raise ValueError(f"`compare` must be an algorithm name or a list of them, got {self.compare!r}")
        cmp_ = (self.compare,) if isinstance(self.compare, str) else tuple(self.compare)
        for a in cmp_:
            check_choice(a, "compare", COMPARE_ALGORITHMS)
        if len(set(cmp_)) != len(cmp_):
            raise ValueError(f"`compare` must not repeat an algorithm, got {list(cmp_)}")
        set_("compare", cmp_)
        if isinstance(self.edge_models, bool) or not isinstance(self.edge_models, (int, np.integer)) \
                or not 0 <= self.edge_models <= 100000:
            raise ValueError(f"`edge_models` must be an integer in [0, 100000], got {_show(self.edge_models)}")
        set_("edge_models", int(self.edge_models))
        self._check_sizes(pgc)

    def _check_sizes(self, pgc: PGConfig) -> None:
        """The limits of docs/study.md ("Limits"): domain size, simulated steps, model stacks, Monte Carlo batches."""
        S, A, gamma = domain_shape(self.domain, self.domain_kwargs)
        T = resolve_horizon(self.horizon, self.horizon_tol, gamma)
        how = "`horizon`" if self.horizon is not None else f"`horizon_tol` = {self.horizon_tol:g} at gamma = {gamma!r}"
        if T > MAX_HORIZON:
            raise ValueError(f"`horizon` (the simulated episode length T) must be at most {MAX_HORIZON:,} steps, "
                             f"got T = {T:,} (from {how})")
        if self.episodes * T > MAX_SIMULATED_STEPS:
            raise ValueError(f"`episodes` x horizon must be at most {MAX_SIMULATED_STEPS:,} simulated steps per "
                             f"policy, got {self.episodes:,} x {T:,} = {self.episodes * T:,}")
        if self.episodes * max(S, A) > MAX_STEP_ENTRIES:
            raise ValueError(f"`episodes` x max(S, A) must be at most {MAX_STEP_ENTRIES:,} (the arrays of one "
                             f"simulated step), got {self.episodes:,} x {max(S, A):,}")
        size = S * A * S
        if self.posterior_models * size > MAX_MODEL_STACK_ENTRIES:
            raise ValueError(f"`posterior_models` x S x A x S must be at most {MAX_MODEL_STACK_ENTRIES:,} entries "
                             f"(the posterior draws are held at once), got {self.posterior_models:,} x {size:,}")
        rows = len(self.variants) + len(self.compare)
        if (self.edge_models + 2 * rows) * size > MAX_MODEL_STACK_ENTRIES:
            raise ValueError(f"(`edge_models` + 2 x rows) x S x A x S must be at most {MAX_MODEL_STACK_ENTRIES:,} "
                             f"entries (the edge-of-the-set models are held at once), got "
                             f"({self.edge_models:,} + 2 x {rows}) x {size:,}")
        mc = [("`pg`", pgc.batch_size, pgc.resolved_horizon(gamma))] if self.gradient == "monte-carlo" else []
        if any(a.startswith("paper") for a in self.compare):
            mc.append(("the paper's rows", 1, resolve_horizon(None, PGConfig().horizon_tol, gamma)))
        for what, batch, t in mc:
            if batch * t > MAX_BATCH_STEPS:
                raise ValueError(f"Monte Carlo training ({what}): batch_size x horizon must be at most "
                                 f"{MAX_BATCH_STEPS:,} steps per iteration, got {batch:,} x {t:,} at gamma = {gamma!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (``variants`` as a list)."""
        d = asdict(self)
        d["variants"] = list(self.variants)
        d["compare"] = list(self.compare)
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



@dataclass(frozen=True)
class TrainSpec:
    """One trained row of the study: its name, variant, algorithm, gradient, :class:`PGConfig` and budget.

    ``name`` is the variant for the default rows and ``"<variant>@<algorithm>"``
    for the comparison rows; ``budget`` is the ``d0`` the row trains against
    (``nominal_d0`` for the non-robust constrained baseline, ``d0`` for the other
    constrained rows, nan for the unconstrained ones).
    """

    name: str
    variant: str
    algorithm: str
    gradient: str
    config: PGConfig
    budget: float

    @property
    def train_algorithm(self) -> str:
        """The ``algorithm`` argument of :func:`rcmdp_pg.train` (both paper rows are ``"paper"``)."""
        return "paper" if self.algorithm.startswith("paper") else self.algorithm


def train_specs(cfg: StudyConfig, budget: Any) -> list[TrainSpec]:
    """The rows :func:`rcmdp_pg.study.run_study` (and the budget sweep) train, in order.

    The default rows (one per ``cfg.variants``) use ``cfg.pg`` and
    ``cfg.gradient``; the non-robust constrained baseline trains against the
    budget rule on the nominal scale (``budget.nominal_d0``). Then one
    robust-constrained row per ``cfg.compare`` algorithm: the paper's rows
    are Monte Carlo with no budget margin (the printed method has none).
    """
    u_range = budget.u_hi - budget.u_lo
    base = cfg.pg_config(u_range)
    out = []
    for v in cfg.variants:
        d0 = budget.d0
        pgc = base
        if v == "nonrobust-constrained" and math.isfinite(budget.nominal_d0):
            d0 = budget.nominal_d0
            pgc = cfg.pg_config(budget.nominal_hi - budget.nominal_lo)
        alg = pgc.algorithm if pgc.algorithm != "auto" else (
            "epigraph" if v.endswith("-constrained") else "lagrangian")
        if alg == "epigraph":  # the epigraph certifies its final policy: no margin needed
            pgc = PGConfig(**{**pgc.to_dict(), "budget_margin": 0.0})
        out.append(TrainSpec(v, v, alg, cfg.gradient, pgc, float(d0) if v.endswith("-constrained") else math.nan))
    if "robust-constrained" in cfg.variants or cfg.compare:
        for a in cfg.compare:
            if a in ("paper", "paper-separate"):
                pgc = PGConfig.paper_algorithm1(adversary="cost" if a == "paper" else "separate",
                                                iterations=cfg.iterations)
                grad = "monte-carlo"
            else:
                pgc = PGConfig(**{**base.to_dict(), "algorithm": a,
                                  "budget_margin": 0.0 if a == "epigraph" else base.budget_margin})
                grad = cfg.gradient
            out.append(TrainSpec(f"robust-constrained@{a}", "robust-constrained", a, grad, pgc, float(budget.d0)))
    return out
