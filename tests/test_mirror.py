"""Left-right mirroring (training.data.mirror): the label law, swapped sides and classes, an involution."""

from __future__ import annotations

import numpy as np

import llt_jax as L
from llt_jax._metrics import TURN_LEFT, TURN_RIGHT
from training.data.mirror import mirror_motion
from training.sim.simulator import simulate_motion


def _walk():
    return simulate_motion(np.random.default_rng(5), 0.5, 25.0)


def test_mirrored_labels_are_the_original_with_left_negated():
    walk = _walk()
    mirrored = mirror_motion(walk)
    dt = 1.0 / walk.fps
    labels, valid = L.labels_from_trajectory(walk.T_world_waist, dt)
    labels_m, valid_m = L.labels_from_trajectory(mirrored.T_world_waist, dt)
    np.testing.assert_array_equal(valid, valid_m)
    np.testing.assert_allclose(labels_m[..., 0], labels[..., 0], atol=1e-9)
    np.testing.assert_allclose(labels_m[..., 1], -np.asarray(labels[..., 1]), atol=1e-9)
    np.testing.assert_allclose(labels_m[..., 2], -np.asarray(labels[..., 2]), atol=1e-9)
    assert np.abs(labels[..., 2]).max() > 0.01  # the walk turns, so the law is not trivially met


def test_feet_swap_sides_and_stay_proper_rotations():
    walk = _walk()
    mirrored = mirror_motion(walk)
    R = mirrored.T_world_foot[..., :3, :3]
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    # the mirrored left foot is the reflected right foot
    np.testing.assert_allclose(mirrored.T_world_foot[:, 0, :3, 3], walk.T_world_foot[:, 1, :3, 3] * [1, -1, 1])
    np.testing.assert_allclose(mirrored.legs_world[:, 1], walk.legs_world[:, 0] * [1, -1, 1])
    # in the waist frame the left foot stays on the left (+y)
    T_waist_foot = np.linalg.inv(mirrored.T_world_waist)[:, None] @ mirrored.T_world_foot
    assert np.mean(T_waist_foot[:, 0, 1, 3] > T_waist_foot[:, 1, 1, 3]) > 0.95
    seg, seg_m = walk.segment, mirrored.segment
    assert np.all(seg_m[seg == TURN_LEFT] == TURN_RIGHT) and np.all(seg_m[seg == TURN_RIGHT] == TURN_LEFT)


def test_mirroring_twice_gives_the_motion_back():
    walk = _walk()
    twice = mirror_motion(mirror_motion(walk))
    for name in ("T_world_waist", "T_world_foot", "legs_world", "segment"):
        np.testing.assert_array_equal(getattr(twice, name), getattr(walk, name))
