"""The waist-camera model: projection, the visibility rules, RealSense-like noise, the rig and template."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import llt_jax as L
from llt_jax.camera import mount_transform
from llt_jax.markers import LATERAL, MEDIAL, TOE, marker_normals
from training.data import simulated
from training.sim import observe as cam
from training.sim import simulator as sim


def _standing(n: int = 4, foot_x: float = 0.08, legs: bool = True) -> SimpleNamespace:
    """A person standing at the origin: pelvis 0.9 m up, ankles 0.09 m up, feet 0.18 m apart."""
    T_world_waist = np.tile(np.eye(4), (n, 1, 1))
    T_world_waist[:, 2, 3] = 0.9
    T_world_foot = np.tile(np.eye(4), (n, 2, 1, 1))
    T_world_foot[:, 0, :3, 3] = (foot_x, 0.09, 0.09)
    T_world_foot[:, 1, :3, 3] = (foot_x, -0.09, 0.09)
    legs_world = None
    if legs:
        legs_world = np.zeros((n, 2, 3, 3))
        for f, y in ((0, 0.09), (1, -0.09)):
            legs_world[:, f, 0] = (0.0, y, 0.83)
            legs_world[:, f, 1] = (0.04, y, 0.46)
            legs_world[:, f, 2] = T_world_foot[:, f, :3, 3]
    return SimpleNamespace(
        T_world_waist=T_world_waist, T_world_foot=T_world_foot, legs_world=legs_world, fps=25.0
    )


@pytest.fixture(scope="module")
def walk() -> sim.Motion:
    return sim.simulate_motion(np.random.default_rng(2), 2.0)


def test_mount_axes_follow_opencv():
    landscape = mount_transform(pitch_down_deg=85.0, forward=0.18, roll_deg=0.0)[:3, :3]
    np.testing.assert_allclose(landscape[:, 0], [0.0, -1.0, 0.0], atol=1e-12)  # image x = wearer's right
    T = mount_transform(pitch_down_deg=85.0, forward=0.18)  # the default: on its side
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0)
    np.testing.assert_allclose(R[:, 1], [0.0, -1.0, 0.0], atol=1e-12)  # image y = wearer's right
    assert R[0, 0] > 0.99  # image x toward the toes
    np.testing.assert_allclose(R[:, 2], landscape[:, 2], atol=1e-12)  # the same optical axis
    optical = R[:, 2]
    assert np.isclose(np.degrees(np.arcsin(-optical[2])), 85.0)  # looking down by the pitch
    assert optical[0] > 0  # and forward
    np.testing.assert_allclose(T[:3, 3], [0.18, 0.0, 0.0])


def test_default_rig_is_d455_like():
    rig = L.CameraRig.default()
    fx, fy, cx, cy = rig.intrinsics
    w, h = rig.image_size
    assert (w, h) == (640, 480) and (cx, cy) == (320.0, 240.0)
    assert np.isclose(np.degrees(2 * np.arctan(w / 2 / fx)), 90.0)
    assert np.isclose(np.degrees(2 * np.arctan(h / 2 / fy)), 65.0)
    d435 = L.CameraRig.from_fov(69.0, 42.0)
    assert np.isclose(np.degrees(2 * np.arctan(w / 2 / d435.intrinsics[0])), 69.0)
    np.testing.assert_allclose(rig.depth_range, [0.2, 3.0])
    p = np.array([[0.1, -0.05, 0.8], [0.0, 0.0, 1.0]])
    uv, z = rig.project(p)
    np.testing.assert_allclose(rig.unproject(uv, z), p, atol=1e-12)


def test_sample_rig_jitters_within_a_few_degrees_and_centimetres():
    base = L.CameraRig.default()
    rigs = [cam.sample_rig(np.random.default_rng(i)) for i in range(20)]
    again = cam.sample_rig(np.random.default_rng(3))
    np.testing.assert_array_equal(rigs[3].T_waist_camera, again.T_waist_camera)
    offsets = np.array([r.T_waist_camera[:3, 3] - base.T_waist_camera[:3, 3] for r in rigs])
    assert np.abs(offsets).max() <= 0.02 + 1e-12 and np.abs(offsets).max() > 0.005
    angles = [
        np.degrees(
            np.arccos(
                np.clip((np.trace(base.T_waist_camera[:3, :3].T @ r.T_waist_camera[:3, :3]) - 1) / 2, -1, 1)
            )
        )
        for r in rigs
    ]
    assert 0.5 < max(angles) < 6.0
    focal = np.array([r.intrinsics[0] / base.intrinsics[0] for r in rigs])
    assert np.all(np.abs(focal - 1) <= 0.015 + 1e-12)


def test_template_layout_and_mirror():
    t = L.shoe_template(foot_length=0.27, ankle_height=0.1)
    assert t.shape == (2, 3, 3)
    np.testing.assert_allclose(t[1], t[0] * [1, -1, 1])  # right = left mirrored in y
    for f, side in ((0, 1.0), (1, -1.0)):
        assert t[f, TOE, 0] > t[f, MEDIAL, 0] > 0 and t[f, TOE, 0] > t[f, LATERAL, 0] > 0  # forefoot
        assert side * t[f, LATERAL, 1] > 0.03 and side * t[f, MEDIAL, 1] < -0.03  # outer and inner side
        assert np.all(t[f, :, 2] > -0.1) and np.all(t[f, :, 2] < 0.0)  # on the shoe, above the floor
    # the triangle is wide enough for a well-conditioned 3-marker fit: every side at least 6 cm
    sides = np.linalg.norm(t[0][:, None] - t[0][None], axis=-1)[np.triu_indices(3, 1)]
    assert sides.min() > 0.06, sides
    jittered = L.shoe_template(0.27, 0.1, np.random.default_rng(0), jitter=0.004)
    assert 0 < np.abs(jittered - t).max() <= 0.004
    n = marker_normals()
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0)


def test_standing_feet_show_all_six_markers_to_the_default_rig():
    """The standing calibration needs every marker in view while the wearer stands (paper section 3.2.1)."""
    m = _standing()
    obs = cam.observe(
        m,
        L.shoe_template(),
        L.CameraRig.default(),
        np.random.default_rng(0),
        cam.ObservationNoise.ideal(),
    )
    assert obs.marker_visible.all()


def test_marker_behind_the_other_leg_is_invisible():
    """Swing the left shank across the line of sight to the right toe marker: that marker disappears."""
    rig = L.CameraRig.default()
    template = L.shoe_template()
    m = _standing()
    ideal = cam.ObservationNoise.ideal()
    before = cam.observe(m, template, rig, np.random.default_rng(0), ideal)
    assert before.marker_visible[:, 1, TOE].all()
    T_world_camera = m.T_world_waist[0] @ rig.T_waist_camera
    camera = T_world_camera[:3, 3]
    toe = m.T_world_foot[0, 1, :3, :3] @ template[1, TOE] + m.T_world_foot[0, 1, :3, 3]
    # Knee and ankle of the left leg placed on the sight line at 40 % and 70 % of the way down.
    blocked = SimpleNamespace(**vars(m))
    blocked.legs_world = m.legs_world.copy()
    blocked.legs_world[:, 0, 1] = camera + 0.4 * (toe - camera) + [0.0, 0.0, 0.0]
    blocked.legs_world[:, 0, 2] = camera + 0.7 * (toe - camera)
    after = cam.observe(blocked, template, rig, np.random.default_rng(0), ideal)
    assert not after.marker_visible[:, 1, TOE].any()
    assert not after.in_view[:, 1, TOE].any()
    occluded = cam.leg_occlusion(
        before.markers_ideal.astype(np.float64), np.zeros((4, 2, 3, 3)) + [0.0, 0.0, -5.0], 0.08, 0.055
    )
    assert not occluded.any()  # legs far away hide nothing


def test_facing_depth_and_image_bounds():
    rig = L.CameraRig.default()
    template = L.shoe_template()
    ideal = cam.ObservationNoise.ideal()
    m = _standing(legs=False)
    flipped = SimpleNamespace(**vars(m))
    flipped.T_world_foot = m.T_world_foot.copy()
    flipped.T_world_foot[:, :, :3, :3] = np.diag(
        [1.0, -1.0, -1.0]
    )  # shoe upside down: markers face the floor
    assert not cam.observe(flipped, template, rig, np.random.default_rng(0), ideal).marker_visible.any()
    far = SimpleNamespace(**vars(m))
    far.T_world_foot = m.T_world_foot.copy()
    far.T_world_foot[:, :, 2, 3] = -3.5  # out of depth range (> 3 m below the camera)
    obs = cam.observe(far, template, rig, np.random.default_rng(0), ideal)
    uv, _ = rig.project(obs.markers_ideal.astype(np.float64))
    assert not obs.marker_visible.any() and (uv[..., 1] > 0).all()
    aside = SimpleNamespace(**vars(m))
    aside.T_world_foot = m.T_world_foot.copy()
    aside.T_world_foot[:, :, 1, 3] += 1.5  # far to the left: outside the image
    assert not cam.observe(aside, template, rig, np.random.default_rng(0), ideal).marker_visible.any()


def test_visible_markers_are_in_image_and_depth_range(walk):
    rig = cam.sample_rig(np.random.default_rng(1))
    template = L.shoe_template(walk.subject["foot_length"], walk.subject["ankle_height"])
    obs = cam.observe(walk, template, rig, np.random.default_rng(1))
    vis = obs.marker_visible
    assert vis.dtype == bool and vis.shape == (walk.T_world_waist.shape[0], 2, 3)
    uv, z = rig.project(obs.markers_ideal.astype(np.float64))
    w, h = rig.image_size
    assert np.all((uv[vis] >= 0) & (uv[vis] <= [w - 1, h - 1]))
    assert np.all((z[vis] >= rig.depth_range[0]) & (z[vis] <= rig.depth_range[1]))
    assert np.all(obs.markers[~vis] == 0.0)
    assert not (vis & ~obs.in_view).any()
    # Realistic, not ideal: some frames with all three markers, many with fewer than two.
    counts = vis.sum(-1)
    assert 0.0 < np.mean(counts == 3) < 0.9 and 0.05 < np.mean(counts < 2) < 0.9
    assert np.mean(counts >= 2) > 0.2


def test_random_losses_dropouts_and_bursts(walk):
    rig = L.CameraRig.default()
    template = L.shoe_template(walk.subject["foot_length"], walk.subject["ankle_height"])
    lossy = cam.ObservationNoise(dropout=0.1, burst_rate_hz=1.0, burst_mean_frames=6.0, blur_max_drop=0.0)
    obs = cam.observe(walk, template, rig, np.random.default_rng(5), lossy)
    lost = obs.in_view & ~obs.marker_visible
    frac = lost.sum() / obs.in_view.sum()
    assert 0.12 < frac < 0.4  # 10 % independent plus bursts covering ~20 % of the time
    # Bursts: whole-foot losses lasting several frames while the markers were in view.
    foot_lost = (obs.in_view.any(-1) & ~obs.marker_visible.any(-1))[:, 0]
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], foot_lost.astype(int), [0]]))))[::2]
    assert runs.size and runs.max() >= 5
    ideal = cam.observe(walk, template, rig, np.random.default_rng(5), cam.ObservationNoise.ideal())
    np.testing.assert_array_equal(ideal.marker_visible, ideal.in_view)


def test_depth_noise_grows_with_the_square_of_depth():
    rig = L.CameraRig.default()
    noise = cam.ObservationNoise(
        dropout=0,
        burst_rate_hz=0,
        global_burst_rate_hz=0,
        blur_max_drop=0,
        depth_outlier_prob=0,
        depth_sigma_floor=0,
    )
    template = np.zeros((2, 3, 3)) + [0.0, 0.0, 0.1]  # markers 10 cm above the ankle, facing up
    spreads = []
    for drop in (0.5, 1.5):  # camera-to-marker depth about 0.4 m and 1.4 m
        m = _standing(n=4000, legs=False)
        m.T_world_foot[:, :, 2, 3] = 0.9 - drop - 0.1
        m.T_world_foot[:, :, 0, 3] = 0.18 + 0.05
        obs = cam.observe(m, template, rig, np.random.default_rng(0), noise)
        assert obs.marker_visible.all()
        err = obs.markers[..., 2].astype(np.float64) - obs.markers_ideal[..., 2]
        spreads.append((err.std(), obs.markers_ideal[..., 2].mean()))
    (s1, z1), (s2, z2) = spreads
    assert s2 / s1 == pytest.approx((z2 / z1) ** 2, rel=0.1)
    assert s1 == pytest.approx(noise.depth_sigma_at_1m * z1**2, rel=0.1)


def test_floor_normal_is_world_up_in_the_camera_frame(walk):
    rig = L.CameraRig.default()
    obs = cam.observe(walk, L.shoe_template(), rig, np.random.default_rng(0), cam.ObservationNoise.ideal())
    R_world_camera = (walk.T_world_waist @ rig.T_waist_camera)[:, :3, :3]
    up = np.einsum("tji,j->ti", R_world_camera, [0.0, 0.0, 1.0])
    np.testing.assert_allclose(obs.floor_normal_camera, up, atol=1e-6)
    noisy = cam.observe(walk, L.shoe_template(), rig, np.random.default_rng(0))
    np.testing.assert_allclose(np.linalg.norm(noisy.floor_normal_camera, axis=-1), 1.0, atol=1e-6)
    angle = np.degrees(np.arccos(np.clip(np.sum(noisy.floor_normal_camera * up, -1), -1, 1)))
    assert 0.01 < np.median(angle) < 2.0


@settings(max_examples=15)
@given(st.integers(0, 2**31 - 1))
def test_segment_distance_matches_dense_sampling(seed):
    rng = np.random.default_rng(seed)
    p0, p1, q0, q1 = rng.normal(size=(4, 3))
    s = np.linspace(0, 1, 401)
    a = p0 + s[:, None] * (p1 - p0)
    b = q0 + s[:, None] * (q1 - q0)
    brute = np.linalg.norm(a[:, None] - b[None], axis=-1).min()
    d = cam.segment_distance(p0, p1, q0, q1)
    assert d <= brute + 1e-9 and d == pytest.approx(brute, abs=5e-3)


def test_observe_rejects_bad_shapes():
    m = _standing()
    m.T_world_foot = m.T_world_foot[:, :1]
    with pytest.raises(ValueError, match="T_world_foot"):
        cam.observe(m, L.shoe_template(), L.CameraRig.default(), np.random.default_rng(0))


def test_fitting_the_observed_markers_recovers_the_true_feet():
    """End to end with llt_jax.fit_feet: the template, marker and frame conventions agree."""
    import jax.numpy as jnp

    from llt_jax import fit_feet

    s = simulated.simulate_session(3, 0.5)
    fit = fit_feet(
        jnp.asarray(s["markers"]),
        jnp.asarray(s["marker_visible"]),
        jnp.asarray(s["template"]),
        jnp.asarray(s["floor_normal_camera"]),
    )
    T_world_camera = s["T_world_waist"].astype(np.float64) @ s["T_waist_camera"].astype(np.float64)
    T_camera_foot = np.linalg.inv(T_world_camera)[:, None] @ s["T_world_foot"].astype(np.float64)
    kind = np.asarray(fit.fit_kind)
    err_t = np.linalg.norm(np.asarray(fit.t_camera_foot) - T_camera_foot[..., :3, 3], axis=-1)
    R_err = np.swapaxes(np.asarray(fit.R_camera_foot), -1, -2) @ T_camera_foot[..., :3, :3]
    err_deg = np.degrees(np.arccos(np.clip((np.trace(R_err, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))
    counts = s["marker_visible"].sum(-1)
    assert np.all((kind == 2) == (counts == 3))
    assert np.mean(kind == 1) > 0.15 and np.all(counts[kind == 1] == 2)
    # 3 markers: the full fit is millimetre-exact. 2 markers: the planar fit takes the foot for flat, and the
    # forefoot markers sit ~15 cm ahead of the ankle, so a pitched foot (heel and toe rockers) moves the
    # ankle it reports by centimetres: its known error, and why the layout aims at 3-marker fits.
    for k, max_t, max_deg in ((2, 0.006, 5.0), (1, 0.04, 15.0)):
        sel = kind == k
        assert sel.any()
        assert np.median(err_t[sel]) < max_t and np.median(err_deg[sel]) < max_deg, (k, np.median(err_t[sel]))


def test_intrinsics_named_round_trip_and_checked():
    rig = L.CameraRig.default()
    k = rig.pinhole
    assert isinstance(k, L.camera.Intrinsics) and k.fx > 0 and k.cx == rig.intrinsics[2]
    np.testing.assert_array_equal(k.as_array(), rig.intrinsics)  # files keep the (4,) array
    assert L.camera.Intrinsics.of(rig.intrinsics.astype(np.float32)) == L.camera.Intrinsics.of(
        k.as_array(np.float32)
    )
    p = np.array([[0.1, -0.2, 1.3], [0.0, 0.05, 0.4]])
    for a, b in zip(L.camera.project(p, k), L.camera.project(p, rig.intrinsics), strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="session intrinsics: intrinsics must be 4 finite numbers"):
        L.camera.Intrinsics.of([600.0, 0.0, 320.0, 240.0], "session intrinsics")
