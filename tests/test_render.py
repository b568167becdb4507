"""Synthetic RGB-D rendering (training.sim.render) and the `llt render` / `llt markers` round trip."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import llt_jax as L
from llt_jax import vision
from llt_jax.recording import ArraySource, open_recording
from training.app.cli import main
from training.data.session import load_session, save_session
from training.data.simulated import simulate_session
from training.sim.observe import ObservationNoise
from training.sim.render import RenderConfig, camera_geometry, render_frames, render_session

# A short simulated walk: standing, then straight ahead (29 frames; 10 fps keeps the rendering cheap).
PLAN = (("stand", 1.5, 0.0, 0.0), ("walk", 1.4, 1.1, 0.0))


@pytest.fixture(scope="module")
def session():
    """Observed without noise, so that its markers and floor normal are the exact geometry."""
    return simulate_session(0, 1.0, fps=10.0, plan=PLAN, noise=ObservationNoise.ideal())


def _frames(session, frames: slice) -> dict:
    """`session` cut to `frames` (the per-frame arrays; the others unchanged)."""
    n = len(session["timestamps"])
    return {k: (v[frames] if v.ndim and v.shape[0] == n else v) for k, v in session.items()}


@pytest.fixture(scope="module")
def rendered(session):
    return render_session(session, RenderConfig(seed=3))


def test_geometry_matches_the_session(session):
    geo = camera_geometry(session)
    # markers in the camera frame are the template carried by the true foot poses
    seen = session["marker_visible"]
    assert seen.any()
    np.testing.assert_allclose(geo["markers"][seen], session["markers"][seen], atol=1e-5)
    n = geo["floor"][:, :3]
    np.testing.assert_allclose(n, session["floor_normal_camera"], atol=1e-6)
    # the ankle (foot origin) is above the floor by the foot's world height
    ankle = geo["T_camera_foot"][:, :, :3, 3]
    height = np.einsum("ti,tfi->tf", n, ankle) + geo["floor"][:, None, 3]
    np.testing.assert_allclose(height, session["T_world_foot"][:, :, 2, 3], atol=1e-5)


def test_images_and_ground_truth(session, rendered):
    T = len(session["timestamps"])
    assert rendered["colour"].shape == (T, 480, 640, 3) and rendered["colour"].dtype == np.uint8
    assert rendered["depth"].shape == (T, 480, 640) and rendered["depth"].dtype == np.uint16
    gt = rendered["ground_truth"]
    K = session["intrinsics"]
    seen = 0
    for t, f, k in zip(*np.nonzero(gt["marker_pixels"] > 60), strict=True):
        p = gt["markers"][t, f, k]
        u, v = int(round(K[0] * p[0] / p[2] + K[2])), int(round(K[1] * p[1] / p[2] + K[3]))
        # some pixel near the centre (the centre itself may be on the shoe the sphere sits in) shows it
        hsv = cv2.cvtColor(rendered["colour"][t, v - 3 : v + 4, u - 3 : u + 4], cv2.COLOR_RGB2HSV)
        want = L.markers.DEFAULT_COLOURS[3 * f + k].hue
        off = np.abs((hsv[..., 0].astype(float) - want + 90) % 180 - 90)
        assert (off[hsv[..., 1] > 120] < 6).any(), (t, f, k, want)
        seen += 1
    assert seen > 20
    assert gt["marker_visible"].any() and not gt["marker_visible"].all()  # legs and shoes hide some


def test_depth_is_realsense_like(session, rendered):
    """Floor depth: noise of a few millimetres growing with distance, quantised to 1 mm, holes at edges."""
    geo = camera_geometry(session)
    K = session["intrinsics"]
    v, u = np.mgrid[0:480, 0:640]
    rays = np.stack([(u - K[2]) / K[0], (v - K[3]) / K[1], np.ones((480, 640))], -1)
    t = 0
    n, d = geo["floor"][t, :3], geo["floor"][t, 3]
    z_floor = -d / (rays @ n)
    depth = rendered["depth"][t].astype(np.float64) / 1000
    floor_px = (depth > 0) & (np.abs(depth - z_floor) < 0.03)
    assert floor_px.mean() > 0.3
    err = depth[floor_px] - z_floor[floor_px]
    assert abs(np.median(err)) < 0.001 and 0.0003 < np.std(err) < 0.006
    holes = rendered["depth"][t] == 0
    assert 0.002 < holes.mean() < 0.35  # legs nearer than the 0.2 m minimum range have no depth
    # holes gather at depth edges: beside the shoes and legs far more often than on open floor
    objects = ((depth > 0) & (np.abs(depth - z_floor) > 0.03)).astype(np.uint8)
    beside = (cv2.dilate(objects, np.ones((9, 9), np.uint8)) > 0) & (objects == 0)
    open_floor = cv2.dilate(objects, np.ones((41, 41), np.uint8)) == 0
    assert holes[beside].mean() > 3 * holes[open_floor].mean()


def test_motion_blur_only_where_a_foot_moves(session):
    m, K = camera_geometry(session)["markers"], session["intrinsics"]
    u, v = K[0] * m[..., 0] / m[..., 2] + K[2], K[1] * m[..., 1] / m[..., 2] + K[3]
    in_view = ((u > 20) & (u < 620) & (v > 20) & (v < 460)).all(-1)[1:-1]  # (T - 2, 2) whole foot in view
    speed = np.linalg.norm(m[2:] - m[:-2], axis=-1).max(-1)  # (T - 2, 2)
    fast = int(np.argmax(np.where(in_view, speed, 0).max(-1))) + 1
    assert np.where(in_view, speed, 0).max() > 0.05
    window = _frames(session, slice(fast - 1, fast + 2))
    sharp = list(render_frames(window, RenderConfig(exposure_s=0.0, seed=1)))[1]
    blurred = list(render_frames(window, RenderConfig(exposure_s=0.03, seed=1)))[1]
    diff = np.abs(sharp.colour.astype(int) - blurred.colour.astype(int)).sum(-1) > 6
    assert diff.any()
    np.testing.assert_array_equal(sharp.depth, blurred.depth)  # depth is at the frame time
    ys, xs = np.nonzero(diff)
    assert diff.mean() < 0.1 and (ys.max() - ys.min()) < 400  # a region, not the whole frame


def test_legs_world_occlude(session):
    s = _frames(session, slice(0, 2))
    before = next(iter(render_frames(s))).marker_pixels
    assert before[0, 0] > 0
    # a shin right in front of the left toe marker hides it
    geo = camera_geometry(s)
    T_world_camera = s["T_world_waist"][0] @ s["T_waist_camera"]
    toe_world = T_world_camera[:3, :3] @ geo["markers"][0, 0, 0] + T_world_camera[:3, 3]
    cam_world = T_world_camera[:3, 3]
    legs = np.zeros((2, 2, 3, 3), np.float32)
    legs[:, :, 0] = cam_world + 0.5 * (toe_world - cam_world) + [0, 0, 0.1]
    legs[:, :, 1] = cam_world + 0.5 * (toe_world - cam_world)
    legs[:, :, 2] = cam_world + 0.5 * (toe_world - cam_world) - [0, 0, 0.2]
    s = dict(s, legs_world=legs)
    after = next(iter(render_frames(s))).marker_pixels
    assert after[0, 0] == 0


def test_lighting_changes_exposure(session):
    s = _frames(session, slice(0, 2))
    s["timestamps"] = np.array([0.0, 4.5])
    steady = [f.colour.mean() for f in render_frames(s, RenderConfig(lighting_changes=False))]
    varied = [f.colour.mean() for f in render_frames(s, RenderConfig(lighting_changes=True))]
    assert abs(steady[1] - steady[0]) < 2.0
    assert abs(varied[1] - varied[0]) > 3.0


def test_tracker_meets_the_figures_on_a_rendered_recording(session, rendered):
    gt = rendered["ground_truth"]
    src = ArraySource(
        rendered["colour"], rendered["depth"], rendered["timestamps"], rendered["intrinsics"],
        floor_normal_camera=rendered["floor_normal_camera"],
    )  # fmt: skip
    tracked = vision.track_recording(src, template=session["template"])
    s = vision.score_markers(
        tracked.markers, tracked.marker_visible, gt["markers"], gt["marker_visible"], gt["marker_pixels"]
    )
    assert s.err_count >= 40
    # the targets of docs/vision.md (benchmarks/vision.py measures them on simulator and BVH recordings)
    assert s.err_mm_p50 <= 5.0 and s.err_mm_p95 <= 15.0, s
    assert s.correct_identity >= 0.995 and s.reported_absent <= 0.005, s
    # a standing foot's heel marker shows half its disc past the shoe: in the ground truth, too little
    # for the detector
    assert s.recall > 0.6, s


def test_cli_render_then_markers(tmp_path, session):
    short = _frames(session, slice(0, 6))
    save_session(tmp_path / "s.npz", short)
    assert main(["render", str(tmp_path / "s.npz"), "--out", str(tmp_path / "rec"), "--no-blur"]) == 0
    src = open_recording(tmp_path / "rec")
    assert len(src) == 6 and src.image_size == (640, 480)
    assert "session.T_world_waist" in src.ground_truth and "marker_pixels" in src.ground_truth
    # the standing calibration from the rendered frames, through the vision front end: the default layout
    # and mount see all six markers of standing feet; the template keeps the shoe's marker distances
    out = tmp_path / "m.npz"
    assert main(["markers", str(tmp_path / "rec"), "--out", str(out), "--standing-seconds", "0.5"]) == 0
    calibrated = load_session(out)["template"]
    dist = lambda t: np.linalg.norm(t[:, :, None] - t[:, None], axis=-1)  # noqa: E731
    np.testing.assert_allclose(dist(calibrated), dist(short["template"]), atol=0.006)
    code = main(
        ["markers", str(tmp_path / "rec"), "--out", str(out), "--template-from", str(tmp_path / "s.npz")]
    )
    assert code == 0
    tracked = load_session(out)
    assert tracked["markers"].shape == (6, 2, 3, 3) and tracked["marker_visible"].any()
    np.testing.assert_array_equal(tracked["T_world_waist"], short["T_world_waist"])
    np.testing.assert_array_equal(tracked["template"], short["template"])
    visible = tracked["marker_visible"]
    truth = camera_geometry(short)["markers"]
    err = np.linalg.norm(tracked["markers"] - truth, axis=-1)[visible]
    assert np.median(err) < 0.005
    assert main(["render", str(tmp_path / "missing.npz"), "--out", str(tmp_path / "x")]) == 2


def test_standing_calibration_template(session):
    """calibrate_template through the tracker, on the true markers of the frames before the first step."""
    pytest.importorskip("llt_jax._procrustes")
    ankles = session["T_world_foot"][:, :, :3, 3]
    still = int(np.argmax(np.abs(ankles - ankles[0]).max(axis=(1, 2)) > 1e-3))
    assert still >= 5
    truth = camera_geometry(session)["markers"][:still]
    floor = session["floor_normal_camera"][:still]
    tmpl = vision.standing_template(truth, np.ones((still, 2, 3), bool), floor)
    # the calibrated template has the session template's shape (distances between markers)
    want = np.linalg.norm(session["template"][:, :, None] - session["template"][:, None], axis=-1)
    have = np.linalg.norm(tmpl[:, :, None] - tmpl[:, None], axis=-1)
    np.testing.assert_allclose(have, want, atol=1e-4)


def test_pipelined_tracking_gives_the_frame_by_frame_results(session, rendered):
    """`StreamingTracker.track_frames` (the front end of a frame while the step of the one before
    computes) yields every frame, in order, with the results of `push_frame` frame by frame."""
    import jax

    src = ArraySource(
        rendered["colour"], rendered["depth"], rendered["timestamps"], rendered["intrinsics"],
        floor_normal_camera=rendered["floor_normal_camera"],
    )  # fmt: skip
    frames = list(src)
    tracker = L.make_tracker(session["template"], session["T_waist_camera"], fps=10.0)
    one = L.StreamingTracker(tracker)
    want = [jax.device_get(one.push_frame(f)) for f in frames]
    got = list(L.StreamingTracker(tracker).track_frames(iter(frames)))
    assert [f.index for f, _, _ in got] == [f.index for f in frames]
    for (_, det, out), w in zip(got, want, strict=True):
        assert det.markers.shape == (2, 3, 3)
        np.testing.assert_array_equal(out.labels, w.labels)
        np.testing.assert_array_equal(out.T_world_waist, w.T_world_waist)
