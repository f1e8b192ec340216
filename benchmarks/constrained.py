r"""Constrained planning, :math:`\min E[\text{cost}]` s.t. :math:`P(\text{failure}) \le \delta`, against
the unconstrained solve and Storm's multi-objective query on the same matrices, in the same run.

For each model and bound ``delta`` (chosen where the constraint is active: between the least
failure probability and that of the risk-neutral optimum; ``active`` says so):

* ``E_s``: ``ssprisk.solve(ssp, "e")``, the unconstrained risk-neutral solve (best of ``--repeat``);
* ``con_s``: ``ssprisk.solve_constrained(ssp, "e", {"P(failure)": delta})``, the default method
  (the Lagrangian for one constraint: SSP solves at multipliers and an exact breakpoint), certified
  (best of ``--repeat``), with its ``status``, ``error_bound``, ``solves`` and ``evaluations``;
* ``lp_s``: the same with ``method="lp"`` (HiGHS on the occupation-measure LP), in a subprocess
  with a budget of ``--lp-timeout`` seconds (``inf``: it did not finish);
* ``storm_<config>_s``: Storm's ``multi(R{"cost"}min=? [F "goal"], P<=delta [F "failure"])`` on the
  DRN file :func:`ssprisk.to_drn` writes, under each configuration of :data:`STORM_CONFIGS`, each
  in a subprocess of its own (it builds the model and times only the model checking, best of
  ``--repeat`` or one run above ``--enough`` seconds; ``inf``: no answer within ``--timeout``
  seconds, and then the configuration is not run again at the model's other bounds); ``_err`` is
  its relative difference from our certified value (``inf``: it called the query infeasible).
  Storm's multi-objective and min-max precision is ``storm_precision`` (absolute): the power of
  ten at most ``1e-8 * |value|``, as accurate as our certificate (``tol=1e-8``, relative), except
  ``pi_1e-9`` (absolute 1e-9). ``storm_s`` is the fastest *correct* configuration
  (``_err <= 1e-6``), named in ``storm_config``. ``P>=1 [F "goal"]`` is not added: it is needed
  only with zero-cost cycles, which these models do not have, and it misleads Storm's
  floating-point engine.

Ratios, in the same run: ``con/E`` (target <= 10) and ``con/storm`` (target <= 1). ``load``: the
machine's 1-minute load average when the row was measured (2 cores).

Models: rover grids with a crash outcome (``obstacle_mode="fail"``: entering an obstacle ends the
episode as a failure at ``collision_cost``), seed 3, slip 0.02, 15% obstacles, collision cost 20,
at 100x100 and 300x300; FrozenLake 8x8 (slippery; holes are failures, each step costs 1).
``--quick``: a 10x10 rover (collision cost 5) and FrozenLake 4x4, one bound each, Storm's ``pi``
and ``lp`` configurations only.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from .common import best_of, write

ROOT = Path(__file__).resolve().parents[1]
ROVER = {"slip": 0.02, "obstacle_fraction": 0.15, "seed": 3, "obstacle_mode": "fail"}

# name: (kind, parameters, deltas)
MODELS = {
    "rover 100x100": ("rover", {"side": 100, "collision_cost": 20.0}, (0.3, 0.6)),
    "rover 300x300": ("rover", {"side": 300, "collision_cost": 20.0}, (0.3, 0.6)),
    "FrozenLake 8x8": ("frozenlake", {"map_name": "8x8"}, (0.05, 0.2)),
}
QUICK = {
    "rover 10x10": ("rover", {"side": 10, "collision_cost": 5.0}, (0.1,)),
    "FrozenLake 4x4": ("frozenlake", {"map_name": "4x4"}, (0.2,)),
}

#: Storm's configurations: (min-max method or None for Storm's default, exact arithmetic, precision);
#: precision None is :func:`matched_precision`, else an absolute precision as a rational.
STORM_CONFIGS = {
    "pi": ("POLICY_ITERATION", False, None),
    "lp": ("LINEAR_PROGRAMMING", False, None),
    "topological": (None, False, None),
    "exact": (None, True, None),
    "pi_1e-9": ("POLICY_ITERATION", False, "1/1000000000"),
}
QUICK_CONFIGS = ["pi", "lp"]  # --quick: the floating-point ones that finish on its small models
TOL = 1e-8  # solve_constrained's default certified relative accuracy
AGREE = 1e-6  # a Storm answer is correct within this relative difference from our certified value


def matched_precision(value: float) -> str:
    """Storm's absolute precision for an answer as accurate as ours: the power of ten at most
    ``TOL * max(1, |value|)``, as the rational ``stormpy.Rational`` takes ("1/1000000")."""
    k = int(np.floor(np.log10(TOL * max(1.0, abs(value)))))
    return f"1/{10**-k}" if k < 0 else str(10**k)


def build(kind: str, params: dict):
    """The SSP of a model of :data:`MODELS` (rebuilt the same way in the LP's subprocess)."""
    import ssprisk

    if kind == "rover":
        from ssprisk.rover import RoverGrid

        n = params["side"]
        return RoverGrid(n, n, collision_cost=params["collision_cost"], **ROVER).ssp
    import gymnasium

    env = gymnasium.make("FrozenLake-v1", map_name=params["map_name"], is_slippery=True)
    return ssprisk.from_gymnasium(env, failure="auto")


def query(delta: float) -> str:
    return f'multi(R{{"cost"}}min=? [F "goal"], P<={delta!r} [F "failure"])'


def storm_child(job: dict) -> dict:
    """In a subprocess: Storm's constrained value under one configuration (only stormpy is imported)."""
    import stormpy

    envs = stormpy.environments
    method, exact, precision = STORM_CONFIGS[job["config"]]
    eps = stormpy.Rational(precision or job["precision"])
    env = envs.exact() if exact else stormpy.Environment()
    env.modelchecker().multi().precision = eps
    if method is not None:
        env.solver().min_max().method = getattr(envs.MinMaxMethod, method)
    if not exact:
        env.solver().min_max().precision = eps
    model = (stormpy.build_model_from_drn[stormpy.Rational] if exact else stormpy.build_model_from_drn)(job["drn"])
    prop = stormpy.parse_properties(query(job["delta"]))[0]
    t, res = best_of(stormpy.model_checking, model, prop, environment=env, repeat=job["repeat"], enough=job["enough"])
    if not res.is_quantitative:  # a qualitative {false}: Storm calls the query infeasible
        return {"seconds": t, "value": None}
    return {"seconds": t, "value": float(res.get_value(model.initial_states[0]))}


def lp_child(job: dict) -> dict:
    """In a subprocess: our constrained solve with ``method="lp"`` (HiGHS cannot be interrupted)."""
    import ssprisk

    kind, params, _ = (MODELS | QUICK)[job["model"]]
    ssp = build(kind, params)
    t, sol = best_of(ssprisk.solve_constrained, ssp, "e", {"P(failure)": job["delta"]}, method="lp", tol=TOL,
                     on_failure="return", repeat=job["repeat"], enough=job["enough"])  # fmt: skip
    return {"seconds": t, "value": float(sol.value), "status": sol.status}


def child(job: dict, timeout: float) -> dict | None:
    """Run a job of :func:`storm_child` or :func:`lp_child` in a subprocess; None after ``timeout``."""
    cmd = [sys.executable, "-m", "benchmarks.constrained", "--child", json.dumps(job)]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    except subprocess.TimeoutExpired:
        return None
    if res.returncode != 0:
        raise RuntimeError(f"{job}: {res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def relative(value, ref: float) -> float:
    """``|value - ref| / max(1, |ref|)``; ``inf`` for no value (an infeasible verdict)."""
    return np.inf if value is None else abs(value - ref) / max(1.0, abs(ref))


def storm_columns(drn: Path, delta: float, ours: float, args, timed_out: set) -> dict:
    """Each Storm configuration's time and error, and the fastest correct one. A configuration in
    ``timed_out`` (it timed out at another bound on this model) is not run again: ``inf``."""
    row, best = {"storm_precision": matched_precision(ours)}, (np.inf, "none")
    for config in args.configs:
        job = {"kind": "storm", "config": config, "drn": str(drn), "delta": delta, "repeat": args.repeat,
               "enough": args.enough, "precision": row["storm_precision"]}  # fmt: skip
        out = None if config in timed_out else child(job, args.timeout)
        if out is None:
            timed_out.add(config)
        t, err = (np.inf, np.nan) if out is None else (out["seconds"], relative(out["value"], ours))
        row[f"storm_{config}_s"], row[f"storm_{config}_err"] = t, err
        if err <= AGREE and t < best[0]:
            best = (t, config)
        print(f"  storm {config}: {t:.4g} s, error {err:.3g}", flush=True)
    row["storm_s"], row["storm_config"] = best
    return row


def measure(name: str, ssp, drn: Path, delta: float, args, timed_out: set) -> dict:
    """One row: our E and constrained solves, the LP, Storm's configurations, the ratios."""
    import ssprisk

    t_e, e = best_of(ssprisk.solve, ssp, "e", repeat=args.repeat)
    g_e = ssprisk.outcome_probabilities(ssp, e.policy).at_start["failure"]
    t_c, sol = best_of(ssprisk.solve_constrained, ssp, "e", {"P(failure)": delta}, tol=TOL, on_failure="return",
                       repeat=args.repeat)  # fmt: skip
    (con,) = sol.constraints
    row = {"model": name, "states": ssp.n_states, "delta": delta, "P_fail_E": g_e, "load": os.getloadavg()[0],
           "E_s": t_e, "E_value": e.value_at(), "con_s": t_c, "con_value": sol.value, "status": sol.status,
           "method": sol.method, "active": con.active, "error_bound": sol.error_bound, "solves": sol.stats.solves,
           "evaluations": sol.stats.evaluations}  # fmt: skip
    print(f"{name} delta={delta}: E {t_e:.4g} s, constrained {t_c:.4g} s ({sol.status})", flush=True)
    lp = None
    if "ours_lp" not in timed_out:
        job = {"kind": "lp", "model": name, "delta": delta, "repeat": args.repeat, "enough": args.enough}
        lp = child(job, args.lp_timeout)
        if lp is None:
            timed_out.add("ours_lp")
    row["lp_s"] = np.inf if lp is None else lp["seconds"]
    row["lp_err"] = np.nan if lp is None else relative(lp["value"], sol.value)
    print(f"  lp: {row['lp_s']:.4g} s", flush=True)
    row |= storm_columns(drn, delta, sol.value, args, timed_out)
    row["con/E"] = t_c / t_e
    row["con/storm"] = t_c / row["storm_s"]
    return row


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a 10x10 rover and FrozenLake 4x4 (a smoke test)")
    p.add_argument("--out", default=str(Path(__file__).parent / "out"))
    p.add_argument("--repeat", type=int, default=3, help="best of this many runs (default 3)")
    p.add_argument(
        "--enough",
        type=float,
        default=10.0,
        help="Storm and the LP: one run only once a run takes longer (seconds, default 10)",
    )
    p.add_argument("--timeout", type=float, default=120.0, help="seconds per Storm configuration (default 120)")
    p.add_argument("--lp-timeout", type=float, default=600.0, help="seconds for method='lp' (default 600)")
    p.add_argument("--models", help="a comma-separated subset of the models' names")
    p.add_argument("--child", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        job = json.loads(args.child)
        print(json.dumps((storm_child if job["kind"] == "storm" else lp_child)(job)))
        return
    if args.quick:
        args.timeout, args.lp_timeout = min(args.timeout, 5.0), min(args.lp_timeout, 30.0)
    args.configs = QUICK_CONFIGS if args.quick else list(STORM_CONFIGS)
    models = QUICK if args.quick else MODELS
    chosen = args.models.split(",") if args.models else list(models)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        import ssprisk

        for name in chosen:
            kind, params, deltas = models[name]
            ssp = build(kind, params)
            drn = ssprisk.to_drn(ssp, Path(tmp) / "model.drn")
            timed_out = set()  # what timed out on this model is not run again at its other bounds
            for delta in deltas:
                rows.append(measure(name, ssp, drn, delta, args, timed_out))
    df = pd.DataFrame(rows)
    write(df, args.out, "constrained",
          title="min E[cost] s.t. P(failure) <= delta: ssprisk against its E solve and Storm (seconds)")  # fmt: skip


if __name__ == "__main__":
    main()
