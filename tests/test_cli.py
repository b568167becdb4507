"""The `llt` console script: --help, --version, and the demo of what exists."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from training import cli


def test_version_and_help(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.startswith("llt-jax ")
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    out = capsys.readouterr().out
    assert "demo" in out and "COMMAND" in out


def test_console_script_is_installed():
    done = subprocess.run(
        [sys.executable, "-m", "training.cli", "--help"], capture_output=True, text=True, check=True
    )
    assert "usage: llt" in done.stdout


def test_demo_prints_what_it_did_and_writes_figures(tmp_path, capsys):
    assert cli.main(["demo", "--seconds", "4", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "fitted 200 feet" in out and "planar fit" in out
    figures = json.loads((tmp_path / "demo.json").read_text())
    assert figures["frames"] == 100


def test_bad_argument_is_an_error_without_traceback(capsys):
    assert cli.main(["demo", "--seconds", "-1"]) == 2
    err = capsys.readouterr().err
    assert "--seconds must be positive" in err and "Traceback" not in err
