"""Atomic outputs (outputs.py): a final name holds a complete file, the previous one, or nothing."""

import matplotlib

matplotlib.use("Agg")

import hashlib

import matplotlib.figure
import matplotlib.pyplot as plt
import numpy
import pandas
import pytest

import ssprisk
from ssprisk import cli
from ssprisk.cli import main
from ssprisk.paper import figures
from ssprisk.runtime.outputs import (
    atomic_path,
    read_manifest,
    staged_folder,
    verify_manifest,
    write_manifest,
    write_text,
)


def hidden(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_a_completed_write_replaces_the_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "t.csv"
    target.write_text("old\n")
    with atomic_path(target) as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".csv" and tmp != target
        pandas.DataFrame({"J": [2.5]}).to_csv(tmp, index=False)
        assert target.read_text() == "old\n"  # nothing under the final name until the end
    assert target.read_text() == "J\n2.5\n" and hidden(tmp_path) == []
    assert write_text(tmp_path / "m.md", "# x\n").read_text(encoding="utf-8") == "# x\n"


@pytest.mark.parametrize("error", [KeyboardInterrupt, RuntimeError])
def test_an_interrupted_write_keeps_the_previous_file(tmp_path, error):
    target = tmp_path / "t.csv"
    target.write_text("complete earlier run\n")
    with pytest.raises(error), atomic_path(target) as tmp:
        tmp.write_text("half a ta")
        raise error()
    assert target.read_text() == "complete earlier run\n" and hidden(tmp_path) == []
    fresh = tmp_path / "new.csv"
    with pytest.raises(error), atomic_path(fresh) as tmp:
        tmp.write_text("half")
        raise error()
    assert not fresh.exists() and hidden(tmp_path) == []


def test_a_writer_that_writes_nothing_is_an_error_not_an_empty_file(tmp_path):
    target = tmp_path / "t.csv"
    target.write_text("old\n")
    with pytest.raises(FileNotFoundError, match="did not create"), atomic_path(target):
        pass
    assert target.read_text() == "old\n"


def test_figures_save_interrupted_in_the_pdf_keeps_both_previous_files(tmp_path, monkeypatch):
    (tmp_path / "f.png").write_bytes(b"old png")
    (tmp_path / "f.pdf").write_bytes(b"old pdf")
    real = matplotlib.figure.Figure.savefig

    def interrupted(self, fname, *args, **kwargs):
        if str(fname).endswith(".pdf"):
            with open(fname, "wb") as fh:
                fh.write(b"%PDF-1.4 trunc")
            raise KeyboardInterrupt
        return real(self, fname, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", interrupted)
    fig, _ = plt.subplots()
    with pytest.raises(KeyboardInterrupt):
        figures.save(fig, tmp_path, "f")
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # the new PNG, complete
    assert (tmp_path / "f.pdf").read_bytes() == b"old pdf" and hidden(tmp_path) == []
    assert not plt.fignum_exists(fig.number)  # closed even when interrupted


@pytest.mark.xdist_group("two_runs")  # on the worker that computes the shared quick run: no wait
def test_reproduce_interrupted_while_drawing_keeps_the_earlier_run(tmp_path, monkeypatch, capsys, quick_run):
    """A run stopped in its third figure: the outputs are staged, so every file of the earlier
    run is exactly as it was, nothing new appears, and no staging folder or temporary file is left."""
    earlier = {"table1.csv": b"earlier table\n", "bounds.png": b"earlier png", "bounds.pdf": b"earlier pdf"}
    for name, content in earlier.items():
        (tmp_path / name).write_bytes(content)
    real, calls = matplotlib.figure.Figure.savefig, []

    def interrupted(self, fname, *args, **kwargs):
        calls.append(fname)
        if len(calls) == 5:  # the third figure's PNG: the tables are written, two figures too
            with open(fname, "wb") as fh:
                fh.write(b"\x89PNG partial")
            raise KeyboardInterrupt
        return real(self, fname, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", interrupted)
    # the tables as the shared quick run computed them: this test is about the staging
    for name in ("table1", "sensitivity", "model_panel"):
        frame = pandas.read_csv(quick_run.out / f"{name}.csv")
        monkeypatch.setattr(cli, name, lambda *a, _frame=frame, **k: _frame.copy())
    # the earlier files have no manifest: --force writes beside them (see test_cli_runs for the refusal)
    assert main(["reproduce", "--quick", "--runs", "100", "--force", "--out", str(tmp_path)]) == 130
    assert len(calls) == 5 and "interrupted" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == earlier


def test_a_staged_folder_moves_its_files_only_when_the_block_succeeds(tmp_path):
    (tmp_path / "a.csv").write_text("old a")
    with pytest.raises(KeyboardInterrupt), staged_folder(tmp_path) as stage:
        (stage / "a.csv").write_text("new a")
        (stage / "b.csv").write_text("new b")
        raise KeyboardInterrupt
    assert {p.name: p.read_text() for p in tmp_path.iterdir()} == {"a.csv": "old a"}
    with staged_folder(tmp_path) as stage:
        (stage / "a.csv").write_text("new a")
        (stage / "sub").mkdir()
        (stage / "sub" / "b.csv").write_text("new b")
    assert (tmp_path / "a.csv").read_text() == "new a" and (tmp_path / "sub" / "b.csv").read_text() == "new b"
    assert hidden(tmp_path) == []


def test_the_manifest_lists_checksums_and_detects_a_changed_or_missing_file(tmp_path):
    (tmp_path / "a.csv").write_bytes(b"x,y\n1,2\n")
    (tmp_path / "b.png").write_bytes(b"\x89PNG")
    write_manifest(tmp_path, ["a.csv", "b.png"], command=["ssprisk", "x"], seeds={"mc": 3}, timings={"total": 1.5})
    doc = read_manifest(tmp_path)
    assert doc["files"]["a.csv"] == {"bytes": 8, "sha256": hashlib.sha256(b"x,y\n1,2\n").hexdigest()}
    assert doc["command"] == ["ssprisk", "x"] and doc["seeds"] == {"mc": 3} and doc["timings_s"] == {"total": 1.5}
    assert doc["versions"]["ssprisk"] == ssprisk.__version__ and doc["versions"]["numpy"] == numpy.__version__
    assert verify_manifest(tmp_path) == []
    (tmp_path / "a.csv").write_bytes(b"x,y\n1,3\n")
    (tmp_path / "b.png").unlink()
    assert verify_manifest(tmp_path) == ["a.csv", "b.png"]
    with pytest.raises(FileNotFoundError, match="does not exist"):
        write_manifest(tmp_path, ["b.png"])
    assert read_manifest(tmp_path / "nowhere") is None
    with pytest.raises(FileNotFoundError, match="no readable manifest"):
        verify_manifest(tmp_path / "nowhere")
