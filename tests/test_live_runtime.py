"""The live runtime as a library (`llt_jax.live`): a run over a rendered recording gives the streaming
tracker's frames, its sinks are closed whatever happens, the one calibration rule, and `llt live
--playback` on a recording that needs no RealSense library."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest
from loopback import UdpReceiver

import llt_jax as L
from llt_jax import live, vision
from llt_jax.recording import ArraySource, write_recording
from training.data.simulated import simulate_session

STAND_WALK = (("stand", 1.5, 0.0, 0.0), ("walk", 1.5, 1.1, 0.0))


@pytest.fixture(scope="module")
def rendered():
    """A rendered recording (stand 1.5 s, then walk; 30 fps) and its session."""
    from training.sim.render import RenderConfig, render_session

    s = simulate_session(3, 1.0, fps=30.0, plan=STAND_WALK)
    return s, render_session(s, RenderConfig(exposure_s=0.0))


@pytest.fixture(scope="module")
def tracker(rendered):
    """The session's tracker with IMU (one compilation for the tests that share it)."""
    s, _ = rendered
    return L.make_tracker(s["template"], s["T_waist_camera"], fps=30.0, T_camera_imu=s["T_camera_imu"])


def _source(s, r):
    return ArraySource(
        r["colour"],
        r["depth"],
        r["timestamps"],
        r["intrinsics"],
        imu_time=s["imu_time"],
        gyro=s["gyro"],
        accel=s["accel"],
        T_camera_imu=s["T_camera_imu"],
    )


class Collect:
    """A sink that keeps what it is sent and says when it was opened and closed."""

    def __init__(self):
        self.opened = self.closed = 0
        self.calibrating = 0
        self.frames: list = []

    def open(self, run):
        self.opened += 1

    def send(self, index, detection, out):
        if out is None:
            self.calibrating += 1
            return
        assert index == len(self.frames)
        self.frames.append(out)

    def close(self):
        self.closed += 1

    def summary(self):
        return [f"collected {len(self.frames)} frames"]


def _assert_same_frames(got, expected):
    assert len(got) == len(expected) > 0
    for a, b in zip(got, expected, strict=True):
        for field in L.TrackerFrame._fields:
            x, y = getattr(a, field), getattr(b, field)
            assert (x is None) == (y is None), field
            if x is not None:
                np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=field)


def test_a_run_gives_the_streaming_trackers_frames(rendered, tmp_path):
    """The law: source -> guided calibration -> tracker -> sink is `StreamingTracker.push_frame` by hand
    over the frames after the calibration (the front end's state carried on from it), frame for frame."""
    s, r = rendered
    made = []

    def tracker_of(calibration):
        made.append(
            L.make_tracker(
                calibration.template, s["T_waist_camera"], fps=30.0, T_camera_imu=s["T_camera_imu"]
            )
        )
        return made[-1]

    collect, recorder = Collect(), live.Recorder()
    source = _source(s, r)
    with live.LiveRun(
        source, tracker_of, sinks=[collect, recorder], calibration=live.GuidedCalibration(24)
    ) as run:
        run.run()
    assert collect.opened == collect.closed == 1 and run.calibration.kind.startswith("standing")
    np.testing.assert_allclose(run.calibration.template, s["template"], atol=0.02)
    frames = list(source)
    k = collect.calibrating  # the frames the calibration took; the last of them is not tracked
    assert 24 <= k < 50 and run.frames_read == len(frames)
    state = vision.DetectorState.initial()
    for frame in frames[:k]:
        _, state = vision.track_frame(frame, state, run.vision_config, None)
    stream = L.StreamingTracker(made[0], run.vision_config)
    stream.vision_state = state
    expected = [jax.device_get(stream.push_frame(frame)) for frame in frames[k:]]
    _assert_same_frames(collect.frames, expected)
    assert run.summary()["sinks"] == [f"collected {len(expected)} frames"]
    # the recorder's session of the tracked frames: the format's, with the IMU samples fused
    written = recorder.write(tmp_path, {"generator": "test"}, input_name="rendered")
    session = L.session.load_session(written["session"])
    n = len(expected)
    assert len(session["timestamps"]) == n and not session["label_valid"].any()
    np.testing.assert_allclose(session["template"], run.calibration.template)
    np.testing.assert_array_equal(session["timestamps"], r["timestamps"][k:])
    np.testing.assert_array_equal(session["imu_time"], np.concatenate([f.imu.time for f in frames[k:]]))
    assert len(np.load(written["track"])["time"]) == n and written["bvh"].is_file()


def test_a_session_source_gives_push_markers(rendered, tracker):
    """A session (markers tracked already) through the runtime: `push_markers` by hand with each frame's
    IMU samples since the frame before."""
    s, _ = rendered
    collect = Collect()
    with live.LiveRun(live.SessionSource(s), tracker, sinks=[collect]) as run:
        run.run()
    stream = L.StreamingTracker(tracker)
    t = s["timestamps"]
    ends = np.searchsorted(s["imu_time"], t, side="right")
    starts = np.concatenate([[0], ends[:-1]])
    expected = []
    for i in range(len(t)):
        imu = tuple(s[k][starts[i] : ends[i]] for k in ("imu_time", "gyro", "accel"))
        expected.append(
            jax.device_get(
                stream.push_markers(
                    s["markers"][i], s["marker_visible"][i], s["floor_normal_camera"][i], t[i], imu
                )
            )
        )
    _assert_same_frames(collect.frames, expected)
    assert run.calibration is None and collect.calibrating == 0


class Failing(Collect):
    def __init__(self, error):
        super().__init__()
        self.error = error

    def send(self, index, detection, out):
        super().send(index, detection, out)
        if index == 3:
            raise self.error


def test_sinks_are_closed_when_the_run_raises_or_is_stopped(rendered, tracker):
    session, _ = rendered
    before, failing, after, recorder = (
        Collect(),
        Failing(RuntimeError("receiver gone")),
        Collect(),
        live.Recorder(),
    )
    with pytest.raises(RuntimeError, match="receiver gone"):
        with live.LiveRun(
            live.SessionSource(session), tracker, sinks=[before, failing, after, recorder]
        ) as run:
            run.run()
    assert before.closed == failing.closed == after.closed == 1
    assert len(before.frames) == 4 and len(after.frames) == 3 and len(recorder.result["time"]) == 3
    # Ctrl-C: the run stops, keeps what was tracked and closes its sinks
    stopping, recorder = Failing(KeyboardInterrupt()), live.Recorder()
    with live.LiveRun(live.SessionSource(session), tracker, sinks=[stopping, recorder]) as run:
        run.run()
    assert run.interrupted and stopping.closed == 1 and len(recorder.result["time"]) == 3


def test_a_run_refuses_what_it_cannot_run(rendered, tracker):
    s, _ = rendered
    source = live.SessionSource(s)
    with pytest.raises(ValueError, match="tracker: give a llt_jax.Tracker"):
        live.LiveRun(source, tracker, calibration=live.GuidedCalibration(10))
    with pytest.raises(ValueError, match="tracker: give a llt_jax.Tracker"):
        live.LiveRun(source, lambda calibration: tracker)
    with pytest.raises(TypeError, match="sinks: list lacks"):
        live.LiveRun(source, tracker, sinks=[[]])
    with pytest.raises(RuntimeError, match="context manager"):
        live.LiveRun(source, tracker, sinks=[Collect()]).run()


def test_one_calibration_rule_standing_else_walking(rendered):
    s, r = rendered
    tracked = vision.track_recording(iter(_source(s, r)), vision.DetectorConfig())
    markers, visible, normals = tracked.markers, tracked.marker_visible, tracked.floor_normal_camera
    standing = live.calibrate_from_frames(markers, visible, normals, 24)
    assert standing.kind == "standing, first 24 frames" and standing.standing_error is None
    np.testing.assert_allclose(standing.template, s["template"], atol=0.02)
    hidden = visible.copy()
    hidden[:24, 0, 0] = False  # the left toe tip hidden while standing: the walking frames give it
    walking = live.calibrate_from_frames(markers, hidden, normals, 24)
    assert walking.kind.startswith("walking frames") and "left" in walking.standing_error
    np.testing.assert_allclose(walking.template, s["template"], atol=0.03)
    hidden[:, 0, 0] = False  # never seen: neither
    with pytest.raises(live.CalibrationError, match="; from walking frames neither: "):
        live.calibrate_from_frames(markers, hidden, normals, 24)


def test_llt_live_plays_a_recording_back(rendered, tmp_path, capsys):
    """`llt live --playback` on a recording folder (no RealSense library needed): the guided calibration,
    every tracked frame to a UDP receiver, the profile, and a second run that takes the profile."""
    from training.app.cli import main

    s, r = rendered
    recording = write_recording(tmp_path / "walk", r["colour"], r["depth"], r["timestamps"], r["intrinsics"])
    out, me = tmp_path / "live", tmp_path / "me.json"
    args = ["live", "--playback", str(recording), "--out", str(out), "--profile", str(me), "--no-pace"]
    rx = UdpReceiver()
    try:
        assert main([*args, "--standing-seconds", "0.8", "--stream", f"udp://127.0.0.1:{rx.port}"]) == 0
        summary = json.loads((out / "live.json").read_text())
        rx.wait(summary["frames_tracked"])
    finally:
        rx.close()
    text = capsys.readouterr().out
    assert "status: calibrated" in text and "status: tracking" in text and "wrote profile" in text, text
    n = summary["frames_tracked"]
    assert n >= 40 and len(rx.data) == n and summary["calibration"].startswith("standing")
    assert summary["outputs"][0]["sent"] == n and not summary["pace"]["paced"]
    session = L.session.load_session(out / "session.npz")
    assert len(session["timestamps"]) == n and json.loads(str(session["source"]))["generator"] == "llt live"
    assert json.loads(str(session["subject"]))["leg_length"] > 0
    assert len(np.load(out / "track.npz")["time"]) == n and (out / "avatar.bvh").is_file()
    assert main([*args, "--seconds", "1.0"]) == 0
    text = capsys.readouterr().out
    assert "no calibration" in text and "status: calibrated" not in text
    summary = json.loads((out / "live.json").read_text())
    assert summary["calibration"] == "profile" and 28 <= summary["frames_tracked"] <= 33
