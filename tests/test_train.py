"""The trainer: smoke run, checkpoints (restore, checksum, config mismatch), resume after a kill,
two devices, two processes on localhost. Tiny models and few steps; synthetic sessions from
test_train_data, real simulator sessions where the command line reads files.
"""

from __future__ import annotations

import atexit
import json
import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

import jax
import numpy as np
import pytest
from test_train_data import synthetic_session

from llt_jax import LLTConfig, load_model
from training.data.windows import AugmentConfig, frames_from_sessions
from training.learn.config import TrainConfig
from training.learn.train import train

REPO = pathlib.Path(__file__).resolve().parents[1]
TINY = LLTConfig(window=10, d_foot=8, foot_layers=1, fusion_layers=1, heads=2, mlp_hidden=8)
CONFIG = TrainConfig(
    batch_size=8,
    epochs=2,
    stride=5,
    eval_every=4,
    warmup_steps=2,
    learning_rate=3e-3,
    augment=AugmentConfig(0.002, 0.05, 0.2, 4),
)
TINY_FLAGS = [
    "--window",
    "10",
    "--d-foot",
    "8",
    "--foot-layers",
    "1",
    "--fusion-layers",
    "1",
    "--heads",
    "2",
    "--mlp-hidden",
    "8",
    "--batch-size",
    "8",
    "--epochs",
    "2",
    "--eval-every",
    "4",
    "--stride",
    "5",
    "--val-fraction",  # no validation pass in the subprocess runs: one program less to compile
    "0",
]


@pytest.fixture(scope="module")
def frames():
    sessions = [synthetic_session(i, 100) for i in range(3)]
    return frames_from_sessions(sessions[:2], ["a", "b"]), frames_from_sessions(sessions[2:], ["c"])


def _params(directory):
    return jax.tree_util.tree_leaves(load_model(directory)[1])


def test_train_saves_a_checkpoint_that_load_model_reads(frames, tmp_path):
    train_frames, val_frames = frames
    records = []
    result = train(
        train_frames, val_frames, tmp_path / "ck", TINY, CONFIG, progress=False, log=records.append
    )
    # 2 sessions x 19 windows = 38 windows, 4 batches of 8 per epoch, 2 epochs.
    assert result["step"] == 8 and result["stopped"] == "finished"
    assert {"val_loss", "val_speed_mae_mps", "samples_per_s"} <= set(records[-1])
    apply_fn, params, config = load_model(tmp_path / "ck")
    assert config == TINY
    feats = np.zeros((2, 10, 2, 9), np.float32)
    assert jax.jit(apply_fn)(params, feats, np.ones((2, 10, 2), bool)).shape == (2, 10, 3)
    # An existing run is never overwritten silently; another config is refused with the directory named.
    with pytest.raises(ValueError, match="already holds a checkpoint"):
        train(train_frames, val_frames, tmp_path / "ck", TINY, CONFIG, progress=False)
    other = LLTConfig(window=10, d_foot=8, foot_layers=1, fusion_layers=1, heads=2, mlp_hidden=16)
    with pytest.raises(ValueError, match=r"ck was written with another model config \(mlp_hidden"):
        train(train_frames, val_frames, tmp_path / "ck", other, CONFIG, resume=True, progress=False)


def test_damaged_checkpoint_is_an_error_naming_it(frames, tmp_path):
    train(frames[0], None, tmp_path / "ck", TINY, CONFIG, max_steps=2, progress=False)
    blobs = [p for p in (tmp_path / "ck" / "2" / "params").rglob("*") if p.is_file() and p.parent.name == "d"]
    assert blobs
    for blob in blobs:  # overwrite bytes in place: orbax alone would return wrong values or fail obscurely
        data = bytearray(blob.read_bytes())
        data[len(data) // 2] ^= 0xFF
        blob.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"checkpoint .*ck/2 is damaged"):
        load_model(tmp_path / "ck")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_model(tmp_path / "nothing")


def test_two_devices_give_the_same_result_as_one(frames, tmp_path):
    assert len(jax.devices()) >= 2, "conftest sets --xla_force_host_platform_device_count=2"
    one = train(
        frames[0],
        None,
        tmp_path / "one",
        TINY,
        CONFIG,
        max_steps=3,
        progress=False,
        devices=jax.devices()[:1],
    )
    two = train(
        frames[0],
        None,
        tmp_path / "two",
        TINY,
        CONFIG,
        max_steps=3,
        progress=False,
        devices=jax.devices()[:2],
    )
    np.testing.assert_allclose(two["train_loss"], one["train_loss"], rtol=1e-5)
    # Adam moves every weight by about lr per step whatever the gradient's size, so weights whose gradient
    # is at rounding level may differ by up to lr (3e-3) x 3 steps; the rest agree to float rounding.
    for a, b in zip(_params(tmp_path / "one"), _params(tmp_path / "two"), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-2)
        assert np.mean(np.abs(a - b) < 1e-5) > 0.5


# --- runs in other processes (the command line, a killed run, jax.distributed) ------------------------------


@pytest.fixture(scope="module")
def session_dir(tmp_path_factory):
    from training.data.session import save_session
    from training.data.simulated import simulate_session

    d = tmp_path_factory.mktemp("sessions")
    for i in range(3):
        save_session(d / f"sim_{i}.npz", simulate_session(100 + i, minutes=0.12))
    return d


_CACHE = {}


def _env(devices: int) -> dict[str, str]:
    env = dict(os.environ)
    # The runs of one test compile the same programs: share them through JAX's persistent cache.
    if "dir" not in _CACHE:
        _CACHE["dir"] = tempfile.mkdtemp(prefix="llt_jax_cache_")
        atexit.register(shutil.rmtree, _CACHE["dir"], True)
    env["JAX_COMPILATION_CACHE_DIR"] = _CACHE["dir"]
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    env["JAX_PLATFORMS"] = "cpu"
    return env


def _llt(args, devices=1, **kw):
    return subprocess.Popen(
        [sys.executable, "-m", "training.app.cli", "train", "--no-progress", *args],
        cwd=REPO,
        env=_env(devices),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        **kw,
    )


def test_resume_after_kill_matches_an_uninterrupted_run(session_dir, tmp_path):
    flags = [*TINY_FLAGS, "--epochs", "3", "--eval-every", "1", "--data", str(session_dir)]
    full = _llt([*flags, "--out", str(tmp_path / "full")])
    killed = _llt([*flags, "--out", str(tmp_path / "killed")])
    deadline = time.monotonic() + 150
    while not (tmp_path / "killed" / "3" / "commit_success.txt").exists():  # a few steps done, more to go
        assert killed.poll() is None and time.monotonic() < deadline, (
            killed.stdout.read() if killed.poll() else "timeout"
        )
        time.sleep(0.01)
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    meta_steps = sorted(int(p.name) for p in (tmp_path / "killed").iterdir() if p.name.isdigit())
    total = json.loads((tmp_path / "killed" / str(meta_steps[-1]) / "meta" / "metadata").read_text())[
        "trainer"
    ]["total_steps"]
    assert meta_steps[-1] < total, "the run finished before it was killed; the test proves nothing"
    resumed = _llt([*flags, "--out", str(tmp_path / "killed"), "--resume"])
    assert resumed.wait(timeout=200) == 0, resumed.stdout.read()
    assert full.wait(timeout=200) == 0, full.stdout.read()
    for a, b in zip(_params(tmp_path / "full"), _params(tmp_path / "killed"), strict=True):
        np.testing.assert_array_equal(a, b)
    assert (tmp_path / "killed" / "learning_curves.png").stat().st_size > 0


def test_two_processes_on_localhost_match_one_process_with_two_devices(session_dir, tmp_path):
    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    flags = [*TINY_FLAGS, "--max-steps", "3", "--data", str(session_dir)]
    procs = [
        _llt(
            [
                *flags,
                "--out",
                str(tmp_path / "multi"),
                "--coordinator",
                f"localhost:{port}",
                "--num-processes",
                "2",
                "--process-id",
                str(i),
            ]
        )
        for i in range(2)
    ]
    single = _llt([*flags, "--out", str(tmp_path / "single")], devices=2)
    for p in (*procs, single):
        assert p.wait(timeout=240) == 0, p.stdout.read()
    out = procs[0].stdout.read()
    assert "2 devices in 2 processes" in out, out
    for a, b in zip(_params(tmp_path / "multi"), _params(tmp_path / "single"), strict=True):
        np.testing.assert_allclose(
            a, b, rtol=1e-4, atol=1e-2
        )  # see test_two_devices_give_the_same_result_as_one
        assert np.mean(np.abs(a - b) < 1e-5) > 0.5


@pytest.fixture(scope="module")
def tiny_checkpoint(frames, tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny") / "ck"
    train(frames[0], frames[1], out, TINY, CONFIG, max_steps=2, progress=False)
    return out


def test_llt_evaluate_writes_the_report_keys_and_plots(tiny_checkpoint, session_dir, tmp_path):
    from training.app.cli import main

    report_path = tmp_path / "report.json"
    rc = main(
        [
            "evaluate",
            "--checkpoint",
            str(tiny_checkpoint),
            "--data",
            str(session_dir),
            "--json",
            str(report_path),
            "--plots",
            str(tmp_path / "plots"),
            "--no-progress",
        ]
    )
    assert rc == 0
    report = json.loads(report_path.read_text())
    assert set(report["classes"]) == {"straight", "left", "right"}
    for c in report["classes"].values():
        assert set(c) == {
            "frames",
            "speed_mae_mps",
            "angular_mae_radps",
            "linear_in_tolerance",
            "angular_in_tolerance",
            "linear_frames",
            "angular_frames",
        }
    assert {"ate_m", "rte_10s_m", "drift_pct"} <= set(report["trajectory"])
    assert report["label_heading"] == "raw" and report["sessions"] == 3
    assert sum(c["frames"] for c in report["classes"].values()) > 0
    plots = sorted(p.name for p in (tmp_path / "plots").iterdir())
    assert "figure8_relative_errors.png" in plots and sum(p.startswith("figure7_") for p in plots) == 3
    # A missing data folder is an error that names it.
    assert (
        main(
            [
                "evaluate",
                "--checkpoint",
                str(tiny_checkpoint),
                "--data",
                str(tmp_path / "none"),
                "--json",
                str(report_path),
            ]
        )
        == 2
    )


def test_runs_from_before_frame_differences_resume_with_them_off(tmp_path):
    """A checkpoint's meta from before `LLTConfig.frame_differences` existed has no such key: it was a run
    with plain feature inputs, so resuming it with them off is allowed and with them on is refused."""
    import dataclasses

    from llt_jax import LLTConfig
    from training.learn.config import TrainConfig
    from training.learn.resume import check_same_config

    config = TrainConfig()
    old = json.loads(LLTConfig(frame_differences=False).to_json())
    del old["frame_differences"]
    meta = {"model_config": old, "train_config": json.loads(json.dumps(config.as_dict()))}
    check_same_config(tmp_path, meta, LLTConfig(frame_differences=False), config)
    with pytest.raises(ValueError, match="frame_differences: checkpoint False vs now True"):
        check_same_config(tmp_path, meta, dataclasses.replace(LLTConfig(), frame_differences=True), config)


def test_runs_from_before_camera_rates_resume_as_they_were(tmp_path):
    """A session 5-7 checkpoint knows neither `LLTConfig.rate_input` nor the augmentation's `rates` and
    `rate_fraction`: it resumes with them off (and `stored_configs` reads them so), and is refused with
    them on."""
    import dataclasses

    from llt_jax import LLTConfig
    from training.data.windows import AugmentConfig
    from training.learn.config import TrainConfig
    from training.learn.resume import check_same_config, stored_train_config

    config = TrainConfig()
    old_model = json.loads(LLTConfig(odometry=True).to_json())
    del old_model["rate_input"]
    old_train = json.loads(json.dumps(config.as_dict()))
    del old_train["augment"]["rates"], old_train["augment"]["rate_fraction"]
    meta = {"model_config": old_model, "train_config": old_train}
    check_same_config(tmp_path, meta, LLTConfig(odometry=True), config)
    assert TrainConfig(**stored_train_config(old_train)) == config
    with pytest.raises(ValueError, match="rate_input: checkpoint False vs now True"):
        check_same_config(tmp_path, meta, LLTConfig(odometry=True, rate_input=True), config)
    with pytest.raises(ValueError, match="augment"):
        rates = dataclasses.replace(config, augment=AugmentConfig(rates=(15.0,)))
        check_same_config(tmp_path, meta, LLTConfig(odometry=True), rates)


def test_damaged_latest_checkpoint_falls_back_to_the_step_before(frames, tmp_path):
    full = train(frames[0], None, tmp_path / "full", TINY, CONFIG, progress=False)
    said = []
    train(frames[0], None, tmp_path / "ck", TINY, CONFIG, max_steps=6, progress=False, say=said.append)
    assert "stops at the first of: 8 steps = 2 epochs x 4 steps of 8 windows; max_steps 6" in said[0]
    steps = sorted(int(p.name) for p in (tmp_path / "ck").iterdir() if p.name.isdigit())
    assert steps == [4, 6]
    for blob in (tmp_path / "ck" / "6" / "params").rglob("*"):
        if blob.is_file() and blob.parent.name == "d":
            data = bytearray(blob.read_bytes())
            data[len(data) // 2] ^= 0xFF
            blob.write_bytes(bytes(data))
    said.clear()
    result = train(
        frames[0], None, tmp_path / "ck", TINY, CONFIG, resume=True, progress=False, say=said.append
    )
    assert any("ck/6 is damaged" in line and "resuming from the step before" in line for line in said), said
    assert "training from step 4" in said[-1]
    assert result["step"] == full["step"] == 8 and result["stopped"] == "finished"
    for a, b in zip(_params(tmp_path / "full"), _params(tmp_path / "ck"), strict=True):
        np.testing.assert_array_equal(a, b)  # steps 5-8 again, exactly as the uninterrupted run


def test_resume_takes_the_settings_from_the_checkpoint(session_dir, tmp_path, capsys):
    from training.app.cli import main

    out = str(tmp_path / "run")
    assert (
        main(
            [
                "train",
                "--no-progress",
                *TINY_FLAGS,
                "--data",
                str(session_dir),
                "--out",
                out,
                "--max-steps",
                "2",
            ]
        )
        == 0
    )
    printed = capsys.readouterr()
    assert "stops at the first of:" in printed.err and "--max-steps 2" in printed.err
    assert f"continue with: llt train --data {session_dir} --out {out} --resume" in printed.out
    # no size or training flags repeated: the checkpoint's are used
    assert main(["train", "--no-progress", "--data", str(session_dir), "--out", out, "--resume"]) == 0
    printed = capsys.readouterr()
    assert (
        "resuming" in printed.err
        and "(step 20 of 20; stopped: all 20 steps of the schedule done)" in printed.out
    )
    _, _, config = load_model(out)
    assert config == LLTConfig(
        window=10, d_foot=8, foot_layers=1, fusion_layers=1, heads=2, mlp_hidden=8, odometry=True
    )
    # a flag that disagrees is refused, naming the setting and both values
    assert (
        main(["train", "--data", str(session_dir), "--out", out, "--resume", "--lr", "0.1", "--d-foot", "16"])
        == 2
    )
    err = capsys.readouterr().err
    assert "d_foot: checkpoint 8, given 16" in err and "learning_rate: checkpoint 0.002, given 0.1" in err


def test_quick_preset_trains_the_small_model_with_a_time_budget(session_dir, tmp_path, capsys):
    from training.app.cli import main
    from training.learn.config import MODEL_PRESETS

    out = tmp_path / "quick"
    assert (
        main(
            [
                "train",
                "--no-progress",
                "--preset",
                "quick",
                "--data",
                str(session_dir),
                "--out",
                str(out),
                "--max-steps",
                "1",
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    assert "--minutes 2" in err
    assert load_model(out)[2] == MODEL_PRESETS["quick"]


def test_ctrl_c_saves_a_checkpoint_and_prints_the_resume_command(session_dir, tmp_path):
    # many epochs: the run must still be training when Ctrl-C comes (the programs may come from the cache)
    flags = [*TINY_FLAGS, "--epochs", "2000", "--eval-every", "100000", "--data", str(session_dir)]
    run = _llt([*flags, "--out", str(tmp_path / "run")])
    lines = []
    while not lines or "stops at the first of" not in lines[-1]:  # the loop is about to start
        line = run.stdout.readline()
        assert line, "".join(lines)
        lines.append(line)
    time.sleep(3.0)  # compiled and training: no checkpoint yet (validation every 1000 steps)
    run.send_signal(signal.SIGINT)
    assert run.wait(timeout=120) == 130
    output = "".join(lines) + run.stdout.read()
    assert "stopped: interrupted (Ctrl-C); a checkpoint was saved" in output, output
    command = next(line for line in output.splitlines() if line.startswith("continue with: "))
    assert command.endswith(f"--out {tmp_path / 'run'} --resume")
    steps = [int(p.name) for p in (tmp_path / "run").iterdir() if p.name.isdigit()]
    assert len(steps) == 1 and steps[0] > 0  # saved at the step it stopped, not at a validation pass
    assert f"(step {steps[0]} of " in output


def test_config_max_steps_shortens_the_schedule(frames, tmp_path):
    import dataclasses

    said = []
    short = dataclasses.replace(CONFIG, max_steps=5)
    result = train(frames[0], None, tmp_path / "ck", TINY, short, progress=False, say=said.append)
    assert result["step"] == result["total_steps"] == 5 and result["stopped"] == "finished"
    assert "5 steps (the config's max_steps; 2 epochs would be 8)" in said[0]
    with pytest.raises(ValueError, match="must be positive"):
        dataclasses.replace(CONFIG, max_steps=-1)
