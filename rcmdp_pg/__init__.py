"""rcmdp_pg: robust-constrained policy gradient (the paper's Algorithm 1), certified by :mod:`rcmdp_lp`."""

from rcmdp_lp import __version__  # one distribution, one version

from ._config import PGConfig
from ._policy import softmax_policy
from ._result import PGResult
from ._optimality import OptimalityReport, check_optimality
from ._saddle import SaddleReport, check_saddle, regression_check, relative_gap
from ._train import train
from ._sweep import SweepResult, sweep
from .study import StudyConfig, StudyResult, run_study

__all__: list[str] = [
    "PGConfig",
    "PGResult",
    "SaddleReport",
    "OptimalityReport",
    "check_optimality",
    "check_saddle",
    "regression_check",
    "relative_gap",
    "softmax_policy",
    "train",
    "StudyConfig",
    "StudyResult",
    "run_study",
    "SweepResult",
    "sweep",
]
