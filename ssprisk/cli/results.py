"""The result file of ``ssprisk solve --out``: the answer, the labels and the whole policy, in JSON.

One document for nested, static and constrained alike (``"format": "ssprisk.result"``, version
:data:`VERSION`; :func:`read_result` reads every version of :data:`READABLE`: version 1, without
the constrained objective, is version 2's layout of nested and static risk):

``objective``, ``model``, ``risk``
    ``"nested"``, ``"static"`` or ``"constrained"``, a one-line description of the model, and the
    measure's canonical spec (:attr:`ssprisk.RiskMeasure.spec`, e.g. ``"cvar:0.7"``: what
    :func:`ssprisk.parse_risk` reads back; constrained: the objective's).
``method``, ``value``, ``status``, ``error_bound``, ``message``, ``J``
    The fields of the result protocol (:class:`ssprisk.solvers.solution.Result`); ``J`` holds
    every state's value, ``"nan"`` where the method does not compute it (static VaR, CVaR and
    EVaR, and constrained planning: the start only), ``"inf"`` where it is infinite (JSON has
    no inf or nan).
``start``, ``state_labels``, ``action_labels``
    The start state's label and the model's labels (null: the model has none; a label that is no
    JSON scalar is written as its ``str``).
``policy``
    The whole policy. Nested and static: :meth:`ssprisk.static.StaticPolicy.to_dict`, for static
    VaR and CVaR the budget-dependent ``table`` (the action of every state by the budget left),
    otherwise a stationary policy (an empty table and ``fallback``, the action of every state).
    Constrained (``policy_form``): ``"randomized"``, ``{"probabilities": [[...], ...]}`` (the
    stationary action probabilities, one row per state of ``state_labels``, one column per
    action of ``action_labels``); ``"budget"``, the budget-dependent
    :meth:`~ssprisk.static.StaticPolicy.to_dict` with its ``mixing`` (the randomized (units
    left, state) pairs); null when the problem is infeasible. :func:`load_policy` reads it back
    for :func:`ssprisk.simulate`, :func:`ssprisk.outcome_probabilities`,
    :func:`ssprisk.evaluate_static` and :func:`ssprisk.evaluate_policy` (``.stationary_actions``).
``actions``
    The action label of every state before any cost is paid (nested: the policy; constrained: the
    most likely action); static adds ``actions_after_budget`` (once the budget is spent),
    ``var_threshold`` (b*) and ``beta``.
``dual_bound``, ``multipliers``, ``constraints``, ``outcomes``, ``randomized`` (constrained)
    The certified lower bound on the optimum and the Lagrange multipliers; each constraint as
    given (``text``, ``spec``, ``bound``) with the ``value`` the policy attains, its certified
    ``error``, ``active``, ``holds`` (certified within the bound), and for an infeasible problem
    ``least`` (the least value a policy was found to attain) and ``least_lower`` (a certified
    lower bound on it); the policy's exact outcome probabilities from the start; where it
    randomizes, ``[state label, units left or null, [probabilities]]``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ssprisk import __version__
from ssprisk.cli._constrained import constraint_rows, most_likely, randomized_pairs
from ssprisk.constrained import ConstrainedSolution
from ssprisk.constrained.functionals import solved_as
from ssprisk.model.mdp import SSP
from ssprisk.runtime.outputs import write_text
from ssprisk.static import StaticPolicy, StaticSolution

__all__ = ["FORMAT", "VERSION", "READABLE", "result_document", "write_result", "read_result", "load_policy"]

#: The ``format`` field of a result file.
FORMAT = "ssprisk.result"
#: The version of the result file's layout.
VERSION = 2
#: The versions :func:`read_result` reads.
READABLE = (1, 2)


def _label(x):
    """A label as a JSON scalar (numpy scalars as Python's, anything else but str/int/float/bool as str)."""
    if isinstance(x, np.generic):
        x = x.item()
    return x if isinstance(x, str | int | float | bool) else str(x)


def _labels(labels) -> list | None:
    return None if labels is None else [_label(x) for x in labels]


def _finite(doc):
    """JSON has no inf or nan: they are written as the strings "inf", "-inf" and "nan"."""
    if isinstance(doc, dict):
        return {k: _finite(v) for k, v in doc.items()}
    if isinstance(doc, list):
        return [_finite(v) for v in doc]
    if isinstance(doc, float) and not np.isfinite(doc):
        return str(doc)
    return doc


def result_document(ssp: SSP, sol, model: str, *, constraints=None) -> dict:
    """The result file's document of a nested :class:`~ssprisk.Solution`, a
    :class:`~ssprisk.StaticSolution` or (with the ``constraints`` as given, a list of
    :class:`~ssprisk.cli._constrained.GivenConstraint`) a :class:`~ssprisk.ConstrainedSolution`
    of ``ssp`` (see the module docstring)."""
    if isinstance(sol, ConstrainedSolution):
        return _constrained_document(ssp, sol, model, constraints)
    static = isinstance(sol, StaticSolution)
    policy = sol.policy if static else StaticPolicy.stationary(sol.policy)
    doc = _common(ssp, sol, model, "static" if static else "nested")
    doc["actions"] = _labelled(ssp, policy.actions_at(0))
    if static:
        doc.update(actions_after_budget=_labelled(ssp, policy.fallback), var_threshold=sol.var_threshold, beta=sol.beta)
    doc["policy"] = policy.to_dict()
    return doc


def _labelled(ssp: SSP, actions) -> list:
    names = ssp.action_labels
    return [_label(a) if names is None else _label(names[int(a)]) for a in actions]


def _common(ssp: SSP, sol, model: str, objective: str) -> dict:
    return {
        "format": FORMAT, "version": VERSION, "ssprisk": __version__,
        "objective": objective, "model": model, "risk": sol.risk.spec,
        "method": sol.method, "value": sol.value_at(), "status": sol.status, "error_bound": sol.error_bound,
        "message": sol.message, "start": ssp.start if ssp.state_labels is None else _label(ssp.state_labels[ssp.start]),
        "J": np.asarray(sol.J, dtype=float).tolist(), "state_labels": _labels(ssp.state_labels),
        "action_labels": _labels(ssp.action_labels),
    }  # fmt: skip


def _constraint(given, row) -> dict:
    """One constraint of the document: as given, and the row of the answer (``checked_as``: the
    quantity the solver bounded when it is another, e.g. ``"P(C > 40) <= 0.1"`` for ``var:0.1<=40``)."""
    return {"text": None if given is None else given.text, "spec": row.spec, "bound": row.bound,
            "checked_as": solved_as(row.spec, row.bound), "value": row.value, "error": row.error,
            "active": row.active, "holds": row.holds, "least": row.least, "least_lower": row.least_lower}  # fmt: skip


def _constrained_document(ssp: SSP, sol: ConstrainedSolution, model: str, given) -> dict:
    doc = _common(ssp, sol, model, "constrained")
    rows = constraint_rows(sol, list(given)) if given is not None else [(None, r) for r in sol.constraints]
    state = (lambda s: s) if ssp.state_labels is None else (lambda s: _label(ssp.state_labels[s]))
    doc.update(
        dual_bound=sol.dual_bound,
        multipliers=[float(m) for m in sol.multipliers],
        constraints=[_constraint(g, r) for g, r in rows],
        outcomes={k: float(v) for k, v in sol.outcomes.items()},
        randomized=[[state(s), left, [float(x) for x in p]] for left, s, p in randomized_pairs(sol.policy)],
    )  # fmt: skip
    if sol.policy is None:
        doc.update(actions=None, policy_form=None, policy=None)
    elif isinstance(sol.policy, StaticPolicy):
        doc.update(actions=_labelled(ssp, most_likely(ssp, sol.policy)), policy_form="budget",
                   policy=sol.policy.to_dict())  # fmt: skip
    else:
        pi = np.asarray(sol.policy, dtype=float)
        doc.update(actions=_labelled(ssp, most_likely(ssp, pi)), policy_form="randomized",
                   policy={"probabilities": pi.tolist()})  # fmt: skip
    return doc


def write_result(path: Path, doc: dict) -> Path:
    """Write a result document as JSON, one field a line (atomically: never a partial file under this name)."""
    doc = _finite(doc)
    # one field a line, each value compact (a budget table of thousands of actions stays readable)
    fields = [f"{json.dumps(k)}: {json.dumps(v, separators=(', ', ': '))}" for k, v in doc.items()]
    return write_text(Path(path), "{\n " + ",\n ".join(fields) + "\n}\n")


def read_result(path) -> dict:
    """The document of a result file, its format checked.

    Raises
    ------
    FileNotFoundError
        When there is no file at ``path``.
    ValueError
        When the file is not JSON or not a result of ``ssprisk solve --out``.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"no result file at {path}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path} is not a JSON file: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ValueError(f'{path} is not a result of ssprisk solve --out (no "format": "{FORMAT}")')
    if doc.get("version") not in READABLE:
        raise ValueError(f"{path} is a result file of version {doc.get('version')!r}; this ssprisk reads versions "
                         f"{', '.join(map(str, READABLE))}")  # fmt: skip
    return doc


def load_policy(path, ssp: SSP | None = None):
    """The policy of a result file of ``ssprisk solve --out``.

    A :class:`~ssprisk.static.StaticPolicy`: budget-dependent for static VaR and CVaR and for
    constrained planning with VaR/CVaR (randomizing at the pairs of its ``mixing``), stationary
    for nested risk and the other static measures (its actions: ``.stationary_actions``); an
    ndarray of shape (S, A), the action probabilities, for a stationary randomized policy of
    constrained planning. :func:`ssprisk.simulate`, :func:`ssprisk.outcome_probabilities` and
    :func:`ssprisk.evaluate_static` take each of them.

    Parameters
    ----------
    path : str or Path
    ssp : SSP, optional
        The model the policy is for: its number of states and its state and action labels must
        be the file's (the policy holds indices, which mean the same states and actions only
        then), and the policy must be one of its policies (available actions, probabilities).

    Returns
    -------
    StaticPolicy or ndarray of shape (n_states, n_actions)

    Raises
    ------
    FileNotFoundError, ValueError
        For a missing file, a file that is not a result file (:func:`read_result`), a file without
        a policy (an infeasible constrained problem), a policy that does not validate
        (:meth:`~ssprisk.static.StaticPolicy.from_dict`, the probabilities), or a model it does
        not fit.

    Examples
    --------
    >>> policy = load_policy("result.json", ssp)  # doctest: +SKIP
    >>> ssprisk.evaluate_static(ssp, "cvar:0.5", policy).value  # doctest: +SKIP
    >>> ssprisk.outcome_probabilities(ssp, load_policy("constrained.json", ssp)).at_start  # doctest: +SKIP
    """
    doc = read_result(path)
    form = doc.get("policy_form") if doc.get("objective") == "constrained" else "deterministic"
    if form is None:
        raise ValueError(f"{path} holds no policy: {doc.get('message') or 'the problem is infeasible'}")
    try:
        read = _probabilities if form == "randomized" else StaticPolicy.from_dict
        policy = read(doc.get("policy"))
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    if ssp is not None:
        _check_fits(path, doc, policy, ssp)
    return policy


def _probabilities(d) -> np.ndarray:
    """The ``{"probabilities": [[...], ...]}`` of a randomized policy: a finite, non-negative matrix."""
    rows = d.get("probabilities") if isinstance(d, dict) else None
    try:
        pi = np.array(rows, dtype=np.float64)
    except (TypeError, ValueError):
        pi = np.zeros(0)
    if pi.ndim != 2 or not pi.size or not np.all(np.isfinite(pi)) or np.any(pi < 0):
        raise ValueError('the policy\'s "probabilities" must be a list of rows of non-negative numbers, one row '
                         "per state and one number per action")  # fmt: skip
    return pi


def _check_fits(path, doc: dict, policy, ssp: SSP) -> None:
    n = policy.shape[0] if isinstance(policy, np.ndarray) else policy.fallback.size
    if n != ssp.n_states:
        raise ValueError(f"{path}: the policy has {n} states, the model {ssp.n_states}")
    for kind, ours in (("state", ssp.state_labels), ("action", ssp.action_labels)):
        theirs, ours = doc.get(f"{kind}_labels"), _labels(ours)
        if theirs != ours:
            i = next((i for i, (a, b) in enumerate(zip(theirs or [], ours or [], strict=False)) if a != b), None)
            where = "" if i is None else f" (at {kind} {i}: {theirs[i]!r} in the file, {ours[i]!r} in the model)"
            raise ValueError(f"{path}: the file's {kind} labels are not the model's{where}; the policy's indices "
                             "would name other states or actions")  # fmt: skip
    try:
        if isinstance(policy, np.ndarray):
            ssp.check_policy(policy, randomized=True)
        elif doc.get("objective") == "constrained":
            policy.check(ssp)
    except ValueError as exc:
        raise ValueError(f"{path}: the policy is not one of this model's: {exc}") from None
