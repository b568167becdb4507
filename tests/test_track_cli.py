"""`llt track` (sessions and rendered recordings), the UDP live stream on loopback, and `llt demo`."""

from __future__ import annotations

import json
import threading

import cv2
import numpy as np
import pytest
from loopback import UdpReceiver

import kinematics as kin
from llt_jax.outputs import SCHEMA, parse_output_url
from training.app.cli import main
from training.data.session import save_session
from training.data.simulated import simulate_session


@pytest.fixture(scope="module")
def session_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("track") / "walk.npz"
    save_session(path, simulate_session(21, 0.15))  # 9 s at 30 fps: 270 frames
    return path


def test_track_session_with_live_stream(tmp_path, session_file, capsys):
    rx = UdpReceiver()
    try:
        out = tmp_path / "out"
        code = main(["track", str(session_file), "--out", str(out), "--stream", f"udp://127.0.0.1:{rx.port}"])
        assert code == 0, capsys.readouterr().err
        # every frame arrives (loopback, small datagrams); allow the thread a moment to drain the socket
        for _ in range(50):
            if len(rx.data) >= 270:
                break
            threading.Event().wait(0.05)
    finally:
        rx.close()
    track = np.load(out / "track.npz")
    n = len(track["time"])
    assert n == 270 and len(rx.data) == n
    msgs = [json.loads(m.decode()) for m in rx.data]
    assert all(m["schema"] == SCHEMA for m in msgs)
    assert [m["frame"] for m in msgs] == list(range(n))
    m = msgs[150]
    assert set(m) == {"schema", "frame", "t", "trunk", "velocity", "feet", "joints"}
    assert set(m["feet"]) == {"left", "right"} and len(m["joints"]) == 12
    np.testing.assert_allclose(m["trunk"]["position"], track["T_world_waist"][150, :3, 3], atol=1e-5)
    np.testing.assert_allclose(m["t"], track["time"][150], atol=1e-6)
    np.testing.assert_allclose(list(m["joints"].values()), track["q"][150], atol=1e-6)
    R = track["T_world_waist"][150, :3, :3]
    w, x, y, z = m["trunk"]["quaternion_wxyz"]
    R_q = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    np.testing.assert_allclose(R_q, R, atol=1e-5)
    assert m["feet"]["left"]["visible"] == bool(track["fit_kind"][150, 0] > 0)
    # the outputs: evaluation against the session's ground truth, plots, a BVH and a video of every frame
    report = json.loads((out / "evaluation.json").read_text())
    assert set(report["classes"]["straight"]) >= {"speed_mae_mps", "linear_in_tolerance", "linear_frames"}
    assert {"ate_m", "rte_10s_m", "drift_pct"} <= set(report["trajectory"])
    assert (
        list((out / "plots").glob("figure7_*.png"))
        and (out / "plots" / "figure8_relative_errors.png").is_file()
    )
    clip = kin.read_bvh(out / "avatar.bvh")
    assert clip.values.shape[0] == n
    video = cv2.VideoCapture(str(out / "track.mp4"))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == n
    ok, frame = video.read()
    assert ok and frame.shape[0] == 480
    video.release()
    printed = capsys.readouterr().out
    assert "speed MAE" in printed and f"sent {n} frames" in printed


def test_stream_and_batch_runs_agree(tmp_path, session_file):
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["track", str(session_file), "--out", str(a), "--no-video"]) == 0
    assert (
        main(["track", str(session_file), "--out", str(b), "--no-video", "--stream", "udp://127.0.0.1:9"])
        == 0
    )
    ta, tb = np.load(a / "track.npz"), np.load(b / "track.npz")
    np.testing.assert_allclose(ta["T_world_waist"], tb["T_world_waist"], atol=1e-4)
    assert not (a / "track.mp4").exists()
    # the evaluation is causal, exactly as the tracker runs: `llt evaluate` gives `llt track`'s figures
    assert (
        main(["evaluate", "--data", str(session_file), "--json", str(tmp_path / "e.json"), "--no-progress"])
        == 0
    )
    evaluated = json.loads((tmp_path / "e.json").read_text())
    tracked = json.loads((a / "evaluation.json").read_text())
    compared = 0
    for name, figures in tracked["classes"].items():
        for key, value in figures.items():
            other = evaluated["classes"][name][key]
            if value is None or other is None:
                assert value is other, (name, key)
                continue
            assert abs(value - other) <= 1e-6, (name, key, value, other)
            compared += 1
    for key in ("ate_m", "drift_pct"):  # to 1e-6 relative: a drift of 22 % is float32 to 2e-6 %
        a, b = tracked["trajectory"][key], evaluated["trajectory"][key]
        assert abs(a - b) <= 1e-6 * max(1.0, abs(a)), (key, a, b)
    assert compared >= 12


def test_track_rendered_recording(tmp_path, capsys):
    from llt_jax.recording import write_recording
    from training.sim.render import RenderConfig, render_session

    # stands (the feet still for about 1 s), then walks; 72 frames at 30 fps
    s = simulate_session(0, 1.0, fps=30.0, plan=(("stand", 1.5, 0.0, 0.0), ("walk", 0.9, 1.1, 0.0)))
    n = len(s["timestamps"])
    r = render_session(s, RenderConfig(exposure_s=0.0))
    gt = dict(r["ground_truth"])
    gt.update({f"session.{k}": v for k, v in s.items()})
    write_recording(
        tmp_path / "rec.npz",
        r["colour"],
        r["depth"],
        r["timestamps"],
        r["intrinsics"],
        floor_normal_camera=r["floor_normal_camera"],
        ground_truth=gt,
    )
    out = tmp_path / "out"
    # the standing calibration over the first 0.8 s, from the rendered frames (no template given)
    assert main(["track", str(tmp_path / "rec.npz"), "--out", str(out), "--standing-seconds", "0.8"]) == 0
    assert "standing calibration" not in capsys.readouterr().err
    track = np.load(out / "track.npz")
    assert len(track["time"]) == n and np.all(track["fit_kind"][:20] > 0)  # both feet while standing
    assert (out / "evaluation.json").is_file()
    video = cv2.VideoCapture(str(out / "track.mp4"))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == n
    video.release()


def test_bad_inputs_are_named(tmp_path, session_file, capsys):
    assert main(["track", str(tmp_path / "missing.npz"), "--out", str(tmp_path / "o")]) == 2
    assert "missing.npz" in capsys.readouterr().err
    assert main(["track", str(session_file), "--out", str(tmp_path / "o"), "--stream", "tcp://x:1"]) == 2
    assert "udp://HOST:PORT" in capsys.readouterr().err
    assert (
        main(["track", str(session_file), "--out", str(tmp_path / "o"), "--template-from", str(session_file)])
        == 2
    )
    assert "apply to recordings only" in capsys.readouterr().err
    assert main(["track", str(session_file), "--out", str(tmp_path / "o"), "--realtime"]) == 2
    assert "--stream" in capsys.readouterr().err
    for url in ("udp://127.0.0.1", "udp://host:notaport", "udp://host:70000", "udp://host:0", "udp://:9870"):
        with pytest.raises(ValueError, match="udp://HOST:PORT") as err:
            parse_output_url(url)
        assert repr(url) in str(err.value)
    # a session file that lacks markers is named as such, not read as a recording
    from training.data.session import load_session

    broken = {k: v for k, v in load_session(session_file).items() if k != "markers"}
    np.savez(tmp_path / "broken.npz", **broken)
    assert main(["track", str(tmp_path / "broken.npz"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "read as a session" in err and "'markers'" in err and "colour" not in err
    (tmp_path / "text.npz").write_text("not a zip")
    assert main(["track", str(tmp_path / "text.npz"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "text.npz" in err and "not a zip archive" in err and "pickle" not in err
    assert parse_output_url("udp://localhost:9870")[1:3] == ("localhost", 9870)


def test_quick_demo_writes_the_report(tmp_path, capsys):
    from training.sim.commands import QUICK_PLAN

    assert main(["demo", "--quick", "--out", str(tmp_path), "--workers", "2"]) == 0
    assert "report:" in capsys.readouterr().out
    figures = json.loads((tmp_path / "demo.json").read_text())
    # the plan after 2 s of standing still (the IMU's bias is estimated there)
    assert figures["frames"] == 60 + sum(round(seconds * 30) for _, seconds, _, _ in QUICK_PLAN)
    assert figures["evaluation"]["imu"] is True and figures["evaluation_vision"]["imu"] is False
    assert figures["vision"]["correct_identity"] > 0.95
    for name in ("report.html", "report.md", "track.mp4", "keyframes.png", "avatar.bvh"):
        assert (tmp_path / name).is_file(), name
    md = (tmp_path / "report.md").read_text()
    assert "| straight |" in md and "(0.0288)" in md and "vision only / **vision + IMU**" in md
    html = (tmp_path / "report.html").read_text()
    assert "<table>" in html and 'src="keyframes.png"' in html


def test_mount_option_is_checked():
    from llt_jax import DEFAULT_MOUNT, Mount, mount_transform
    from training.app.track import set_mount

    np.testing.assert_allclose(
        Mount.parse("80,0.15").transform(), mount_transform(80.0, 0.15, roll_deg=-90.0)
    )
    np.testing.assert_allclose(
        Mount.parse("80,0.15,0").transform(), mount_transform(80.0, 0.15, roll_deg=0.0)
    )
    assert Mount.parse(DEFAULT_MOUNT.text()) == DEFAULT_MOUNT
    with pytest.raises(ValueError, match="PITCH_DEG,FORWARD_M"):
        Mount.parse("85")
    with pytest.raises(ValueError, match="roll within 180"):
        Mount.parse("85,0.18,270")
    with pytest.raises(ValueError, match="0-90 degrees"):
        Mount.parse("120,0.1")
    # a real recording's session does not know its mount: the default goes in; a simulated one keeps its own
    real = {
        "source": np.asarray('{"generator": "llt markers"}'),
        "T_waist_camera": np.eye(4, dtype=np.float32),
    }
    assert set_mount(real, None) == DEFAULT_MOUNT.text()
    np.testing.assert_allclose(real["T_waist_camera"], DEFAULT_MOUNT.transform(), atol=1e-6)
    simulated = {"source": np.asarray('{"generator": "training.sim.simulator"}'), "T_waist_camera": np.eye(4)}
    assert set_mount(simulated, None) is None
    np.testing.assert_array_equal(simulated["T_waist_camera"], np.eye(4))


def test_rate_warning_only_where_most_slots_are_interpolated():
    from training.app.track import rate_warning

    for fps in (30.0, 29.97, 25.0, 24.0, 60.0, 90.0):
        assert rate_warning({"fps": np.asarray(fps)}, "x") is None, fps
    for fps in (15.0, 6.0):
        assert f"runs at {fps:g} fps" in rate_warning({"fps": np.asarray(fps)}, "x")
    # a model with the camera's frame interval as an input was trained down to 15 fps
    for fps in (15.0, 25.0, 30.0, 60.0):
        assert rate_warning({"fps": np.asarray(fps)}, "x", rate_input=True) is None, fps
    for fps in (10.0, 6.0):
        assert "trained for cameras of 14.7 fps and more" in rate_warning(
            {"fps": np.asarray(fps)}, "x", rate_input=True
        )


def test_camera_panel_turns_forward_up():
    """A camera on its side records forward along image x; the video's panel turns it so forward is up."""
    from llt_jax import CameraRig
    from training.app import video

    rig = CameraRig.default()
    T_camera_waist = np.linalg.inv(rig.T_waist_camera)
    ahead = (T_camera_waist @ np.array([0.45, 0.0, -0.9, 1.0]))[:3]  # on the floor, ahead of the pelvis
    behind = (T_camera_waist @ np.array([0.0, 0.0, -0.9, 1.0]))[:3]
    markers = np.zeros((2, 3, 3))
    markers[0, 0], markers[1, 0] = ahead, behind
    visible = np.zeros((2, 3), bool)
    visible[:, 0] = True
    w, h = (int(v) for v in rig.image_size)
    colour = np.zeros((h, w, 3), np.uint8)
    args = (
        colour,
        rig.intrinsics,
        rig.image_size,
        markers,
        visible,
        np.tile(np.eye(4), (2, 1, 1)),
        np.zeros(2),
    )
    plain = video.camera_panel(*args)
    turned = video.camera_panel(*args, T_waist_camera=rig.T_waist_camera)
    assert plain.shape[1] > plain.shape[0] and turned.shape[0] > turned.shape[1]  # landscape -> portrait

    def row_of(img, rgb):
        ys, _ = np.nonzero(np.all(img == np.array(rgb, np.uint8), axis=-1))
        return ys.mean()

    # the left foot's circle (ahead) above the right foot's (behind) once turned
    assert row_of(turned, video._FOOT_COLOURS[0]) < row_of(turned, video._FOOT_COLOURS[1])


def test_profile_is_written_once_and_reused(tmp_path, capsys):
    """--profile: the first run calibrates and writes it; later runs skip the calibration and take the
    template, mount and leg lengths from it; a damaged profile is refused with the file and key named."""
    from llt_jax.recording import write_recording
    from training.app.profile import load_profile
    from training.data.session import load_session
    from training.sim.render import RenderConfig, render_session

    s = simulate_session(0, 1.0, fps=30.0, plan=(("stand", 1.2, 0.0, 0.0), ("walk", 0.6, 1.1, 0.0)))
    r = render_session(s, RenderConfig(exposure_s=0.0))
    rec = tmp_path / "real.npz"  # no ground truth: as from a real camera
    write_recording(
        rec,
        r["colour"],
        r["depth"],
        r["timestamps"],
        r["intrinsics"],
        floor_normal_camera=r["floor_normal_camera"],
    )
    me = tmp_path / "me.json"
    common = ["--standing-seconds", "0.8", "--profile", str(me)]
    assert main(["markers", str(rec), "--out", str(tmp_path / "a.npz"), *common, "--height", "1.9"]) == 0
    assert "wrote profile" in capsys.readouterr().out
    profile = load_profile(me)
    a = load_session(tmp_path / "a.npz")
    np.testing.assert_allclose(profile.template, a["template"], atol=1e-6)
    assert profile.mount == "85,0.35,-90" and profile.calibration["kind"].startswith("standing")
    assert profile.subject["leg_length"] == pytest.approx(0.475 * 1.9)
    assert json.loads(str(a["subject"]))["leg_length"] == pytest.approx(0.475 * 1.9, rel=1e-5)

    # the next run: no calibration; the profile's template (edited here to tell it apart) is the session's
    data = json.loads(me.read_text())
    data["template"][0][0][0] += 0.004
    data["mount"] = "80,0.3,-90"
    me.write_text(json.dumps(data))
    assert main(["markers", str(rec), "--out", str(tmp_path / "b.npz"), *common]) == 0
    assert "no calibration" in capsys.readouterr().out
    b = load_session(tmp_path / "b.npz")
    np.testing.assert_allclose(b["template"], np.asarray(data["template"]), atol=1e-6)
    import llt_jax as L

    np.testing.assert_allclose(b["T_waist_camera"], L.Mount.parse("80,0.3,-90").transform(), atol=1e-6)
    assert (
        main(
            [
                "track",
                str(tmp_path / "b.npz"),
                "--out",
                str(tmp_path / "o"),
                "--no-video",
                "--profile",
                str(me),
            ]
        )
        == 0
    )
    assert "camera mount: 85" not in capsys.readouterr().out  # the profile's mount, not the default rig's

    for bad, what in (
        ("{not json", "not JSON"),
        (json.dumps({**data, "template": [[[float("nan")] * 3] * 3] * 2}), "not finite"),
        (json.dumps({**data, "mount": "85"}), "'mount'"),
        (json.dumps({**data, "subject": {"leg_length": -1}}), "subject.leg_length"),
        (json.dumps({k: v for k, v in data.items() if k != "template"}), "'template' missing"),
    ):
        me.write_text(bad)
        assert main(["markers", str(rec), "--out", str(tmp_path / "c.npz"), *common]) != 0
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and str(me) in err and what in err, err
    save_session(tmp_path / "sim.npz", s)
    assert main(["track", str(tmp_path / "sim.npz"), "--out", str(tmp_path / "p"), "--profile", str(me)]) != 0
    assert "knows its camera mount" in capsys.readouterr().err
