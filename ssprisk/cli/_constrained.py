"""``ssprisk solve --constraint``: constrained planning on the command line.

The constraints are read twice, before any computation: their text by argparse
(:func:`constraint_arg`, :func:`ssprisk.constrained.parse_constraint_text`), then against the
model once it is built (:func:`check_constraints`): an outcome the model does not have (with the
flag that declares it for the model's source), a bound outside [0, 1] for a probability, a second
cost (the command line has none), two VaR/CVaR bounds, a CVaR objective with one, costs off any
grid without ``--cost-scale``. Each is a one-line :class:`~ssprisk.cli._checks.UsageError` naming
the ``--constraint`` as given. :func:`solve_and_report` then calls
:func:`ssprisk.solve_constrained` and prints the answer: the value, its status, the dual bound and
the gap, each constraint's value, bound and activity, the exact outcome probabilities and the
states where the policy randomizes (for an infeasible problem, the least value a policy attains).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np

from ssprisk.batch.constrained import constraint_rows as rows_in_order
from ssprisk.cli._checks import UsageError
from ssprisk.constrained import parse_constraint_text, solve_constrained
from ssprisk.constrained.functionals import parse_constraints, solved_as, spec_name
from ssprisk.model.labels import suggest
from ssprisk.model.mdp import SSP
from ssprisk.risk import CVaR, RiskMeasure
from ssprisk.rover.grid import ACTIONS, RoverGrid
from ssprisk.static import StaticPolicy
from ssprisk.static.grid import on_grid, rational_scale
from ssprisk.status import INFEASIBLE

__all__ = ["GivenConstraint", "constraint_arg", "check_constraints", "solve_and_report", "most_likely",
           "randomized_pairs", "randomized_at_start", "constraint_rows", "checked_as", "OUTCOME_HINTS"]  # fmt: skip

#: How each model source declares a failure outcome (for the error of a constraint on an outcome the model lacks).
OUTCOME_HINTS = {
    "grid": "a rover grid's obstacles are failures with --obstacle-mode fail --collision-cost C",
    "prism": "name the failure states with --failure LABEL (a label or a PRISM expression)",
    "transitions": "name the failure states with --failure LABELS, or end rows in an outcome column",
    "gym": "with --gym the failures are the terminated steps rewarded less than the goal's (--failure auto, the "
    "default: FrozenLake's holes), and this environment may have none",
}
#: At most this many randomized (state, budget) pairs are printed.
SHOWN = 8


@dataclass(frozen=True)
class GivenConstraint:
    """One ``--constraint`` as given (``text``) and as read (``spec <= bound``)."""

    text: str
    spec: str
    bound: float


def constraint_arg(text: str) -> GivenConstraint:
    """An argparse type: ``SPEC<=BOUND`` (:func:`ssprisk.constrained.parse_constraint_text`)."""
    try:
        spec, bound = parse_constraint_text(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return GivenConstraint(text, spec, bound)


def _check_names(ssp: SSP, given: list[GivenConstraint], source: str) -> None:
    for g in given:
        # the names as ssprisk.constrained reads them, in the command line's words (the flags that declare them)
        kind, name = spec_name(g.spec) or (None, None)
        if kind == "outcome" and name not in ssp.outcome_names:
            names = list(ssp.outcome_names)
            close = suggest(name, names)
            hint = f"{close} ({OUTCOME_HINTS[source]})" if close else f"; {OUTCOME_HINTS[source]}"
            raise UsageError(f"--constraint {g.text!r}: the model has no outcome {name!r} (its outcomes: "
                             f"{', '.join(names)}){hint}")  # fmt: skip
        if kind == "cost" and name.lower() not in ("c", "cost"):
            raise UsageError(f"--constraint {g.text!r}: the command line has no second cost {name!r} (that "
                             "is ssprisk.solve_constrained's costs=); bound the model's expected cost with "
                             "e<=BOUND")  # fmt: skip


def _check_grid(ssp: SSP, what: str, cost_scale: float | None) -> None:
    if cost_scale is not None:
        if not on_grid(ssp, cost_scale):
            x = f"{cost_scale:g}"
            raise UsageError(f"{what}: --cost-scale {x}: some step cost times {x} is not an integer; name a "
                             "--cost-scale that makes every cost one (10 for costs in tenths)")  # fmt: skip
    elif not on_grid(ssp) and rational_scale(ssp) is None:
        raise UsageError(f"{what}: VaR and CVaR of the total cost are exact on a cost grid, and this model's step "
                         "costs are on none (not fractions with small denominators); pass --cost-scale K such that "
                         "every cost times K is an integer, or round the costs")  # fmt: skip


def check_constraints(ssp: SSP, risk: RiskMeasure, given: list[GivenConstraint], source: str,
                      cost_scale: float | None) -> None:  # fmt: skip
    """Every constraint checked against the model, and the cost grid its VaR/CVaR need (see the module)."""
    _check_names(ssp, given, source)
    parsed = []
    for g in given:
        try:
            (c,) = parse_constraints(ssp, [(g.spec, g.bound)])
        except ValueError as exc:
            raise UsageError(f"--constraint {g.text!r}: {exc}") from None
        parsed.append(c)
    tails = [g.text for g, c in zip(given, parsed, strict=True) if not c.linear]
    if len(tails) > 1:
        raise UsageError(f"--constraint {tails[0]!r} and {tails[1]!r}: one VaR or CVaR bound at a time (each needs "
                         "its own budget); bound probabilities and expectations beside it")  # fmt: skip
    cvar = isinstance(risk, CVaR) and risk.eps < 1.0
    if cvar and tails:
        raise UsageError(f"--risk {risk.spec} with --constraint {tails[0]!r}: one VaR or CVaR at a time (each needs "
                         "its own budget); bound probabilities and expectations instead")  # fmt: skip
    if not cvar and not tails:
        if cost_scale is not None:
            raise UsageError("--cost-scale sets the cost grid of VaR and CVaR, and neither --risk nor any "
                             "--constraint here uses one")  # fmt: skip
        return
    _check_grid(ssp, f"--constraint {tails[0]!r}" if tails else f"--risk {risk.spec}", cost_scale)


def constraint_rows(sol, given: list[GivenConstraint]) -> list[tuple[GivenConstraint, object]]:
    """Each given constraint with its row of ``sol.constraints`` (:func:`ssprisk.batch.constrained.constraint_rows`)."""
    return list(zip(given, rows_in_order(sol, [g.spec for g in given]), strict=True))


def checked_as(g: GivenConstraint) -> str:
    """``" (as P(C > b) <= eps)"`` when the solver checks the constraint as another quantity
    (:func:`ssprisk.constrained.functionals.solved_as`), else ""."""
    other = solved_as(g.spec, g.bound)
    return "" if other is None else f" (as {other})"


def most_likely(ssp: SSP, policy) -> np.ndarray:
    """The most likely action of every state (with the whole budget, for a budget-dependent policy), shape (S,)."""
    if isinstance(policy, StaticPolicy):
        actions = np.array(policy.actions_at(0), dtype=np.int64)
        for s, p in policy.mixing_at(0).items():
            actions[s] = int(np.argmax(p))
        return actions
    return np.argmax(np.asarray(policy), axis=1)


def randomized_pairs(policy) -> list[tuple[int | None, int, np.ndarray]]:
    """``(units left or None, state, action probabilities)`` of every place the policy randomizes
    (units left None for a stationary policy; -1 once the budget is spent)."""
    if policy is None:
        return []
    if isinstance(policy, StaticPolicy):
        order = sorted(policy.mixing, key=lambda key: (-key[0], key[1]))  # the whole budget first, spent last
        return [(lv, st, np.asarray(policy.mixing[lv, st])) for lv, st in order]
    pi = np.asarray(policy)
    return [(None, int(s), pi[s]) for s in np.flatnonzero(np.count_nonzero(pi > 0, axis=1) > 1)]


def randomized_at_start(policy) -> np.ndarray:
    """The states where the policy randomizes (with the whole budget, for a budget-dependent one), sorted."""
    if isinstance(policy, StaticPolicy):
        return np.array(sorted(policy.mixing_at(0)), dtype=np.int64)
    return np.array([s for _, s, _ in randomized_pairs(policy)], dtype=np.int64)


def _name(labels, i: int, kind: str) -> str:
    """A state or an action by its label, or ``kind`` and its index when the model has no labels."""
    return f"{kind} {i}" if labels is None else repr(labels[i]) if isinstance(labels[i], str) else str(labels[i])


def _print_randomized(ssp: SSP, policy, layout) -> None:
    pairs = randomized_pairs(policy)
    if not pairs:
        print("the policy is deterministic (it randomizes nowhere)")
        return
    parts = []
    rover = isinstance(layout, RoverGrid)
    actions = ACTIONS if rover and ssp.action_labels is None else ssp.action_labels  # the rover's E, W, N, S
    for left, s, p in pairs[:SHOWN]:
        probs = ", ".join(f"{_name(actions, a, 'action')}: {p[a]:.6g}" for a in np.flatnonzero(p > 0))
        where = "" if left is None else " once the budget is spent" if left < 0 else f" with {left} budget unit(s) left"
        cell = ""
        if rover:  # rows counted from the bottom, as the map is printed
            r, c = layout.coords(s)
            cell = f" (row {int(r)}, column {int(c)})"
        parts.append(f"{_name(ssp.state_labels, s, 'state')}{cell}{where} ({probs})")
    more = f"; and {len(pairs) - SHOWN} more" if len(pairs) > SHOWN else ""
    print(f"randomizes at {len(pairs)} place(s): {'; '.join(parts)}{more}")


def _print_answer(sol, given: list[GivenConstraint]) -> None:
    if sol.status == INFEASIBLE:
        print("value at the start: INFEASIBLE (no policy meets the constraints)")
        for g, r in constraint_rows(sol, given):
            if np.isfinite(r.least):
                lower = f" (certified >= {r.least_lower:.10g})" if np.isfinite(r.least_lower) else ""
                verdict = "above" if r.least > r.bound else "within"
                print(f"constraint {g.spec} <= {g.bound:g}: the least value a policy attains is {r.least:.10g}"
                      f"{lower}, {verdict} the bound")  # fmt: skip
        print(f"status {sol.status}; {sol.message}")
        return
    note = "" if sol.converged else f" (status {sol.status}: the gap is above the tolerance, see below)"
    print(f"value at the start = {sol.value:.10g}{note}")
    print(f"status {sol.status}, dual bound {sol.dual_bound:.10g}, certified relative gap {sol.error_bound:.1e}")
    for g, r in constraint_rows(sol, given):
        state = "active" if r.active else "inactive"
        print(f"constraint {g.spec} <= {g.bound:g}{checked_as(g)}: {r.value:.10g} (certified error {r.error:.1e}), "
              f"{state}" + ("" if r.holds else ", NOT certified within its bound"))  # fmt: skip
    shown = ", ".join(f"{name} {p:.10g}" for name, p in sol.outcomes.items())
    print(f"outcome probabilities from the start (exact): {shown}")


def solve_and_report(model, risk: RiskMeasure, given: list[GivenConstraint], method: str, cost_scale):
    """:func:`ssprisk.solve_constrained` of the model, its answer printed (see the module)."""
    ssp = model.ssp
    sol = solve_constrained(ssp, risk, [(g.spec, g.bound) for g in given], method=method, cost_scale=cost_scale,
                            on_failure="return")  # fmt: skip
    bounds = ", ".join(f"{g.spec} <= {g.bound:g}" for g in given)
    print(f"{model.description}, constrained: minimize {risk.name} subject to {bounds}; method {sol.method}")
    _print_answer(sol, given)
    if sol.status != INFEASIBLE:
        _print_randomized(ssp, sol.policy, model.layout)
        if isinstance(model.layout, RoverGrid):  # its most likely actions as arrows
            print(model.layout.render(most_likely(ssp, sol.policy), legend=True))
    return sol
