"""Labels and their integration are exact inverses (DESIGN.md, "Labels")."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import llt_jax as L
from kinematics import geometry as geo


def _walk(T: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    yaw = np.cumsum(rng.normal(0.0, 0.05, T))
    yaw[5] += 3.5  # a jump across the +-pi seam must not break the labels
    p = np.cumsum(rng.normal(0.0, 0.04, (T, 2)), axis=0)
    T_world_waist = np.zeros((T, 4, 4))
    T_world_waist[:, :3, :3] = np.asarray(geo.rot_z(yaw))
    T_world_waist[:, :2, 3] = p
    T_world_waist[:, 2, 3] = 0.95
    T_world_waist[:, 3, 3] = 1.0
    return T_world_waist


@pytest.mark.parametrize("batch", [(), (1,), (3, 2)])
def test_integrating_labels_gives_the_trajectory_back(batch):
    T = 120
    poses = np.stack([_walk(T, s) for s in range(int(np.prod(batch, dtype=int)))]).reshape(*batch, T, 4, 4)
    labels, valid = L.labels_from_trajectory(jnp.asarray(poses, jnp.float32), 1.0 / 25.0)
    assert labels.shape == (*batch, T, 3) and valid.shape == (*batch, T)
    assert not bool(valid[..., -1].any()) and bool(valid[..., :-1].all())
    p0 = poses[..., 0, :2, 3]
    yaw0 = np.arctan2(poses[..., 0, 1, 0], poses[..., 0, 0, 0])
    positions, yaw = L.integrate_labels(labels[..., :-1, :], 1.0 / 25.0, p0=p0, yaw0=yaw0)
    np.testing.assert_allclose(positions, poses[..., :2, 3], atol=1e-5)
    true_yaw = np.arctan2(poses[..., 1, 0], poses[..., 0, 0])
    np.testing.assert_allclose(np.asarray(geo.wrap_angle(yaw - true_yaw)), 0.0, atol=1e-5)


def test_per_frame_time_steps_for_dropped_frames():
    poses = _walk(60, 7)
    dt = np.full(59, 0.04)
    dt[10:13] = 0.12  # gaps in the timestamps
    labels, _ = L.labels_from_trajectory(poses, dt)
    positions, _ = L.integrate_labels(
        labels[:-1], dt, p0=poses[0, :2, 3], yaw0=np.arctan2(poses[0, 1, 0], poses[0, 0, 0])
    )
    np.testing.assert_allclose(positions, poses[:, :2, 3], atol=1e-9)


def test_straight_walk_labels_are_forward_speed():
    T, fps, speed = 50, 25.0, 1.2
    yaw0 = 0.7
    t = np.arange(T) / fps
    poses = np.tile(np.eye(4), (T, 1, 1))
    poses[:, :3, :3] = np.asarray(geo.rot_z(np.full(T, yaw0)))
    poses[:, 0, 3] = speed * t * np.cos(yaw0)
    poses[:, 1, 3] = speed * t * np.sin(yaw0)
    labels, _ = L.labels_from_trajectory(poses, 1.0 / fps)
    np.testing.assert_allclose(labels[:-1], np.tile([speed, 0.0, 0.0], (T - 1, 1)), atol=1e-9)


def test_integration_gradient_matches_finite_differences():
    rng = np.random.default_rng(3)
    labels = rng.normal(0.0, [1.0, 0.2, 0.05], (30, 3))

    def end_point(lab):
        positions, yaw = L.integrate_labels(lab, 0.04)
        return positions[-1, 0] + 2.0 * positions[-1, 1] + yaw[-1]

    grad = jax.grad(end_point)(labels)
    eps = 1e-6
    for idx in [(0, 0), (5, 1), (17, 2), (29, 0)]:
        bump = np.zeros_like(labels)
        bump[idx] = eps
        fd = (end_point(labels + bump) - end_point(labels - bump)) / (2 * eps)
        np.testing.assert_allclose(grad[idx], fd, rtol=1e-6, atol=1e-8)


def test_smoothed_heading_removes_stride_sway():
    T, fps = 250, 25.0
    t = np.arange(T) / fps
    sway = np.deg2rad(8.0) * np.sin(2 * np.pi * t / 1.1)  # one gait cycle of 1.1 s
    poses = np.tile(np.eye(4), (T, 1, 1))
    poses[:, :3, :3] = np.asarray(geo.rot_z(sway))
    poses[:, 0, 3] = 1.0 * t
    raw, _ = L.labels_from_trajectory(poses, 1 / fps)
    smooth, _ = L.labels_from_trajectory(poses, 1 / fps, smoothing_window=int(round(1.1 * fps)))
    core = slice(30, T - 30)
    assert np.abs(raw[core, 2]).max() > 5 * np.abs(smooth[core, 2]).max()
