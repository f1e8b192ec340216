"""ssprisk: risk-averse stochastic shortest path planning.

Reproduces and extends Ahmadi, Dixit, Burdick and Ames, "Risk-Averse Stochastic Shortest
Path Planning" (CDC 2021): the transient MDP model, coherent one-step risk measures, exact
risk-averse Bellman solvers, a correct well-posedness certificate, the paper's
difference-convex programs, and the rover experiment of its Table 1.

The modules form layers, each importing only from the ones above it in this list:
``errors``, ``status``, ``outputs``, ``progress`` → ``validation``, ``records``, ``atoms`` → ``mdp`` → ``risk`` →
``linalg`` → ``operators`` → ``graph`` → ``wellposed`` → ``solution`` → ``settings`` → ``evaluation`` →
``certification`` → ``bounds`` → ``solvers`` → ``dcp`` → ``api`` → ``io``, ``gridworld``, ``rover``, ``simulate``,
``examples`` → ``sweep`` → ``experiments``, ``variants`` → ``figures`` → ``cli``.
"""

from . import status
from .api import METHODS, solve
from .bounds import robust_certificate
from .certification import evaluate_policy
from .dcp import DCProgram, build_dcp, solve_dcp
from .errors import ConvergenceError, ConvergenceWarning, IllPosedError, InvalidSSPError, SolverError
from .experiments import bound_table, paper_claims, paper_table, sensitivity, table1
from .mdp import SSP
from .operators import bellman_operator, bellman_residual, greedy_policy, policy_operator, q_values
from .risk import CVaR, EVaR, Expectation, MeanSemideviation, RiskMeasure, WorstCase, coherence_check, parse_risk
from .rover import RoverGrid, paper_grid
from .settings import DCPSettings, EvaluateSettings, NewtonSettings, PISettings, VISettings
from .simulate import (
    CollisionFloor,
    MonteCarloResult,
    WorstCaseChain,
    collision_floor,
    exact_failure_probability,
    simulate,
    worst_case_chain,
)
from .solution import Solution, SolverStats
from .solvers import brute_force, newton, policy_iteration, value_iteration
from .sweep import sweep
from .variants import MODEL_VARIANTS, model_panel, random_map_study
from .wellposed import (
    AssumptionCheck,
    Attractor,
    Prop2Bound,
    RobustCertificate,
    check_assumption1,
    finite_certificate,
    proposition2_bound,
    robust_attractor,
)

__version__ = "0.1.0"

__all__ = [
    "SSP",
    "RiskMeasure",
    "Expectation",
    "CVaR",
    "EVaR",
    "WorstCase",
    "MeanSemideviation",
    "parse_risk",
    "coherence_check",
    "Solution",
    "SolverStats",
    "status",
    "VISettings",
    "PISettings",
    "NewtonSettings",
    "EvaluateSettings",
    "DCPSettings",
    "q_values",
    "bellman_operator",
    "policy_operator",
    "greedy_policy",
    "bellman_residual",
    "value_iteration",
    "evaluate_policy",
    "policy_iteration",
    "newton",
    "solve",
    "METHODS",
    "brute_force",
    "check_assumption1",
    "proposition2_bound",
    "finite_certificate",
    "robust_certificate",
    "robust_attractor",
    "bound_table",
    "AssumptionCheck",
    "Prop2Bound",
    "RobustCertificate",
    "Attractor",
    "RoverGrid",
    "paper_grid",
    "simulate",
    "exact_failure_probability",
    "MonteCarloResult",
    "collision_floor",
    "CollisionFloor",
    "worst_case_chain",
    "WorstCaseChain",
    "sweep",
    "model_panel",
    "random_map_study",
    "MODEL_VARIANTS",
    "solve_dcp",
    "build_dcp",
    "DCProgram",
    "table1",
    "sensitivity",
    "paper_claims",
    "paper_table",
    "InvalidSSPError",
    "IllPosedError",
    "SolverError",
    "ConvergenceError",
    "ConvergenceWarning",
    "__version__",
]
