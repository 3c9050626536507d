"""Shared constants and argument checks of the study package (domains, labels, colours)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rcmdp_lp import domains as _domains

__all__ = ["DOMAIN_NAMES", "PAPER_DOMAINS", "DOMAIN_DEFAULTS", "DOMAIN_QUICK", "DEFAULT_PG", "DOMAIN_PG", "LABELS", "COLORS"]

#: Domain names accepted by :class:`StudyConfig` (``"river-swim"`` spellings are normalised).
DOMAIN_NAMES = ("inventory", "river_swim", "machine_replacement", "garnet", "gridworld")
#: The paper's study domains: the defaults of the budget sweep and of ``validation/study_inventory.py --all-domains``
#: (the gridworld is run on request, ``--domain gridworld``).
PAPER_DOMAINS = DOMAIN_NAMES[:4]

#: Builder arguments of each domain in the full study and in the quick one.
DOMAIN_DEFAULTS: dict[str, dict[str, Any]] = {
    "inventory": {"S": 20},
    "river_swim": {},
    "machine_replacement": {},
    "garnet": {"S": 20, "A": 4, "branching": 4, "rng": 1},
    "gridworld": {"side": 5, "rng": 0},  # S = 25, A = 4: dense, the study's exact references stay fast
}
DOMAIN_QUICK: dict[str, dict[str, Any]] = {
    "inventory": {"S": 8},
    "river_swim": {},
    "machine_replacement": {},
    "garnet": {"S": 8, "A": 3, "branching": 3, "rng": 1},
    "gridworld": {"side": 3, "rng": 0},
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


def _meets_rounding(value: float, budget: float, *scales: float) -> bool:
    """``value <= budget`` up to rounding: ``value - budget <= 1e-9 (|value| + |budget| + sum |scales|)``.

    ``scales`` are other values of the same constraint (its range over policies, the policy's robust value),
    so that a budget at 0 still allows a rounding error of the data's size; non-finite ones are ignored. A
    budget of ``+inf`` is met by every finite value. The earlier ``budget (1 + 1e-9) + 1e-9`` had an absolute
    floor and, for a negative budget, moved the threshold the wrong way.
    """
    value, budget = float(value), float(budget)
    if budget == math.inf:
        return not math.isnan(value)
    s = sum(abs(float(x)) for x in scales if math.isfinite(float(x)))
    return bool(value - budget <= 1e-9 * (abs(value) + abs(budget) + s))


#: Relative size below which two expected returns are a tie, not a win (:func:`_clearly_above`).
RETURN_TIE_RTOL = 1e-9


def _clearly_above(a: float, *others: float) -> bool:
    """``a`` exceeds every one of ``others`` by more than rounding: ``a - b > 1e-9 (|a| + |b|)``.

    The paper's claims compare expected returns ("higher return"); two policies that differ by rounding
    (Garnet's non-robust and robust unconstrained policies: 2.831044963822787 against ...799, the same
    policy to 2e-13) are a tie, which does not make one higher. A NaN never exceeds.
    """
    a = float(a)
    for b in others:
        b = float(b)
        if not a - b > RETURN_TIE_RTOL * (abs(a) + abs(b)):
            return False
    return True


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

