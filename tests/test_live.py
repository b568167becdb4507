"""`llt live`: the guided calibration, the mount and body from the floor, the pacer, and whole runs on a
RealSense recording written through librealsense's software device (playback, profile, Ctrl-C)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest
from test_recording import _realsense_or_skip

from llt_jax import live
from training.app import live as live_mod
from training.data.simulated import simulate_session

STAND_WALK = (("stand", 1.5, 0.0, 0.0), ("walk", 1.5, 1.1, 0.0))


@pytest.fixture(scope="module")
def standing():
    """A simulated session that stands for 1.5 s, then walks."""
    return simulate_session(3, 1.0, fps=30.0, plan=STAND_WALK)


def _frame(t):
    return SimpleNamespace(timestamp=t, usable=False, index=0)  # no depth: no camera height


def _det(markers, visible, normal):
    return SimpleNamespace(markers=markers, marker_visible=visible, floor_normal_camera=normal)


def _standing_markers(s, n, noise_m=0.001):
    """The template's markers where the standing feet put them, in the camera frame, all visible."""
    rng = np.random.default_rng(0)
    T_world_camera = s["T_world_waist"][:n].astype(np.float64) @ s["T_waist_camera"].astype(np.float64)
    T_camera_foot = np.linalg.inv(T_world_camera)[:, None] @ s["T_world_foot"][:n].astype(np.float64)
    template = s["template"].astype(np.float64)
    markers = (
        np.einsum("tfij,fkj->tfki", T_camera_foot[..., :3, :3], template) + T_camera_foot[:, :, None, :3, 3]
    )
    return markers + noise_m * rng.standard_normal(markers.shape), np.ones((n, 2, 3), bool)


def test_guided_calibration_says_what_is_missing(standing):
    s = standing
    markers, visible = _standing_markers(s, 20)
    normals = s["floor_normal_camera"]
    cal = live.GuidedCalibration(window=20)
    t = 0.0
    # no floor
    for i in range(20):
        status = cal.add(_frame(t := t + 1 / 30), _det(markers[i], visible[i], np.full(3, np.nan)))
    assert status.startswith("floor not found")
    # the left toe tip and the right lateral ball hidden
    hidden = visible.copy()
    hidden[:, 0, 0] = hidden[:, 1, 2] = False
    for i in range(20):
        status = cal.add(_frame(t := t + 1 / 30), _det(markers[i], hidden[i], normals[i]))
    assert "left toe tip marker (red)" in status and "right lateral ball marker (magenta)" in status
    assert status.endswith("not seen") and cal.result is None
    # moving
    for i in range(20):
        moved = markers[i] + (0.004 * i)  # 8 cm over the window
        status = cal.add(_frame(t := t + 1 / 30), _det(moved, visible[i], normals[i]))
    assert status.startswith("hold still: a marker moved") and cal.result is None
    # still, all seen: the template after a full window
    statuses = [cal.add(_frame(t := t + 1 / 30), _det(markers[i], visible[i], normals[i])) for i in range(20)]
    assert statuses[-1] == "calibrated" and cal.result is not None
    assert all(x.startswith("hold still") for x in statuses[:-1]), statuses[
        :3
    ]  # until the moves leave the window
    from llt_jax import vision

    expected = vision.standing_template(markers, visible, normals[:20])  # the standing window's frames
    np.testing.assert_allclose(cal.result.template, expected, atol=1e-5)
    np.testing.assert_allclose(cal.result.template, s["template"], atol=0.02)  # the calibration's accuracy
    np.testing.assert_allclose(cal.result.floor_normal_camera, normals[:20].mean(0), atol=1e-3)
    assert cal.result.camera_height_m is None  # no depth in these frames


def test_calibration_times_out_with_what_was_missing(standing):
    s = standing
    cal = live.GuidedCalibration(window=10, timeout_s=0.5)
    markers, hidden = _standing_markers(s, 40)
    hidden[:, 0] = False  # the left shoe never seen
    with pytest.raises(live.CalibrationError, match="left toe tip marker .red.*not seen"):
        for i in range(40):
            cal.add(_frame(i / 30), _det(markers[i], hidden[i], s["floor_normal_camera"][i]))


@pytest.mark.parametrize("pitch,roll", [(85.0, -90.0), (70.0, -90.0), (60.0, 0.0), (45.0, -30.0)])
def test_mount_from_floor_inverts_the_mount(pitch, roll):
    import llt_jax as L

    R = L.Mount(pitch, 0.3, roll).transform()[:3, :3]
    up_camera = R.T @ np.array([0.0, 0.0, 1.0])
    got_pitch, got_roll = live_mod.mount_from_floor(up_camera, 0.3, roll_deg=-90.0)
    assert got_pitch == pytest.approx(pitch, abs=1e-6)
    # the roll is measured where the camera looks less than 75 degrees down, else the given one is kept
    assert got_roll == pytest.approx(roll if pitch < 75 else -90.0, abs=1e-6)


def test_body_from_camera_height_inverts_the_template_body():
    import kinematics as kin
    from training.app import profile as prof

    for height in (1.55, 1.8):
        subject = prof.subject_for_height(height)
        skeleton = kin.skeleton_from_subject(subject)
        leg = subject["leg_length"]
        camera = kin.HIP_DROP + leg * (1 + kin.ANKLE_HEIGHT_PER_LEG)  # the waist origin above the floor, standing
        got, got_subject = live_mod.subject_from_camera_height(camera)
        assert got == pytest.approx(height, rel=1e-6)
        assert got_subject == pytest.approx(subject)
        assert kin.skeleton_from_subject(got_subject).joint_names == skeleton.joint_names
    with pytest.raises(ValueError, match="is the camera on the waist"):
        live_mod.subject_from_camera_height(3.5)


def test_pacer_sleeps_until_due_and_measures_lateness():
    now = [100.0]
    pacer = live.Pacer(sleep=False, clock=lambda: now[0])
    for k, t in enumerate([5.0, 5.1, 5.2, 5.3]):
        pacer.wait(t)
        now[0] += 0.1 if k < 2 else 0.25  # the last two frames take longer than their interval
        pacer.done(t)
    np.testing.assert_allclose(pacer.lag_s, [0.1, 0.1, 0.25, 0.4], atol=1e-9)
    summary = pacer.summary(1 / 30)
    assert summary["frames_late"] == 4 and not summary["kept_pace"]
    pacer.restart()  # after a pause that is not the recording's (compiling): a new record
    pacer.wait(9.0)
    assert pacer.done(9.0) == 0.0 and pacer.lag_s == [0.0]
    real = live.Pacer(sleep=True)
    t0 = time.perf_counter()
    for t in (0.0, 0.05, 0.1):
        real.wait(t)
        real.done(t)
    assert time.perf_counter() - t0 >= 0.095  # slept until each frame was due


@pytest.fixture(scope="module")
def walk_bag(tmp_path_factory):
    """A RealSense recording (stand, then walk; colour, aligned depth, IMU) through the software device."""
    _realsense_or_skip()
    from llt_jax.recording import Frame, split_imu
    from llt_jax.recording._bag_writer import write_realsense_bag
    from training.sim.render import RenderConfig, render_session

    s = simulate_session(3, 1.0, fps=30.0, plan=STAND_WALK)
    r = render_session(s, RenderConfig(exposure_s=0.0))
    per_frame = split_imu(r["timestamps"], s["imu_time"], s["gyro"], s["accel"])
    K = np.asarray(r["intrinsics"], np.float32)
    frames = (
        Frame(i, float(t), r["colour"][i], r["depth"][i], K, imu=per_frame[i])
        for i, t in enumerate(r["timestamps"])
    )
    w, h = (int(v) for v in s["image_size"])
    path = write_realsense_bag(tmp_path_factory.mktemp("bag") / "walk.bag", frames, (w, h), K, imu=True)
    return path, s


def test_live_playback_calibrates_streams_and_writes_a_profile(tmp_path, walk_bag, capsys):
    from training.app.cli import main
    from training.app.profile import load_profile
    from training.data.session import load_session

    bag, s = walk_bag
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.settimeout(0.2)
    port = receiver.getsockname()[1]
    me, out = tmp_path / "me.json", tmp_path / "live"
    args = [
        "live",
        "--playback",
        str(bag),
        "--out",
        str(out),
        "--profile",
        str(me),
        "--standing-seconds",
        "0.8",
    ]
    assert main([*args, "--stream", f"udp://127.0.0.1:{port}", "--view", "--view-port", "0"]) == 0
    text = capsys.readouterr().out
    assert "preview: http://" in text
    assert "status: calibrated" in text and "status: tracking" in text, text
    assert "(pitch measured from the floor)" in text and "wrote profile" in text
    profile = load_profile(me)
    true_pitch = np.degrees(np.arcsin(-float(s["T_waist_camera"][2, 2])))  # the optical axis below level
    assert float(profile.mount.split(",")[0]) == pytest.approx(true_pitch, abs=2.0)
    assert profile.floor["camera_height_m"] == pytest.approx(float(s["T_world_waist"][0, 2, 3]), abs=0.05)
    true_leg = json.loads(str(s["subject"]))["leg_length"]
    assert profile.subject["leg_length"] == pytest.approx(true_leg, rel=0.1)
    assert 1.0 <= profile.body_height_m <= 2.5
    summary = json.loads((out / "live.json").read_text())
    assert summary["pace"]["paced"] and summary["calibration"].startswith("standing")
    n = summary["frames_tracked"]
    assert n >= 40 and summary["frames_read"] >= len(s["timestamps"]) - 2
    session = load_session(out / "session.npz")
    assert len(session["timestamps"]) == n and "imu_time" in session
    np.testing.assert_allclose(session["template"], profile.template, atol=1e-6)
    track = np.load(out / "track.npz")
    assert len(track["time"]) == n and (out / "avatar.bvh").is_file()
    got = 0
    try:
        while receiver.recv(65536):
            got += 1
    except TimeoutError:
        pass
    receiver.close()
    assert got == n
    # the next run takes the profile: no calibration, every frame tracked; --seconds stops it early
    assert main([*args, "--mount", "80,0.3"]) == 2  # the profile has its mount: refused, not ignored
    assert "--mount" in capsys.readouterr().err
    args[2] = str(bag.with_suffix(".bag"))  # the name asked for, where librealsense wrote a .db3
    assert main([*args, "--seconds", "1.0"]) == 0
    text = capsys.readouterr().out
    assert "no calibration" in text and "status: calibrated" not in text
    assert (bag.suffix == ".db3") == ("the same recording as a ROS 2 bag" in text)
    summary = json.loads((out / "live.json").read_text())
    assert summary["calibration"] == "profile" and 28 <= summary["frames_tracked"] <= 33


def test_live_ctrl_c_keeps_what_was_tracked(tmp_path, walk_bag):
    """Ctrl-C (SIGINT) while tracking: the run stops cleanly (exit 0) and writes the session so far."""
    from training.data.session import load_session

    bag, _ = walk_bag
    out = tmp_path / "live"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "training.app.cli", "live", "--playback", str(bag), "--out", str(out)]
    proc = subprocess.Popen(
        [*cmd, "--standing-seconds", "0.8"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    lines = []
    try:
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("status: tracking"):
                time.sleep(0.5)
                proc.send_signal(signal.SIGINT)
                break
        rest, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = "".join(lines) + rest
    assert proc.returncode == 0, text
    assert "stopped (Ctrl-C) after" in text, text
    session = load_session(out / "session.npz")
    summary = json.loads((out / "live.json").read_text())
    assert summary["interrupted"] and 0 < len(session["timestamps"]) == summary["frames_tracked"] < 45
    assert len(np.load(out / "track.npz")["time"]) == summary["frames_tracked"]


def test_live_refuses_bad_arguments(tmp_path, capsys):
    from training.app.cli import main

    cases = [
        (["--playback", str(tmp_path / "none.bag")], "no such recording"),
        (["--playback", "x.bag", "--recalibrate"], "--recalibrate overwrites a --profile"),
        (["--no-pace"], "--no-pace is for --playback"),
        (["--playback", "x.bag", "--seconds", "0"], "--seconds must be positive"),
        (["--playback", "x.bag", "--camera", "640x480"], "--camera: expected WIDTHxHEIGHT@FPS"),
        (["--playback", "x.bag", "--camera", "640x480@25"], "6, 15, 30, 60 or 90 fps"),
        (["--playback", "x.bag", "--height", "3"], "--height must be"),
        (["--playback", "x.bag", "--mount", "95,0.3"], "--mount: pitch must be 0-90"),
        (["--playback", "x.bag", "--stream", "osc://h:1"], "--stream"),
        # refused before the recording opens (and anyone stands to calibrate): a bad option value
        (["--playback", "x.bag", "--stream", "vrchat://127.0.0.1?knees=2"], "knees"),
    ]
    for extra, message in cases:
        assert main(["live", "--out", str(tmp_path / "o"), *extra]) == 2, extra
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, (extra, err)
