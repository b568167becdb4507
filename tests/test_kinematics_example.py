"""The avatar BVH of a simulated walk: exported, read back through the project's BVH reader, it
reproduces the trunk trajectory and the feet; the committed example file is a valid walk."""

from __future__ import annotations

import pathlib
import sys

import numpy as np

import kinematics as kin

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"
sys.path.insert(0, str(EXAMPLES))

from simulated_walk import simulated_walk  # noqa: E402


def _read_back(path):
    clip = kin.read_bvh(path)
    R, t = kin.bvh_local_poses(clip)
    T_file, _ = kin.bvh_forward_kinematics(clip.skeleton, R, t)
    M = kin.M_FILE_FROM_OURS
    positions = T_file[..., :3, 3] @ M / 100.0  # file cm, Y-up -> metres, our axes (v = M^T v_file)
    rotations = np.swapaxes(M, 0, 1) @ T_file[..., :3, :3] @ M
    return clip, positions, rotations


def test_simulated_walk_round_trip(tmp_path):
    motion, skeleton, q, Ts = simulated_walk(seed=3, seconds=2.0)
    dp, dr = kin.pose_error(skeleton, q, Ts)
    assert float(np.percentile(dp, 99)) < 1e-3
    path = kin.export_avatar_bvh(tmp_path / "walk.bvh", skeleton, q, motion.T_world_waist, motion.fps)
    clip, positions, rotations = _read_back(path)
    assert clip.num_frames == len(q) and clip.fps == motion.fps
    np.testing.assert_allclose(positions[:, 0], motion.T_world_waist[:, :3, 3], atol=1e-6)
    np.testing.assert_allclose(rotations[:, 0], motion.T_world_waist[:, :3, :3], atol=1e-5)
    for e, name in enumerate(("LeftFoot", "RightFoot")):
        k = clip.skeleton.index(name)
        np.testing.assert_allclose(positions[:, k], motion.T_world_foot[:, e, :3, 3], atol=2e-3)


def test_committed_example_is_a_walk():
    clip, positions, _ = _read_back(EXAMPLES / "simulated_walk.bvh")
    assert clip.num_frames == 200 and clip.fps == 25.0
    assert np.isfinite(positions).all()
    root = positions[:, 0]
    assert 0.8 < np.median(root[:, 2]) < 1.2  # waist height, metres
    assert np.linalg.norm(root[-1, :2] - root[0, :2]) > 3.0  # walked several metres in 8 s
    feet = positions[:, [clip.skeleton.index("LeftFoot"), clip.skeleton.index("RightFoot")], 2]
    assert feet.min() > 0.0 and feet.max() < 0.5  # ankles stay near the floor
