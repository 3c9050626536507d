"""Old location of the ambiguity sets: they live in :mod:`rcmdp_lp.sets` (one module per set).

Kept so that old imports and pickles keep working.
"""

from .sets import AmbiguitySet, L1Ball, LInfBall, WeightedL1Ball, ambiguity_from_dict
from .sets.base import _readonly

__all__ = ["AmbiguitySet", "L1Ball", "LInfBall", "WeightedL1Ball", "ambiguity_from_dict"]
