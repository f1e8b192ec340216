"""Sweeps (sweep.py): the same records on every executor, resumable after a kill, failures as records."""

import concurrent.futures as cf
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import ssprisk
from ssprisk.api import solve
from ssprisk.batch.sweep import RECORD_FIELDS, expand, load_results, sweep, task_key
from ssprisk.cli import main
from ssprisk.model.examples import one_state_example
from ssprisk.montecarlo import simulate
from ssprisk.risk import CVaR
from ssprisk.rover.grid import RoverGrid

SPEC = [
    {"grid": "6x6", "map_seed": [0, 1, 2], "slip": [0.05, 0.1], "risk": ["e", "cvar:0.3", "evar:0.7"], "runs": 300},
    {"grid": "4x5", "map_seed": 3, "n_uncertain": 2, "risk": "cvar:0.7", "runs": 200},
]
N_TASKS = 3 * 2 * 3 + 1


def values(df):
    return df.drop(columns="time_s")


@pytest.fixture(scope="module")
def serial():
    return sweep(SPEC, executor="serial", seed=11)


def test_records_have_the_documented_columns_and_match_direct_solves(serial):
    assert len(serial) == N_TASKS and list(serial.columns[-len(RECORD_FIELDS) :]) == list(RECORD_FIELDS)
    assert (serial.status == "optimal").all() and (serial.error == "").all()
    row = serial.iloc[4]  # map_seed 0, slip 0.1, cvar:0.3
    assert (row.map_seed, row.slip, row.risk) == (0, 0.1, "cvar:0.3")
    grid = RoverGrid(6, 6, seed=0, slip=0.1)
    assert row.J == solve(grid.ssp, CVaR(0.3)).value_at() and row.n_states == 36
    # the failure rate is a Monte Carlo estimate of the policy's exact rate: within 5 standard errors
    pol = solve(grid.ssp, CVaR(0.3)).policy
    exact = simulate(grid, pol, runs=20_000, seed=0, progress=False).exact_failure
    assert abs(row.fr_exact - exact) < 5 * np.sqrt(exact * (1 - exact) / 300) + 1e-12


def test_a_user_model_against_its_closed_form_and_failures_are_records():
    """one_state_example under CVaR_eps: J = 1/(1 - p/eps) for eps > p, infinite (ill_posed)
    for eps <= p; p_loop = 1.5 raises inside the model, which becomes an error record."""
    spec = {"model": one_state_example, "p_loop": [0.2, 0.5, 1.5], "risk": ["cvar:0.4", "cvar:0.8"]}
    df = sweep(spec, executor="serial")
    assert df.model.iloc[0] == "ssprisk.model.examples:one_state_example"
    J = {(r.p_loop, r.risk): (r.J, r.status) for r in df.itertuples()}
    assert J[(0.2, "cvar:0.4")][0] == pytest.approx(1 / (1 - 0.2 / 0.4), rel=1e-12)
    assert J[(0.5, "cvar:0.8")][0] == pytest.approx(1 / (1 - 0.5 / 0.8), rel=1e-12)
    assert J[(0.5, "cvar:0.4")] == (np.inf, "ill_posed")
    bad = df[df.p_loop == 1.5]
    assert (bad.status == "error").all() and bad.error.str.contains("ValueError: p_loop must lie in").all()
    assert np.isnan(bad.J).all() and len(df) == 6  # the sweep went on


def test_the_same_sweep_on_every_executor_gives_identical_records(serial):
    pool = sweep(SPEC, workers=2, seed=11)
    with cf.ThreadPoolExecutor(2) as ex:
        threads = sweep(SPEC, executor=ex, seed=11)
    pd.testing.assert_frame_equal(values(pool), values(serial), check_exact=True)
    pd.testing.assert_frame_equal(values(threads), values(serial), check_exact=True)


def test_a_dask_local_cluster_gives_identical_records(serial, constrained):
    distributed = pytest.importorskip("distributed")
    with (
        distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
        distributed.Client(cluster) as client,
    ):
        dask = sweep(SPEC, executor=client, seed=11)
        static_dask = sweep(STATIC_SPEC, executor=client, seed=11)
        constrained_dask = sweep(CONSTRAINED_SPEC, executor=client, seed=5)
    pd.testing.assert_frame_equal(values(dask), values(serial), check_exact=True)
    pd.testing.assert_frame_equal(values(constrained_dask), values(constrained), check_exact=True)
    pd.testing.assert_frame_equal(values(static_dask), values(sweep(STATIC_SPEC, executor="serial", seed=11)))


STATIC_SPEC = {
    "grid": "4x5",
    "map_seed": [0, 1],
    "risk": ["cvar:0.3", "var:0.3", "e", "evar:0.3", "erm:0.1"],
    "objective": "static",
}


def test_a_static_sweep_gives_solve_statics_values_on_the_pool():
    df = sweep(STATIC_SPEC, workers=2, seed=11)
    assert len(df) == 10 and (df.error == "").all() and set(df.objective) == {"static"}
    for r in df.itertuples():
        grid = ssprisk.rover.RoverGrid(4, 5, seed=r.map_seed, progress=False)
        ref = ssprisk.solve_static(grid.ssp, r.risk, on_failure="return")
        assert r.J == ref.value and r.status == ref.status and r.error_bound == ref.error_bound
        # the exact nominal failure probability of the static policy
        assert r.fr_nominal == ssprisk.rover.static_failure_probability(grid, ref.policy)
    assert np.isnan(df.fr_exact).all()  # the Monte Carlo is for stationary policies
    with pytest.raises(ValueError, match="objective must be one of"):
        expand({**STATIC_SPEC, "objective": "robust"})


def test_records_depend_on_the_task_not_on_the_spec_order_or_the_seed_only_through_the_key(serial):
    reordered = sweep(list(reversed(SPEC)), executor="serial", seed=11)
    a = values(serial).set_index("key").sort_index()
    b = values(reordered).set_index("key").sort_index()
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    other = sweep(SPEC, executor="serial", seed=12)
    assert set(other.key).isdisjoint(serial.key)
    assert (other.J == serial.J).all() and not (other.fr_exact == serial.fr_exact).all()  # new MC draws
    params = expand(SPEC)[0]
    assert task_key(params, 11) == serial.key.iloc[0] and task_key(params, 11) != task_key(params, 12)


def test_a_killed_sweep_resumes_with_each_task_exactly_once(tmp_path, serial):
    out = tmp_path / "sweep"
    script = textwrap.dedent(
        f"""
        from ssprisk.batch.sweep import sweep
        from tests_spec import SPEC
        sweep(SPEC, executor="serial", seed=11, out={str(out)!r}, flush_every=0.0)
        """
    )
    (tmp_path / "tests_spec.py").write_text(f"SPEC = {SPEC!r}\n")
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=tmp_path)
    deadline = time.monotonic() + 120
    # finished parts only: pathlib's "*" also matches the hidden temporary file of a part being written
    while len(list((out / "parts").glob("part-*.parquet"))) < 3 and time.monotonic() < deadline:
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    stored = load_results(out)
    assert 3 <= len(stored) < N_TASKS, len(stored)  # killed part-way, the finished tasks kept
    assert not (out / "results.parquet").exists()
    # every part under its final name is complete (load_results read them all); a kill during a
    # write can only leave a hidden temporary file, which is ignored
    assert all(p.name.startswith(".") for p in (out / "parts").iterdir() if not p.name.startswith("part-"))
    resumed = sweep(SPEC, executor="serial", seed=11, out=out)
    assert resumed.attrs == {"reused": len(stored), "computed": N_TASKS - len(stored)}
    assert resumed.key.is_unique and len(resumed) == N_TASKS
    pd.testing.assert_frame_equal(values(resumed), values(serial), check_exact=True)
    pd.testing.assert_frame_equal(pd.read_parquet(out / "results.parquet"), resumed, check_exact=True)
    again = sweep(SPEC, executor="serial", seed=11, out=out)
    assert again.attrs == {"reused": N_TASKS, "computed": 0}
    forced = sweep(SPEC[1], executor="serial", seed=11, out=out, resume=False)
    assert forced.attrs == {"reused": 0, "computed": 1}
    assert load_results(out).set_index("key").loc[forced.key.iloc[0], "time_s"] == forced.time_s.iloc[0]


@pytest.mark.parametrize(
    "spec,kw,error,match",
    [
        ({"grid": "4x5"}, {}, ValueError, "needs 'risk'"),
        ({"risk": "e"}, {}, ValueError, "needs 'grid'"),
        ({"grid": "4x5", "risk": "e", "slpi": 0.1}, {}, ValueError, "unknown spec key.*'slpi'.*valid keys: grid"),
        ({"grid": "4x5", "risk": "e", "slip": []}, {}, ValueError, "empty list"),
        ({"grid": "4x5", "risk": "e", "slip": [np.array([1])]}, {}, TypeError, "must be a number"),
        ({"model": lambda: None, "risk": "e"}, {}, TypeError, "module-level function"),
        ({"model": "ssprisk.model.examples:nothing", "risk": "e"}, {}, ValueError, "cannot be imported"),
        ([{"grid": "4x5", "risk": "e"}] * 2, {}, ValueError, "same task twice"),
        ({"grid": "4x5", "risk": "e"}, {"workers": 2, "executor": "serial"}, ValueError, "local pool"),
        ({"grid": "4x5", "risk": "e"}, {"executor": "threads"}, TypeError, "executor must be"),
        ({"grid": "4x5", "risk": "e"}, {"seed": -1}, ValueError, "seed must be"),
    ],
)
def test_bad_sweeps_are_clear_errors(spec, kw, error, match):
    with pytest.raises(error, match=match):
        sweep(spec, **kw)


def test_a_bad_grid_or_risk_is_an_error_record_not_a_crash():
    df = sweep([{"grid": "ten", "risk": "e"}, {"grid": "4x5", "risk": "cvar:7"}], executor="serial")
    assert (df.status == "error").all()
    assert "grid must look like" in df.error.iloc[0] and "eps must lie in" in df.error.iloc[1]


def test_the_cli_runs_resumes_and_forces_a_config(tmp_path, capsys):
    config = tmp_path / "s.toml"
    config.write_text('seed = 3\n[tasks]\ngrid = "4x5"\nmap_seed = [0, 1]\nrisk = ["e", "cvar:0.3"]\nruns = 50\n')
    out = tmp_path / "out"
    assert main(["sweep", str(config), "--out", str(out), "--workers", "2"]) == 0
    assert "4 task(s) (4 optimal): 4 computed now, 0 from" in capsys.readouterr().out
    first = pd.read_csv(out / "results.csv")
    assert main(["sweep", str(config), "--out", str(out)]) == 0
    assert "0 computed now, 4 from" in capsys.readouterr().out
    assert main(["sweep", str(config), "--out", str(out), "--force"]) == 0
    assert "4 computed now, 0 from" in capsys.readouterr().out
    pd.testing.assert_frame_equal(pd.read_csv(out / "results.csv").drop(columns="time_s"), first.drop(columns="time_s"))
    expected = sweep(expand({"grid": "4x5", "map_seed": [0, 1], "risk": ["e", "cvar:0.3"], "runs": 50}), seed=3,
                     executor="serial")  # fmt: skip
    assert first.J.tolist() == expected.J.tolist() and first.fr_exact.tolist() == expected.fr_exact.tolist()


@pytest.mark.parametrize(
    "text,argv,match",
    [
        ("[tasks]\ngrid = '4x5'\n", [], "needs 'risk'"),
        ("grid = '4x5'\n", [], "needs a \\[tasks\\] table"),
        ("[tasks\n", [], "cannot be read"),
        ("[tasks]\ngrid = '4x5'\nrisk = 'e'\n", ["--workers", "2", "--scheduler", "tcp://x:1"], "--workers sets"),
        ("[tasks]\ngrid = '4x5'\nrisk = 'e'\n", ["--resume", "--force"], "not allowed with"),
    ],
)
def test_bad_sweep_configs_are_usage_errors(text, argv, match, tmp_path, capsys):
    config = tmp_path / "c.toml"
    config.write_text(text)
    try:
        rc = main(["sweep", str(config), "--out", str(tmp_path / "o"), *argv])
    except SystemExit as exc:  # argparse's own errors
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1
    assert __import__("re").search(match, err), err


def test_the_example_config_expands():
    import tomllib

    doc = tomllib.loads((Path(__file__).resolve().parents[1] / "examples" / "sweep_random_maps.toml").read_text())
    assert len(expand(doc["tasks"])) == 120 and doc["seed"] == 2021


def _children(pid: int) -> set[int]:
    """The live processes whose parent is ``pid`` (from /proc)."""
    kids = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # gone meanwhile
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            kids.add(int(stat.parent.name))
    return kids


def _alive(pids: set[int]) -> set[int]:
    alive = set()
    for p in pids:
        try:
            state = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            alive.add(p)
    return alive


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_sigkilled_sweep_leaves_no_worker_and_its_resume_gives_every_task_once(tmp_path):
    config = tmp_path / "k.toml"
    config.write_text(f'[tasks]\ngrid = "10x10"\nmap_seed = {list(range(24))}\nrisk = ["e", "cvar:0.3"]\nruns = 3000\n')
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "ssprisk", "sweep", str(config), "--out", str(out), "--workers", "2"]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers: set[int] = set()
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:  # until both workers run and one part is stored
        workers |= _children(proc.pid)
        if len(workers) >= 2 and list((out / "parts").glob("part-*.parquet")):
            break
        time.sleep(0.1)
    assert proc.poll() is None and len(workers) >= 2, "the sweep ended before it could be killed: make it longer"
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    deadline = time.monotonic() + 10
    while _alive(workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _alive(workers), f"workers {sorted(_alive(workers))} outlived the killed sweep"
    stored = len(load_results(out))
    assert 0 < stored < 48
    res = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert f"{48 - stored} computed now, {stored} from" in res.stdout
    df = pd.read_parquet(out / "results.parquet")
    assert len(df) == 48 and df.key.is_unique and (df.status == "optimal").all()


# ---------------------------------------------------------------------------- constrained tasks
CONSTRAINED_SPEC = {
    "grid": "4x5",
    "map_seed": [0, 1],
    "obstacle_mode": "fail",
    "collision_cost": 5.0,
    "objective": "constrained",
    "risk": "e",
    "constraint": ["P(failure)<=0.1", "P(failure)<=0.3", "var:0.1<=10; P(failure)<=0.5"],
    "runs": 400,
}


def dash_or_crawl(p_crash: float = 0.2) -> ssprisk.SSP:
    """Dash reaches the dock at cost 1 but crashes with probability ``p_crash``; crawl costs 4 and is safe."""
    rows = [("home", "dash", "dock", 1 - p_crash, 1.0), ("home", "dash", "crash", p_crash, 1.0),
            ("home", "crawl", "dock", 1.0, 4.0)]  # fmt: skip
    return ssprisk.SSP.from_transitions(rows, start="home", goal="dock", failure="crash")


@pytest.fixture(scope="module")
def constrained():
    return sweep(CONSTRAINED_SPEC, executor="serial", seed=5)


def test_constrained_tasks_record_solve_constraineds_answer_and_a_monte_carlo_confirms_it(constrained):
    df = constrained
    cols = list(df.columns)
    assert len(df) == 6 and (df.error == "").all() and cols[cols.index("J") - 1] == "runs"  # the parameters first
    assert cols[cols.index("J") : cols.index("error") + 1] == list(RECORD_FIELDS)  # then the fields of every task
    assert set(cols[cols.index("error") + 1 :]) == {"value[P(failure)]", "least[P(failure)]", "value[var:0.1]",
                                                    "least[var:0.1]", "p_goal", "p_failure"}  # fmt: skip
    for r in df.to_dict("records"):
        grid = RoverGrid(4, 5, seed=r["map_seed"], obstacle_mode="fail", collision_cost=5.0, progress=False)
        items = [ssprisk.constrained.parse_constraint_text(t) for t in r["constraint"].split(";")]
        ref = ssprisk.solve_constrained(grid.ssp, "e", items, on_failure="return")
        assert r["J"] == ref.value and r["status"] == ref.status and r["method_used"] == ref.method
        assert r["dual_bound"] == ref.dual_bound or (np.isnan(ref.dual_bound) and np.isnan(r["dual_bound"]))
        if ref.status == "infeasible":  # map 0 cannot go below 0.143, map 1 below 0.173
            assert r["least[P(failure)]"] == ref.constraints[0].least > 0.1 and np.isnan(r["p_failure"])
            continue
        p = r["p_failure"]
        assert p == ref.outcomes["failure"] and r["p_goal"] == pytest.approx(1 - p, abs=1e-12)
        assert r["value[P(failure)]"] == pytest.approx(p, abs=1e-12) and p <= float(items[-1][1]) + 1e-12
        # the policy's failure probability, by its own Monte Carlo runs
        assert abs(r["fr"] - p) < 5 * np.sqrt(p * (1 - p) / 400) + 1e-12
    var = df[df.constraint.str.startswith("var")]
    ok = var[var.status == "optimal"]
    assert len(ok) and (ok["value[var:0.1]"] <= 10 + 1e-9).all()  # the policy's VaR_0.1, within its bound
    assert set(df.status) == {"infeasible", "optimal"}


def test_constrained_sweeps_are_identical_on_the_pool_and_resume(constrained, tmp_path):
    pd.testing.assert_frame_equal(values(sweep(CONSTRAINED_SPEC, workers=2, seed=5)), values(constrained),
                                  check_exact=True)  # fmt: skip
    out = tmp_path / "c"
    first = sweep(CONSTRAINED_SPEC, executor="serial", seed=5, out=out)
    again = sweep(CONSTRAINED_SPEC, executor="serial", seed=5, out=out)
    assert again.attrs == {"reused": 6, "computed": 0}
    pd.testing.assert_frame_equal(again, first, check_exact=True)
    pd.testing.assert_frame_equal(values(first), values(constrained), check_exact=True)


def test_a_constrained_user_model_gives_the_closed_form():
    """min E s.t. P(crash) <= d dashes with probability q = min(d / p, 1): E = q + 4 (1 - q)."""
    spec = {"model": dash_or_crawl, "p_crash": [0.2, 0.4], "objective": "constrained", "risk": "e",
            "constraint": ["P(failure)<=0.05", "P(failure)<=0.1", "P(failure)<=0.5"]}  # fmt: skip
    df = sweep(spec, executor="serial")
    assert len(df) == 6 and (df.status == "optimal").all()
    for r in df.to_dict("records"):
        d = float(r["constraint"].split("<=")[1])
        q = min(d / r["p_crash"], 1.0)
        assert r["J"] == pytest.approx(q + 4 * (1 - q), rel=1e-12)
        assert r["p_failure"] == pytest.approx(q * r["p_crash"], abs=1e-12)
        assert r["method_used"] == ("unconstrained" if q == 1 else "lp")  # "auto" on a small model: the LP


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"constraint": None}, "needs 'constraint'"),
        ({"constraint": "P(failure)=0.1"}, "a constraint is written SPEC<=BOUND"),
        ({"risk": "evar:0.3"}, "minimizes risk 'e' or 'cvar:EPS'"),
        ({"method": "newton"}, "the method of a constrained task is one of"),
        ({"objective": "nested"}, "constraint applies to objective 'constrained', not 'nested'"),
        ({"objective": "nested", "constraint": None, "cost_scale": 10}, "cost_scale is the cost grid of objective"),
    ],
)
def test_bad_constrained_specs_are_clear_errors_before_computing(change, match):
    spec = {k: v for k, v in {**CONSTRAINED_SPEC, **change}.items() if v is not None}
    with pytest.raises(ValueError, match=match):
        expand(spec)


def test_a_constrained_task_on_a_model_without_the_outcome_is_an_error_record():
    df = sweep({"grid": "4x5", "objective": "constrained", "risk": "e", "constraint": "P(failure)<=0.1"},
               executor="serial")  # fmt: skip
    assert df.status.iloc[0] == "error" and "no outcome 'failure'" in df.error.iloc[0] and np.isnan(df.J.iloc[0])


def test_a_constrained_toml_config_runs_from_the_cli_and_the_example_expands(tmp_path, capsys):
    import tomllib

    config = tmp_path / "c.toml"
    config.write_text('[tasks]\ngrid = "4x5"\nobstacle_mode = "fail"\ncollision_cost = 5.0\nobjective = '
                      '"constrained"\nrisk = "e"\nconstraint = ["P(failure)<=0.1", "P(failure)<=0.3"]\n')  # fmt: skip
    out = tmp_path / "out"
    assert main(["sweep", str(config), "--out", str(out), "--workers", "2"]) == 0
    assert "2 task(s) (1 infeasible, 1 optimal): 2 computed now" in capsys.readouterr().out
    table = pd.read_csv(out / "results.csv")
    assert {"p_failure", "dual_bound", "value[P(failure)]", "least[P(failure)]"} <= set(table.columns)
    config.write_text(config.read_text().replace('risk = "e"', 'risk = "max"'))
    assert main(["sweep", str(config), "--out", str(out)]) == 2
    assert "minimizes risk 'e' or 'cvar:EPS'" in capsys.readouterr().err
    doc = tomllib.loads((Path(__file__).resolve().parents[1] / "examples" / "sweep_constrained.toml").read_text())
    assert len(expand(doc["tasks"])) == 60


def test_a_parameter_that_is_also_a_record_field_is_one_column():
    # "floor": True asks for the collision floor, which the record holds under the same name
    df = sweep({"grid": "4x5", "map_seed": [0, 1], "risk": "e", "floor": True}, executor="serial", progress=False)
    assert df.columns.is_unique and list(df.columns[-len(RECORD_FIELDS) :]) == list(RECORD_FIELDS)
    for _, r in df.iterrows():
        grid = ssprisk.rover.RoverGrid(4, 5, seed=int(r.map_seed))
        assert r.floor == ssprisk.rover.collision_floor(grid).probability
