"""BVH reader, writer and forward kinematics (kinematics/_bvh.py).

References: scipy's Euler conventions (upper-case = intrinsic, as BVH channels mean them), hand-computed
FK of tiny skeletons, and write -> read round trips in every dialect the writer has.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from kinematics import (
    BvhSkeleton,
    bvh_forward_kinematics,
    bvh_local_poses,
    euler_from_matrix,
    format_bvh,
    matrix_from_euler,
    parse_bvh,
    read_bvh,
    write_bvh,
)

ORDERS = ["".join(p) for p in itertools.permutations("XYZ")]


@pytest.mark.parametrize("order", ORDERS)
def test_matrix_from_euler_matches_scipy_intrinsic(order):
    rng = np.random.default_rng(0)
    angles = rng.uniform(-180, 180, size=(50, 3))
    expected = Rotation.from_euler(order, angles, degrees=True).as_matrix()
    np.testing.assert_allclose(matrix_from_euler(angles, order), expected, atol=1e-12)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_from_matrix_inverts(order):
    R = Rotation.random(200, random_state=1).as_matrix()
    angles = euler_from_matrix(R, order)
    np.testing.assert_allclose(matrix_from_euler(angles, order), R, atol=1e-10)
    assert np.all(np.abs(angles[:, 1]) <= 90.0 + 1e-9)


@pytest.mark.parametrize("order", ORDERS)
@pytest.mark.parametrize("middle", [90.0, -90.0])
def test_euler_from_matrix_at_gimbal_lock(order, middle):
    R = matrix_from_euler(np.array([[30.0, middle, 40.0], [-10.0, middle, 5.0]]), order)
    np.testing.assert_allclose(matrix_from_euler(euler_from_matrix(R, order), order), R, atol=1e-7)


def test_matrix_from_euler_subsets_of_channels():
    # A joint may have fewer than three rotation channels (hinge joints).
    np.testing.assert_allclose(
        matrix_from_euler(np.array([30.0]), "Y"), Rotation.from_euler("Y", 30, degrees=True).as_matrix()
    )
    np.testing.assert_allclose(matrix_from_euler(np.zeros((4, 0)), ""), np.broadcast_to(np.eye(3), (4, 3, 3)))


SIMPLE = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Leg
  {
    OFFSET 0 -10 0
    CHANNELS 3 Xrotation Yrotation Zrotation
    End Site
    {
      OFFSET 0 -5 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
1 2 3 0 0 0 0 0 0
0 0 0 90 0 0 90 0 0
"""


def test_parse_and_fk_of_a_tiny_skeleton_by_hand():
    clip = parse_bvh(SIMPLE)
    assert clip.skeleton.names == ("Hips", "Leg")
    assert clip.skeleton.parents == (-1, 0)
    assert clip.fps == 30.0 and clip.num_frames == 2
    T, ends = bvh_forward_kinematics(clip.skeleton, *bvh_local_poses(clip))
    np.testing.assert_allclose(T[0, 0, :3, 3], [1, 2, 3])
    np.testing.assert_allclose(T[0, 1, :3, 3], [1, -8, 3])
    np.testing.assert_allclose(ends[0, 0], [1, -13, 3])
    # Frame 1: root turned 90 deg about Z (x -> y), so the leg (0, -10, 0) points along +x.
    np.testing.assert_allclose(T[1, 1, :3, 3], [10, 0, 0], atol=1e-12)
    # Leg turned 90 deg about X: its End Site (0, -5, 0) -> (0, 0, -5) locally, then Rz(90) -> (0, 0, -5).
    np.testing.assert_allclose(ends[1, 0], [10, 0, -5], atol=1e-12)


def test_free_layout_names_with_spaces_and_position_channels_on_every_joint():
    text = (
        "HIERARCHY ROOT my root { OFFSET 0 0 0 CHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation\n"
        "JOINT child joint {\nOFFSET 0 100 0\nCHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation\n"
        "End Site { OFFSET 1 0 0 } } }\nMOTION\nFrames: 1\nFrame Time: 0.01\n"
        "0 0 0 0 0 0  0 7 0 0 0 0\n"
    )
    clip = parse_bvh(text)
    assert clip.skeleton.names == ("my root", "child joint")
    assert clip.fps == 100.0
    T, ends = bvh_forward_kinematics(clip.skeleton, *bvh_local_poses(clip))
    # The position channels (0, 7, 0) replace OFFSET (0, 100, 0).
    np.testing.assert_allclose(T[0, 1, :3, 3], [0, 7, 0])
    np.testing.assert_allclose(ends[0, 0], [1, 7, 0])


def test_partial_position_channels_replace_only_their_component():
    text = SIMPLE.replace(
        "CHANNELS 3 Xrotation Yrotation Zrotation", "CHANNELS 4 Yposition Xrotation Yrotation Zrotation"
    )
    text = text.replace("1 2 3 0 0 0 0 0 0", "0 0 0 0 0 0 -4 0 0 0").replace(
        "0 0 0 90 0 0 90 0 0", "0 0 0 0 0 0 -4 0 0 0"
    )
    clip = parse_bvh(text)
    _, translations = bvh_local_poses(clip)
    np.testing.assert_allclose(translations[0, 1], [0, -4, 0])


def _random_skeleton(rng, n_joints=6):
    parents = [-1] + [int(rng.integers(0, j)) for j in range(1, n_joints)]
    offsets = rng.normal(size=(n_joints, 3)) * 10
    offsets[0] = 0
    leaves = [j for j in range(n_joints) if j not in parents]
    return BvhSkeleton(
        tuple(f"j{j}" for j in range(n_joints)),
        tuple(parents),
        offsets,
        tuple(leaves),
        rng.normal(size=(len(leaves), 3)),
    )


@pytest.mark.parametrize("order", ["ZXY", "ZYX", "XYZ", ("YZX", "XZY", "ZYX", "XYZ", "ZXY", "YXZ")])
@pytest.mark.parametrize("position_channels", ["root", "all"])
@pytest.mark.parametrize("scale", [1.0, 100.0, 1 / 0.0254])
def test_write_read_round_trip_gives_the_same_world_poses(tmp_path, order, position_channels, scale):
    rng = np.random.default_rng(3)
    skel = _random_skeleton(rng)
    F = 7
    rotations = (
        Rotation.random(F * skel.num_joints, random_state=4).as_matrix().reshape(F, skel.num_joints, 3, 3)
    )
    root = rng.normal(size=(F, 3))
    translations = None
    if position_channels == "all":
        translations = skel.offsets + 0.1 * rng.normal(size=(F, skel.num_joints, 3))
    path = write_bvh(
        tmp_path / "x.bvh", skel, rotations, root, 60.0, rotation_order=order,
        position_channels=position_channels, translations=translations, scale=scale, precision=9,
    )  # fmt: skip
    clip = read_bvh(path)
    assert clip.fps == 60.0 and clip.num_frames == F
    per_joint = 6 if position_channels == "all" else 3
    assert [len(c) for c in clip.channels] == [6] + [per_joint] * (skel.num_joints - 1)
    T_in, ends_in = _fk_with(skel, rotations, root, translations)
    T_out, ends_out = bvh_forward_kinematics(clip.skeleton, *bvh_local_poses(clip))
    # The writer emits joints depth first; compare by name.
    idx = [clip.skeleton.names.index(n) for n in skel.names]
    np.testing.assert_allclose(T_out[:, idx][..., :3, :3], T_in[..., :3, :3], atol=1e-7)
    np.testing.assert_allclose(T_out[:, idx][..., :3, 3] / scale, T_in[..., :3, 3], atol=1e-6)
    assert ends_out.shape == ends_in.shape


def _fk_with(skel, rotations, root, translations):
    F, J = rotations.shape[:2]
    t = np.broadcast_to(skel.offsets, (F, J, 3)).copy() if translations is None else translations.copy()
    t[:, 0] = root
    return bvh_forward_kinematics(skel, rotations, t)


@given(st.integers(1, 5), st.sampled_from(ORDERS))
def test_format_parse_round_trip_of_the_motion_table(n_frames, order):
    rng = np.random.default_rng(n_frames)
    skel = _random_skeleton(rng, 4)
    rotations = Rotation.random(n_frames * 4, random_state=n_frames).as_matrix().reshape(n_frames, 4, 3, 3)
    text = format_bvh(
        skel, rotations, rng.normal(size=(n_frames, 3)), 120.0, rotation_order=order, precision=10
    )
    clip = parse_bvh(text)
    R, _ = bvh_local_poses(clip)
    idx = [clip.skeleton.names.index(n) for n in skel.names]
    np.testing.assert_allclose(R[:, idx], rotations, atol=1e-8)


def test_writer_rejects_bad_arguments(tmp_path):
    skel = _random_skeleton(np.random.default_rng(0), 3)
    R = np.broadcast_to(np.eye(3), (2, 3, 3, 3))
    with pytest.raises(ValueError, match="rotations must be"):
        write_bvh(tmp_path / "a.bvh", skel, R[:, :2], np.zeros((2, 3)), 30)
    with pytest.raises(ValueError, match="root_positions"):
        write_bvh(tmp_path / "a.bvh", skel, R, np.zeros((3, 3)), 30)
    with pytest.raises(ValueError, match="rotation order"):
        write_bvh(tmp_path / "a.bvh", skel, R, np.zeros((2, 3)), 30, rotation_order="XXY")
    with pytest.raises(ValueError, match="fps"):
        write_bvh(tmp_path / "a.bvh", skel, R, np.zeros((2, 3)), 0)
    assert not list(tmp_path.iterdir())


# ------------------------------------------------------------------------------------- malformed files


def test_truncated_mid_line_names_the_file_line_and_frame(tmp_path):
    path = tmp_path / "cut.bvh"
    path.write_text(SIMPLE[: SIMPLE.rindex("90 0 0") + 2])
    with pytest.raises(ValueError, match=r"cut\.bvh:\d+: truncated: frame 2 of 2 has \d of 9 values"):
        read_bvh(path)


def test_truncated_at_a_line_boundary(tmp_path):
    path = tmp_path / "cut.bvh"
    path.write_text(SIMPLE[: SIMPLE.rindex("\n0 0 0 90") + 1])
    with pytest.raises(ValueError, match="truncated: the header says 'Frames: 2' but only 1 frames follow"):
        read_bvh(path)


def test_truncated_in_the_hierarchy(tmp_path):
    path = tmp_path / "cut.bvh"
    path.write_text(SIMPLE[: SIMPLE.index("End Site")])
    with pytest.raises(ValueError, match=r"cut\.bvh: no MOTION section"):
        read_bvh(path)


def test_missing_motion_section():
    with pytest.raises(ValueError, match="no MOTION section"):
        parse_bvh(SIMPLE[: SIMPLE.index("MOTION")], source="a.bvh")


def test_non_numeric_value_names_line_and_token():
    text = SIMPLE.replace("0 0 0 90 0 0 90 0 0", "0 0 0 90 0 abc 90 0 0")
    with pytest.raises(ValueError, match=r"a\.bvh:20: frame 2: 'abc' is not a number"):
        parse_bvh(text, source="a.bvh")
    with pytest.raises(ValueError, match="OFFSET value: 'x' is not a number"):
        parse_bvh(SIMPLE.replace("OFFSET 0 -10 0", "OFFSET 0 x 0"), source="a.bvh")
    with pytest.raises(ValueError, match="non-finite"):
        parse_bvh(SIMPLE.replace("1 2 3", "1 nan 3"), source="a.bvh")


def test_wrong_channel_count():
    with pytest.raises(ValueError, match="frame 1 has 10 values but the hierarchy declares 9 channels"):
        parse_bvh(SIMPLE.replace("1 2 3 0 0 0 0 0 0", "1 2 3 0 0 0 0 0 0 0"), source="a.bvh")
    # CHANNELS says 6 but names 5: the next word is taken as a channel and rejected by name.
    bad = SIMPLE.replace(
        "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
        "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation",
    )
    with pytest.raises(ValueError, match="unknown channel 'JOINT'"):
        parse_bvh(bad, source="a.bvh")
    with pytest.raises(ValueError, match="declares 7 channels"):
        parse_bvh(SIMPLE.replace("CHANNELS 3", "CHANNELS 7"), source="a.bvh")


def test_other_structural_errors():
    with pytest.raises(ValueError, match="expected 'HIERARCHY'"):
        parse_bvh("MOTION\nFrames: 0\nFrame Time: 0.1\n")
    with pytest.raises(ValueError, match="more|frame lines"):
        parse_bvh(SIMPLE + "0 0 0 0 0 0 0 0 0\n")
    with pytest.raises(ValueError, match="Frame Time"):
        parse_bvh(SIMPLE.replace("Frame Time: 0.0333333", "Frame Time: 0"))
    with pytest.raises(ValueError, match="used twice"):
        parse_bvh(SIMPLE.replace("JOINT Leg", "JOINT Hips"))
    with pytest.raises(ValueError, match="empty file"):
        parse_bvh("\n\n")
    with pytest.raises(FileNotFoundError):
        read_bvh("/nonexistent/x.bvh")


# ------------------------------------------------------------------------------------------ real files


def test_reads_a_bandai_clip_whose_position_channels_carry_the_offsets(shared_data):
    path = sorted((shared_data / "bandai-walk").glob("dataset-2_walk_normal_*.bvh"))[0]
    clip = read_bvh(path)
    assert clip.fps == 30.0
    assert all(len(c) == 6 for c in clip.channels)
    T, _ = bvh_forward_kinematics(clip.skeleton, *bvh_local_poses(clip))
    names = clip.skeleton.names
    hips = T[:, names.index("Hips"), :3, 3]
    toes = np.stack([T[:, names.index(f"Toes_{s}"), :3, 3] for s in "LR"], 1)
    assert 85 < np.median(hips[:, 1]) < 100  # centimetres, Y up
    assert 0 < np.percentile(toes[..., 1], 5) < 8  # toe joints a few cm above the floor at y = 0
    # Writing the clip back in another dialect and reading it gives the same world positions.
    R, t = bvh_local_poses(clip)
    text = format_bvh(
        clip.skeleton, R, t[:, 0], clip.fps, rotation_order="XYZ", position_channels="all", translations=t
    )
    again = parse_bvh(text)
    T2, _ = bvh_forward_kinematics(again.skeleton, *bvh_local_poses(again))
    idx = [again.skeleton.names.index(n) for n in names]
    np.testing.assert_allclose(T2[:, idx][..., :3, 3], T[..., :3, 3], atol=1e-3)


def test_byte_order_mark_and_crlf_line_ends_are_read(tmp_path):
    path = tmp_path / "windows.bvh"
    path.write_bytes(b"\xef\xbb\xbf" + SIMPLE.replace("\n", "\r\n").encode())
    clip = read_bvh(path)
    assert clip.skeleton.names == ("Hips", "Leg") and clip.num_frames == 2
