"""Well-posedness: Assumption 1, Proposition 2, and the robust finiteness certificate.

Owns the decisions that need no solve: Assumption 1 (a proper policy exists), the paper's
Proposition 2 bound and the counterexample to it for risk-averse measures, and the robust
certificate's graph part, :func:`finite_certificate` (which states have a robustly proper
policy) with the tau-step scan :func:`tau_bound`. The certificate's bound on :math:`J^*` by an
exact policy evaluation, :func:`ssprisk.robust_certificate`, needs the solvers and lives in
:mod:`ssprisk.solvers.bounds`. May import :mod:`ssprisk.operators` and everything below it.
"""

from ssprisk.wellposed.certificate import (
    AssumptionCheck,
    Prop2Bound,
    RobustCertificate,
    check_assumption1,
    finite_certificate,
    finite_part,
    proposition2_bound,
    tau_bound,
)

__all__ = [
    "AssumptionCheck",
    "check_assumption1",
    "Prop2Bound",
    "proposition2_bound",
    "RobustCertificate",
    "finite_certificate",
    "finite_part",
    "tau_bound",
]
