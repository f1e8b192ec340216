"""ssprisk: risk-averse stochastic shortest path planning.

Reproduces and extends Ahmadi, Dixit, Burdick and Ames, "Risk-Averse Stochastic Shortest
Path Planning" (CDC 2021): the transient MDP model, coherent one-step risk measures, exact
risk-averse Bellman solvers whose every ``"optimal"`` is certified, a correct well-posedness
certificate, the paper's difference-convex programs, and the rover experiment of its Table 1.

The top level holds what a user of the library needs; the rest lives in subpackages by
domain, which load on first attribute access (``ssprisk.rover``, ``ssprisk.paper``, ...):

================  ==========================================================================
``model``         the SSP, its storage and validation, transition records, small examples
``risk``          the one-step coherent risk measures and their risk envelopes
``operators``     Bellman and policy operators, graph operators (attractors), linear solves
``wellposed``     Assumption 1, Proposition 2, the robust finiteness certificate
``solvers``       VI, PI, Newton, exact evaluation, the certificate, settings, ``Solution``
``dcp``           the paper's difference-convex programs (cvxpy + dccp, loaded on first use)
``static``        static E, VaR, CVaR, ERM, EVaR of the total cost, certified (budget DPs, ERM)
``constrained``   how a policy's episodes end, and the cheapest policy whose failure rate meets a bound
``io``            PRISM/Storm, DRN and Gymnasium importers
``montecarlo``    Monte Carlo of a fixed policy and exact hitting probabilities
``rover``         the paper's rover grids and the analyses that need a map
``batch``         sweeps on a process pool or Dask, resumable
``paper``         Table 1, the paper's claims, the model panel, the figures
``runtime``       progress bars, atomic outputs and manifests
================  ==========================================================================

docs/architecture.md gives the import rules between them.
"""

import importlib

from ssprisk import status
from ssprisk.api import METHODS, solve
from ssprisk.batch.sweep import sweep
from ssprisk.constrained import ConstrainedSolution, ParetoFront, outcome_probabilities, pareto, solve_constrained
from ssprisk.dcp import solve_dcp
from ssprisk.errors import (
    ConvergenceError,
    ConvergenceWarning,
    IllPosedError,
    InfeasibleError,
    InvalidSSPError,
    SolverError,
)
from ssprisk.io.gym import from_gymnasium
from ssprisk.io.storm import from_prism, from_storm, to_drn
from ssprisk.model.mdp import SSP
from ssprisk.montecarlo import MonteCarloResult, simulate
from ssprisk.risk import ERM, CVaR, EVaR, Expectation, MeanSemideviation, RiskMeasure, VaR, WorstCase, parse_risk
from ssprisk.solvers.bounds import robust_certificate
from ssprisk.solvers.certification import evaluate_policy
from ssprisk.solvers.methods import brute_force, newton, policy_iteration, value_iteration
from ssprisk.solvers.solution import Solution
from ssprisk.static import StaticPolicy, StaticSolution, evaluate_static, solve_static
from ssprisk.wellposed.certificate import RobustCertificate

__version__ = "0.1.0"

__all__ = [
    "SSP",
    "RiskMeasure",
    "Expectation",
    "CVaR",
    "EVaR",
    "WorstCase",
    "MeanSemideviation",
    "VaR",
    "ERM",
    "parse_risk",
    "solve",
    "METHODS",
    "value_iteration",
    "policy_iteration",
    "newton",
    "brute_force",
    "evaluate_policy",
    "solve_dcp",
    "solve_static",
    "evaluate_static",
    "outcome_probabilities",
    "Solution",
    "StaticSolution",
    "StaticPolicy",
    "solve_constrained",
    "ConstrainedSolution",
    "pareto",
    "ParetoFront",
    "status",
    "robust_certificate",
    "RobustCertificate",
    "simulate",
    "MonteCarloResult",
    "sweep",
    "from_prism",
    "from_storm",
    "from_gymnasium",
    "to_drn",
    "InvalidSSPError",
    "IllPosedError",
    "InfeasibleError",
    "SolverError",
    "ConvergenceError",
    "ConvergenceWarning",
    "__version__",
]

#: The subpackages and modules loaded on first attribute access (as scipy does).
SUBPACKAGES = (
    "model", "risk", "operators", "wellposed", "solvers", "dcp", "static", "constrained", "io", "montecarlo",
    "rover", "batch", "paper", "runtime", "api", "cli",
)  # fmt: skip


def __getattr__(name: str):
    if name in SUBPACKAGES:
        return importlib.import_module(f"ssprisk.{name}")
    raise AttributeError(f"module 'ssprisk' has no attribute {name!r}")


def __dir__():
    return sorted({*__all__, *SUBPACKAGES})
