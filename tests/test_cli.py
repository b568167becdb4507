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


@pytest.mark.parametrize(
    "flag, value, message",
    [
        ("--minutes", "0", "--minutes must be a positive number, got 0"),
        ("--minutes", "-1", "--minutes must be a positive number, got -1"),
        ("--lr", "-1", "--lr must be a positive number, got -1"),
        ("--lr", "nan", "--lr must be a positive number, got nan"),
        ("--epochs", "0", "--epochs must be a positive number"),
        ("--batch-size", "-4", "--batch-size must be a positive number"),
        ("--max-steps", "0", "--max-steps must be a positive number"),
        ("--drift-weight", "-0.5", "--drift-weight must be zero or more"),
        ("--val-fraction", "1", "--val-fraction must be in [0, 1)"),
        ("--rates", "-15", "--rates must be positive frame rates, got -15"),
        ("--rate-fraction", "1.5", "--rate-fraction must be in [0, 1], got 1.5"),
    ],
)
def test_train_refuses_numbers_no_run_can_use(tmp_path, capsys, flag, value, message):
    # refused before any data is read: the data folder need not exist
    assert (
        cli.main(["train", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "run"), flag, value])
        == 2
    )
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()


def test_train_init_is_refused_with_resume_and_with_another_model_size(tmp_path, capsys):
    base = ["train", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "run"), "--init", "shipped"]
    assert cli.main([*base, "--resume"]) == 2
    assert "--init starts a new run and --resume continues one" in capsys.readouterr().err
    assert cli.main([*base, "--d-foot", "32"]) == 2
    err = capsys.readouterr().err
    assert (
        "--init shipped holds another model (d_foot: --init's 64, given 32)" in err and "Traceback" not in err
    )
    assert cli.main([*base[:-1], str(tmp_path / "nothing")]) == 2
    assert f"--init {tmp_path / 'nothing'}: not a checkpoint" in capsys.readouterr().err
    # the shipped model takes the frame interval: fine-tuning it needs windows emulated at other rates
    assert cli.main(base) == 2
    assert "give --rates (e.g. --rates 15 25)" in capsys.readouterr().err
    assert cli.main([*base[:-2], "--rate-input"]) == 2
    assert "give --rates" in capsys.readouterr().err


def test_rates_below_half_the_datas_cannot_be_emulated():
    from training.data.windows import rate_patterns

    assert rate_patterns([15.0, 20.0, 25.0, 60.0], 30.0) == ((2, 1), (3, 2), (6, 5))
    with pytest.raises(ValueError, match="rates: 10 fps cannot be emulated from 30 fps data"):
        rate_patterns([10.0], 30.0)
