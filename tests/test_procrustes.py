"""Rigid fits of the shoe markers: recovery, noise against scipy, planar fit, degenerate input,
equivariance, gradients, calibration."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import llt_jax as L
from kinematics import geometry as geo

UP_CAMERA = np.array([0.0, -0.94, -0.34], np.float32)  # camera pitched down: up is -y and a bit -z
UP_CAMERA /= np.linalg.norm(UP_CAMERA)


def shoe_template() -> np.ndarray:
    """Markers 0 toe, 1 lateral, 2 heel; left and right mirrored in y."""
    left = np.array([[0.13, 0.01, 0.02], [0.05, 0.045, 0.03], [-0.06, 0.0, 0.05]], np.float32)
    right = left * np.array([1.0, -1.0, 1.0], np.float32)
    return np.stack([left, right])


def random_rigid(rng, batch):
    R = Rotation.random(int(np.prod(batch, dtype=int)) * 2, random_state=rng.integers(1 << 31)).as_matrix()
    R = R.reshape(*batch, 2, 3, 3)
    t = rng.normal(0.0, 0.5, (*batch, 2, 3)) + np.array([0.0, 0.3, 0.8])
    return R, t


def apply(R, t, template):
    template = np.broadcast_to(template, R.shape[:-2] + (3, 3))
    return np.einsum("...ij,...kj->...ki", R, template) + t[..., None, :]


def angle(Ra, Rb):
    """Geodesic angle between rotations; the chordal form stays accurate near zero (arccos of the
    trace does not: float32 rounding alone reads as 3e-4 rad there)."""
    chord = np.linalg.norm(np.asarray(Ra, np.float64) - np.asarray(Rb, np.float64), axis=(-2, -1))
    return 2.0 * np.arcsin(np.clip(chord / (2.0 * np.sqrt(2.0)), 0.0, 1.0))


@pytest.mark.parametrize("batch", [(), (1,), (3, 4)])
def test_exact_markers_give_the_motion_back_in_float32(batch):
    rng = np.random.default_rng(len(batch))
    template = shoe_template()
    R, t = random_rigid(rng, batch)
    markers = apply(R, t, template).astype(np.float32)
    fit = L.fit_feet(markers, np.ones((*batch, 2, 3), bool), template, UP_CAMERA)
    assert fit.R_camera_foot.shape == (*batch, 2, 3, 3) and fit.R_camera_foot.dtype == jnp.float32
    assert fit.t_camera_foot.shape == (*batch, 2, 3)
    assert fit.fit_kind.shape == (*batch, 2) and fit.fit_kind.dtype == jnp.int8
    assert np.all(np.asarray(fit.fit_kind) == 2)
    np.testing.assert_allclose(fit.R_camera_foot, R, atol=1e-5)
    np.testing.assert_allclose(fit.t_camera_foot, t, atol=1e-5)
    assert float(jnp.max(fit.rms_residual)) < 1e-5


@given(seed=st.integers(0, 2**31 - 1), spread=st.floats(0.03, 0.2))
def test_random_templates_are_recovered(seed, spread):
    rng = np.random.default_rng(seed)
    template = rng.normal(0.0, spread, (2, 3, 3)).astype(np.float32)
    # keep well-conditioned triangles (height >= 20 % of the longest edge): the degenerate ones are
    # tested separately below
    for f in range(2):
        p = template[f].astype(np.float64)
        e = [np.linalg.norm(p[i] - p[j]) for i, j in ((0, 1), (0, 2), (1, 2))]
        h = np.linalg.norm(np.cross(p[1] - p[0], p[2] - p[0])) / max(e)
        if h < 0.2 * max(e) or min(e) < 0.02:
            return
    R, t = random_rigid(rng, (20,))
    markers = apply(R, t, template).astype(np.float32)
    fit = L.fit_feet(markers, np.ones((20, 2, 3), bool), template, UP_CAMERA)
    assert np.all(np.asarray(fit.fit_kind) == 2)
    np.testing.assert_allclose(fit.R_camera_foot, R, atol=2e-5)
    np.testing.assert_allclose(fit.t_camera_foot, t, atol=2e-5)


def test_noisy_markers_are_no_worse_than_scipy_align_vectors():
    rng = np.random.default_rng(11)
    template = shoe_template()
    n = 2000
    R, t = random_rigid(rng, (n,))
    markers = apply(R, t, template) + rng.normal(0.0, 0.002, (n, 2, 3, 3))
    fit = L.fit_feet(markers.astype(np.float32), np.ones((n, 2, 3), bool), template, UP_CAMERA)
    ours = angle(np.asarray(fit.R_camera_foot, np.float64), R)
    theirs = np.empty((n, 2))
    for i in range(n):
        for f in range(2):
            a = template[f] - template[f].mean(0)
            b = markers[i, f] - markers[i, f].mean(0)
            est, _ = Rotation.align_vectors(b, a)
            theirs[i, f] = angle(est.as_matrix(), R[i, f])
    assert np.median(ours) <= np.median(theirs) * 1.001 + 1e-6, (np.median(ours), np.median(theirs))
    assert np.mean(ours) <= np.mean(theirs) * 1.001 + 1e-6


def test_reflected_markers_still_give_a_proper_rotation():
    template = shoe_template()
    mirrored = template * np.array([1.0, 1.0, -1.0], np.float32)  # a mirror image of each shoe
    tetra = np.concatenate([template, mirrored], axis=1)  # not used by the fit; just a sanity check
    assert tetra.shape == (2, 6, 3)
    markers = mirrored + np.array([0.0, 0.2, 0.9], np.float32)
    fit = L.fit_feet(markers, np.ones((2, 3), bool), template, UP_CAMERA)
    R = np.asarray(fit.R_camera_foot, np.float64)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-5)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-5)
    # three coplanar points: a reflection is a rotation by pi about an axis in their plane, so the best
    # proper rotation maps them exactly
    assert float(jnp.max(fit.rms_residual)) < 1e-5


def _planar_motion(rng, n):
    """Foot poses on the floor plane of the camera: flat (z = up), any yaw, any height."""
    F = np.asarray(geo.floor_frame(UP_CAMERA), np.float64)
    yaw = rng.uniform(-np.pi, np.pi, (n, 2))
    Rz = np.asarray(geo.rot_z(yaw), np.float64)
    R = F @ Rz
    t = rng.normal(0.0, 0.3, (n, 2, 3)) + np.array([0.0, 0.5, 0.6])
    return R, t, yaw


@pytest.mark.parametrize("hidden", [0, 1, 2])
def test_planar_fit_recovers_yaw_and_translation_of_planar_motion(hidden):
    rng = np.random.default_rng(hidden)
    template = shoe_template()
    R, t, _ = _planar_motion(rng, 20)
    markers = apply(R, t, template).astype(np.float32)
    visible = np.ones((20, 2, 3), bool)
    visible[..., hidden] = False
    markers[..., hidden, :] = np.nan  # hidden values must not matter
    fit = L.fit_feet(markers, visible, template, UP_CAMERA)
    assert np.all(np.asarray(fit.fit_kind) == 1)
    np.testing.assert_allclose(fit.R_camera_foot, R, atol=2e-5)
    np.testing.assert_allclose(fit.t_camera_foot, t, atol=2e-5)


def test_planar_fit_keeps_the_foot_flat_when_it_is_tilted():
    rng = np.random.default_rng(5)
    template = shoe_template()
    R, t, yaw = _planar_motion(rng, 20)
    # pitch the real foot by 10 degrees about its own y axis: the planar fit leaves pitch and roll at the
    # template's (flat) and still finds the yaw
    pitch = Rotation.from_euler("y", 10, degrees=True).as_matrix()
    markers = apply(R @ pitch, t, template).astype(np.float32)
    visible = np.ones((20, 2, 3), bool)
    visible[..., 1] = False
    fit = L.fit_feet(markers, visible, template, UP_CAMERA)
    assert np.all(np.asarray(fit.fit_kind) == 1)
    Rf = np.asarray(fit.R_camera_foot, np.float64)
    np.testing.assert_allclose(Rf[..., :, 2], np.broadcast_to(UP_CAMERA, Rf.shape[:-1]), atol=1e-5)
    F = np.asarray(geo.floor_frame(UP_CAMERA), np.float64)
    fitted_yaw = np.asarray(geo.yaw_of(np.swapaxes(F, -1, -2) @ Rf))
    np.testing.assert_allclose(np.asarray(geo.wrap_angle(fitted_yaw - yaw)), 0.0, atol=0.01)


def _bad_cases():
    template = shoe_template()
    base = apply(
        np.broadcast_to(np.eye(3), (2, 3, 3)), np.array([[0.1, 0.3, 0.8], [-0.1, 0.3, 0.8]]), template
    )
    base = base.astype(np.float32)
    vis = np.ones((2, 3), bool)
    cases = {}
    one = vis.copy()
    one[0, 1:] = False
    cases["one marker"] = (base, one)
    none = vis.copy()
    none[0] = False
    cases["no marker"] = (base, none)
    nan = base.copy()
    nan[0, 1, 0] = np.nan
    cases["nan coordinate"] = (nan, vis)
    inf = base.copy()
    inf[0, 2, 2] = np.inf
    cases["inf coordinate"] = (inf, vis)
    coincident = base.copy()
    coincident[0, 1] = coincident[0, 0]
    cases["coincident three"] = (coincident, vis)
    two = vis.copy()
    two[0, 2] = False
    coincident2 = base.copy()
    coincident2[0, 1] = coincident2[0, 0] + 1e-4
    cases["coincident two"] = (coincident2, two)
    collinear = base.copy()
    collinear[0, 1] = 0.5 * (collinear[0, 0] + collinear[0, 2])
    cases["collinear"] = (collinear, vis)
    far = base.copy()
    far[0, 1] += np.array([0.0, 0.0, 0.2], np.float32)  # 20 cm off the shoe
    cases["implausible marker"] = (far, vis)
    far2 = base.copy()
    far2[0, 0] += np.array([0.3, 0.0, 0.0], np.float32)
    cases["implausible pair"] = (far2, two)
    return cases


def test_degenerate_and_bad_input_is_invisible_with_finite_values_and_gradients():
    cases = _bad_cases()
    names = list(cases)
    markers = np.stack([cases[n][0] for n in names])  # one batch: one compilation for all cases
    visible = np.stack([cases[n][1] for n in names])
    template = shoe_template()
    fit = L.fit_feet(markers, visible, template, UP_CAMERA)
    for i, name in enumerate(names):
        assert int(fit.fit_kind[i, 0]) == 0, name
        assert int(fit.fit_kind[i, 1]) == 2, f"{name}: the other foot is unaffected"
    for leaf in fit[:2] + fit[3:]:
        assert np.all(np.isfinite(np.asarray(leaf)))

    def loss(m):
        f = L.fit_feet(m, visible, template, UP_CAMERA)
        coeff = jnp.broadcast_to(jnp.arange(9.0).reshape(3, 3), f.R_camera_foot.shape)
        return jnp.sum(f.R_camera_foot**2 * coeff) + jnp.sum(f.t_camera_foot)

    grad = np.asarray(jax.grad(loss)(jnp.asarray(markers)))
    for i, name in enumerate(names):
        assert np.all(np.isfinite(grad[i])), name


def test_gradients_are_finite_and_match_finite_differences():
    rng = np.random.default_rng(2)
    template = shoe_template().astype(np.float64)
    R, t = random_rigid(rng, ())
    markers = apply(R, t, template) + rng.normal(0.0, 0.002, (2, 3, 3))
    visible = np.array([[True, True, True], [True, False, True]])  # a 3D fit and a planar fit
    weights = np.ones((2, 3))

    def f(m):
        fit = L.fit_feet(m, visible, template, UP_CAMERA.astype(np.float64), weights)
        coeff = jnp.broadcast_to(jnp.sin(jnp.arange(9.0).reshape(3, 3)), fit.R_camera_foot.shape)
        return jnp.sum(coeff * fit.R_camera_foot) + jnp.sum(fit.t_camera_foot**2)

    m = jnp.asarray(markers, jnp.float64)
    grad = np.asarray(jax.grad(f)(m))
    assert np.all(np.isfinite(grad))
    eps = 1e-6
    for idx in [(0, 0, 0), (0, 1, 2), (0, 2, 1), (1, 0, 1), (1, 2, 2)]:
        d = np.zeros_like(markers)
        d[idx] = eps
        fd = (f(m + d) - f(m - d)) / (2 * eps)
        np.testing.assert_allclose(grad[idx], fd, rtol=1e-4, atol=1e-6)
    assert np.all(grad[1, 1] == 0.0), "a hidden marker has no influence"


def test_equivariance_under_a_common_rigid_motion():
    rng = np.random.default_rng(9)
    template = shoe_template()
    R, t = random_rigid(rng, (20,))
    markers = apply(R, t, template) + rng.normal(0.0, 0.003, (20, 2, 3, 3))
    G = Rotation.random(random_state=4).as_matrix()
    g = np.array([0.3, -0.2, 0.5])
    vis = np.ones((20, 2, 3), bool)
    vis[3, 0, 1] = False  # one planar fit too: the floor normal moves with the camera
    fit = L.fit_feet(markers.astype(np.float32), vis, template, UP_CAMERA)
    moved = np.einsum("ij,...j->...i", G, markers) + g
    fit_moved = L.fit_feet(moved.astype(np.float32), vis, template, (G @ UP_CAMERA).astype(np.float32))
    np.testing.assert_array_equal(fit.fit_kind, fit_moved.fit_kind)
    expected_R = np.einsum("ij,...jk->...ik", G, np.asarray(fit.R_camera_foot, np.float64))
    expected_t = np.einsum("ij,...j->...i", G, np.asarray(fit.t_camera_foot, np.float64)) + g
    np.testing.assert_allclose(fit_moved.R_camera_foot, expected_R, atol=3e-5)
    np.testing.assert_allclose(fit_moved.t_camera_foot, expected_t, atol=3e-5)


def test_weighted_fit_matches_scipy_weighted_alignment():
    rng = np.random.default_rng(1)
    template = shoe_template()
    R, t = random_rigid(rng, (20,))
    markers = apply(R, t, template) + rng.normal(0.0, 0.004, (20, 2, 3, 3))
    w = rng.uniform(0.2, 3.0, (20, 2, 3))
    fit = L.fit_feet(
        markers.astype(np.float32), np.ones((20, 2, 3), bool), template, UP_CAMERA, w.astype(np.float32)
    )
    for i in range(20):
        for f in range(2):
            wi = w[i, f] / w[i, f].sum()
            a = template[f] - wi @ template[f]
            b = markers[i, f] - wi @ markers[i, f]
            est, _ = Rotation.align_vectors(b, a, weights=w[i, f])
            assert angle(np.asarray(fit.R_camera_foot[i, f]), est.as_matrix()) < 1e-4
            expected_t = wi @ markers[i, f] - est.as_matrix() @ (wi @ template[f])
            np.testing.assert_allclose(fit.t_camera_foot[i, f], expected_t, atol=1e-5)


def test_features_are_zero_where_invisible_and_in_the_floor_frame_on_request():
    template = shoe_template()
    markers, vis = _bad_cases()["one marker"]
    fit = L.fit_feet(markers, vis, template, UP_CAMERA)
    feats, visible = L.features_from_fit(fit)
    assert feats.shape == (2, 9) and visible.tolist() == [False, True]
    assert np.all(np.asarray(feats[0]) == 0.0)
    np.testing.assert_allclose(feats[1, :3], fit.t_camera_foot[1])
    np.testing.assert_allclose(geo.matrix_from_rot6d(feats[1, 3:]), fit.R_camera_foot[1], atol=1e-6)
    floor_feats, _ = L.features_from_fit(fit, UP_CAMERA)
    F = np.asarray(geo.floor_frame(UP_CAMERA))
    np.testing.assert_allclose(floor_feats[1, :3], F.T @ np.asarray(fit.t_camera_foot[1]), atol=1e-6)


def test_calibrate_template_from_a_standing_segment_with_missing_frames():
    rng = np.random.default_rng(3)
    template = L.shoe_template()  # the nominal shoe of the default layout: the ankle is where it puts it
    F = np.asarray(geo.floor_frame(UP_CAMERA), np.float64)
    yaw = np.array([0.15, -0.1])
    R = F @ np.asarray(geo.rot_z(yaw), np.float64)
    t = np.array([[0.1, 0.45, 0.55], [-0.12, 0.45, 0.55]])
    T = 60
    markers = apply(np.broadcast_to(R, (T, 2, 3, 3)), np.broadcast_to(t, (T, 2, 3)), template)
    markers = markers + rng.normal(0.0, 0.002, markers.shape)
    visible = rng.random((T, 2, 3)) > 0.2  # a fifth of the observations missing
    markers[~visible] = np.nan
    markers[5, 0, 0] += 0.3  # one outlier frame
    cal = L.calibrate_template(markers, visible, UP_CAMERA)
    np.testing.assert_allclose(cal.template, template, atol=2e-3)
    np.testing.assert_allclose(cal.T_camera_foot[:, :3, :3], R, atol=0.02)
    np.testing.assert_allclose(cal.T_camera_foot[:, :3, 3], t, atol=3e-3)
    assert cal.frames_used.shape == (2, 3)
    # a real shoe differs from the nominal one: the template keeps the measured marker distances exactly
    jittered = L.shoe_template(rng=np.random.default_rng(4), jitter=0.01)
    still = apply(np.broadcast_to(R, (10, 2, 3, 3)), np.broadcast_to(t, (10, 2, 3)), jittered)
    cal = L.calibrate_template(still, np.ones((10, 2, 3), bool), UP_CAMERA)
    dist = lambda x: np.linalg.norm(np.asarray(x)[:, :, None] - np.asarray(x)[:, None], axis=-1)  # noqa: E731
    np.testing.assert_allclose(dist(cal.template), dist(jittered), atol=1e-5)
    np.testing.assert_allclose(cal.template[..., 2], jittered[..., 2], atol=0.012)  # flat: heights kept


def test_calibrate_template_names_the_marker_that_was_never_seen():
    markers = np.zeros((10, 2, 3, 3), np.float32)
    visible = np.ones((10, 2, 3), bool)
    visible[:, 1, 2] = False
    with pytest.raises(ValueError, match="right foot marker 2"):
        L.calibrate_template(markers, visible, UP_CAMERA)


def test_no_recompilation_for_calls_of_the_same_shape():
    template = shoe_template()
    rng = np.random.default_rng(0)
    fit_feet = L.fit_feet
    before = fit_feet._cache_size()
    for _ in range(3):
        m = rng.normal(0.0, 0.1, (20, 2, 3, 3)).astype(np.float32)
        fit_feet(m, np.ones((20, 2, 3), bool), template, UP_CAMERA)
    assert fit_feet._cache_size() - before <= 1


def test_calibration_from_walking_frames_where_a_marker_was_hidden_while_standing():
    """Walking frames with all three markers of a shoe give the template when standing cannot."""
    from llt_jax._procrustes import calibrate_template_walking
    from training.sim.observe import ObservationNoise, observe, sample_rig
    from training.sim.simulator import simulate_motion

    rng = np.random.default_rng(0)
    walk = simulate_motion(np.random.default_rng(3), 0.5, 30.0)
    template = L.shoe_template(walk.subject["foot_length"], walk.subject["ankle_height"], rng)
    obs = observe(walk, template, sample_rig(rng), rng, ObservationNoise())
    visible = obs.marker_visible.copy()
    visible[:30, 1, 2] = False  # the right lateral marker hidden for the first second (standing)
    with pytest.raises(ValueError, match="right foot marker 2"):
        L.calibrate_template(obs.markers[:30], visible[:30], obs.floor_normal_camera[:30])
    cal = calibrate_template_walking(obs.markers, visible, obs.floor_normal_camera)
    dist = lambda t: np.linalg.norm(np.asarray(t)[:, :, None] - np.asarray(t)[:, None], axis=-1)  # noqa: E731
    np.testing.assert_allclose(dist(cal.template), dist(template), atol=2e-3)  # rigid: the distances
    np.testing.assert_allclose(cal.template, template, atol=8e-3)  # the ankle from the nominal shoe
    assert np.all(np.asarray(cal.frames_used) >= 10)
    few = np.zeros_like(visible)
    few[:5] = True
    with pytest.raises(ValueError, match="left shoe's three markers were seen together in 5"):
        calibrate_template_walking(obs.markers, few, obs.floor_normal_camera)
