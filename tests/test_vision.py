"""HSV marker tracking (llt_jax.vision) on frames drawn with OpenCV, where the truth is known exactly."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import cv2
import numpy as np
import pytest

import llt_jax as L
from llt_jax import vision
from llt_jax.recording import Frame

W, H = 640, 480
K = np.array([500.0, 500.0, 320.0, 240.0], np.float32)
R = 0.012
BACK_Z = 1.3  # a fronto-parallel "floor" behind everything; up = toward the camera
UP = np.array([0.0, 0.0, -1.0], np.float32)
# discs are flat: their centre is their surface
FLAT = vision.DetectorConfig(depth_offset=0.0)


def _rgb(hue, s=235, v=235):
    return cv2.cvtColor(np.uint8([[[int(hue) % 180, s, v]]]), cv2.COLOR_HSV2RGB)[0, 0].tolist()


def _frame(discs, index=0, t=0.0, background=(110, 105, 100)):
    """discs: list of (point (3,), hue, saturation); returns a Frame and the drawn centres."""
    colour = np.empty((H, W, 3), np.uint8)
    colour[:] = background
    depth = np.full((H, W), int(BACK_Z * 1000), np.uint16)
    for p, hue, sat in discs:
        u, v = K[0] * p[0] / p[2] + K[2], K[1] * p[1] / p[2] + K[3]
        r_px = K[0] * R / p[2]
        mask = np.zeros((H, W), np.uint8)
        cv2.circle(
            mask, (int(round(u * 16)), int(round(v * 16))), int(round(r_px * 16)), 1, -1, cv2.LINE_8, 4
        )
        colour[mask > 0] = _rgb(hue, sat)
        depth[mask > 0] = int(round(p[2] * 1000))
    return Frame(index, t, colour, depth, K, floor_normal_camera=UP)


def _layout(dx=0.0):
    """Six marker centres, (2, 3, 3): two feet side by side about 0.9 m away."""
    left = np.array([[-0.10, -0.08, 0.90], [-0.16, 0.0, 0.95], [-0.10, 0.07, 1.00]])
    right = left * np.array([-1.0, 1.0, 1.0])
    return np.stack([left, right]) + np.array([dx, 0.0, 0.0])


def _discs(points, colours=L.markers.DEFAULT_COLOURS, hue_shift=0.0, sat=235):
    return [(points[f, k], colours[3 * f + k].hue + hue_shift, sat) for f in range(2) for k in range(3)]


def test_six_markers_found_and_back_projected():
    truth = _layout()
    det, state = vision.track_frame(_frame(_discs(truth)), vision.DetectorState.initial(), FLAT)
    assert det.problem == "" and det.marker_visible.all() and not det.ambiguous.any()
    err = np.linalg.norm(det.markers - truth, axis=-1)
    assert err.max() < 0.002, err  # 1 px is 1.8 mm here
    np.testing.assert_allclose(state.last_position, det.markers, atol=1e-6)
    assert det.markers.dtype == np.float32 and det.marker_visible.shape == (2, 3)


def test_sphere_depth_offset():
    truth = _layout()
    det, _ = vision.track_frame(_frame(_discs(truth)), vision.DetectorState.initial())
    ray = truth / np.linalg.norm(truth, axis=-1, keepdims=True)
    # depth from the blob's core (inner 60 % of the radius), where a sphere is 0.9 r in front of its centre
    offset = 0.7 * np.sqrt(1 - 0.6**2 / 2) / np.sqrt(0.5)
    np.testing.assert_allclose(det.markers, truth + offset * R * ray, atol=0.001)


def test_floor_patches_desaturated_and_oversized_blobs_are_not_markers():
    truth = _layout()
    on_floor = np.array([0.25, 0.1, BACK_Z - 0.003])  # the left toe's colour, lying on the floor
    pale = np.array([0.0, -0.15, 0.9])  # the right toe's hue, but desaturated
    frame = _frame(_discs(truth)[1:] + [(on_floor, 0.0, 235), (pale, 30.0, 70)])
    colour = frame.colour.copy()
    colour[380:470, 20:200] = _rgb(
        L.markers.DEFAULT_COLOURS[4].hue
    )  # a big patch in the right lateral's colour
    frame = dataclasses.replace(frame, colour=colour)
    det, _ = vision.track_frame(frame, vision.DetectorState.initial(), FLAT)
    assert not det.marker_visible[0, 0]  # only the floor patch had its colour
    assert det.marker_visible.sum() == 5
    np.testing.assert_allclose(det.markers[det.marker_visible], truth[det.marker_visible], atol=0.002)


def test_two_candidates_resolved_by_the_previous_frame_or_dropped():
    truth = _layout()
    decoy = truth[0, 0] + np.array([0.2, 0.12, 0.05])
    frame = _frame(_discs(truth) + [(decoy, 0.0, 235)], t=0.04)
    det, _ = vision.track_frame(frame, vision.DetectorState.initial(), FLAT)
    assert not det.marker_visible[0, 0] and det.ambiguous[0, 0]  # no way to tell: invisible
    assert det.marker_visible.sum() == 5
    state = vision.DetectorState.initial()
    state = state._replace(
        last_position=np.where(np.eye(6, dtype=bool)[0].reshape(2, 3, 1), truth + 0.004, np.nan),
        last_time=np.where(np.eye(6, dtype=bool)[0].reshape(2, 3), 0.0, -np.inf),
    )
    det, _ = vision.track_frame(frame, state, FLAT)
    assert det.marker_visible[0, 0]
    np.testing.assert_allclose(det.markers[0, 0], truth[0, 0], atol=0.002)


def test_template_resolves_and_rejects_by_geometry():
    truth = _layout()
    template = truth.astype(np.float32)  # distances are all that matter
    decoy = truth[0, 1] + np.array([0.0, 0.10, 0.05])
    det, _ = vision.track_frame(
        _frame(_discs(truth) + [(decoy, 60.0, 235)]), vision.DetectorState.initial(), FLAT, template
    )
    assert det.marker_visible.all()
    np.testing.assert_allclose(det.markers, truth, atol=0.002)
    # a toe marker 8 cm from where the template puts it is dropped, the other two stay
    moved = truth.copy()
    moved[0, 0] += np.array([0.0, 0.08, 0.0])
    det, _ = vision.track_frame(_frame(_discs(moved)), vision.DetectorState.initial(), FLAT, template)
    assert not det.marker_visible[0, 0] and det.marker_visible[0, 1:].all() and det.marker_visible[1].all()


def test_a_marker_cannot_jump():
    truth = _layout()
    state = vision.DetectorState(truth + np.array([0.0, 0.5, 0.0]), np.zeros((2, 3)))
    det, _ = vision.track_frame(_frame(_discs(truth), t=1 / 30), state, FLAT)
    assert not det.marker_visible.any()  # 0.5 m in a thirtieth of a second is faster than a foot


def test_unusable_frame_gives_nothing_and_keeps_state():
    state = vision.DetectorState(_layout(), np.zeros((2, 3)))
    frame = Frame(3, 0.1, None, None, K, problem="colour image missing or unreadable")
    det, new_state = vision.track_frame(frame, state)
    assert det.problem == "colour image missing or unreadable"
    assert not det.marker_visible.any() and np.all(det.markers == 0)
    assert new_state is state


def test_calibrate_colours_learns_shifted_paint():
    truth = _layout()
    frames = [_frame(_discs(truth + 0.002 * i, hue_shift=12.0, sat=150), index=i, t=i / 30) for i in range(3)]
    det, _ = vision.track_frame(frames[0], vision.DetectorState.initial(), FLAT)
    assert det.marker_visible.sum() < 6  # the default thresholds miss hues 12 units off
    colours = vision.calibrate_colours(frames, FLAT)
    assert len(colours) == 6
    for c, d in zip(colours, L.markers.DEFAULT_COLOURS, strict=True):
        assert abs((c.hue - d.hue - 12.0 + 90) % 180 - 90) < 2.0
        assert c.s_min < 150
    det, _ = vision.track_frame(
        frames[0], vision.DetectorState.initial(), dataclasses.replace(FLAT, colours=colours)
    )
    assert det.marker_visible.all()
    np.testing.assert_allclose(det.markers, truth, atol=0.002)
    with pytest.raises(ValueError, match="'left toe tip: red' was not found"):
        vision.calibrate_colours([_frame(_discs(truth)[1:])], FLAT)


def test_floor_normal_and_plane_from_depth():
    n_true = np.array([0.0, -np.sin(0.9), -np.cos(0.9)])  # camera pitched down, floor 1 m below it
    v, u = np.mgrid[0:H, 0:W]
    rays = np.stack([(u - K[2]) / K[0], (v - K[3]) / K[1], np.ones((H, W))], -1)
    t = -1.0 / (rays @ n_true)  # n . p + 1 = 0
    depth = np.where(t > 0, t, 0.0).astype(np.float32)
    depth[200:260, 300:380] = 0.5  # a shoe
    n = vision.estimate_floor_normal(depth, K)
    assert np.degrees(np.arccos(np.clip(n @ n_true, -1, 1))) < 1.0
    plane = vision.floor_plane(depth, K, n_true)
    assert plane[3] == pytest.approx(1.0, abs=0.01)
    assert vision.estimate_floor_normal(np.zeros((H, W), np.float32), K) is None


def test_track_recording_estimates_floor_without_imu():
    truth = _layout()
    frames = [
        dataclasses.replace(_frame(_discs(truth), index=i, t=i / 30), floor_normal_camera=None)
        for i in range(3)
    ]
    tracked = vision.track_recording(frames, FLAT)
    assert tracked.marker_visible.all()
    np.testing.assert_allclose(tracked.floor_normal_camera, np.tile(UP, (3, 1)), atol=1e-3)
    # an unusable first frame knows no normal yet; offline it takes the first estimate
    bad = Frame(0, -1 / 30, None, None, K, problem="colour image missing or unreadable")
    tracked = vision.track_recording([bad, *frames], FLAT)
    np.testing.assert_array_equal(tracked.floor_normal_camera[0], tracked.floor_normal_camera[1])


def test_the_detection_says_which_floor_normal_it_used():
    truth = _layout()
    imu = np.array([0.0, -0.6, -0.8], np.float32)
    frame = dataclasses.replace(_frame(_discs(truth)), floor_normal_camera=imu)
    det, state = vision.track_frame(frame, vision.DetectorState.initial(), FLAT)
    np.testing.assert_array_equal(det.floor_normal_camera, imu)  # the IMU's, as given
    assert det.floor_normal_camera.dtype == np.float32 and state.floor_normal is None
    # without an IMU: unknown before the first usable frame, then estimated every `floor_every` frames
    bad = Frame(0, 0.0, None, None, K, problem="depth image missing or unreadable")
    det, state = vision.track_frame(bad, vision.DetectorState.initial(), FLAT)
    assert det.floor_normal_camera.shape == (3,) and np.isnan(det.floor_normal_camera).all()
    cfg = dataclasses.replace(FLAT, floor_every=2)
    estimated_at = []
    for i in range(1, 6):
        frame = dataclasses.replace(_frame(_discs(truth), index=i, t=i / 30), floor_normal_camera=None)
        det, state = vision.track_frame(frame, state, cfg)
        estimated_at.append(state.floor_normal_frame)
        np.testing.assert_array_equal(det.floor_normal_camera, state.floor_normal)
        np.testing.assert_allclose(det.floor_normal_camera, UP, atol=1e-3)
    assert estimated_at == [1, 1, 3, 3, 5]
    det, _ = vision.track_frame(bad, state, cfg)  # an unusable frame keeps the last estimate
    np.testing.assert_array_equal(det.floor_normal_camera, state.floor_normal)


def test_import_llt_jax_loads_no_opencv_realsense_or_orbax():
    code = (
        "import sys, llt_jax; loaded = {'cv2', 'pyrealsense2', 'orbax', 'jaxlie'} & set(sys.modules); "
        "assert not loaded, loaded"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
    assert L.vision.track_frame is vision.track_frame and L.open_recording is L.recording.open_recording
    assert {"vision", "recording", "Frame"} <= set(dir(L))


def test_score_markers_counts_identity_and_absence():
    rng = np.random.default_rng(0)
    gt = rng.uniform(-0.3, 0.3, (10, 2, 3, 3)) + np.array([0.0, 0.0, 0.8])
    pixels = np.full((10, 2, 3), 50)
    visible = np.ones((10, 2, 3), bool)
    est = gt + 0.001
    est[0, 0, [0, 1]] = gt[0, 0, [1, 0]]  # two identities swapped in frame 0
    pixels[1, 1, 2] = 0  # reported while not in view in frame 1
    s = vision.score_markers(est, visible, gt, visible, pixels)
    assert s.correct_identity == pytest.approx((60 - 1 - 2) / 59)
    assert s.reported_absent == pytest.approx(1 / 60) and s.frames_reported_absent == pytest.approx(0.1)
    assert s.err_mm_p50 == pytest.approx(np.sqrt(3), rel=1e-3)


def test_foot_pose_errors_vanish_for_perfect_markers():
    pytest.importorskip("llt_jax._procrustes")
    template = np.array([[[0.13, 0.0, -0.03], [0.04, 0.05, -0.04], [-0.06, 0.0, -0.01]]] * 2, np.float32)
    template[1, :, 1] *= -1
    T = np.tile(np.eye(4), (4, 2, 1, 1))
    T[..., :3, 3] = [[0.1, 0.2, 0.8], [-0.1, 0.2, 0.8]]
    markers = np.einsum("tfij,fkj->tfki", T[..., :3, :3], template) + T[..., None, :3, 3]
    s = vision.foot_pose_errors(markers, np.ones((4, 2, 3), bool), template, np.tile(UP, (4, 1)), T)
    assert s.frames == 8 and s.rotation_deg_p50 < 0.05 and s.translation_mm_p50 < 0.1
