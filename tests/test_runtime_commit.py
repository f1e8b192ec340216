"""A run's outputs commit as a whole (outputs.staged_folder through ``ssprisk figures``): interrupted
at any moment, by SIGINT, SIGTERM or SIGKILL, the folder holds the previous run or the new one,
every file matching ``manifest.json`` and nothing else there, once the next run has settled it."""

import signal
import subprocess
import sys
import textwrap
import time

import pytest

from conftest import default_sigint
from ssprisk.cli import main
from ssprisk.runtime.outputs import JOURNAL, read_manifest, recover, staged_folder, verify_manifest, write_manifest

# the child runs the real CLI path of ``ssprisk figures --force`` (refusal, staging, manifest,
# commit) with the drawing replaced by small files, and pauses where the test interrupts it
CHILD = textwrap.dedent(
    """
    import pathlib, sys, time
    import ssprisk.paper.figures as figures
    import ssprisk.runtime.outputs as outputs
    from ssprisk.cli import main

    marks, out = pathlib.Path(sys.argv[1]), sys.argv[2]

    def draw(stage, **kw):
        names = [f"fig{i}.png" for i in range(5)] + ["extra.png"]
        for n in names:
            (stage / n).write_bytes(b"new " + n.encode())
        (marks / "staged").touch()
        time.sleep(float(sys.argv[3]))
        return names

    def pause(name):
        (marks / "moving").touch()
        time.sleep(0.4)

    figures.main, outputs.commit_hook = draw, pause
    sys.exit(main(["figures", "--force", "--out", out]))
    """
)
OLD = {f"fig{i}.png": b"old fig%d.png" % i for i in range(6)}  # fig5 is the previous run's only
NEW = {**{f"fig{i}.png": b"new fig%d.png" % i for i in range(5)}, "extra.png": b"new extra.png"}


def _old_run(out):
    with staged_folder(out) as stage:
        for name, data in OLD.items():
            (stage / name).write_bytes(data)
        write_manifest(stage, OLD, command=["old"])


def _contents(out):
    return {str(p.relative_to(out)): p.read_bytes() for p in out.rglob("*") if p.is_file()}


def _one_whole_run(out):
    """The files of the run ``out`` holds (without the manifest), checked to be exactly the manifest's."""
    files = _contents(out)
    manifest = read_manifest(out)
    assert manifest is not None and verify_manifest(out) == []
    assert sorted(files) == sorted([*manifest["files"], "manifest.json"]), "files beside the manifest's"
    files.pop("manifest.json")
    return files


@pytest.mark.parametrize(
    "moment,sig,code,expected",
    [
        ("staged", signal.SIGINT, 130, OLD),
        ("moving", signal.SIGINT, 130, NEW),  # deferred: the commit completes, then the interrupt
        ("moving", signal.SIGTERM, 143, NEW),
        ("staged", signal.SIGTERM, 143, OLD),
        ("moving", signal.SIGKILL, -9, NEW),  # the journal rolls it forward
        ("staged", signal.SIGKILL, -9, OLD),  # an orphan staging folder, removed
    ],
    ids=lambda v: getattr(v, "name", v) if not isinstance(v, dict) else ("old" if v is OLD else "new"),
)
def test_an_interrupted_forced_rerun_leaves_one_whole_run(tmp_path, moment, sig, code, expected):
    out, marks = tmp_path / "out", tmp_path / "marks"
    out.mkdir()
    marks.mkdir()
    _old_run(out)
    argv = [sys.executable, "-c", CHILD, str(marks), str(out), "30" if moment == "staged" else "0"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=default_sigint)  # fmt: skip
    deadline = time.monotonic() + 60
    while not (marks / moment).exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.02)
    assert (marks / moment).exists(), proc.communicate()
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    if sig != signal.SIGKILL:  # a handled interrupt: one line, nothing left to settle
        assert err.count("\n") == 1 and err.startswith("ssprisk: ")
        assert not [p.name for p in out.iterdir() if p.name.startswith(".")]
    else:
        # the next run settles the folder first, then refuses to replace the complete run
        assert main(["figures", "--out", str(out)]) == 2
    assert _one_whole_run(out) == expected


def test_a_killed_commit_is_rolled_forward_by_recover_alone(tmp_path):
    # the journal of a commit killed after two of its moves, made by hand
    _old_run(tmp_path)
    stage = tmp_path / ".staging-999999999-abcd"
    stage.mkdir()
    for name, data in NEW.items():
        (stage / name).write_bytes(data)
    write_manifest(stage, NEW)
    doc = {"stage": stage.name, "files": sorted([*NEW, "manifest.json"]), "remove": ["fig5.png"]}
    (tmp_path / JOURNAL).write_text(__import__("json").dumps(doc))
    for name in ("extra.png", "fig0.png"):
        (stage / name).replace(tmp_path / name)
    (tmp_path / "manifest.json").unlink()
    recover(tmp_path)
    assert _one_whole_run(tmp_path) == NEW


def test_a_users_file_without_a_manifest_is_refused_without_force(tmp_path, capsys):
    (tmp_path / "table1.csv").write_text("my own table\n")
    for cmd in (["reproduce", "--quick"], ["figures", "--quick"]):
        assert main([*cmd, "--out", str(tmp_path)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "no ssprisk manifest lists (table1.csv)" in err and "--force" in err
    assert (tmp_path / "table1.csv").read_text() == "my own table\n"


def test_a_staging_folder_of_a_running_process_is_left_alone(tmp_path):
    import os

    parents = tmp_path / f".staging-{os.getppid()}-beef"  # a live process (this one's parent)
    mine = tmp_path / f".staging-{os.getpid()}-cafe"  # this process's own (another thread's run)
    gone = tmp_path / ".staging-999999999-dead"  # no such process
    for d in (parents, mine, gone):
        d.mkdir()
    recover(tmp_path)
    assert parents.is_dir() and mine.is_dir() and not gone.exists()
