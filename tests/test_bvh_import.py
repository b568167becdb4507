"""BVH clips into sessions (training/data/bvh/): round trips through the writer in several dialects,
joint-name conventions, units and axes, resampling, segment classes, the command, and the real clips.

The round trips use a procedural walk built here from closed-form joint angles (a straight stretch, a
smooth 90 degree turn, stride-rate sway of the pelvis), so the truth is known at any time: the file is
written at its own rate and the import, at 25 fps, must give the truth at the session's times back.
"""

from __future__ import annotations

import json

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from kinematics import BvhSkeleton, matrix_from_euler, read_bvh, write_bvh
from kinematics.geometry_np import matrix_from_quat, quat_from_matrix, slerp
from llt_jax import integrate_labels, labels_from_trajectory
from training.app.cli import main
from training.data.bvh.batch import session_from_bvh
from training.data.bvh.joints import find_leg_joints, side_and_base
from training.data.bvh.motion import _up_rotation, motion_from_clip
from training.data.bvh.resample import resample_local_poses
from training.data.bvh.segments import STAND, STRAIGHT, TURN_LEFT, TURN_RIGHT, heading_curve, segment_classes
from training.data.session import load_session

DURATION = 4.0  # s; four whole strides at STRIDE_HZ, so the sway averages out
STRIDE_HZ = 1.0
FINE_HZ = 6000  # integration grid; every file rate used here divides it

NAMES = {
    "suffix": ("Hips", "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L", "UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R", "Spine"),
    "prefix": (
        "mixamorig:Hips", "mixamorig:LeftUpLeg", "mixamorig:LeftLeg", "mixamorig:LeftFoot", "mixamorig:LeftToeBase",
        "mixamorig:RightUpLeg", "mixamorig:RightLeg", "mixamorig:RightFoot", "mixamorig:RightToeBase", "mixamorig:Spine",
    ),
    "short": ("root", "lHip", "lKnee", "lAnkle", "lToeJoint", "rHip", "rKnee", "rAnkle", "rToeJoint", "abdomen"),
}  # fmt: skip
PARENTS = (-1, 0, 1, 2, 3, 0, 5, 6, 7, 0)
OFFSETS = np.array(
    [[0, 0, 0], [0, 0.08, -0.03], [0, 0, -0.42], [0, 0, -0.41], [0.13, 0, -0.06],
     [0, -0.08, -0.03], [0, 0, -0.42], [0, 0, -0.41], [0.13, 0, -0.06], [0, 0, 0.1]],
)  # fmt: skip
END_SITES = ((4, [0.05, 0, 0]), (8, [0.05, 0, 0]), (9, [0, 0, 0.4]))


def _axis(axis, a):
    """Rotations about a coordinate axis, (...) -> (..., 3, 3)."""
    return matrix_from_euler(np.rad2deg(np.asarray(a, float))[..., None], axis)


def _rz(a):
    return _axis("Z", a)


def _ry(a):
    return _axis("Y", a)


def _rx(a):
    return _axis("X", a)


def procedural_walk(turn_deg: float = 90.0, speed: float = 1.1):
    """World-frame (z up, metres) walk on the fine grid: world rotations (N, J, 3, 3) and positions (N, J, 3)."""
    t = np.arange(int(DURATION * FINE_HZ) + 1) / FINE_HZ
    w = 2 * np.pi * STRIDE_HZ
    s = np.clip((t - 1.2) / 1.5, 0, 1)
    psi_path = np.deg2rad(turn_deg) * (s - np.sin(2 * np.pi * s) / (2 * np.pi))
    sway = 0.12 * np.sin(w * t)
    dxy = speed * np.stack([np.cos(psi_path), np.sin(psi_path)], -1)
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum(0.5 * (dxy[1:] + dxy[:-1]), 0) / FINE_HZ])
    left = np.stack([-np.sin(psi_path), np.cos(psi_path)], -1)
    xy = xy + 0.03 * np.sin(w * t)[:, None] * left
    z = 0.95 + 0.02 * np.cos(2 * w * t)
    R_pelvis = _rz(psi_path + sway) @ _ry(0.05 * np.sin(2 * w * t)) @ _rx(0.06 * np.sin(w * t))
    R_yaw = _rz(psi_path + sway)
    R = np.zeros((len(t), 10, 3, 3))
    R[:, 0] = R_pelvis
    R[:, 9] = R_pelvis
    for base, phase in ((1, 0.0), (5, np.pi)):
        hip = 0.35 * np.sin(w * t + phase)
        knee = 0.3 * (1 - np.cos(w * t + phase)) / 2 + 0.05
        R[:, base] = R_yaw @ _ry(-hip)
        R[:, base + 1] = R[:, base] @ _ry(knee)
        R[:, base + 2] = R[:, base + 1] @ _ry(hip - knee + 0.1 * np.sin(w * t + phase))
        R[:, base + 3] = R[:, base + 2] @ _ry(0.2 * np.sin(w * t + phase))
    p = np.zeros((len(t), 10, 3))
    p[:, 0] = np.concatenate([xy, z[:, None]], -1)
    for j, par in enumerate(PARENTS):
        if par >= 0:
            p[:, j] = p[:, par] + np.einsum("nab,b->na", R[:, par], OFFSETS[j])
    # Put the floor where the importer looks for it: the toes' low point 4 cm above z = 0.
    lowest = np.percentile(np.minimum(p[:, 4, 2], p[:, 8, 2]), 5)
    p[..., 2] -= lowest - 0.04
    return t, R, p


def _at(fps):
    return np.arange(0, int(round(DURATION * FINE_HZ)) + 1, FINE_HZ // fps) if FINE_HZ % fps == 0 else None


def write_walk(path, *, names="suffix", order="ZXY", position_channels="root", unit=0.01, fps=30, up="+y",
               maya_axes=False, zero_offsets=False, turn_deg=90.0, lift=0.0):  # fmt: skip
    """Write the procedural walk as a BVH dialect; returns the path."""
    t, R_world, p_world = procedural_walk(turn_deg)
    idx = _at(fps)
    R_world, p_world = R_world[idx], p_world[idx]
    W = _up_rotation(up).T  # file <- world
    J = len(PARENTS)
    rng = np.random.default_rng(7)
    A = Rotation.random(J, random_state=8).as_matrix() if maya_axes else np.broadcast_to(np.eye(3), (J, 3, 3))
    # Joint frames re-oriented by constant rotations A_j: same bones, arbitrary local axes.
    R_file = np.einsum("ab,njbc,jcd->njad", W, R_world, A)
    local = np.empty_like(R_file)
    offsets = np.empty((J, 3))
    for j, par in enumerate(PARENTS):
        if par < 0:
            local[:, j] = R_file[:, j]
            offsets[j] = 0
        else:
            local[:, j] = np.swapaxes(R_file[:, par], -1, -2) @ R_file[:, j]
            offsets[j] = A[par].T @ OFFSETS[j]
    root = np.einsum("ab,nb->na", W, p_world[:, 0] + np.array([0, 0, lift]))
    ends_par = tuple(e for e, _ in END_SITES)
    ends = np.array([A[e].T @ np.asarray(o, float) for e, o in END_SITES])
    skel_offsets = np.zeros_like(offsets) if zero_offsets else offsets
    skel = BvhSkeleton(NAMES[names], PARENTS, skel_offsets + 0 * rng.normal(), ends_par, ends)
    translations = None
    if position_channels == "all":
        translations = np.broadcast_to(offsets, (len(idx), J, 3)).copy()
    return write_bvh(path, skel, local, root, fps, rotation_order=order, position_channels=position_channels,
                     translations=translations, scale=1.0 / unit)  # fmt: skip


def truth_at_25fps(turn_deg: float = 90.0):
    """The walk's waist (pelvis) poses and legs at 25 fps, anchored like the importer anchors its world."""
    t, R, p = procedural_walk(turn_deg)
    idx = _at(25)
    R, p = R[idx], p[idx]
    yaw0 = np.arctan2(R[0, 0, 1, 0], R[0, 0, 0, 0])
    A = _rz(-yaw0)
    o = np.array([p[0, 0, 0], p[0, 0, 1], 0.0])
    T = np.zeros((len(idx), 4, 4))
    T[:, :3, :3] = A @ R[:, 0]
    T[:, :3, 3] = (p[:, 0] - o) @ A.T
    T[:, 3, 3] = 1
    legs = np.stack([np.stack([p[:, h], p[:, h + 1], p[:, h + 2]], 1) for h in (1, 5)], 1)
    return T, (legs - o) @ A.T


def _labels(T, fps=25.0):
    labels, _ = labels_from_trajectory(jnp.asarray(T), 1.0 / fps)
    return np.asarray(labels)


DIALECTS = {
    # name: (writer options, expected units, expected up axis)
    "bandai-like cm 30fps": (dict(names="suffix", order="ZXY", position_channels="all", unit=0.01, fps=30, maya_axes=True), "cm", "+y"),
    "mixamo m 60fps zero offsets z-up": (dict(names="prefix", order="ZYX", position_channels="all", unit=1.0, fps=60, up="+z", zero_offsets=True), "m", "+z"),
    "cmu-like inch 120fps": (dict(names="short", order="ZYX", position_channels="root", unit=0.0254, fps=120, maya_axes=True), "inch", "+y"),
    "xyz mm 30fps": (dict(names="suffix", order="XYZ", position_channels="root", unit=0.001, fps=30), "mm", "+y"),
}  # fmt: skip


@pytest.mark.parametrize("dialect", list(DIALECTS))
def test_round_trip_gives_the_waist_trajectory_legs_and_labels_back(tmp_path, dialect):
    options, unit, up = DIALECTS[dialect]
    clip = read_bvh(write_walk(tmp_path / "walk.bvh", **options))
    motion = motion_from_clip(clip, fps=25.0)
    T_true, legs_true = truth_at_25fps()
    assert motion.source["units"] == unit and motion.source["up_axis"] == up
    assert motion.source["floor_offset_m"] == 0.0
    assert motion.num_frames == len(T_true)
    # Interpolation error of slerp/lerp between file frames shrinks with the square of the frame time.
    h2 = (30.0 / options["fps"]) ** 2
    # Each tolerance sits a third to a half above the error seen at 30 fps: loose enough for rounding,
    # tight enough to catch a change of method.
    np.testing.assert_allclose(motion.T_world_waist[:, :3, 3], T_true[:, :3, 3], atol=6e-4 * h2)
    np.testing.assert_allclose(motion.T_world_waist[:, :3, :3], T_true[:, :3, :3], atol=1.6e-3 * h2)
    np.testing.assert_allclose(motion.legs_world, legs_true, atol=2e-3 * h2)
    lab, lab_true = _labels(motion.T_world_waist), _labels(T_true)
    np.testing.assert_allclose(lab[:, :2], lab_true[:, :2], atol=0.012 * h2 + 2e-4)  # m/s
    np.testing.assert_allclose(lab[:, 2], lab_true[:, 2], atol=1.1e-3 * h2 + 2e-5)  # rad per frame
    # The classes come from the heading curve, so they agree with the truth's almost everywhere.
    seg, seg_true = motion.segment, segment_classes(T_true, 25.0)
    assert np.mean(seg == seg_true) > 0.97
    assert np.sum(seg == TURN_LEFT) > 25 and not np.any(seg == TURN_RIGHT)
    # The foot frames: origin at the ankle, x toward the toe joint in the floor plane on average.
    np.testing.assert_allclose(motion.T_world_foot[:, :, :3, 3], motion.legs_world[:, :, 2], atol=1e-9)


def test_import_at_the_file_rate_is_exact(tmp_path):
    clip = read_bvh(write_walk(tmp_path / "walk.bvh", fps=25, order="YXZ", unit=0.01))
    motion = motion_from_clip(clip, fps=25.0)
    T_true, legs_true = truth_at_25fps()
    np.testing.assert_allclose(motion.T_world_waist[:, :3, 3], T_true[:, :3, 3], atol=1e-7)
    np.testing.assert_allclose(_labels(motion.T_world_waist), _labels(T_true), atol=2e-5)


def test_foot_frames_do_not_depend_on_the_dialect(tmp_path):
    a = motion_from_clip(read_bvh(write_walk(tmp_path / "a.bvh", fps=120, names="prefix", maya_axes=True)))
    b = motion_from_clip(
        read_bvh(write_walk(tmp_path / "b.bvh", fps=120, names="short", unit=0.0254, order="XZY"))
    )
    np.testing.assert_allclose(a.T_world_foot, b.T_world_foot, atol=1e-4)
    # x points at the toe joint seen from above; z is up on the flattest frames.
    toe_dir = a.toes_world - a.T_world_foot[..., :3, 3]
    heading = np.arctan2(toe_dir[..., 1], toe_dir[..., 0])
    x = a.T_world_foot[..., :3, 0]
    assert np.median(np.abs(np.angle(np.exp(1j * (np.arctan2(x[..., 1], x[..., 0]) - heading))))) < 0.05


def test_right_turn_and_floor_offset_and_unit_override(tmp_path):
    path = write_walk(tmp_path / "r.bvh", turn_deg=-90.0, lift=0.5, unit=0.01, fps=60)
    motion = motion_from_clip(read_bvh(path), fps=25.0)
    assert abs(motion.source["floor_offset_m"] - 0.5) < 5e-5  # 5th percentile of the toes at 25 fps
    T_true, _ = truth_at_25fps(-90.0)
    np.testing.assert_allclose(motion.T_world_waist[:, :3, 3], T_true[:, :3, 3], atol=5e-4)
    _, yaw_bar = heading_curve(motion.T_world_waist, 25.0)
    assert abs(np.rad2deg(yaw_bar[-1] - yaw_bar[0]) + 90) < 8
    assert np.sum(motion.segment == TURN_RIGHT) > 25 and not np.any(motion.segment == TURN_LEFT)
    # Overriding the units scales everything: the same file read as metres is a 100x giant.
    with pytest.raises(ValueError, match="units"):
        motion_from_clip(read_bvh(path), units="parsec")
    giant = motion_from_clip(read_bvh(path), units="m")
    assert giant.subject["leg_length"] == pytest.approx(100 * motion.subject["leg_length"])


def test_units_that_fit_no_adult_leg_are_an_error(tmp_path):
    path = write_walk(tmp_path / "tiny.bvh", unit=10.0)  # 1 file unit = 10 m: an 8 cm leg in metres
    with pytest.raises(ValueError, match=r"tiny\.bvh: cannot tell the units.*--units"):
        motion_from_clip(read_bvh(path))


def test_session_from_bvh_is_a_valid_session_with_labels_of_its_waist(tmp_path):
    path = write_walk(tmp_path / "walk.bvh", fps=60)
    session, motion = session_from_bvh(path, seed=3)
    again, _ = session_from_bvh(path, seed=3)
    other, _ = session_from_bvh(path, seed=4)
    n = motion.num_frames
    assert session["markers"].shape == (n, 2, 3, 3) and session["toes_world"].shape == (n, 2, 3)
    np.testing.assert_array_equal(session["markers"], again["markers"])
    assert not np.array_equal(session["marker_visible"], other["marker_visible"]) or not np.array_equal(
        session["markers"], other["markers"]
    )
    labels, valid = labels_from_trajectory(jnp.asarray(session["T_world_waist"]), 1.0 / float(session["fps"]))
    np.testing.assert_allclose(session["labels"], np.asarray(labels), atol=1e-6)
    np.testing.assert_array_equal(session["label_valid"], np.asarray(valid))
    source = json.loads(str(session["source"]))
    assert (
        source["joint_mapping"]["ankle_l"] == "Foot_L"
        and source["units"] == "cm"
        and source["file_fps"] == 60
    )
    subject = json.loads(str(session["subject"]))
    assert subject["leg_length"] == pytest.approx(0.83, abs=1e-6)


# ----------------------------------------------------------------------------------------- joint names


@pytest.mark.parametrize(
    "name, expected",
    [
        ("UpperLeg_L", ("l", "upperleg")),
        ("LeftUpLeg", ("l", "upleg")),
        ("mixamorig:RightToeBase", ("r", "toebase")),
        ("lHip", ("l", "hip")),
        ("rToeJoint", ("r", "toejoint")),
        ("R_Knee", ("r", "knee")),
        ("foot.L", ("l", "foot")),
        ("LHipJoint", ("l", "hipjoint")),
        ("KneeRight", ("r", "knee")),
        ("Hips", (None, "hips")),
        ("Root", (None, "root")),
        ("LowerLeg_R", ("r", "lowerleg")),
    ],
)
def test_side_and_base(name, expected):
    assert side_and_base(name) == expected


def _skeleton(names, parents, end_sites=()):
    return BvhSkeleton(
        tuple(names),
        tuple(parents),
        np.zeros((len(names), 3)),
        tuple(end_sites),
        np.zeros((len(end_sites), 3)),
    )


def test_find_leg_joints_in_each_convention():
    for convention, names in NAMES.items():
        found = find_leg_joints(_skeleton(names, PARENTS))
        assert found["pelvis"] == names[0], convention
        assert [found[r] for r in ("hip_l", "knee_l", "ankle_l", "toe_l")] == list(names[1:5])
        assert [found[r] for r in ("hip_r", "knee_r", "ankle_r", "toe_r")] == list(names[5:9])


def test_find_leg_joints_cmu_style_prefers_the_thigh_over_the_hip_offset_joint_and_uses_end_sites():
    names = [
        "Hips",
        "LHipJoint",
        "LeftUpLeg",
        "LeftLeg",
        "LeftFoot",
        "RHipJoint",
        "RightUpLeg",
        "RightLeg",
        "RightFoot",
    ]
    parents = [-1, 0, 1, 2, 3, 0, 5, 6, 7]
    found = find_leg_joints(_skeleton(names, parents, end_sites=(4, 8)))
    assert found["hip_l"] == "LeftUpLeg" and found["hip_r"] == "RightUpLeg"
    assert found["toe_l"] == "LeftFoot/End Site"
    # Bandai: joint_Root above Hips; Hips is the pelvis.
    bandai = ["joint_Root", "Hips", *NAMES["suffix"][1:9]]
    found = find_leg_joints(_skeleton(bandai, [-1, 0, 1, 2, 3, 4, 1, 6, 7, 8]))
    assert found["pelvis"] == "Hips"


def test_explicit_mapping_and_errors_that_list_the_joints():
    names = ["Base", "Th1", "Sh1", "Ft1", "Th2", "Sh2", "Ft2"]
    parents = [-1, 0, 1, 2, 0, 4, 5]
    skel = _skeleton(names, parents, end_sites=(3, 6))
    with pytest.raises(ValueError, match=r"x\.bvh: cannot find the legs.*joints: Base, Th1, Sh1, Ft1, Th2"):
        find_leg_joints(skel, source="x.bvh")
    mapping = {
        "hip_l": "Th1",
        "knee_l": "Sh1",
        "ankle_l": "Ft1",
        "hip_r": "Th2",
        "knee_r": "Sh2",
        "ankle_r": "Ft2",
    }
    found = find_leg_joints(skel, mapping)
    assert found["pelvis"] == "Base" and found["toe_r"] == "Ft2/End Site"
    with pytest.raises(ValueError, match="no such joint; joints: Base"):
        find_leg_joints(skel, {**mapping, "knee_l": "Nope"})
    with pytest.raises(ValueError, match="unknown joint role"):
        find_leg_joints(skel, {"elbow_l": "Th1"})
    upper_only = _skeleton(["Hips", "Spine", "LeftArm", "RightArm"], [-1, 0, 1, 1])
    with pytest.raises(
        ValueError, match="no hip_l, knee_l, ankle_l joint.*joints: Hips, Spine, LeftArm, RightArm"
    ):
        find_leg_joints(upper_only, source="arms.bvh")


def test_missing_legs_in_a_file_is_a_clear_error(tmp_path):
    path = write_walk(tmp_path / "walk.bvh")
    text = path.read_text()
    for old, new in (("UpperLeg_L", "A1"), ("LowerLeg_L", "A2"), ("Foot_L", "A3"), ("Toes_L", "A4")):
        text = text.replace(old, new)
    (tmp_path / "nolegs.bvh").write_text(text)
    with pytest.raises(ValueError, match=r"nolegs\.bvh: cannot find the legs.*A1, A2, A3, A4"):
        motion_from_clip(read_bvh(tmp_path / "nolegs.bvh"))
    mapping = {"hip_l": "A1", "knee_l": "A2", "ankle_l": "A3", "toe_l": "A4"}
    motion = motion_from_clip(read_bvh(tmp_path / "nolegs.bvh"), joints=mapping)
    assert motion.source["joint_mapping"]["toe_l"] == "A4"


# -------------------------------------------------------------------------------- rotations, resampling


def test_quaternions_and_slerp_match_scipy():
    R = Rotation.random(500, random_state=2)
    q = quat_from_matrix(R.as_matrix())
    xyzw = R.as_quat()
    ref = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], -1)
    ref = np.where(ref[:, :1] < 0, -ref, ref)
    np.testing.assert_allclose(q, ref, atol=1e-12)
    np.testing.assert_allclose(matrix_from_quat(q), R.as_matrix(), atol=1e-12)
    a, b = Rotation.random(2, random_state=5)
    w = np.linspace(0, 1, 11)
    mine = matrix_from_quat(
        slerp(quat_from_matrix(a.as_matrix())[None], quat_from_matrix(b.as_matrix())[None], w)
    )
    ref = Slerp([0, 1], Rotation.concatenate([a, b]))(w).as_matrix()
    np.testing.assert_allclose(mine, ref, atol=1e-12)


def test_resampling_keeps_file_frames_and_interpolates_between():
    R = Rotation.random(6, random_state=9).as_matrix().reshape(3, 2, 3, 3)
    t = np.arange(18.0).reshape(3, 2, 3)
    R2, t2 = resample_local_poses(R, t, 10.0, np.array([0.0, 0.05, 0.1, 0.2]))
    np.testing.assert_array_equal(R2[[0, 2, 3]], R)
    np.testing.assert_allclose(t2[1], 0.5 * (t[0] + t[1]))
    mid = Slerp([0, 1], Rotation.from_matrix(R[:2, 0]))(0.5).as_matrix()
    np.testing.assert_allclose(R2[1, 0], mid, atol=1e-12)


# ------------------------------------------------------------------------------------- segment classes


def _trajectory(yaw, xy):
    T = np.zeros((len(yaw), 4, 4))
    T[:, :3, :3] = _rz(yaw)
    T[:, :2, 3] = xy
    T[:, 2, 3] = 0.9
    T[:, 3, 3] = 1
    return T


def test_segment_classes_from_the_heading_curve():
    fps, n = 25.0, 250
    t = np.arange(n) / fps
    sway = np.deg2rad(8) * np.sin(2 * np.pi * t)  # stride sway alone never makes a turn
    walk = _trajectory(sway, np.stack([1.1 * t, 0 * t], -1))
    assert np.all(segment_classes(walk, fps) == STRAIGHT)
    turn = np.deg2rad(90) * np.clip((t - 4) / 2, 0, 1)
    left = segment_classes(_trajectory(sway + turn, np.stack([1.1 * t, 0 * t], -1)), fps)
    assert np.all(left[(t > 4.5) & (t < 5.5)] == TURN_LEFT) and np.all(left[t < 3] == STRAIGHT)
    right = segment_classes(_trajectory(sway - turn, np.stack([1.1 * t, 0 * t], -1)), fps)
    assert np.all(right[(t > 4.5) & (t < 5.5)] == TURN_RIGHT)
    still = segment_classes(_trajectory(0 * t, np.zeros((n, 2))), fps)
    assert np.all(still == STAND)
    backward = segment_classes(_trajectory(0 * t, np.stack([-1.0 * t, 0 * t], -1)), fps)
    assert np.all(backward == 4)
    small = segment_classes(
        _trajectory(np.deg2rad(20) * np.clip((t - 4) / 0.5, 0, 1), np.stack([t, 0 * t], -1)), fps
    )
    assert np.all(small == STRAIGHT)  # a 20 degree correction is no turn


# ------------------------------------------------------------------------------------------ the command


def test_command_imports_good_files_and_reports_the_corrupt_one(tmp_path, capsys):
    src = tmp_path / "in"
    src.mkdir()
    write_walk(src / "a.bvh", fps=30)
    write_walk(src / "b.bvh", fps=60, names="prefix", turn_deg=-90.0)
    text = (src / "a.bvh").read_text()
    (src / "cut.bvh").write_text(text[: len(text) // 2])
    out = tmp_path / "out"
    assert main(["import-bvh", str(src), "--out", str(out), "--no-progress", "--seed", "1"]) == 0
    printed = capsys.readouterr().out
    assert "imported 2 clip(s)" in printed and "cut.bvh" in printed and "truncated" in printed
    summary = json.loads((out / "import_summary.json").read_text())
    assert summary["clips"] == 2 and len(summary["skipped"]) == 1
    assert summary["minutes_per_class"]["turn_left"] > 0 and summary["minutes_per_class"]["turn_right"] > 0
    assert sorted(p.name for p in out.glob("*.npz")) == ["a.npz", "b.npz"]
    session = load_session(out / "b.npz")
    assert np.any(session["segment"] == TURN_RIGHT)
    # Errors in the arguments are clear and change nothing.
    assert main(["import-bvh", str(tmp_path / "missing"), "--out", str(out)]) == 2
    assert "no such file or folder" in capsys.readouterr().err
    assert main(["import-bvh", str(src), "--out", str(out), "--joints", "hip_l"]) == 2
    assert "role=Joint" in capsys.readouterr().err
    # An explicit mapping from a JSON file: the toe point becomes the toe joint's End Site.
    mapping = tmp_path / "map.json"
    mapping.write_text(json.dumps({"toe_l": "Toes_L/End Site"}))
    out2 = tmp_path / "out2"
    assert (
        main(
            ["import-bvh", str(src / "a.bvh"), "--out", str(out2), "--no-progress", "--joints", str(mapping)]
        )
        == 0
    )
    source = json.loads(str(load_session(out2 / "a.npz")["source"]))
    assert source["joint_mapping"]["toe_l"] == "Toes_L/End Site"


# ------------------------------------------------------------------------------------------ real clips


def _bandai(shared_data, name):
    return shared_data / "bandai-walk" / f"dataset-2_{name}.bvh"


def test_real_walks_speed_stance_toes_and_skeleton(shared_data):
    for name in ("walk_normal_002", "walk_feminine_003"):
        motion = motion_from_clip(read_bvh(_bandai(shared_data, name)))
        assert motion.source["units"] == "cm" and motion.source["up_axis"] == "+y"
        assert motion.source["joint_mapping"]["pelvis"] == "Hips"
        p = motion.T_world_waist[:, :2, 3]
        speed = np.linalg.norm(np.diff(p, axis=0), axis=-1).sum() / ((motion.num_frames - 1) / motion.fps)
        assert 0.95 < speed < 1.45, (name, speed)
        assert np.all(motion.segment == STRAIGHT)
        # Stance: the toe joint near its lowest height barely moves in the world.
        toes = motion.toes_world
        v = np.linalg.norm(np.diff(toes[..., :2], axis=0), axis=-1) * motion.fps  # (T-1, 2)
        low = toes[:-1, :, 2] < np.percentile(toes[..., 2], 5, axis=0) + 0.01
        assert np.median(v[low]) < 0.1, (name, np.median(v[low]))
        assert 0.03 < np.percentile(toes[..., 2], 5) < 0.06  # toe joint ~4 cm over the floor
        # Flat stance feet have z up.
        z = motion.T_world_foot[:-1, :, :3, 2][low]
        assert np.median(z[:, 2]) > np.cos(np.deg2rad(10))
        assert 0.75 < motion.subject["leg_length"] < 0.9


@pytest.mark.parametrize("name, sign", [("walk-turn-left_normal_002", 1), ("walk-turn-right_active_004", -1)])
def test_real_turns_turn_about_90_degrees_and_are_classed_from_the_heading(shared_data, name, sign):
    motion = motion_from_clip(read_bvh(_bandai(shared_data, name)))
    _, yaw_bar = heading_curve(motion.T_world_waist, motion.fps)
    total = np.rad2deg(yaw_bar[-1] - yaw_bar[0])
    assert 75 < sign * total < 110, total
    turn, other = (TURN_LEFT, TURN_RIGHT) if sign > 0 else (TURN_RIGHT, TURN_LEFT)
    seconds = np.sum(motion.segment == turn) / motion.fps
    assert 1.0 < seconds < 3.5 and not np.any(motion.segment == other)
    assert not np.any(motion.segment == STAND)


def test_real_clip_session_labels_integrate_back_to_the_pelvis_path(shared_data):
    session, motion = session_from_bvh(_bandai(shared_data, "walk-turn-left_active_003"))
    T = session["T_world_waist"].astype(np.float64)
    psi0 = np.arctan2(T[0, 1, 0], T[0, 0, 0])
    positions, yaw = integrate_labels(
        jnp.asarray(session["labels"][:-1], jnp.float64),
        1.0 / float(session["fps"]),
        p0=T[0, :2, 3],
        yaw0=psi0,
    )
    np.testing.assert_allclose(np.asarray(positions), T[:, :2, 3], atol=2e-3)
    heading = np.unwrap(np.arctan2(T[:, 1, 0], T[:, 0, 0]))
    np.testing.assert_allclose(np.asarray(yaw), heading, atol=1e-3)
    assert session["marker_visible"].shape == (motion.num_frames, 2, 3)


# ------------------------------------------------------------------------------- a simulated walk


def _frame_along(down: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """Rotations (T, 3, 3) whose -z is `down` and whose x is `forward` orthogonalised."""
    z = -down / np.linalg.norm(down, axis=-1, keepdims=True)
    x = forward - np.sum(forward * z, -1, keepdims=True) * z
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    return np.stack([x, np.cross(z, x), z], -1)


def simulated_walk_bvh(path, motion, unit=0.01, order="ZXY"):
    """Write the simulator's Motion as a Y-up BVH: pelvis, thigh and shank along the legs, foot = foot frame."""
    s = motion.subject
    toe = np.array([0.5 * s["foot_length"], 0.0, 0.04 - s["ankle_height"]])  # toe joint 4 cm over the floor
    names = (
        "Hips",
        "UpperLeg_L",
        "LowerLeg_L",
        "Foot_L",
        "Toes_L",
        "UpperLeg_R",
        "LowerLeg_R",
        "Foot_R",
        "Toes_R",
    )
    parents = (-1, 0, 1, 2, 3, 0, 5, 6, 7)
    R_world = [motion.T_world_waist[:, :3, :3]]
    offsets = [np.zeros(3)]
    for f, side in ((0, 1.0), (1, -1.0)):
        hip, knee, ankle = (motion.legs_world[:, f, k] for k in range(3))
        fwd = motion.T_world_waist[:, :3, 0]
        R_world += [
            _frame_along(knee - hip, fwd),
            _frame_along(ankle - knee, fwd),
            motion.T_world_foot[:, f, :3, :3],
        ]
        R_world += [motion.T_world_foot[:, f, :3, :3]]
        offsets += [np.array([0.0, side * 0.5 * s["hip_width"], -s["hip_drop"]]), [0, 0, -s["thigh_length"]]]
        offsets += [[0, 0, -s["shank_length"]], toe]
    R_world = np.stack(R_world, 1)
    W = _up_rotation("+y").T
    R_file = np.einsum("ab,njbc->njac", W, R_world)
    local = R_file.copy()
    for j, par in enumerate(parents):
        if par >= 0:
            local[:, j] = np.swapaxes(R_file[:, par], -1, -2) @ R_file[:, j]
    skel = BvhSkeleton(names, parents, np.asarray(offsets, float), (4, 8), np.array([[0.04, 0, 0]] * 2))
    root = np.einsum("ab,nb->na", W, motion.T_world_waist[:, :3, 3])
    return write_bvh(path, skel, local, root, motion.fps, rotation_order=order, scale=1 / unit, precision=7)


def test_simulated_walk_round_trip_gives_its_waist_feet_and_labels_back(tmp_path):
    from training.sim.simulator import simulate_motion

    motion = simulate_motion(np.random.default_rng(11), minutes=0.2, fps=100.0)
    path = simulated_walk_bvh(tmp_path / "sim.bvh", motion)
    imported = motion_from_clip(read_bvh(path), fps=25.0)
    sub = slice(0, None, 4)  # the 100 fps truth at the session's times
    T_waist = motion.T_world_waist[sub]
    T_feet = motion.T_world_foot[sub]
    n = imported.num_frames
    assert n == len(T_waist)
    # The importer's world: origin under the waist at frame 0, x its heading; the simulator's is another.
    yaw0 = np.arctan2(T_waist[0, 1, 0], T_waist[0, 0, 0])
    A = np.eye(4)
    A[:3, :3] = _rz(-yaw0)
    A[:3, 3] = -_rz(-yaw0) @ np.array([T_waist[0, 0, 3], T_waist[0, 1, 3], 0.0])
    T_waist, T_feet = A @ T_waist, A @ T_feet
    # The session's times fall on file frames here, so everything comes back to the writer's precision.
    np.testing.assert_allclose(imported.T_world_waist[:, :3, 3], T_waist[:, :3, 3], atol=1e-6)
    np.testing.assert_allclose(_labels(imported.T_world_waist), _labels(T_waist), atol=1e-4)
    np.testing.assert_allclose(imported.T_world_foot, T_feet, atol=1e-6)
    legs = np.einsum("ab,tlkb->tlka", A[:3, :3], motion.legs_world[sub]) + A[:3, 3]
    np.testing.assert_allclose(imported.legs_world, legs, atol=1e-6)
    # The waist up to the importer's one constant correction (the clip's mean pelvis tilt is level).
    waist_err = np.linalg.norm(imported.T_world_waist[:, :3, :3] - T_waist[:, :3, :3], axis=(-1, -2))
    assert np.max(waist_err) < 2e-3
