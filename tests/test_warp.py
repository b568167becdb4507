"""Time warping and body-size retargeting (training.data.warp): label laws, cadence, the import's copies."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_bvh_import import write_walk

import llt_jax as L
from kinematics import read_bvh
from training.data import warp
from training.data.bvh.batch import import_files, session_from_bvh
from training.data.bvh.motion import motion_from_clip
from training.sim.simulator import simulate_motion


def _labels(T, dt):
    labels, valid = L.labels_from_trajectory(T, dt)
    return np.asarray(labels), np.asarray(valid)


def test_time_warp_keeps_the_poses_and_scales_the_speeds(tmp_path):
    clip = read_bvh(write_walk(tmp_path / "walk.bvh", fps=60))
    k = 1.12
    warped = motion_from_clip(warp.time_warp_clip(clip, k), fps=30.0)
    same_poses = motion_from_clip(clip, fps=30.0 / k)  # the original clip sampled at the same poses
    assert warped.num_frames == same_poses.num_frames
    # the same poses up to the rounding of the resampling times (float64)
    np.testing.assert_allclose(warped.T_world_waist, same_poses.T_world_waist, atol=1e-5)
    np.testing.assert_allclose(warped.T_world_foot, same_poses.T_world_foot, atol=1e-5)
    lw, vw = _labels(warped.T_world_waist, 1.0 / 30.0)
    lo, vo = _labels(same_poses.T_world_waist, k / 30.0)
    np.testing.assert_array_equal(vw, vo)
    np.testing.assert_allclose(lw[:, :2], k * lo[:, :2], atol=1e-4)  # m/s: k times as fast
    np.testing.assert_allclose(lw[:, 2], lo[:, 2], atol=1e-5)  # rad per frame: the same turn per pose
    assert np.abs(lo[:, 0]).max() > 0.5 and np.abs(lo[:, 2]).max() > 0.01
    with pytest.raises(ValueError, match="positive"):
        warp.time_warp_clip(clip, 0.0)


def test_body_scale_scales_lengths_and_speeds_not_turns():
    walk = simulate_motion(np.random.default_rng(3), 0.3, 30.0)
    s = 1.08
    big = warp.scale_motion(walk, s)
    dt = 1.0 / walk.fps
    lb, vb = _labels(big.T_world_waist, dt)
    lo, vo = _labels(walk.T_world_waist, dt)
    np.testing.assert_array_equal(vb, vo)
    np.testing.assert_allclose(lb[:, :2], s * lo[:, :2], atol=1e-9)
    np.testing.assert_allclose(lb[:, 2], lo[:, 2], atol=1e-9)
    # the feet in the waist frame are s times as far, with the same orientation; the floor stays at z = 0
    rel = np.linalg.inv(walk.T_world_waist)[:, None] @ walk.T_world_foot
    rel_b = np.linalg.inv(big.T_world_waist)[:, None] @ big.T_world_foot
    np.testing.assert_allclose(rel_b[..., :3, 3], s * rel[..., :3, 3], atol=1e-9)
    np.testing.assert_allclose(rel_b[..., :3, :3], rel[..., :3, :3], atol=1e-9)
    np.testing.assert_allclose(big.legs_world, s * walk.legs_world)
    for key in ("foot_length", "ankle_height", "thigh_length", "shank_length"):
        if key in walk.subject:
            assert big.subject[key] == pytest.approx(s * walk.subject[key])


def _alternation_cadence(m):
    """Steps per second counted independently: how often the leading foot (in the waist frame) changes
    while the waist moves faster than 0.5 m/s."""
    R, p = m.T_world_waist[:, :3, :3], m.T_world_waist[:, None, :3, 3]
    ahead = np.einsum("tji,tfj->tfi", R, m.T_world_foot[:, :, :3, 3] - p)[:, :, 0]
    speed = np.linalg.norm(np.diff(m.T_world_waist[:, :2, 3], axis=0), axis=1) * m.fps
    side = np.sign(ahead[1:, 0] - ahead[1:, 1])[speed > 0.5]
    return np.sum(side[1:] != side[:-1]) / (len(side) / m.fps)


def test_cadence_of_real_walks(shared_data):
    # the waist's bob against the feet's alternation, over three styles (GAIT-STATS.md: their steady
    # strides at 1.67-2.23 steps/s)
    for style in ("normal", "active", "masculine"):
        for f in sorted((shared_data / "bandai-walk").glob(f"dataset-2_walk_{style}_*.bvh"))[:3]:
            m = motion_from_clip(read_bvh(f))
            rate = warp.cadence(m)
            assert 1.5 < rate < 2.5 and rate == pytest.approx(_alternation_cadence(m), abs=0.12), f.name
    standing = dataclasses.replace(m, T_world_waist=np.repeat(m.T_world_waist[:1], m.num_frames, 0))
    assert warp.cadence(standing) is None


@given(step_rate=st.one_of(st.none(), st.floats(1.0, 3.0)), seed=st.integers(0, 1000))
def test_drawn_warps_keep_cadence_real(step_rate, seed):
    k, s = warp.draw_warp(np.random.default_rng(seed), step_rate)
    assert warp.TIME_WARP_RANGE[0] <= k <= warp.TIME_WARP_RANGE[1]
    assert warp.BODY_SCALE_RANGE[0] <= s <= warp.BODY_SCALE_RANGE[1]
    if step_rate is not None:
        lo, hi = warp.CADENCE_RANGE
        reachable = warp.TIME_WARP_RANGE[0] * step_rate <= hi and warp.TIME_WARP_RANGE[1] * step_rate >= lo
        if reachable:  # the warped cadence is a real one
            assert lo - 1e-9 <= k * step_rate <= hi + 1e-9
        else:  # a clip too far out is warped toward the real range, as far as the warp range allows
            assert k == (warp.TIME_WARP_RANGE[1] if step_rate < lo else warp.TIME_WARP_RANGE[0])


def test_import_writes_augmented_copies_with_their_factors(tmp_path):
    path = write_walk(tmp_path / "walk.bvh", fps=60)
    report = import_files([path], tmp_path / "out", mirror=True, augment=1, progress=False)
    names = sorted(p.name for p in (tmp_path / "out").glob("*.npz"))
    assert names == ["walk.npz", "walk_aug1.npz", "walk_mirrored.npz", "walk_mirrored_aug1.npz"]
    assert len(report.imported) == 4 and not report.skipped
    plain, _ = session_from_bvh(path)
    again, motion = session_from_bvh(path, augment=1)
    source = json.loads(str(again["source"]))
    k, s = source["time_warp"], source["body_scale"]
    assert k != 1.0 and s != 1.0 and motion.source["body_scale"] == s
    # a faster clip is shorter by the warp (same poses, faster clock)
    assert len(again["timestamps"]) == pytest.approx(len(plain["timestamps"]) / k, abs=1.5)
    # the session's labels are the augmented motion's
    labels, _ = _labels(motion.T_world_waist, 1.0 / 30.0)
    np.testing.assert_allclose(again["labels"], labels, atol=1e-5)
    # every draw is the clip's own: the same call gives the same copy
    np.testing.assert_array_equal(session_from_bvh(path, augment=1)[0]["markers"], again["markers"])
