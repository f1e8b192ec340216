"""ssprisk against Storm on the risk-neutral SSP ``Rmin=? [F goal]``, on the same matrices.

Each model is built by Storm (stormpy, the ``[storm]`` extra); ssprisk reads that very model
(:func:`ssprisk.io.storm.from_storm`, or :func:`ssprisk.io.storm.to_drn` for the rover grids, which Storm
then reads back), so both tools solve the same transition matrix. Timed in the same run, best
of ``--repeat`` runs (one run above a second); each Storm method runs in a subprocess of its
own, which builds the model again and times only the model checking, so that a method that
does not terminate costs at most ``--timeout`` (recorded as ``inf``):

* ``ours``: ``ssprisk.solve(ssp, Expectation(), on_failure="return")``, everything included
  (the compiled topological pipeline and its a-posteriori bound, or Newton where it hands over:
  ``methods`` says what ran);
* ``newton``: the same with ``method="newton"`` (the default before the topological pipeline:
  validation, the robust certificate, Newton, the a-posteriori bound), the previous
  implementation measured in the same run;
* Storm's sound methods at relative precision 1e-12: ``topological`` (its default method with
  ``force_soundness``: an SCC decomposition, each SCC solved in topological order) and
  ``sound_vi`` (sound value iteration). Left out: optimistic value iteration (on consensus
  coin2 K=64 it did not terminate in 9 minutes) and policy iteration (157 s on the 300x300
  rover against 0.93 s for topological, and slower than topological on every model tried).
  ``storm_best`` is the fastest of them; ``ratio = ours / storm_best``.

``agreement`` is the largest relative difference :math:`|J - J_{Storm}|/\\max(1, |J_{Storm}|)`
against Storm's topological result (its sound VI where that timed out) over the states both
call finite; ``inf_mismatch`` counts
states where one tool says infinite and the other does not; ``transitions`` counts the
positive-probability entries of ssprisk's SSP (goal rows included). ``status`` is ours: the zero-cost
actions of csma, wlan and firewire leave our a-posteriori bound without a cost scale, so those
answers are ``optimal_inaccurate`` (uncertified), although they agree with Storm.

Models: the rover grids and the PRISM programs shipped with stormpy. With ``--suite DIR`` (a
checkout of https://github.com/prismmodelchecker/prism-benchmarks) the benchmark-suite MDPs
of the consensus, csma, firewire and wlan families are added, with the suite's own properties
(``models/mdps/<family>/*_min.pctl``). The zeroconf family is not included: its programs have
no reward structure, so there is no ``Rmin`` to compare.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import stormpy
import stormpy.examples.files as files

from ssprisk import Expectation, solve
from ssprisk.io.storm import build_prism, from_storm, to_drn
from ssprisk.rover.grid import RoverGrid

from .common import best_of, write

EXAMPLES = Path(files.prism_mdp_coin_2_2).parent

# name, family, file (in the stormpy examples, or "suite:<path>"), constants, reward, target
PRISM = [
    ("coin2 K=16", "consensus", "coin2.nm", "K=16", "steps", "finished"),
    ("coin2 K=64", "consensus", "coin2.nm", "K=64", "steps", "finished"),
    ("csma2_2", "csma", "csma2_2.nm", "", "time", "all_delivered"),
    ("firewire delay=3", "firewire", "firewire.nm", "delay=3,fast=0.5", "time", "elected"),
    ("leader4", "leader", "leader4.nm", "", "rounds", "elected"),
]
SUITE = [
    ("coin4 K=2", "consensus", "suite:consensus/coin4.nm", "K=2", "steps", "finished"),
    ("coin4 K=4", "consensus", "suite:consensus/coin4.nm", "K=4", "steps", "finished"),
    ("csma2_4", "csma", "suite:csma/csma2_4.nm", "", "time", "all_delivered"),
    ("csma2_6", "csma", "suite:csma/csma2_6.nm", "", "time", "all_delivered"),
    ("csma3_2", "csma", "suite:csma/csma3_2.nm", "", "time", "all_delivered"),
    ("firewire delay=36", "firewire", "suite:firewire/firewire.nm", "delay=36", "time", "done"),
    ("firewire_abst delay=3", "firewire", "suite:firewire_abst/firewire_abst.nm", "delay=3", "time", "done"),
    ("wlan1", "wlan", "suite:wlan/wlan1.nm", "COL=0", "time", "s1=12 & s2=12"),
    ("wlan2", "wlan", "suite:wlan/wlan2.nm", "COL=0", "time", "s1=12 & s2=12"),
]
QUICK = [PRISM[0]]

STORM_METHODS = {
    "topological": ("TOPOLOGICAL", True),
    "sound_vi": ("SOUND_VALUE_ITERATION", True),
}


def environment(method: str) -> stormpy.Environment:
    """Storm's solver environment for one of :data:`STORM_METHODS`, relative precision 1e-12."""
    name, sound = STORM_METHODS[method]
    env = stormpy.Environment()
    mm = env.solver().min_max()
    mm.method = getattr(type(mm.method), name)
    mm.precision = stormpy.Rational(1e-12)
    mm.relative_termination_criterion = True
    env.solver().force_soundness = sound
    return env


def timed(fn, repeat: int):
    """Best of ``repeat`` runs of ``fn()``, one run only once a run takes more than a second."""
    return best_of(fn, repeat=repeat, enough=1.0)


def prism_model(path: Path, constants: str, reward: str, target: str):
    """(Storm model, property, target label) for ``R{reward}min=? [F target]``."""
    model, prop, label, _ = build_prism(path, constants=constants, reward=reward, target=target)
    return model, prop, label


def model_arguments(description: str) -> argparse.ArgumentParser:
    """The options that choose the models, shared by this benchmark and ``benchmarks/certificate.py``."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--quick", action="store_true", help="one small PRISM model and a 20x20 rover (a smoke test)")
    p.add_argument("--suite", help="a checkout of prismmodelchecker/prism-benchmarks: add its MDPs")
    p.add_argument("--rover", default="100,300", help="rover sides, comma-separated (default 100,300)")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--out", default=str(Path(__file__).parent / "out"))
    return p


def rover_sides(args) -> list[int]:
    return [20] if args.quick else [int(s) for s in args.rover.split(",") if s]


def prism_cases(args):
    """Yield ``(name, family, constants, source, model, label)`` for the chosen PRISM models.

    ``source`` holds the fields a subprocess needs to build the model again.
    """
    for name, family, file, constants, reward, target in QUICK if args.quick else PRISM + (SUITE if args.suite else []):
        path = Path(args.suite) / "models" / "mdps" / file[6:] if file.startswith("suite:") else EXAMPLES / file
        model, _, label = prism_model(path, constants, reward, target)
        source = {"path": str(path), "constants": constants, "reward": reward, "target": target}
        yield name, family, constants, source, model, label


def rover_model(side: int, tmp: Path):
    """(DRN file, SSP) of the seeded rover grid: Storm reads the very matrices ssprisk solves."""
    ssp = RoverGrid(side, side, seed=1).ssp
    return to_drn(ssp, tmp / f"rover{side}.drn"), ssp


def storm_model(source: dict):
    """(Storm model, property) from a source: ``{"drn": path}`` or a PRISM case's fields."""
    if "drn" in source:
        return stormpy.build_model_from_drn(source["drn"]), stormpy.parse_properties('R{"cost"}min=? [F "goal"]')[0]
    model, prop, _ = prism_model(Path(source["path"]), source["constants"], source["reward"], source["target"])
    return model, prop


def storm_child(spec: str) -> None:
    """Run in a subprocess: time one Storm method on one model, save its values."""
    job = json.loads(spec)
    model, prop = storm_model(job["source"])
    env = environment(job["method"])
    t, res = timed(lambda: stormpy.model_checking(model, prop, environment=env), job["repeat"])
    np.save(job["values"], np.array(res.get_value_vector()))
    print(json.dumps({"seconds": t}))


def storm_time(source: dict, method: str, repeat: int, timeout: float, tmp: Path):
    """(seconds, values) of one Storm method, in a subprocess so that a method that does not
    terminate (Storm cannot be interrupted from Python) costs at most ``timeout``: (inf, None)."""
    values = tmp / f"{method}.npy"
    job = json.dumps({"source": source, "method": method, "repeat": repeat, "values": str(values)})
    cmd = [sys.executable, "-m", "benchmarks.storm", "--child", job]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=Path(__file__).parent.parent)
    except subprocess.TimeoutExpired:
        return np.inf, None
    if res.returncode != 0:
        raise RuntimeError(res.stderr[-2000:])
    return json.loads(res.stdout.strip().splitlines()[-1])["seconds"], np.load(values)


def compare(name: str, family: str, source: dict, ssp, constants: str, args, tmp: Path) -> dict:
    t_ours, sol = timed(lambda: solve(ssp, Expectation(), on_failure="return"), args.repeat)
    t_newton, _ = timed(lambda: solve(ssp, Expectation(), method="newton", on_failure="return"), args.repeat)
    row = {"model": name, "family": family, "constants": constants, "states": ssp.n_states,
           "transitions": ssp.positive_atoms()[0].size, "ours": t_ours, "status": sol.status,
           "methods": "+".join(sol.stats.methods), "newton": t_newton}  # fmt: skip
    ref = None
    for method in STORM_METHODS:
        row[method], values = storm_time(source, method, args.repeat, args.timeout, tmp)
        ref = values if ref is None else ref
    row["storm_best"] = min(row[m] for m in STORM_METHODS)
    row["ratio"] = row["ours"] / row["storm_best"]
    if ref is None:  # Storm's reference method timed out
        row["agreement"], row["inf_mismatch"] = np.nan, -1
        return row
    fin = np.isfinite(ref) & np.isfinite(sol.J)
    row["agreement"] = float(np.max(np.abs(sol.J[fin] - ref[fin]) / np.maximum(1.0, np.abs(ref[fin])), initial=0.0))
    row["inf_mismatch"] = int((np.isinf(ref) != np.isinf(sol.J)).sum())
    return row


def main():
    p = model_arguments(__doc__.splitlines()[0])
    p.add_argument("--timeout", type=float, default=300.0, help="seconds per Storm method and model (default 300)")
    p.add_argument("--child", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        return storm_child(args.child)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for side in rover_sides(args):
            drn, ssp = rover_model(side, tmp)
            rows.append(compare(f"rover {side}x{side}", "rover", {"drn": str(drn)}, ssp, "seed=1", args, tmp))
            print(rows[-1], flush=True)
        for name, family, constants, source, model, label in prism_cases(args):
            ssp = from_storm(model, reward=source["reward"], target=label)
            rows.append(compare(name, family, source, ssp, constants, args, tmp))
            print(rows[-1], flush=True)
    df = pd.DataFrame(rows)
    write(df, args.out, "storm", title="ssprisk vs Storm, Rmin=? [F goal] (seconds; ratio = ours / storm_best)")


if __name__ == "__main__":
    main()
