"""Ambiguity sets: the protocol (:mod:`.base`), one module per set, and the registry (docs/sets.md).

Registering a set makes it known to model files, the command line and
:func:`ambiguity_from_dict`; every algorithm reaches it through the
:class:`AmbiguitySet` protocol. One line per set:
"""

from .base import (
    RECTANGULARITIES, WORST_METHODS, AmbiguitySet, ambiguity_from_dict, register, registered, unregister,
)
from .l1 import L1Ball
from .linf import LInfBall
from .weighted_l1 import WeightedL1Ball
from .srect_l1 import SRectL1Ball
from .scenario import ScenarioSet

register(L1Ball)
register(LInfBall)
register(WeightedL1Ball)
register(SRectL1Ball)
register(ScenarioSet)

__all__ = ["AmbiguitySet", "L1Ball", "LInfBall", "WeightedL1Ball", "SRectL1Ball", "ScenarioSet", "ambiguity_from_dict", "register", "unregister",
           "registered", "RECTANGULARITIES", "WORST_METHODS"]
