"""Old location of the numpy worst-case rows (``method="numpy"``): they live in the set modules.

:func:`l1_worst` is in :mod:`rcmdp_lp.sets.l1`, :func:`linf_worst` in
:mod:`rcmdp_lp.sets.linf`, :func:`weighted_l1_worst` in
:mod:`rcmdp_lp.sets.weighted_l1`. Kept so that old imports keep working.
"""

from scipy import optimize, sparse  # noqa: F401  (patched by tests as ``_worst_fast.optimize``)

from .sets._greedy import _prefix_index, _walk  # noqa: F401
from .sets.l1 import l1_worst
from .sets.linf import linf_worst
from .sets.weighted_l1 import _HIGHS_METHODS, _radius_zero_lam, _weighted_l1_highs, weighted_l1_worst  # noqa: F401

__all__ = ["l1_worst", "linf_worst", "weighted_l1_worst"]
