r"""The exact solvers of :math:`J = \mathfrak D J`, their settings, result and certificate.

Owns value iteration, policy iteration, safeguarded semismooth Newton and brute force
(:mod:`~ssprisk.solvers.methods`), exact policy evaluation (:mod:`~ssprisk.solvers.evaluation`),
the a-posteriori certificate that defines status ``"optimal"``
(:mod:`~ssprisk.solvers.certification`), the robust certificate's bound on :math:`J^*`
(:mod:`~ssprisk.solvers.bounds`), the settings of every method (:mod:`~ssprisk.solvers.settings`)
and the one result type :class:`Solution` (:mod:`~ssprisk.solvers.solution`). May import
:mod:`ssprisk.wellposed` and everything below it.
"""

from ssprisk.solvers.bounds import robust_certificate
from ssprisk.solvers.certification import evaluate_policy
from ssprisk.solvers.methods import brute_force, newton, policy_iteration, value_iteration
from ssprisk.solvers.settings import DCPSettings, EvaluateSettings, NewtonSettings, PISettings, VISettings
from ssprisk.solvers.solution import Solution, SolverStats

__all__ = [
    "value_iteration",
    "policy_iteration",
    "newton",
    "brute_force",
    "evaluate_policy",
    "robust_certificate",
    "Solution",
    "SolverStats",
    "VISettings",
    "PISettings",
    "NewtonSettings",
    "EvaluateSettings",
    "DCPSettings",
]
