"""The browser preview (`training.app.preview`, `--view`): it serves viser's page headless, a WebSocket
client receives the scene, frames pushed in reach the handles (the last one after `flush`), the throttle
and the server's backlog stay bounded, a port in use is one line, and headless Chromium shows the page.

The frames are `llt_jax.TrackerFrame`s built from a simulated session's truth (the trunk, the feet, the
labels) with joint angles that change every frame: the preview draws whatever the tracker gives it, and
running the tracker here would cost a compile (the tracker is tested in test_tracker.py)."""

from __future__ import annotations

import pathlib
import socket
import subprocess
import sys
import time
import urllib.request

import cv2
import numpy as np
import pytest
from viser import transforms as vtf

import kinematics as kin
import llt_jax as L
from training.app import video as V
from training.app.preview import Preview, preview_camera
from training.data.session import session_skeleton
from training.data.simulated import simulate_session

REPO = pathlib.Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"


WALK = slice(90, None)  # the session stands still for its first 3 s


@pytest.fixture(scope="module")
def session():
    s = simulate_session(21, 0.1)  # 6 s at 30 fps
    return {k: s[k][WALK] if k in ("timestamps", "markers", "marker_visible") else v for k, v in s.items()}


@pytest.fixture(scope="module")
def skeleton(session):
    return session_skeleton(session)


@pytest.fixture(scope="module")
def camera(session):
    return L.CameraRig(
        session["intrinsics"], session["image_size"], session["depth_range"], session["T_waist_camera"]
    )


def _frames(session, skeleton) -> list[L.TrackerFrame]:
    T_world_waist = np.asarray(session["T_world_waist"][WALK], np.float64)
    T_world_foot = np.asarray(session["T_world_foot"][WALK], np.float64)
    visible = session["marker_visible"]
    q0 = np.asarray(skeleton.q_neutral, np.float64)
    frames = []
    for i in range(len(T_world_waist)):
        fit_kind = np.where(visible[i].all(-1), 2, np.where(visible[i].any(-1), 1, 0)).astype(np.int8)
        labels = np.array([1.0 + 0.01 * i, -0.2 + 0.003 * i, 0.01], np.float32)
        frames.append(
            L.TrackerFrame(
                time=np.float32(session["timestamps"][i]),
                labels=labels,
                angular_speed=np.float32(labels[2] * 30.0),
                T_world_waist=T_world_waist[i].astype(np.float32),
                Ts_waist_foot=(np.linalg.inv(T_world_waist[i]) @ T_world_foot[i]).astype(np.float32),
                Ts_world_foot=T_world_foot[i].astype(np.float32),
                q=(q0 + 0.2 * np.sin(0.1 * i + np.arange(len(q0)))).astype(np.float32),
                fit_kind=fit_kind,
                marker_visible=visible[i],
                imu_valid=np.bool_(False),
            )
        )
    return frames


@pytest.fixture(scope="module")
def frames(session, skeleton):
    return _frames(session, skeleton)


@pytest.fixture
def preview(skeleton, camera):
    p = Preview(skeleton, camera, port=0)
    yield p
    p.close()


def _scene_names(payload: bytes) -> set[str]:
    """The scene-node names in one message of viser's wire format (its `_message_producer`: two
    little-endian uint64 sizes, then zstd-compressed msgpack `{"messages": [...]}`)."""
    import msgspec
    import zstandard

    size, compressed = int.from_bytes(payload[:8], "little"), int.from_bytes(payload[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(payload[16 : 16 + compressed], max_output_size=size)
    return {m["name"] for m in msgspec.msgpack.decode(inner)["messages"] if isinstance(m.get("name"), str)}


def test_serves_the_page_and_the_scene_over_websocket(preview, frames, session):
    assert preview.url == f"http://127.0.0.1:{preview.port}" and preview.port > 0
    with urllib.request.urlopen(preview.url, timeout=10) as r:
        assert r.status == 200
        html = r.read().decode()
    assert "<title>Viser</title>" in html and '<div id="root">' in html

    preview.update(frames[0], markers=session["markers"][0])
    assert preview.flush()
    import viser
    from websockets.sync.client import connect

    # viser's client connects to the page's own host and port and names its version as the subprotocol
    with connect(
        f"ws://127.0.0.1:{preview.port}", subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10
    ) as ws:
        assert ws.subprotocol == f"viser-v{viser.__version__}"
        names: set[str] = set()
        deadline = time.monotonic() + 10
        while "/world/avatar" not in names and time.monotonic() < deadline:
            names |= _scene_names(ws.recv(timeout=10))
    assert {"/world", "/world/floor", "/world/avatar", "/world/foot_left/shoe", "/world/trail"} <= names


def test_handles_hold_the_last_frame(preview, frames, session, skeleton, camera):
    n = 60
    for i in range(n):
        preview.update(
            frames[i],
            markers=session["markers"][i],
            status={"calibration": "calibrated", "latency_ms": 7.25},
        )
    assert preview.flush()
    last = frames[n - 1]
    dash = preview.handles.dashboard.content
    assert f"| forward | {float(last.labels[0]):+.2f} m/s |" in dash
    assert f"| left | {float(last.labels[1]):+.2f} m/s |" in dash
    assert f"| turn | {np.degrees(float(last.angular_speed)):+.1f} °/s |" in dash
    assert f"| time | {float(last.time):.2f} s |" in dash
    status = preview.handles.status.content
    assert "| calibration | calibrated |" in status and "| latency | 7.2 ms |" in status
    assert "| frame rate | 30.0 fps |" in status  # from the frames' times
    seen = np.mean([np.asarray(f.fit_kind) > 0 for f in frames[:n]], 0)
    assert f"L {100 * seen[0]:.0f} % · R {100 * seen[1]:.0f} %" in status

    points, segments = kin.avatar_world_points(skeleton, last.q[None], last.T_world_waist[None])
    np.testing.assert_allclose(preview.handles.avatar.points, points[0][np.asarray(segments)], atol=1e-5)
    np.testing.assert_allclose(preview.handles.joints.points, points[0], atol=1e-5)

    Ts = np.asarray(last.T_world_waist, np.float64) @ np.asarray(last.Ts_waist_foot, np.float64)
    for side in range(2):  # the shoes ride on the IK targets
        np.testing.assert_allclose(preview.handles.foot_frames[side].position, Ts[side, :3, 3], atol=1e-5)
        R = vtf.SO3(np.asarray(preview.handles.foot_frames[side].wxyz)).as_matrix()
        np.testing.assert_allclose(R, Ts[side, :3, :3], atol=1e-5)

    vis = session["marker_visible"][n - 1]
    T_world_camera = np.asarray(last.T_world_waist, np.float64) @ np.asarray(
        camera.T_waist_camera, np.float64
    )
    p_world = session["markers"][n - 1] @ T_world_camera[:3, :3].T + T_world_camera[:3, 3]
    np.testing.assert_allclose(preview.handles.markers.points, p_world[vis], atol=1e-4)

    # following: the world is moved so that the avatar's waist stands over the origin
    waist = np.asarray(last.T_world_waist, np.float64)[:3, 3]
    R_view_world = vtf.SO3(np.asarray(preview.handles.world.wxyz)).as_matrix()
    np.testing.assert_allclose((R_view_world @ waist + preview.handles.world.position)[:2], 0, atol=1e-5)
    # the trail: the waist's path on the floor, from the first frame to the last
    trail = preview.handles.trail.points
    np.testing.assert_allclose(trail[0, 0, :2], frames[0].T_world_waist[:2, 3], atol=1e-6)
    assert np.hypot(*(trail[-1, 1, :2] - waist[:2])) < 0.05
    assert preview.handles.trail.visible and preview.handles.frustum.visible


def test_feet_are_coloured_by_fit_kind(preview, frames):
    def colours(fit_kind):
        preview.update(frames[10]._replace(fit_kind=np.array(fit_kind, np.int8)))
        assert preview.flush()
        return [np.array(box.color) for box in preview.handles.feet]

    found_3d, not_seen = colours([2, 0])
    assert found_3d[1] > found_3d[0] and not_seen[0] > not_seen[1]  # green: a 3D fit; red: extrapolated
    planar, found_3d_right = colours([1, 2])
    np.testing.assert_array_equal(found_3d_right, found_3d)
    assert not np.array_equal(planar, found_3d) and not np.array_equal(planar, not_seen)


def test_image_is_the_video_camera_panel(preview, frames, session, camera):
    rng = np.random.default_rng(0)
    w, h = (int(v) for v in camera.image_size)
    colour = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    frame, markers = frames[20], session["markers"][20]
    original = colour.copy()
    preview.update(frame, colour=colour, markers=markers)
    colour[:] = 0  # the caller reuses its buffer: the preview drew its own copy
    assert preview.flush()
    assert preview.images_drawn >= 1
    image = preview.handles.image.image
    T_camera_foot = np.linalg.inv(np.asarray(camera.T_waist_camera, np.float64)) @ np.asarray(
        frame.Ts_waist_foot, np.float64
    )
    expected = V.camera_panel(
        original,
        np.asarray(camera.intrinsics, np.float64),
        camera.image_size,
        markers,
        frame.marker_visible,
        T_camera_foot,
        frame.fit_kind,
        camera.T_waist_camera,
    )
    assert image.shape[0] == V.PANEL_H and image.shape[1] > expected.shape[1]  # camera view | dashboard
    np.testing.assert_array_equal(image[:, : expected.shape[1]], expected)


def test_throttle_and_backlog_stay_bounded(skeleton, camera, frames, session):
    scene_hz, image_hz = 20.0, 5.0
    with Preview(skeleton, camera, port=0, scene_hz=scene_hz, image_hz=image_hz) as preview:
        preview.update(frames[0], markers=session["markers"][0])
        assert preview.flush()
        backlog = len(preview.server._websock_server._broadcast_buffer.message_from_id)
        drawn, images = preview.frames_drawn, preview.images_drawn
        start = time.monotonic()
        for i, frame in enumerate(frames):
            preview.update(frame, markers=session["markers"][i])
        elapsed = time.monotonic() - start
        assert preview.flush()
        # at most one drawing per period (and the last frame from flush), however fast frames come
        assert preview.frames_drawn - drawn <= elapsed * scene_hz + 2
        assert preview.images_drawn - images <= elapsed * image_hz + 1
        # handles are updated in place: what a browser joining now replays does not grow with the frames
        assert len(preview.server._websock_server._broadcast_buffer.message_from_id) <= backlog + 5


def test_port_in_use_is_one_line(skeleton):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with pytest.raises(OSError) as err:
            Preview(skeleton, port=port)
    message = str(err.value)
    assert str(port) in message and "--view-port" in message and "\n" not in message


def test_unknown_status_key_is_refused(preview):
    with pytest.raises(ValueError, match="latency"):
        preview.update(status={"latency": 3.0})


def test_a_live_run_calibrates_first(session, skeleton, camera, frames):
    """A live run knows the intrinsics at the start, the mount and the body only after the calibration:
    until then the page shows the calibration's status and the camera view as it comes (not turned)."""
    w, h = (int(v) for v in camera.image_size)
    # image_hz: each update here gets its image (the throttle is tested below)
    with Preview(
        camera=preview_camera(camera.intrinsics, camera.image_size), port=0, image_hz=1e3
    ) as preview:
        preview.update(
            colour=np.full((h, w, 3), 90, np.uint8),
            markers=session["markers"][0],
            marker_visible=session["marker_visible"][0],
            status={"calibration": "stand still: left heel marker not seen"},
        )
        assert preview.flush()
        assert "stand still: left heel marker not seen" in preview.handles.status.content
        assert "waiting" in preview.handles.dashboard.content
        dash_w = preview.handles.image.image.shape[1] - w * V.PANEL_H // h
        assert dash_w > 0  # camera view as recorded (landscape) | dashboard
        assert not preview.handles.frustum.visible and not preview.handles.markers.visible

        preview.skeleton, preview.camera = skeleton, camera  # calibrated
        preview.update(frames[0], markers=session["markers"][0], status={"calibration": "calibrated"})
        assert preview.flush()
        assert preview.handles.image.image.shape[1] == h * V.PANEL_H // w + dash_w  # turned: forward up
        assert (
            preview.handles.frustum.visible
            and "| calibration | calibrated |" in preview.handles.status.content
        )
        points, segments = kin.avatar_world_points(skeleton, frames[0].q[None], frames[0].T_world_waist[None])
        np.testing.assert_allclose(preview.handles.avatar.points, points[0][np.asarray(segments)], atol=1e-5)


@pytest.mark.skipif(not pathlib.Path(CHROMIUM).exists(), reason=f"no headless browser: {CHROMIUM} is absent")
def test_chromium_shows_the_page(tmp_path, skeleton, camera, frames, session):
    """The page as a person sees it: the left column holds the dashboard image (dark), the 3D view beside
    it draws the avatar (near-black strokes on the white floor) with WebGL."""
    with Preview(skeleton, camera, port=0) as preview:
        for i in range(40):
            preview.update(frames[i], markers=session["markers"][i], status={"calibration": "calibrated"})
        assert preview.flush()
        out = tmp_path / "preview.png"
        for wait in ("6", "15"):  # software WebGL on a busy 2-core machine may need longer to draw
            r = subprocess.run(
                [
                    sys.executable,
                    str(REPO / "scripts" / "preview_screenshot.py"),
                    preview.url,
                    str(out),
                    "--wait",
                    wait,
                ],
                capture_output=True,
                text=True,
                timeout=120,
            )
            assert r.returncode == 0, r.stderr
            img = cv2.imread(str(out))
            assert img is not None and img.shape == (900, 1400, 3)
            left, right = img[:, :560], img[:, 600:]
            if (right.max(-1) < 70).sum() > 1500:
                break
    assert (left.max(-1) < 40).mean() > 0.1  # the camera view and dashboard panels
    dark_strokes = (right.max(-1) < 70).sum()
    assert dark_strokes > 1500, "the 3D view shows no avatar (WebGL drew nothing?)"
