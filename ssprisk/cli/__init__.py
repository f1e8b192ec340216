"""The ``ssprisk`` command line.

``ssprisk reproduce``  Table 1 (ours next to the paper's), the paper's claims checked, and all figures.
``ssprisk solve``      one model under one risk measure: a rover grid (its policy drawn as arrows), a PRISM
                       file, a transitions table or a Gymnasium id; nested or static risk, or constrained
                       planning (``--constraint "P(failure)<=0.05"``); ``--out`` JSON with the whole
                       policy, which :func:`load_policy` reads back (:mod:`ssprisk.cli.results`);
                       ``--plot`` on the model's map.
``ssprisk figures``    regenerate the figures.
``ssprisk sweep``      many solves from a TOML config, on a local pool or a Dask cluster; resumable.
``ssprisk demo``       the one-state counterexample to Proposition 2.

Every expected failure is one line on stderr with an exit status: 2 for bad arguments (an
option of another model or objective, a label or a constant the model does not have, a model
file that cannot be built), output paths that cannot be written, a complete earlier run in
``--out``, or files there that no manifest of ours lists (both without ``--force``), and
requests whose estimated memory exceeds the available memory, all checked before any
computation (a constraint the model cannot have among them); 1 for a solve
that is ill-posed, not converged (no unsolved value is printed as ``J*(s0)``) or infeasible
(the least value a policy attains is printed instead) and other errors; 130 for an interrupt, 143 for ``SIGTERM``.

``reproduce`` and ``figures`` stage their outputs with their ``manifest.json`` and commit them
into place as a whole, journaled and with interrupts deferred, so that ``--out`` holds one
whole run at any moment (:mod:`ssprisk.runtime.outputs`); the data files hold no
timings (those go to ``timings.csv``), so two runs give byte-identical tables. Progress bars
go to stderr, on a terminal or with ``--progress`` (:mod:`ssprisk.runtime.progress`).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
import time
import tomllib
from pathlib import Path

import pandas

from ssprisk import __version__
from ssprisk.api import solve
from ssprisk.batch.sweep import expand, sweep
from ssprisk.cli._checks import UsageError, check_memory, positive_int, writable_folder
from ssprisk.cli._solve import SOLVE_DESCRIPTION, SOLVE_HELP, add_solve_arguments, run_solve
from ssprisk.cli.results import load_policy, read_result
from ssprisk.errors import IllPosedError
from ssprisk.model.examples import one_state_example
from ssprisk.montecarlo import memory_estimate
from ssprisk.paper.reproduction import (
    QUICK_SLIPS,
    SENSITIVITY_SEED,
    SLIPS,
    TABLE1_SEED,
    paper_claims,
    sensitivity,
    table1,
    table1_markdown,
)
from ssprisk.paper.safety import QUICK_SAFETY_SIZES, safety_panel
from ssprisk.paper.static_compare import TABLE1_MODEL, static_panel
from ssprisk.paper.variants import model_panel
from ssprisk.risk import CVaR, EVaR, Expectation
from ssprisk.rover.grid import PAPER_SEEDS, PAPER_SIZES
from ssprisk.runtime.outputs import (
    MANIFEST,
    atomic_path,
    foreign_files,
    read_manifest,
    recover,
    staged_folder,
    write_manifest,
)
from ssprisk.runtime.processes import Terminated, sigterm_raises
from ssprisk.solvers.bounds import robust_certificate
from ssprisk.wellposed.certificate import proposition2_bound

__all__ = ["main", "build_parser", "load_policy", "read_result"]


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, no traceback, no usage dump
        self.exit(2, f"ssprisk: error: {message}\n")


def _check_runs_memory(runs: int) -> None:
    n_states = max(M * N for M, N in PAPER_SIZES)
    check_memory(memory_estimate(n_states, runs), f"--runs {runs}", "use fewer --runs")


def _demo(args) -> int:
    ssp = one_state_example()
    print("One-state SSP: cost 1, self-loop 0.5, goal 0.5")
    print(f"Proposition 2 bound: {proposition2_bound(ssp).bound:g}")
    for risk in (Expectation(), CVaR(0.7), EVaR(0.7), CVaR(0.5)):
        cert = robust_certificate(ssp, risk)
        try:  # the solve reuses the certificate rather than deciding finiteness again
            val = f"{solve(ssp, risk, certificate=cert).value_at():.6g}"
        except IllPosedError:
            val = "inf"
        print(f"  {risk.name:<9} J*(s0) = {val:<10} robust bound = {cert.bound:g}")
    return 0


_TIME_COLUMNS = ("time_s", "time_dcp_exact", "time_dcp_paper")


def _refuse_complete_run(out: Path, force: bool) -> None:
    """``--out`` must be empty or hold one run of ours: replace it, or write beside others' files,
    only with ``--force``. An interrupted commit found there is settled first."""
    recover(out)
    if force:
        return
    if read_manifest(out) is not None:
        raise UsageError(
            f"--out {str(out)!r} already holds a complete run ({MANIFEST}); "
            "pass --force to replace it, or name another folder"
        )
    foreign = foreign_files(out)
    if foreign:
        shown = ", ".join(foreign[:5]) + (", ..." if len(foreign) > 5 else "")
        raise UsageError(
            f"--out {str(out)!r} holds {len(foreign)} file(s) no ssprisk manifest lists ({shown}); "
            "pass --force to write beside them (files of the same name are replaced), or name an empty folder"
        )


def _stage_manifest(stage: Path, args, **fields) -> list[str]:
    """Write the run's manifest into the stage (committed last, with the files); the staged names."""
    names = sorted(str(p.relative_to(stage)) for p in stage.rglob("*") if p.is_file())
    write_manifest(stage, names, command=args.command_line, **fields)
    return names


def reproduce_tables(args, stage: Path, runs: int, timings: dict):
    """The data files of ``ssprisk reproduce`` (``args``: its parsed command line) written into
    ``stage``, with ``runs`` Monte Carlo runs per row; the stages' seconds go into ``timings``.
    Returns ``(table, sensitivity, claims, model_panel, static_panel, safety_panel)`` for the figures.
    No data file holds a timing, so two runs write byte-identical files."""
    t0 = time.perf_counter()
    table = table1(runs=runs, include_dcp=not args.no_dcp and not args.quick, progress=args.progress)
    timings["table1"] = time.perf_counter() - t0
    claims = paper_claims(table)
    t0 = time.perf_counter()
    slips = QUICK_SLIPS if args.quick else SLIPS
    sens = sensitivity(slips=slips, runs=200 if args.quick else 2000, progress=args.progress)
    timings["sensitivity"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    panel = model_panel(progress=args.progress)
    panel.to_csv(stage / "model_panel.csv", index=False)
    timings["model_panel"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    static = static_panel(TABLE1_MODEL if args.quick else None)  # --quick: Table 1's model only
    static.to_csv(stage / "static_vs_nested.csv", index=False)
    timings["static_vs_nested"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    safety = safety_panel(QUICK_SAFETY_SIZES if args.quick else PAPER_SIZES)  # the exact frontiers, notebook 09
    safety[0].to_csv(stage / "pareto.csv", index=False)
    safety[1].to_csv(stage / "safety_points.csv", index=False)
    timings["safety"] = time.perf_counter() - t0
    # the data files hold no timings, so two runs give byte-identical tables
    times = table[["grid", "risk", *(c for c in (*_TIME_COLUMNS, "time_paper_s") if c in table)]]
    data = table.drop(columns=[c for c in _TIME_COLUMNS if c in table])
    for name, frame in (
        ("table1.csv", data),
        ("sensitivity.csv", sens),
        ("claims.csv", claims),
        ("timings.csv", times),
    ):
        frame.to_csv(stage / name, index=False)
    md = [
        "# Table 1 of Ahmadi et al. (CDC 2021): ours next to the paper's",
        "",
        f"Monte Carlo: {runs} runs per row (F.R. all runs) and 100 runs (F.R. 100 runs, as in the paper); "
        "F.R. exact is the Rao-Blackwellized (exact per map) failure rate. Transition model: uniform wind, "
        "slip 0.1 (the paper's Figure 2 is missing; see the sensitivity table). Solve times: timings.csv.",
        "",
        table1_markdown(table, timings=False),
        "",
        "## The paper's claims, checked on our numbers",
        "",
        "| grid | claim | holds | detail |",
        "|---|---|---|---|",
        *(f"| {r.grid} | {r.claim} | {'yes' if r.holds else 'no'} | {r.detail} |" for r in claims.itertuples()),
    ]
    (stage / "table1.md").write_text("\n".join(md) + "\n", encoding="utf-8")
    return table, sens, claims, panel, static, safety


def _reproduce(args) -> int:
    out = writable_folder(Path(args.out), "--out")
    _refuse_complete_run(out, args.force)
    runs = args.runs if args.runs is not None else (1000 if args.quick else 10_000)
    _check_runs_memory(runs)
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    with staged_folder(out) as stage:  # an interrupt leaves the previous run as it was
        table, sens, claims, panel, static, safety = reproduce_tables(args, stage, runs, timings)
        from ssprisk.paper import figures  # matplotlib only when drawing

        t0 = time.perf_counter()
        n_fig = len(figures.main(stage, table=table, sens=sens, panel=panel, static=static, safety=safety,
                                 quick=args.quick))  # fmt: skip
        timings["figures"] = time.perf_counter() - t0
        timings["total"] = time.perf_counter() - t_start
        seeds = {
            "table1": TABLE1_SEED,
            "sensitivity": SENSITIVITY_SEED,
            "maps": {f"{m}x{n}": v for (m, n), v in PAPER_SEEDS.items()},
        }
        _stage_manifest(stage, args, seeds=seeds, timings=timings)
    with pandas.option_context("display.width", 200, "display.max_columns", 20, "display.precision", 4):
        cols = ["grid", "risk", "J", "J_paper", "fr", "fr_exact", "fr_paper"]
        if "J_dcp_exact" in table:
            cols[3:3] = ["J_dcp_exact", "J_dcp_paper"]
        print(table[cols].to_string(index=False))
        print()
        print(claims.to_string(index=False))
    print(
        f"\nwrote {out / 'table1.csv'}, {out / 'table1.md'}, {n_fig} figure files and {out / MANIFEST} "
        f"in {timings['total']:.1f} s"
    )
    return 0


def _figures(args) -> int:
    from ssprisk.paper import figures  # matplotlib only when drawing

    out = writable_folder(Path(args.out), "--out")
    _refuse_complete_run(out, args.force)
    _check_runs_memory(args.runs)
    t0 = time.perf_counter()
    with staged_folder(out) as stage:
        figures.main(stage, runs=args.runs, quick=args.quick, progress=args.progress)
        names = _stage_manifest(stage, args, timings={"total": time.perf_counter() - t0})
    for name in names:
        print(out / name)
    return 0


def _load_config(path: Path) -> tuple[list[dict], int]:
    """The task specs and the seed of a sweep config (TOML); a bad file is a usage error."""
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise UsageError(f"config {str(path)!r} does not exist") from None
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise UsageError(f"config {str(path)!r} cannot be read: {exc}") from None
    unknown = sorted(set(doc) - {"seed", "tasks"})
    tasks = doc.get("tasks")
    if unknown or tasks is None:
        raise UsageError(f"config {str(path)!r} needs a [tasks] table (or [[tasks]] tables) and may set seed; "
                          f"unknown: {', '.join(unknown) or 'none'}")  # fmt: skip
    specs = [tasks] if isinstance(tasks, dict) else list(tasks)
    try:
        expand(specs)  # every spec error before any computation
    except (ValueError, TypeError) as exc:
        raise UsageError(f"config {str(path)!r}: {exc}") from None
    return specs, doc.get("seed", 0)


def _sweep(args) -> int:
    config = Path(args.config)
    specs, seed = _load_config(config)
    out = writable_folder(Path(args.out or f"{config.stem}-out"), "--out")
    if args.workers is not None and args.scheduler:
        raise UsageError("--workers sets the local pool; a --scheduler's cluster has its own workers")
    executor = None
    if args.scheduler:
        try:
            from distributed import Client
        except ImportError:
            raise UsageError("--scheduler needs dask.distributed: pip install 'ssprisk[dask]'") from None
        try:
            executor = Client(args.scheduler, timeout=10)
        except (OSError, TimeoutError) as exc:
            raise UsageError(f"cannot connect to the scheduler at {args.scheduler!r}: {exc}") from None
    t0 = time.perf_counter()
    try:
        df = sweep(specs, out=out, executor=executor, workers=args.workers, seed=seed, resume=not args.force,
                   progress=args.progress)  # fmt: skip
    finally:
        if executor is not None:
            executor.close()
    with atomic_path(out / "results.csv") as tmp:
        df.to_csv(tmp, index=False)
    counts = ", ".join(f"{n} {k}" for k, n in df.status.value_counts().items())
    print(f"{len(df)} task(s) ({counts}): {df.attrs['computed']} computed now, {df.attrs['reused']} from {out}")
    if (df.status == "error").any():
        print(f"failed tasks are records with their error: see the error column of {out / 'results.csv'}")
    print(f"wrote {out / 'results.parquet'} and {out / 'results.csv'} in {time.perf_counter() - t0:.1f} s")
    return 0


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="progress bars on stderr (default: only when stderr is a terminal)",
    )


def _output_options(p: argparse.ArgumentParser, default: str) -> None:
    p.add_argument("--out", default=default, help=f"output folder (default: {default})")
    p.add_argument(
        "--force",
        action="store_true",
        help="replace a complete earlier run in --out (one with a manifest.json); default: refuse",
    )
    _common(p)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="ssprisk", description="Risk-averse stochastic shortest path planning (Ahmadi et al., CDC 2021).")
    p.add_argument("--version", action="version", version=f"ssprisk {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    r = sub.add_parser("reproduce", help="reproduce Table 1 and all figures")
    _output_options(r, "reproduce-out")
    r.add_argument(
        "--runs", type=positive_int, default=None, help="Monte Carlo runs per row (default 10000, quick 1000)"
    )
    r.add_argument(
        "--quick", action="store_true", help="1000 runs, three slips, no DCPs (under a minute; default: off)"
    )
    r.add_argument("--no-dcp", action="store_true", help="skip the DCP columns (default: solve both DCPs)")
    r.set_defaults(func=_reproduce)

    s = sub.add_parser("solve", help=SOLVE_HELP, description=SOLVE_DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    add_solve_arguments(s)
    _common(s)
    s.set_defaults(func=run_solve)

    f = sub.add_parser("figures", help="regenerate every figure")
    _output_options(f, "figures")
    f.add_argument("--runs", type=positive_int, default=2000, help="Monte Carlo runs per Table 1 row (default 2000)")
    f.add_argument("--quick", action="store_true", help="three slips in the sensitivity figure (default: five)")
    f.set_defaults(func=_figures)

    w = sub.add_parser("sweep", help="run a sweep of solves from a TOML config (resumable)")
    w.add_argument("config", help="the sweep's TOML file: a [tasks] table of parameter lists, optional seed")
    w.add_argument("--out", default=None, help="results folder (default: CONFIG's name + '-out')")
    w.add_argument("--workers", type=positive_int, default=None, help="local worker processes (default: all cores)")
    w.add_argument("--scheduler", default=None, help="a Dask scheduler's address, e.g. tcp://host:8786 (default: none)")
    mode = w.add_mutually_exclusive_group()
    mode.add_argument("--resume", action="store_true", default=True, help="skip tasks already stored (default)")
    mode.add_argument("--force", action="store_true", help="recompute every task (default: resume)")
    _common(w)
    w.set_defaults(func=_sweep)

    d = sub.add_parser("demo", help="the one-state counterexample to Proposition 2")
    d.set_defaults(func=_demo)
    return p


@contextlib.contextmanager
def _progress_log():
    """While a command runs, show the solvers' progress lines (the ``"ssprisk"`` logger's INFO
    records, written only by long solves when stderr is not a terminal: a batch job's log) on
    stderr, unless the application configured that logger itself."""

    class Stderr(logging.StreamHandler):
        """A handler on whatever ``sys.stderr`` is when a record is written."""

        @property
        def stream(self):
            return sys.stderr

        @stream.setter
        def stream(self, _value):
            pass

    logger = logging.getLogger("ssprisk")
    if logger.handlers or logger.level != logging.NOTSET:
        yield
        return
    handler = Stderr()
    handler.setFormatter(logging.Formatter("%(asctime)s ssprisk: %(message)s", "%H:%M:%S"))
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(logging.NOTSET)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ssprisk`` console script."""
    import matplotlib

    matplotlib.use("Agg")  # the command line renders off-screen
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(_join_negative_grid(argv))
    args.command_line = ["ssprisk", *argv]
    try:
        with sigterm_raises(), _progress_log():  # SIGTERM cleans up as Ctrl-C does
            return int(args.func(args) or 0)
    except UsageError as exc:
        print(f"ssprisk: error: {exc}", file=sys.stderr)
        return 2
    except Terminated:
        print("ssprisk: terminated (no partial output file was left)", file=sys.stderr)
        return 143
    except KeyboardInterrupt:  # outputs are atomic: whatever was complete before is intact
        print("ssprisk: interrupted (no partial output file was left)", file=sys.stderr)
        return 130
    except MemoryError:
        print("ssprisk: error: out of memory; try a smaller --grid or fewer --runs", file=sys.stderr)
        return 1
    except (ValueError, RuntimeError, OSError) as exc:  # user-facing errors: one line, no traceback
        print(f"ssprisk: error: {exc}", file=sys.stderr)
        return 1


def _join_negative_grid(argv: list[str]) -> list[str]:
    # argparse takes "--grid -2x3" for an option followed by a missing value; join it so the
    # grid's own check reports the negative side
    out = []
    for tok in argv:
        if out and out[-1] == "--grid" and tok.startswith("-") and tok[1:2].isdigit():
            out[-1] = f"--grid={tok}"
        else:
            out.append(tok)
    return out


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
