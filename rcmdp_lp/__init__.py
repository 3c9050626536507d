"""rcmdp_lp: exact worst cases, robust evaluation and certificates for robust constrained MDPs.

Implements the model of Russel, Benosman and Van Baar, "Robust
Constrained-MDPs" (2020); the mathematics is in docs/ of the project.
"""

from ._numba_cache import ensure_cache_dir as _ensure_cache_dir

_ensure_cache_dir()  # before the first compiled kernel: a read-only install still imports (rcmdp_lp._numba_cache)

from ._data import SupportOnlyWarning, UnvisitedPairWarning, estimate, hoeffding_radius  # noqa: E402
from ._errors import ConvergenceError, RcmdpError, SolverError
from ._evaluate import Evaluation, RobustEvaluation, bellman_operator, evaluate, robust_evaluate
from ._io import load_model, load_policy, save_model, save_policy
from ._model import RCMDP
from .sets import AmbiguitySet, L1Ball, LInfBall, WeightedL1Ball
from .sets import SRectL1Ball
from .sets import ScenarioSet
from ._worst import worst_case, worst_case_values
from ._certify import Certificate, certify
from ._verify import VerifyReport, policy_sha256, verify, verify_report
from ._reference import (
    CMDPSolution, LagrangianBound, MDPSolution, RobustMDPSolution, best_lagrangian_bound,
    lagrangian_bound, solve_cmdp, solve_mdp, solve_robust_mdp,
)
from ._bnb import BnBProgress, Reference, reference_optimum
from ._reference_io import load_reference, save_reference
from ._gym import from_gymnasium
from . import domains

__version__ = "0.1.0"  # the distribution's version (pyproject.toml reads it)

__all__ = [
    "from_gymnasium",
    "solve_mdp",
    "solve_cmdp",
    "solve_robust_mdp",
    "lagrangian_bound",
    "best_lagrangian_bound",
    "reference_optimum",
    "MDPSolution",
    "CMDPSolution",
    "RobustMDPSolution",
    "LagrangianBound",
    "Reference",
    "BnBProgress",
    "RCMDP",
    "AmbiguitySet",
    "L1Ball",
    "LInfBall",
    "WeightedL1Ball",
    "SRectL1Ball",
    "ScenarioSet",
    "hoeffding_radius",
    "estimate",
    "UnvisitedPairWarning",
    "SupportOnlyWarning",
    "worst_case",
    "worst_case_values",
    "evaluate",
    "robust_evaluate",
    "bellman_operator",
    "Evaluation",
    "RobustEvaluation",
    "RcmdpError",
    "SolverError",
    "ConvergenceError",
    "load_model",
    "save_model",
    "load_policy",
    "save_policy",
    "save_reference",
    "load_reference",
    "domains",
    "certify",
    "Certificate",
    "verify",
    "verify_report",
    "VerifyReport",
    "policy_sha256",
]
