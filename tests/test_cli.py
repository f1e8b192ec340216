"""Tests of the command line (cli.py): happy paths and error paths."""

import subprocess
import sys

import pytest

from ssprisk.cli import main


def test_solve_happy_path(capsys, tmp_path):
    rc = main(["solve", "--grid", "4x5", "--risk", "cvar:0.3", "--plot", str(tmp_path / "p.png")])
    out = capsys.readouterr().out
    assert rc == 0
    assert "J*(s0) = 16.54" in out and "converged: True" in out and "G" in out
    assert (tmp_path / "p.png").exists() and (tmp_path / "p.pdf").exists()


@pytest.mark.parametrize("method", ["vi", "newton", "dcp"])
def test_solve_methods_agree(capsys, method):
    assert main(["solve", "--grid", "4x5", "--risk", "e", "--method", method]) == 0
    assert "J*(s0) = 8.74949" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv,match",
    [
        (["solve", "--risk", "cvar:1.5"], "eps must lie in"),
        (["solve", "--grid", "0x3"], "positive sides"),
        (["solve", "--grid", "ten"], "must look like"),
        (["solve", "--method", "magic"], "invalid choice"),
        (["solve", "--slip", "1.2"], "slip must lie"),
        (["reproduce", "--runs", "-3"], "positive integer"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_bad_arguments_one_line_and_exit_2(argv, match, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert match in err and err.count("\n") == 1 and "Traceback" not in err


def test_demo(capsys):
    assert main(["demo"]) == 0
    out = capsys.readouterr().out
    assert "Proposition 2 bound: 2" in out and "3.5" in out and "inf" in out


def test_reproduce_quick_writes_outputs(tmp_path, capsys):
    assert main(["reproduce", "--quick", "--runs", "200", "--out", str(tmp_path)]) == 0
    for name in ("table1.csv", "table1.md", "claims.csv", "sensitivity.csv", "policies_10x10.png", "bounds.pdf"):
        assert (tmp_path / name).exists(), name
    md = (tmp_path / "table1.md").read_text()
    assert "J*(s0) paper" in md and "13.25" in md
    assert "wrote" in capsys.readouterr().out


def test_console_script_module_entry():
    res = subprocess.run([sys.executable, "-m", "ssprisk", "solve", "--grid", "0x3"], capture_output=True, text=True)
    assert res.returncode == 2 and res.stderr.startswith("ssprisk: error:")
