"""The `llt` console script: --help, --version, and the demo of what exists."""

from __future__ import annotations

import subprocess
import sys

import pytest

from training.app import cli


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
        [sys.executable, "-m", "training.app.cli", "--help"], capture_output=True, text=True, check=True
    )
    assert "usage: llt" in done.stdout


def test_bad_argument_is_an_error_without_traceback(capsys):
    assert cli.main(["demo", "--workers", "0"]) == 2
    err = capsys.readouterr().err
    assert "--workers must be at least 1" in err and "Traceback" not in err
