"""Body-size calibration, invisible-foot extrapolation, and the avatar's BVH export and rendering."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import kinematics as kin

SK = kin.template_skeleton()


def _walk_angles(key, n):
    """Untwisted, walking-like angles; a third of the frames with the knee straight (stance)."""
    cols = []
    for k in jax.random.split(jax.random.key(key), 2):
        ks = jax.random.split(k, 5)
        flex = jax.random.uniform(ks[0], (n,), minval=-0.4, maxval=0.7)
        abd = jax.random.uniform(ks[1], (n,), minval=-0.1, maxval=0.2)
        knee = jax.random.uniform(ks[2], (n,), minval=0.0, maxval=1.2) * (
            jax.random.uniform(ks[4], (n,)) > 0.3
        )
        ankle = jax.random.uniform(ks[3], (n,), minval=-0.4, maxval=0.3)
        zero = jnp.zeros(n)
        cols.append(jnp.stack([zero, abd, flex, knee, ankle, zero], -1))
    return jnp.concatenate(cols, -1).astype(jnp.float32)


def test_calibration_recovers_a_simulated_subject():
    subject = kin.template_skeleton(kin.BodyDims(leg_length=0.80, hip_width=0.20, foot_length=0.25))
    g = kin.leg_geometry(subject)
    truth = kin.LegGeometry(
        g.hip_offset + jnp.asarray([[0.02, 0.0, 0.01], [0.02, -0.005, 0.01]], jnp.float32),
        g.thigh_length * jnp.asarray([1.0, 0.99], jnp.float32),
        g.shank_length * jnp.asarray([1.0, 0.99], jnp.float32),
    )
    subject = kin.with_leg_geometry(subject, truth)
    observed = kin.foot_poses(subject, _walk_angles(0, 64))
    start = kin.template_skeleton()  # 5-6 cm longer legs, 2 cm narrower hips, hips 2 cm off in x and z
    cal = kin.calibrate_body(start, observed)
    before = np.abs(np.asarray(kin.leg_geometry(start).hip_offset - truth.hip_offset)).max()
    err_hip = np.abs(np.asarray(cal.geometry.hip_offset - truth.hip_offset)).max()
    leg = lambda geo: np.asarray(geo.thigh_length + geo.shank_length)  # noqa: E731
    err_leg = np.abs(leg(cal.geometry) - leg(truth)).max()
    assert before > 0.015
    assert err_hip < 0.006, err_hip  # metres
    assert err_leg < 0.006, err_leg
    assert float(cal.loss[-1]) < 0.2 * float(cal.loss[0])
    # The fitted body reproduces the observed feet.
    dp, _ = kin.pose_error(cal.skeleton, kin.solve_ik(cal.skeleton, observed), observed)
    assert float(dp.max()) < 2e-3


def test_extrapolation_follows_then_decays_to_neutral():
    neutral = kin.foot_poses(SK, SK.q_neutral)
    fps, n = 30.0, 90
    t = np.arange(n) / fps
    q = np.zeros((n, SK.n_joints), np.float32)
    q[:, SK.joint_index("left_hip_flexion")] = 0.6 * t  # the left foot swings forward steadily
    observed = kin.foot_poses(SK, jnp.asarray(q))
    visible = np.ones((n, 2), bool)
    visible[30:, 0] = False
    out = np.asarray(kin.extrapolate_feet(observed, visible, fps, neutral))
    assert np.isfinite(out).all()
    np.testing.assert_array_equal(out[visible[:, 0], 0], np.asarray(observed)[visible[:, 0], 0])
    np.testing.assert_array_equal(out[:, 1], np.asarray(observed)[:, 1])
    # Just after it disappears the foot keeps moving along the regression line (no freeze, no jump).
    step = np.linalg.norm(out[30, 0, :3, 3] - out[29, 0, :3, 3])
    true_step = np.linalg.norm(np.asarray(observed)[30, 0, :3, 3] - np.asarray(observed)[29, 0, :3, 3])
    assert 0.5 * true_step < step < 1.5 * true_step
    np.testing.assert_allclose(
        out[33, 0, :3, 3], np.asarray(observed)[33, 0, :3, 3], atol=1e-2
    )  # an arc, not a line
    # Bounded, then back to the neutral stance; the motion is continuous all along.
    jumps = np.linalg.norm(np.diff(out[:, 0, :3, 3], axis=0), axis=-1)
    assert jumps.max() < 3 * true_step
    np.testing.assert_allclose(out[-1, 0], np.asarray(neutral)[0], atol=0.02)
    R = out[:, 0, :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-5)


def test_extrapolation_without_history_uses_neutral():
    neutral = kin.foot_poses(SK, SK.q_neutral)
    observed = jnp.broadcast_to(neutral, (5, 2, 4, 4)) + 0.5
    out = kin.extrapolate_feet(observed, np.zeros((5, 2), bool), 30.0, neutral)
    np.testing.assert_allclose(out, np.broadcast_to(neutral, (5, 2, 4, 4)), atol=1e-6)
    with pytest.raises(ValueError, match="visible"):
        kin.extrapolate_feet(observed, np.zeros((4, 2), bool), 30.0, neutral)


def _walk_trajectory(n, fps):
    t = np.arange(n) / fps
    q = np.zeros((n, SK.n_joints))
    phase = 2 * np.pi * 1.0 * t
    for side, leg in enumerate(SK.legs):
        s = np.sin(phase + np.pi * side)
        q[:, leg[2]] = 0.35 * s
        q[:, leg[3]] = 0.5 * np.clip(np.sin(phase + np.pi * side + 1.0), 0, None)
    T = np.tile(np.eye(4), (n, 1, 1))
    yaw = 0.4 * t
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = np.cos(yaw), -np.sin(yaw), np.sin(yaw), np.cos(yaw)
    T[:, 0, 3], T[:, 1, 3], T[:, 2, 3] = 1.1 * t, 0.1 * t**2, 1.03
    return q, T


def test_avatar_bvh_round_trip(tmp_path):
    """Export, read back with the project's BVH reader: the trunk and the feet come back."""
    fps = 30.0
    q, T_world_waist = _walk_trajectory(40, fps)
    path = kin.export_avatar_bvh(tmp_path / "walk.bvh", SK, q, T_world_waist, fps)
    clip = kin.read_bvh(path)
    assert clip.num_frames == 40 and clip.fps == fps
    R, t = kin.bvh_local_poses(clip)
    T_file, _ = kin.bvh_forward_kinematics(clip.skeleton, R, t)
    to_ours = kin.M_FILE_FROM_OURS.T / 100.0  # centimetres, Y-up file axes -> metres, our axes
    np.testing.assert_allclose(T_file[:, 0, :3, 3] @ to_ours.T, T_world_waist[:, :3, 3], atol=1e-5)
    M = kin.M_FILE_FROM_OURS
    np.testing.assert_allclose(M.T @ T_file[:, 0, :3, :3] @ M, T_world_waist[:, :3, :3], atol=1e-5)
    feet = np.asarray(kin.foot_poses(SK, jnp.asarray(q)))
    for e, name in enumerate(("LeftFoot", "RightFoot")):
        p = T_file[:, clip.skeleton.index(name), :3, 3] @ to_ours.T
        expected = (
            np.einsum("fab,fb->fa", T_world_waist[:, :3, :3], feet[:, e, :3, 3]) + T_world_waist[:, :3, 3]
        )
        np.testing.assert_allclose(p, expected, atol=1e-5)
    assert "Head" in clip.skeleton.names  # the rigid upper body is there


def test_stick_figure_gif(tmp_path):
    q, T_world_waist = _walk_trajectory(6, 30.0)
    out = kin.render_stick_figure(tmp_path / "walk.gif", SK, q, T_world_waist, 30.0, dpi=40)
    from PIL import Image

    with Image.open(out) as im:
        assert im.n_frames == 6
    with pytest.raises(ValueError, match=".png"):
        kin.render_stick_figure(tmp_path / "walk.png", SK, q, T_world_waist, 30.0)
