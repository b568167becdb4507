"""The OSC outputs of `llt_jax.outputs`: VMC, VRChat OSC trackers and VirtualMotionTracker, each received by a
real OSC server on loopback and decoded, and their bytes against python-osc's own builders.

The poses are checked against the tracker's output converted independently of the package's conversion
(`output_reference`: the basis change `B` written out, rotations through scipy); and against facts that
need no basis change at all (a foot in front of the hips has positive Unity Z, a left turn is a negative
Unity yaw, toes up is a negative Unity pitch)."""

from __future__ import annotations

import numpy as np
import pytest
from loopback import OscReceiver, UdpReceiver
from output_reference import (
    ATOL_M,
    ATOL_R,
    B,
    euler_matrix,
    example_frames,
    set_angles,
    tracker_frame,
    tracker_messages,
    unity_pose_of,
    vmc_world,
    yaw_matrix,
)
from pythonosc import osc_bundle_builder, osc_message_builder
from pythonosc.osc_message import OscMessage
from scipy.spatial.transform import Rotation

import kinematics as kin
from llt_jax.outputs import VMC_BONES, open_outputs

# Unity's HumanBodyBones names (UnityEngine.HumanBodyBones, without LastBone): what VMC may carry.
HUMAN_BODY_BONES = set(
    "Hips LeftUpperLeg RightUpperLeg LeftLowerLeg RightLowerLeg LeftFoot RightFoot Spine Chest UpperChest "
    "Neck Head LeftShoulder RightShoulder LeftUpperArm RightUpperArm LeftLowerArm RightLowerArm LeftHand "
    "RightHand LeftToes RightToes LeftEye RightEye Jaw".split()
)


@pytest.fixture(scope="module")
def skeleton():
    return kin.template_skeleton()


@pytest.fixture(scope="module")
def frames(skeleton):
    """Synthetic frames with known poses (`output_reference.example_frames`)."""
    return example_frames(skeleton)


def test_vmc_bones_and_conformance(skeleton, frames):
    rx = OscReceiver()
    try:
        with open_outputs([f"vmc://127.0.0.1:{rx.port}"], skeleton) as outputs:
            for i, out in enumerate(frames):
                outputs.send(i, out)
            rx.wait(len(frames))
        assert outputs.counts()[0][1:] == (len(frames), 0)
    finally:
        rx.close()
    # one bundle per frame, each with Root/Pos, nine Bone/Pos, OK and T, with the spec's type tags
    assert len(rx.datagrams) == len(frames) and all(bundle for bundle, _ in rx.datagrams)
    assert len(rx.calls) == 12 * len(frames)  # the server's default handler saw every message too
    for (_, messages), out in zip(rx.datagrams, frames, strict=True):
        addresses = [a for a, _, _ in messages]
        assert addresses == ["/VMC/Ext/Root/Pos"] + ["/VMC/Ext/Bone/Pos"] * 9 + ["/VMC/Ext/OK", "/VMC/Ext/T"]
        tags = {a: t for a, t, _ in messages}
        assert tags["/VMC/Ext/Root/Pos"] == "sfffffff" and tags["/VMC/Ext/T"] == "f"
        assert all(t == "sfffffff" for a, t, _ in messages if a == "/VMC/Ext/Bone/Pos")
        assert tags["/VMC/Ext/OK"] in ("i", "iii", "iiii")  # v2.0, v2.5, v2.7 forms
        root, *bones, ok, t = messages
        assert root[2][0] == "root"
        names = [b[2][0] for b in bones]
        assert set(names) <= HUMAN_BODY_BONES and len(set(names)) == 9
        for _, _, args in [root, *bones]:
            assert abs(np.linalg.norm(args[4:8]) - 1.0) < 1e-5  # unit quaternions x, y, z, w
        loaded, calibration_state, calibration_mode, tracking = ok[2]
        assert (loaded, calibration_state, calibration_mode) == (1, 3, 0)
        assert tracking == int(bool(np.any(out.fit_kind > 0)))
        assert abs(t[2][0] - float(out.time)) < 1e-6
    worlds = [vmc_world(m) for _, m in rx.datagrams]
    fk = [np.asarray(kin.forward_kinematics(skeleton, out.q), np.float64) for out in frames]
    # the composed chain lands on the tracker's waist and feet, converted here
    for world, out, Ts in zip(worlds, frames, fk, strict=True):
        p, R = unity_pose_of(out.T_world_waist)
        np.testing.assert_allclose(world["Hips"][0], p, atol=ATOL_M)
        np.testing.assert_allclose(world["Hips"][1], R, atol=ATOL_R)
        for f, side in enumerate(("Left", "Right")):
            p, R = unity_pose_of(out.Ts_world_foot[f])
            np.testing.assert_allclose(world[f"{side}Foot"][0], p, atol=ATOL_M)
            np.testing.assert_allclose(world[f"{side}Foot"][1], R, atol=ATOL_R)
            knee = (
                np.asarray(out.T_world_waist, np.float64) @ Ts[skeleton.link_index(f"{side.lower()}_shank")]
            )
            np.testing.assert_allclose(world[f"{side}LowerLeg"][0], unity_pose_of(knee)[0], atol=ATOL_M)
            # no toe joint in the template: the toes in line with the foot, at the ball of the foot
            heel, tip = np.asarray(skeleton.points_foot[f], np.float64)
            ball = np.asarray(out.Ts_world_foot[f], np.float64) @ np.append(heel + 0.77 * (tip - heel), 1.0)
            np.testing.assert_allclose(world[f"{side}Toes"][0], B @ ball[:3], atol=ATOL_M)
            np.testing.assert_allclose(world[f"{side}Toes"][1], world[f"{side}Foot"][1], atol=ATOL_R)
    # standing upright, facing the initial heading: every rotation is the identity (the normalized T-pose)
    for _, _, args in rx.datagrams[0][1][:10]:
        np.testing.assert_allclose(args[4:8], [0.0, 0.0, 0.0, 1.0], atol=1e-6)
    local = {args[0]: args for a, _, args in rx.datagrams[1][1] if a == "/VMC/Ext/Bone/Pos"}
    assert local["LeftUpperLeg"][1] < 0 < local["RightUpperLeg"][1]  # left hip at -X (Unity X = right)
    assert local["Hips"][2] == pytest.approx(0.98, abs=1e-5)  # hips above the root at the waist's height
    down = np.array([0.0, -1.0, 0.0])
    thigh = Rotation.from_quat(local["LeftUpperLeg"][4:8]).apply(down)
    shank = Rotation.from_quat(local["LeftLowerLeg"][4:8]).apply(down)
    assert (
        thigh[2] > 0.5 and shank[2] < -0.4
    )  # hip flexion swings the thigh forward (+Z), the knee folds back
    # a foot in front of and left of the hips: positive Unity Z and negative Unity X, from the world poses
    hips, foot = worlds[1]["Hips"][0], worlds[1]["LeftFoot"][0]
    assert foot[2] - hips[2] > 0.2 and foot[0] - hips[0] < -0.05
    # after a 90 degree left turn, in front of the hips is Unity -X, and the root's yaw is -90 degrees
    hips, foot = worlds[2]["Hips"][0], worlds[2]["LeftFoot"][0]
    assert foot[0] - hips[0] < -0.2 and foot[2] - hips[2] < -0.05
    np.testing.assert_allclose(
        Rotation.from_matrix(worlds[2]["root"][1]).as_euler("zxy", degrees=True), [0, 0, -90], atol=1e-3
    )


def test_vrchat_trackers(skeleton, frames):
    rx = OscReceiver()
    try:
        url = f"vrchat://127.0.0.1:{rx.port}?knees=1&head_offset=0.1,0,0.6"
        with open_outputs([url], skeleton) as outputs:
            for i, out in enumerate(frames):
                outputs.send(i, out)
            per_frame = 2 * 6  # hip, feet, (knees=1) knees and head: position and rotation each
            rx.wait(per_frame * len(frames))
        assert outputs.counts()[0][1:] == (len(frames), 0)
    finally:
        rx.close()
    assert len(rx.datagrams) == per_frame * len(frames) and not any(bundle for bundle, _ in rx.datagrams)
    messages = [m for _, ms in rx.datagrams for m in ms]
    expected = {
        f"/tracking/trackers/{k}/{w}"
        for k in ("1", "2", "3", "4", "5", "head")
        for w in ("position", "rotation")
    }
    assert {a for a, _, _ in messages} == expected and all(t == "fff" for _, t, _ in messages)
    fk = [np.asarray(kin.forward_kinematics(skeleton, out.q), np.float64) for out in frames]
    for i, (out, Ts) in enumerate(zip(frames, fk, strict=True)):
        ms = messages[i * per_frame : (i + 1) * per_frame]
        T = np.asarray(out.T_world_waist, np.float64)
        poses = {"1": T, "2": out.Ts_world_foot[0], "3": out.Ts_world_foot[1]}
        poses["4"] = T @ Ts[skeleton.link_index("left_shank")]
        poses["5"] = T @ Ts[skeleton.link_index("right_shank")]
        head = np.eye(4)
        head[:3, :3] = yaw_matrix(np.arctan2(T[1, 0], T[0, 0]))
        head[:3, 3] = T[:3, 3] + head[:3, :3] @ [0.1, 0.0, 0.6]
        poses["head"] = head
        for k, pose in poses.items():
            p, R = tracker_messages(ms, f"/tracking/trackers/{k}")
            p_ref, R_ref = unity_pose_of(pose)
            np.testing.assert_allclose(p, p_ref, atol=ATOL_M, err_msg=f"frame {i} tracker {k}")
            np.testing.assert_allclose(R, R_ref, atol=ATOL_R, err_msg=f"frame {i} tracker {k}")
    # facts in Unity's own terms: the head is above the hip; a 90 degree left turn is a yaw of -90 degrees;
    # the pitched foot (toes up) has a negative pitch (x) and its toes rise (+Y)
    by_frame = [{a: args for a, _, args in messages[i * per_frame : (i + 1) * per_frame]} for i in range(3)]
    assert by_frame[0]["/tracking/trackers/head/position"][1] == pytest.approx(1.6, abs=1e-5)
    np.testing.assert_allclose(by_frame[2]["/tracking/trackers/1/rotation"], [0.0, -90.0, 0.0], atol=1e-3)
    np.testing.assert_allclose(by_frame[0]["/tracking/trackers/2/rotation"], [0.0, 0.0, 0.0], atol=1e-3)
    for f in (1, 2):
        pitch = by_frame[f]["/tracking/trackers/2/rotation"][0]
        assert pitch == pytest.approx(-30.0, abs=0.5)  # hip 35 - knee 30 + ankle 25 degrees, toes up
        toes = euler_matrix(by_frame[f]["/tracking/trackers/2/rotation"]) @ [0.0, 0.0, 1.0]
        assert toes[1] > 0.45
    foot, hip = (np.array(by_frame[1][f"/tracking/trackers/{k}/position"]) for k in ("2", "1"))
    assert foot[2] - hip[2] > 0.2 and foot[0] - hip[0] < -0.05  # in front (+Z) and to the left (-X)


def test_vmt_trackers_and_disable_on_close(skeleton, frames):
    rx = OscReceiver()
    try:
        with open_outputs([f"vmt://127.0.0.1:{rx.port}?index=4"], skeleton, vmt_mode=7) as outputs:
            for i, out in enumerate(frames):
                outputs.send(i, out)
        rx.wait(3 * len(frames) + 3)
    finally:
        rx.close()
    assert len(rx.datagrams) == 3 * len(frames) + 3 and not any(bundle for bundle, _ in rx.datagrams)
    messages = [m for _, ms in rx.datagrams for m in ms]
    assert all(a == "/VMT/Room/Unity" and t == "iiffffffff" for a, t, _ in messages)
    for i, out in enumerate(frames):
        poses = [out.T_world_waist, out.Ts_world_foot[0], out.Ts_world_foot[1]]
        for k, pose in enumerate(poses):
            index, enable, offset, *p_q = messages[3 * i + k][2]
            assert (index, enable, offset) == (4 + k, 7, 0.0)
            p_ref, R_ref = unity_pose_of(pose)
            np.testing.assert_allclose(p_q[:3], p_ref, atol=ATOL_M)
            np.testing.assert_allclose(Rotation.from_quat(p_q[3:]).as_matrix(), R_ref, atol=ATOL_R)
    # closing disables the three trackers (enable 0)
    assert [m[2][:2] for m in messages[-3:]] == [[4, 0], [5, 0], [6, 0]]


def builder_dgram(address: str, type_tags: str, values) -> bytes:
    """python-osc's own bytes for one message: OscMessageBuilder with explicit type tags."""
    builder = osc_message_builder.OscMessageBuilder(address)
    for tag, value in zip(type_tags, values, strict=True):
        builder.add_arg(value, tag)
    return builder.build().dgram


def builder_bundle(messages: list[bytes]) -> bytes:
    """python-osc's own bytes for one bundle (time tag "immediately") of message datagrams."""
    builder = osc_bundle_builder.OscBundleBuilder(osc_bundle_builder.IMMEDIATELY)
    for dgram in messages:
        builder.add_content(OscMessage(dgram))
    return builder.build().dgram


def test_osc_addresses_encode_as_python_osc_builders():
    """The outputs' encoding (each address's start encoded once, then the frame's values) gives exactly
    python-osc's builders' bytes, for values that round to float32 in every way and strings of every
    padding."""
    from llt_jax.outputs._osc import BUNDLE_HEADER, OscAddress, bundle_dgram

    rng = np.random.default_rng(5)
    edge = [0.0, -0.0, 1e-45, -3e-39, 1.0 + 2**-30, 3.4e38, -3.4e38, np.inf, -np.inf, np.nan, 0.1, 1]
    floats = edge + (rng.normal(size=60) * 10.0 ** rng.integers(-8, 8, 60)).tolist()
    for address, tags, leading in (
        ("/VMC/Ext/Bone/Pos", "sfffffff", ["Hips"]),  # a name of 4 bytes: 4 bytes of padding
        ("/VMC/Ext/Bone/Pos", "sfffffff", ["LeftUpperLeg"]),
        ("/VMC/Ext/Root/Pos", "sfffffff", ["root"]),
        ("/tracking/trackers/head/rotation", "fff", []),
        ("/VMT/Room/Unity", "iiffffffff", [7, 1, 0.0]),
        ("/VMC/Ext/T", "f", []),
        ("/abc", "sifsf", ["x", -(2**31)]),  # mixed tags after the leading values
    ):
        message = OscAddress(address, tags, leading)
        for start in range(0, len(floats), 7):
            rest = [
                "yz"
                if t == "s"
                else int(rng.integers(-(2**31), 2**31))
                if t == "i"
                else floats[(start + j) % len(floats)]
                for j, t in enumerate(tags[len(leading) :])
            ]
            assert message.dgram(rest) == builder_dgram(address, tags, [*leading, *rest]), (address, rest)
    with pytest.raises(ValueError, match="values for type tags"):
        OscAddress("/VMC/Ext/T", "f").dgram([1.0, 2.0])
    messages = [builder_dgram("/a", "f", [1.5]), builder_dgram("/VMC/Ext/OK", "iiii", [1, 3, 0, 1])]
    assert bundle_dgram(messages) == builder_bundle(messages)
    assert bundle_dgram([]) == BUNDLE_HEADER == builder_bundle([])


def test_outputs_send_python_osc_builders_bytes(skeleton, frames):
    """Every datagram the three OSC outputs send is, byte for byte, what python-osc's builders make of the
    same messages (the frame's `UnityPose` values, in the documented order and type tags)."""
    from llt_jax.outputs import LegChain, unity_pose

    receivers = [UdpReceiver() for _ in range(3)]
    urls = [
        f"vmc://127.0.0.1:{receivers[0].port}",
        f"vrchat://127.0.0.1:{receivers[1].port}?knees=1",
        f"vmt://127.0.0.1:{receivers[2].port}?index=2",
    ]
    try:
        with open_outputs(urls, skeleton) as outputs:
            for i, out in enumerate(frames):
                outputs.send(i, out)
        for rx, count in zip(receivers, (3, 12 * 3, 3 * 3 + 3), strict=True):
            rx.wait(count)
    finally:
        for rx in receivers:
            rx.close()
    vmc, vrchat, vmt = (rx.data for rx in receivers)
    assert (len(vmc), len(vrchat), len(vmt)) == (3, 36, 12)
    chain = LegChain(skeleton)
    for i, out in enumerate(frames):
        pose = unity_pose(out, chain)
        expected = [
            builder_dgram(
                "/VMC/Ext/Root/Pos", "sfffffff", ["root", *pose.root_position, *pose.root_quaternion]
            )
        ]
        for name, p, q in zip(VMC_BONES, pose.bone_positions, pose.bone_quaternions, strict=True):
            expected.append(builder_dgram("/VMC/Ext/Bone/Pos", "sfffffff", [name, *p, *q]))
        expected.append(builder_dgram("/VMC/Ext/OK", "iiii", [1, 3, 0, int(bool(np.any(out.fit_kind > 0)))]))
        expected.append(builder_dgram("/VMC/Ext/T", "f", [float(out.time)]))
        assert vmc[i] == builder_bundle(expected), f"VMC frame {i}"
        expected = []
        for k, stem in enumerate(("1", "2", "3", "4", "5", "head")):
            p, r = pose.tracker_positions[k], pose.tracker_euler_degrees[k]
            expected.append(builder_dgram(f"/tracking/trackers/{stem}/position", "fff", list(p)))
            expected.append(builder_dgram(f"/tracking/trackers/{stem}/rotation", "fff", list(r)))
        assert vrchat[12 * i : 12 * (i + 1)] == expected, f"VRChat frame {i}"
        expected = [
            builder_dgram(
                "/VMT/Room/Unity",
                "iiffffffff",
                [2 + k, 1, 0.0, *pose.tracker_positions[k], *pose.tracker_quaternions[k]],
            )
            for k in range(3)
        ]
        assert vmt[3 * i : 3 * (i + 1)] == expected, f"VMT frame {i}"
    disable = [
        builder_dgram("/VMT/Room/Unity", "iiffffffff", [2 + k, 0, 0.0, 0, 0, 0, 0, 0, 0, 1]) for k in range(3)
    ]
    assert vmt[9:] == disable


def test_unity_euler_angles_round_trip_through_scipy():
    from llt_jax.outputs import unity_euler_degrees

    R = Rotation.random(200, random_state=3).as_matrix()
    # and the gimbal locks: pitched straight up or down in Unity (about Unity X = our -y), with a yaw
    locks = [
        Rotation.from_euler("zy", [yaw, pitch], degrees=True).as_matrix()
        for yaw in (0, 30)
        for pitch in (90, -90)
    ]
    R = np.concatenate([R, np.stack(locks)])
    angles = unity_euler_degrees(R)
    assert np.all((angles > -180.0 - 1e-9) & (angles <= 180.0 + 1e-9))
    for a, r in zip(angles, R, strict=True):
        np.testing.assert_allclose(euler_matrix(a), B @ r @ B.T, atol=1e-9)


def test_vmc_toes_follow_a_toe_joint(frames):
    skeleton = kin.template_skeleton(with_toes=True)
    q = set_angles(skeleton, left_toe_extension=30.0, left_knee_flexion=20.0, right_ankle_inversion=10.0)
    out = tracker_frame(skeleton, q, yaw=0.4, position=(0.3, -0.2, 1.0))
    rx = OscReceiver()
    try:
        with open_outputs([f"vmc://127.0.0.1:{rx.port}"], skeleton) as outputs:
            outputs.send(0, out)
            rx.wait(1)
    finally:
        rx.close()
    world = vmc_world(rx.datagrams[0][1])
    Ts = np.asarray(kin.forward_kinematics(skeleton, q.astype(np.float32)), np.float64)
    for side in ("left", "right"):
        toe = np.asarray(out.T_world_waist, np.float64) @ Ts[skeleton.link_index(f"{side}_toe")]
        p, R = unity_pose_of(toe)
        np.testing.assert_allclose(world[f"{side.capitalize()}Toes"][0], p, atol=ATOL_M)
        np.testing.assert_allclose(world[f"{side.capitalize()}Toes"][1], R, atol=ATOL_R)
    local = {args[0]: args for a, _, args in rx.datagrams[0][1] if a == "/VMC/Ext/Bone/Pos"}
    toes_up = Rotation.from_quat(local["LeftToes"][4:8]).apply([0.0, 0.0, 1.0])
    assert toes_up[1] == pytest.approx(np.sin(np.radians(30.0)), abs=1e-5)  # extension lifts the toes
