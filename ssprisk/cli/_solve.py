"""``ssprisk solve``: one model under one risk measure, nested or static, or constrained planning
(:mod:`ssprisk.cli._constrained`), its answer printed, written to JSON (:mod:`ssprisk.cli.results`)
and drawn on the model's map.

Every option belongs to one model source or one objective (:data:`SOURCE_OPTIONS`,
:data:`OBJECTIVE_OPTIONS`), or to all; an option given with another source or objective is a
usage error, found before any computation; an option may belong to several (``--failure`` to
three sources, ``--method`` and ``--cost-scale`` to two objectives), and each value of
``--method`` to one objective (:data:`METHODS`). The options of a source or an objective
therefore default to None in argparse (given or not is then known) and get their documented
defaults (:data:`DEFAULTS`, :data:`METHODS`, :data:`RISK_DEFAULTS`) once checked.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ssprisk.api import solve
from ssprisk.cli._checks import (
    UsageError,
    check_memory,
    grid_arg,
    nonneg_float,
    positive_float,
    risk_spec,
    seed_arg,
    slip_arg,
    writable_folder,
)
from ssprisk.cli._constrained import (
    check_constraints,
    constraint_arg,
    most_likely,
    randomized_at_start,
    solve_and_report,
)
from ssprisk.cli._layout import RING, plot_layout
from ssprisk.cli._models import SOURCES, Model, load_model, model_source, no_map, risk_for
from ssprisk.cli.results import result_document, write_result
from ssprisk.rover.grid import PAPER_SEEDS, PAPER_UNCERTAIN, RoverGrid
from ssprisk.rover.gridworld import OBSTACLE_MODES, SLIP_MODELS
from ssprisk.static import solve_static, static_measure
from ssprisk.static.grid import on_grid
from ssprisk.status import ILL_POSED
from ssprisk.wellposed.certificate import finite_certificate

__all__ = ["SOLVE_HELP", "SOLVE_DESCRIPTION", "add_solve_arguments", "check_applicable", "run_solve"]

SOLVE_HELP = (
    "solve one model (a rover grid, a PRISM file, a transitions table or a Gymnasium id) under nested or static "
    "risk, or constrained (e.g. --constraint 'P(failure)<=0.05')"
)

SOLVE_DESCRIPTION = """\
Solve one model under one risk measure: print the value at the start, its status and its
certified error bound; --out writes the answer, the labels and the whole policy as JSON,
--plot draws the policy on the model's map.

models (one of them; default: a rover grid):
  rover grid          the paper's Mars rover grid: --grid MxN, --slip, --slip-model,
                      --obstacle-mode, --collision-cost, --seed; printed with its policy as arrows;
                      --obstacle-mode fail makes entering an obstacle a failure
  --prism FILE        a PRISM program (MDP or DTMC), built by Storm: --reward names the reward
                      model of the costs, --target the goal (a label or an expression), --failure
                      the failure states (a label or an expression), --const the program's
                      undefined constants
  --transitions CSV   a table with the columns s, a, s', p, cost and optionally terminal (True/False,
                      yes/no, 1/0: the row ends the episode) and outcome (the row ends the episode
                      in that outcome, e.g. failure); --start, --goal and --failure name states by
                      their labels
  --gym ID            a Gymnasium toy-text environment (FrozenLake-v1, CliffWalking-v1, Taxi-v4);
                      --gym-arg KEY=VALUE passes gymnasium.make's arguments; rewards become costs;
                      --failure auto (FrozenLake's holes are failures) or none, --failure-cost C

objectives (--objective):
  nested (default)    the paper's nested risk of the cost to go: --risk e, cvar:EPS, evar:EPS, max or
                      msd:KAPPA, solved by --method auto, topological, newton, pi, vi or dcp
  static              the risk of the total cost, minimized over policies that act on the cost paid
                      so far: --risk e, var:EPS, cvar:EPS, erm:BETA or evar:EPS; --cost-scale sets the
                      cost grid of E, VaR and CVaR
  constrained         implied by --constraint: minimize --risk e (default) or cvar:EPS subject to
                      --constraint SPEC<=BOUND (repeatable), SPEC one of P(OUTCOME) (e.g. P(failure)),
                      e, cvar:EPS, var:EPS; --method auto, lagrangian or lp; --cost-scale sets the
                      cost grid of VaR and CVaR; the optimal policy may randomize at a few states

An option of another model or objective is a usage error (exit status 2), as is every bad
argument and every constraint the model cannot have; 1 is a solve that is ill-posed, not
certified or (constrained) infeasible. The policy of an --out file reads back with
ssprisk.cli.load_policy(path, ssp), for ssprisk.simulate, ssprisk.outcome_probabilities and
ssprisk.evaluate_static.
"""

#: The options (argparse dests) of each model source; an option of some sources only is a usage
#: error with the others.
SOURCE_OPTIONS = {
    "grid": ("grid", "slip", "slip_model", "obstacle_mode", "collision_cost", "seed"),
    "prism": ("reward", "target", "const", "failure"),
    "transitions": ("start", "goal", "failure"),
    "gym": ("gym_arg", "failure", "failure_cost"),
}
#: The options of each objective.
OBJECTIVE_OPTIONS = {"nested": ("method",), "static": ("cost_scale",),
                     "constrained": ("method", "cost_scale", "constraint")}  # fmt: skip
#: The values of ``--method`` of each objective (the first is its default).
METHODS = {"nested": ("auto", "topological", "newton", "pi", "vi", "dcp"), "constrained": ("auto", "lagrangian", "lp")}
#: The defaults of the source options (the others' default, None, means "none" or "the model's").
DEFAULTS = {"grid": (10, 10), "slip": 0.1, "slip_model": "uniform", "obstacle_mode": "passable", "target": "goal",
            "const": (), "goal": (), "gym_arg": (), "failure_cost": 0.0}  # fmt: skip
#: The defaults of ``--risk`` by objective.
RISK_DEFAULTS = {"nested": "cvar:0.3", "static": "cvar:0.3", "constrained": "e"}
_HINTS = {("const", "gym"): "; pass gymnasium.make's arguments with --gym-arg KEY=VALUE",
          ("gym_arg", "prism"): "; set the program's constants with --const NAME=VALUE",
          ("failure", "grid"): "; a rover grid's obstacles are failures with --obstacle-mode fail --collision-cost C",
          ("failure_cost", "grid"): "; a rover grid's collisions cost --collision-cost C",
          **{("constraint", o): "; constrained planning is --objective constrained (implied by --constraint)"
             for o in ("nested", "static")}}  # fmt: skip


def _flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def add_solve_arguments(s: argparse.ArgumentParser) -> None:
    """The options of ``ssprisk solve`` (but ``--progress``), in groups by model and objective."""
    _grid_arguments(s)
    _model_arguments(s)
    _objective_arguments(s)


def _grid_arguments(s: argparse.ArgumentParser) -> None:
    src = s.add_argument_group("models (one of them; default: a rover grid)")
    src.add_argument("--prism", default=None, metavar="FILE", help="a PRISM model file (default: none)")
    src.add_argument(
        "--transitions",
        default=None,
        metavar="CSV",
        help="a CSV table with columns s, a, s', p, cost[, terminal][, outcome] (default: none)",
    )
    src.add_argument("--gym", default=None, metavar="ID",
                     help="a Gymnasium toy-text id, e.g. CliffWalking-v1 (default: none)")  # fmt: skip
    g = s.add_argument_group("rover grid (the default model)")
    g.add_argument("--grid", type=grid_arg, default=None, help="MxN, e.g. 10x20 (default 10x10)")
    g.add_argument("--slip", type=slip_arg, default=None, help="slip probability in [0, 1) (default 0.1)")
    g.add_argument(
        "--slip-model",
        choices=SLIP_MODELS,
        default=None,
        help="where a slip goes (see ssprisk.rover.gridworld; default uniform, Table 1's)",
    )
    g.add_argument(
        "--obstacle-mode",
        choices=OBSTACLE_MODES,
        default=None,
        help="what an obstacle does (see ssprisk.rover.gridworld; default passable, Table 1's)",
    )
    g.add_argument(
        "--collision-cost",
        type=nonneg_float,
        default=None,
        help="the cost C of a collision with --obstacle-mode crash, reset or wall (default: none)",
    )
    g.add_argument("--seed", type=seed_arg, default=None,
                   help="obstacle layout seed (default: the paper grid's, else 0)")  # fmt: skip


def _model_arguments(s: argparse.ArgumentParser) -> None:
    p = s.add_argument_group("PRISM model (--prism)")
    p.add_argument("--reward", default=None, help="the reward model of the costs (default: the only one)")
    p.add_argument("--target", default=None, help="the goal: a label or a PRISM expression (default goal)")
    p.add_argument(
        "--const",
        action="append",
        default=None,
        metavar="NAME=VALUE",
        help="values of the undefined constants, e.g. N=4,K=2; repeatable (default: none)",
    )
    p.add_argument(
        "--failure",
        action="append",
        default=None,
        metavar="FAILURE",
        help="the failure states: --prism a label or a PRISM expression (e.g. crash or 'x=0 & y=3'); "
        "--transitions their labels, comma-separated or repeated; --gym auto (a terminated step rewarded "
        "less than the goal's: FrozenLake's holes) or none (default: --prism, --transitions none; --gym auto)",
    )
    t = s.add_argument_group("transitions table (--transitions)")
    t.add_argument("--start", default=None, help="the start state's label (default: the first row's state)")
    t.add_argument(
        "--goal",
        action="append",
        default=None,
        metavar="LABELS",
        help="goal states' labels, comma-separated or repeated (default: only the terminal rows end)",
    )
    y = s.add_argument_group("Gymnasium environment (--gym)")
    y.add_argument(
        "--gym-arg",
        action="append",
        default=None,
        metavar="KEY=VALUE",
        help="an argument of gymnasium.make, e.g. is_slippery=True or map_name=8x8 (a Python literal "
        "where it reads as one, else a string); repeatable (default: none)",
    )
    y.add_argument("--failure-cost", type=nonneg_float, default=None, metavar="C",
                   help="added to the cost of every step that ends in a failure (default 0)")  # fmt: skip


def _objective_arguments(s: argparse.ArgumentParser) -> None:
    o = s.add_argument_group("objective")
    o.add_argument(
        "--objective",
        choices=tuple(OBJECTIVE_OPTIONS),
        default=None,
        help="nested risk (the paper's), static risk of the total cost, or constrained planning (default "
        "nested; constrained with --constraint)",
    )
    o.add_argument(
        "--risk",
        type=risk_spec,
        default=None,
        help="nested: e, cvar:EPS, evar:EPS, max or msd:KAPPA; static: e, var:EPS, cvar:EPS, erm:BETA, "
        "evar:EPS; constrained (the objective): e or cvar:EPS; EPS the tail mass (default cvar:0.3; "
        "constrained: e)",
    )
    o.add_argument(
        "--constraint",
        action="append",
        type=constraint_arg,
        default=None,
        metavar="SPEC<=BOUND",
        help="constrained: a bound, e.g. 'P(failure)<=0.05', 'e<=30', 'cvar:0.1<=40' or 'var:0.1<=40' "
        "(P(OUTCOME) of any outcome of the model); repeatable (default: none)",
    )
    o.add_argument(
        "--method",
        choices=tuple(dict.fromkeys(m for ms in METHODS.values() for m in ms)),
        default=None,
        help="nested: the solver, auto, topological, newton, pi, vi or dcp (default auto: topological for e, "
        "newton otherwise); constrained: auto, lagrangian "
        "(one constraint) or lp (default auto: the LP on small models)",
    )
    o.add_argument(
        "--cost-scale",
        type=positive_float,
        default=None,
        help="static: every cost times this is an integer, the grid of E, VaR and CVaR (default: exact "
        "for integer costs and fractions, else a certified bracket between costs rounded down and up); "
        "constrained: the grid of VaR and CVaR (default: integer costs and fractions)",
    )
    w = s.add_argument_group("output")
    w.add_argument(
        "--out",
        default=None,
        metavar="JSON",
        help="write the answer, the labels and the whole policy to this JSON file (default: none)",
    )
    w.add_argument("--plot", default=None, metavar="PNG",
                   help="draw the policy on the model's map (rover grids, FrozenLake, CliffWalking) into this "
                        "PNG and a PDF; constrained: the most likely action, randomized states marked "
                        "(default: none)")  # fmt: skip


def _owners(owners: dict, dest: str) -> list[str]:
    return [o for o, dests in owners.items() if dest in dests]


def _where(owners: list[str], objective: bool) -> str:
    names = owners if objective else [SOURCES[o] for o in owners]
    text = names[0] if len(names) == 1 else f"{', '.join(names[:-1])} or {names[-1]}"
    return f"--objective {text}" if objective else text


def _refuse_foreign(args, owners: dict, chosen: str, objective: bool) -> None:
    """A usage error for the given options of ``owners`` (sources or objectives) that ``chosen`` does not take."""
    dests = list(dict.fromkeys(d for ds in owners.values() for d in ds))
    bad = [d for d in dests if getattr(args, d) is not None and chosen not in _owners(owners, d)]
    if not bad:
        return
    who = _owners(owners, bad[0])
    given = [d for d in bad if _owners(owners, d) == who]
    flags = ", ".join(_flag(d) for d in given)
    verb = "applies" if len(given) == 1 else "apply"
    here = f"--objective {chosen}" if objective else SOURCES[chosen]
    hint = next((_HINTS[d, chosen] for d in given if (d, chosen) in _HINTS), "")
    raise UsageError(f"{flags} {verb} to {_where(who, objective)} only, not to {here}{hint}")


def check_applicable(args, source: str) -> None:
    """Refuse the options of another model source or objective; then fill in the defaults.

    The objective is ``--objective``, or constrained when ``--constraint`` is given, else nested;
    each value of ``--method`` belongs to one objective (:data:`METHODS`)."""
    if args.objective is None:
        args.objective = "constrained" if args.constraint else "nested"
    _refuse_foreign(args, SOURCE_OPTIONS, source, objective=False)
    _refuse_foreign(args, OBJECTIVE_OPTIONS, args.objective, objective=True)
    if args.objective == "constrained" and not args.constraint:
        raise UsageError("--objective constrained needs at least one --constraint SPEC<=BOUND, e.g. "
                         "--constraint 'P(failure)<=0.05'")  # fmt: skip
    methods = METHODS.get(args.objective, ())
    if args.method is not None and args.method not in methods:
        owner = next(o for o, ms in METHODS.items() if args.method in ms)
        raise UsageError(f"--method {args.method} is a method of --objective {owner}; --objective {args.objective} "
                         f"takes {', '.join(methods[:-1])} or {methods[-1]}")  # fmt: skip
    for dest, value in DEFAULTS.items():
        if getattr(args, dest) is None:
            setattr(args, dest, value)
    if args.method is None and methods:
        args.method = methods[0]
    if args.risk is None:
        args.risk = RISK_DEFAULTS[args.objective]


def _grid_model(args) -> Model:
    M, N = args.grid
    if (args.obstacle_mode == "passable") != (args.collision_cost is None):
        raise UsageError("--collision-cost goes with --obstacle-mode crash, fail, reset or wall, and they need it")
    check_memory(RoverGrid.memory_estimate(M, N), f"a {M}x{N} grid", "use a smaller --grid")
    seed = args.seed if args.seed is not None else PAPER_SEEDS.get((M, N), 0)
    try:
        grid = RoverGrid(M, N, slip=args.slip, slip_model=args.slip_model, n_uncertain=PAPER_UNCERTAIN.get((M, N), 0),
                         seed=seed, obstacle_mode=args.obstacle_mode, collision_cost=args.collision_cost,
                         progress=args.progress)  # fmt: skip
    except ValueError as exc:  # a model the arguments describe cannot be built: their error
        raise UsageError(str(exc)) from None
    mode = "" if args.collision_cost is None else f", {args.obstacle_mode} obstacles (C={args.collision_cost:g})"
    return Model(grid.ssp, f"{M}x{N} rover grid, slip {args.slip:g} ({args.slip_model}){mode}, seed {seed}", grid)


def run_solve(args) -> int:
    """``ssprisk solve``: every check first, then the solve, the report, ``--out`` and ``--plot``."""
    source = model_source(args)
    check_applicable(args, source)
    risk = risk_for(args.risk, args.objective)
    if args.out:
        writable_folder(Path(args.out).resolve().parent, "--out's folder")
    if args.plot:
        writable_folder(Path(args.plot).parent, "--plot's folder")
        if no_map(args, source):  # known before the model is built
            raise UsageError(f"--plot draws the policy on a map of the states, and {no_map(args, source)}")
    model = _grid_model(args) if source == "grid" else load_model(args, source)
    if args.plot and model.layout is None:
        raise UsageError(f"--plot draws the policy on a map of the states, and {model.no_layout}")
    ssp = model.ssp
    if args.objective == "constrained":
        check_constraints(ssp, risk, args.constraint, source, args.cost_scale)  # before any computation
        sol = solve_and_report(model, risk, args.constraint, args.method, args.cost_scale)
    elif args.objective == "static":
        kind = static_measure(risk)[0]
        if args.cost_scale is not None and kind in ("e", "var", "cvar") and not on_grid(ssp, args.cost_scale):
            x = f"{args.cost_scale:g}"
            raise UsageError(f"--cost-scale {x}: some step cost times {x} is not an integer; name a --cost-scale "
                             "that makes every cost one (10 for costs in tenths), or leave it out (exact for "
                             "integer costs and fractions, else a certified bracket)")  # fmt: skip
        sol = solve_static(ssp, risk, cost_scale=args.cost_scale, on_failure="return")
        _print_static(model, sol, kind)
    else:
        sol = solve(ssp, risk, method=args.method, on_failure="return", progress=args.progress)
        (_print_grid if isinstance(model.layout, RoverGrid) else _print_nested)(model, sol)
    if args.out:
        given = args.constraint if args.objective == "constrained" else None
        write_result(Path(args.out), result_document(ssp, sol, model.description, constraints=given))
        print(f"wrote {args.out}")
    if args.plot:
        _plot(model, sol, Path(args.plot), objective=args.objective)
    return 0 if sol.converged else 1


def _print_value(value: float, converged: bool, status: str) -> None:
    if converged:
        print(f"value at the start = {value:.10g}")
    elif status == ILL_POSED:
        print(f"value at the start = {value:.10g} (status ill_posed: infinite, see the status line)")
    else:  # never a number that looks like the answer
        print(f"value at the start: NOT SOLVED (status {status}); the last iterate was {value:.10g}")


def _start_name(ssp) -> str:
    return repr(ssp.state_labels[ssp.start]) if ssp.state_labels is not None else str(ssp.start)


def _print_static(model: Model, sol, kind: str) -> None:
    print(f"{model.description}, static {sol.risk.spec} of the total cost from state {_start_name(model.ssp)}")
    _print_value(sol.value, sol.converged, sol.status)
    name, threshold = ("beta", sol.beta) if kind in ("erm", "evar") else ("b*", sol.var_threshold)
    print(f"status {sol.status}, certified relative error {sol.error_bound:.1e}, threshold {name} = "
          f"{threshold:g}; {sol.message}")  # fmt: skip


def _print_nested(model: Model, sol) -> None:
    print(f"{model.description}, nested {sol.risk.name}, method {sol.method}")
    _print_value(sol.value_at(), sol.converged, sol.status)
    print(f"status {sol.status}, certified relative error {sol.error_bound:.1e}; {sol.message}")


def _print_grid(model: Model, sol) -> None:
    grid = model.layout
    # the certificate the solver used (the DCP computes its own bound, not this verdict)
    cert = sol.certificate if sol.certificate is not None else finite_certificate(grid.ssp, sol.risk)
    print(f"{model.description}, risk {sol.risk.name}, method {sol.method}")
    if sol.converged:
        print(f"J*(s0) = {sol.value_at():.10g}")
    elif sol.status == ILL_POSED:  # the infinite values are certified; the finite ones solved exactly
        print(f"J*(s0) = {sol.value_at():.10g} (status ill_posed: some values are infinite, see below)")
    else:  # never a number that looks like the answer
        print(f"J*(s0): NOT SOLVED (status {sol.status}); the last iterate at s0 was {sol.value_at():.10g}")
    print(
        f"converged: {sol.converged} after {sol.n_iter} iteration(s), residual {sol.residual:.2e}, "
        f"{sol.wall_time * 1e3:.1f} ms; {sol.message}"
    )
    verdict = "finite" if cert.finite else f"INFINITE values at {cert.offending_states.size} state(s)"
    if not cert.finite and cert.start_finite:
        verdict += ", none of which the start can reach (its values are finite)"
    print(f"robust certificate: {verdict}")
    print(grid.render(sol.policy, legend=True, infinite=~np.isfinite(sol.J)))


def _plot(model: Model, sol, out: Path, *, objective: str) -> None:
    """Draw the policy on the model's map: static, its actions before any cost is paid; constrained,
    the most likely action of each state (with the whole budget), its randomized states ringed."""
    marked = None
    if objective == "constrained":
        if sol.policy is None:
            print(f"no plot: the problem is infeasible, there is no policy to draw on {out}", file=sys.stderr)
            return
        actions = most_likely(model.ssp, sol.policy)
        marked = randomized_at_start(sol.policy)
    else:
        actions = sol.policy.actions_at(0) if objective == "static" else sol.policy
    title = _plot_title(sol, objective, marked)
    if isinstance(model.layout, RoverGrid):
        from ssprisk.paper.figures import plot_policy, save  # matplotlib only when drawing

        ax = plot_policy(model.layout, actions, title=title)
        if marked is not None and marked.size:
            r, c = model.layout.coords(marked)
            ax.scatter(c, r, s=260, facecolors="none", edgecolors=RING, linewidths=1.8)
        paths = save(ax.figure, out.parent if str(out.parent) else ".", out.stem)
    else:
        paths = plot_layout(model.layout, actions, title=title, out=out, marked=marked)
    print(f"wrote {' and '.join(str(p) for p in paths)}")


def _plot_title(sol, objective: str, marked) -> str:
    if objective == "constrained":
        ring = "; ringed: randomizes" if marked.size else ""
        return f"constrained {sol.risk.name} = {sol.value:.4g}\nthe most likely actions{ring}"
    what = "static " if objective == "static" else ""
    # a budget-dependent policy is drawn as it acts with nothing paid yet (as ssprisk.paper.figures does)
    note = "" if objective != "static" or sol.policy.is_stationary else f" (full budget b* = {sol.var_threshold:g})"
    return f"{what}{sol.risk.name}: J*(s0) = {sol.value_at():.4g}{note}"
