"""The live outputs (`llt_jax.outputs`): VMC, VRChat OSC trackers, VirtualMotionTracker, the JSON line
over UDP and WebSocket, each received by a real server on loopback and decoded.

The poses are checked against the tracker's output converted here, independently of the package's
conversion: the basis change is written out below (`B`) and rotations go through scipy; and against
facts that need no basis change at all (a foot in front of the hips has positive Unity Z, a left turn is a
negative Unity yaw, toes up is a negative Unity pitch)."""

from __future__ import annotations

import json
import socket
import threading
import time

import numpy as np
import pytest
from loopback import UdpReceiver
from pythonosc import osc_bundle_builder, osc_message_builder, osc_server
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_message import OscMessage
from pythonosc.parsing import osc_types
from scipy.spatial.transform import Rotation
from websockets.sync.client import connect

import kinematics as kin
import llt_jax as L
from llt_jax.outputs import SCHEMA, VMC_BONES, open_outputs, parse_output_url

# Unity from ours, written from the axes: X = right = -(our y, left), Y = up = our z, Z = forward = our x.
B = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
ATOL_M = 1e-4  # float32 poses sent as OSC float32
ATOL_R = 1e-4

# Unity's HumanBodyBones names (UnityEngine.HumanBodyBones, without LastBone): what VMC may carry.
HUMAN_BODY_BONES = set(
    "Hips LeftUpperLeg RightUpperLeg LeftLowerLeg RightLowerLeg LeftFoot RightFoot Spine Chest UpperChest "
    "Neck Head LeftShoulder RightShoulder LeftUpperArm RightUpperArm LeftLowerArm RightLowerArm LeftHand "
    "RightHand LeftToes RightToes LeftEye RightEye Jaw".split()
)
PARENT = {
    "Hips": "root",
    "LeftUpperLeg": "Hips",
    "RightUpperLeg": "Hips",
    "LeftLowerLeg": "LeftUpperLeg",
    "RightLowerLeg": "RightUpperLeg",
    "LeftFoot": "LeftLowerLeg",
    "RightFoot": "RightLowerLeg",
    "LeftToes": "LeftFoot",
    "RightToes": "RightFoot",
}


class OscReceiver:
    """A python-osc server on loopback that records every datagram: whether it is a bundle, and each
    message's address, OSC type tags and arguments. A blocking server in a thread, so that datagrams are
    handled one at a time in arrival order (the threading server's handler threads may reorder them)."""

    def __init__(self):
        self.datagrams: list[tuple[bool, list[tuple[str, str, list]]]] = []
        self.calls: list[tuple[str, tuple]] = []
        receiver = self

        class Recording(Dispatcher):
            def call_handlers_for_packet(self, data, client_address):
                receiver.record(data)
                return super().call_handlers_for_packet(data, client_address)

        dispatcher = Recording()
        dispatcher.set_default_handler(lambda address, *args: self.calls.append((address, args)))
        self.server = osc_server.BlockingOSCUDPServer(("127.0.0.1", 0), dispatcher)
        self.port = self.server.server_address[1]
        self.thread = threading.Thread(target=self.server.serve_forever, args=(0.02,), daemon=True)
        self.thread.start()

    def record(self, data: bytes) -> None:
        bundle = OscBundle.dgram_is_bundle(data)
        contents = list(OscBundle(data)) if bundle else [OscMessage(data)]
        messages = []
        for m in contents:
            assert isinstance(m, OscMessage), "no nested bundles"
            _, index = osc_types.get_string(m.dgram, 0)
            tags, _ = osc_types.get_string(m.dgram, index)
            messages.append((m.address, tags.lstrip(","), m.params))
        self.datagrams.append((bundle, messages))

    def wait(self, count: int, timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while len(self.datagrams) < count and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.05)  # and nothing more than expected after that

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def yaw_matrix(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def tracker_frame(skeleton, q, yaw=0.0, position=(0.0, 0.0, 1.0), t=0.5, fit=(2, 2)) -> L.TrackerFrame:
    """A TrackerFrame whose feet are the forward kinematics (the library's JAX FK) of `q`."""
    T = np.eye(4)
    T[:3, :3] = yaw_matrix(yaw)
    T[:3, 3] = position
    Ts_waist_foot = np.asarray(kin.foot_poses(skeleton, np.asarray(q, np.float32)), np.float64)
    return L.TrackerFrame(
        time=np.float32(t),
        labels=np.array([1.0, 0.0, 0.0], np.float32),
        angular_speed=np.float32(0.0),
        T_world_waist=T.astype(np.float32),
        Ts_waist_foot=Ts_waist_foot.astype(np.float32),
        Ts_world_foot=(T @ Ts_waist_foot).astype(np.float32),
        q=np.asarray(q, np.float32),
        fit_kind=np.asarray(fit, np.int8),
        marker_visible=np.ones((2, 3), bool),
        imu_valid=np.asarray(False),
    )


def set_angles(skeleton, **angles_deg) -> np.ndarray:
    q = np.zeros(skeleton.n_joints)
    for name, value in angles_deg.items():
        q[skeleton.joint_index(name)] = np.radians(value)
    return q


def unity_pose_of(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A pose of ours (4, 4) as (position, rotation matrix) in Unity's axes."""
    T = np.asarray(T, np.float64)
    return B @ T[:3, 3], B @ T[:3, :3] @ B.T


def vmc_world(messages) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Compose one VMC bundle's root and local bone poses into world poses (Unity axes)."""
    local = {}
    for address, _, args in messages:
        if address in ("/VMC/Ext/Root/Pos", "/VMC/Ext/Bone/Pos"):
            local[args[0]] = (np.array(args[1:4]), Rotation.from_quat(args[4:8]).as_matrix())  # x, y, z, w
    world = {"root": local["root"]}
    for bone in VMC_BONES:
        p_parent, R_parent = world[PARENT[bone]]
        p, R = local[bone]
        world[bone] = (p_parent + R_parent @ p, R_parent @ R)
    return world


def euler_matrix(angles_deg) -> np.ndarray:
    """Unity's Euler (x, y, z) in degrees: about z, then x, then y (extrinsic), in Unity's coordinates."""
    x, y, z = angles_deg
    return Rotation.from_euler("zxy", [z, x, y], degrees=True).as_matrix()


def tracker_messages(messages, stem: str) -> tuple[np.ndarray, np.ndarray]:
    by_address = {address: (tags, args) for address, tags, args in messages}
    tags_p, p = by_address[f"{stem}/position"]
    tags_r, r = by_address[f"{stem}/rotation"]
    assert tags_p == tags_r == "fff"
    return np.array(p), euler_matrix(r)


@pytest.fixture(scope="module")
def skeleton():
    return kin.template_skeleton()


@pytest.fixture(scope="module")
def frames(skeleton):
    """Synthetic frames with known poses: standing in the T-pose; stepping forward with the left foot
    pitched toes-up; the same after the trunk turned 90 degrees left."""
    step = set_angles(
        skeleton,
        left_hip_flexion=35.0,
        left_knee_flexion=30.0,
        left_ankle_dorsiflexion=25.0,
        right_hip_abduction=8.0,
    )
    return [
        tracker_frame(skeleton, np.zeros(skeleton.n_joints), position=(0.0, 0.0, 1.0), t=0.0),
        tracker_frame(skeleton, step, position=(0.5, 0.2, 0.98), t=0.04, fit=(2, 0)),
        tracker_frame(skeleton, step, yaw=np.pi / 2, position=(1.0, 1.5, 0.97), t=0.08, fit=(0, 0)),
    ]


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


def test_udp_and_websocket_json_lines(skeleton, frames):
    rx = UdpReceiver()
    port = free_port()
    received: list[str] = []
    try:
        outputs = open_outputs([f"udp://127.0.0.1:{rx.port}", f"ws://127.0.0.1:{port}"], skeleton)
        ws = outputs.outputs[1]
        client_ready = threading.Event()

        def client():
            with connect(f"ws://127.0.0.1:{port}/") as connection:
                client_ready.set()
                for message in connection:
                    received.append(message)

        thread = threading.Thread(target=client, daemon=True)
        thread.start()
        assert client_ready.wait(10)
        deadline = time.monotonic() + 10
        while ws.clients < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        for i, out in enumerate(frames):
            outputs.send(i, out)
        rx.wait(len(frames))
        outputs.close()  # the server sends what it holds, then closes: the client's loop ends
        thread.join(10)
    finally:
        rx.close()
    assert [c[1:] for c in outputs.counts()] == [(3, 0), (3, 0)]
    lines = [d.decode() for d in rx.data]
    assert received == lines and len(lines) == 3 and all(line.endswith("\n") for line in lines)
    messages = [json.loads(line) for line in lines]
    assert [m["frame"] for m in messages] == [0, 1, 2] and all(m["schema"] == SCHEMA for m in messages)
    m = messages[2]
    np.testing.assert_allclose(m["trunk"]["position"], frames[2].T_world_waist[:3, 3], atol=1e-6)
    assert m["trunk"]["yaw"] == pytest.approx(np.pi / 2, abs=1e-6)
    w, x, y, z = m["feet"]["left"]["quaternion_wxyz"]
    np.testing.assert_allclose(
        Rotation.from_quat([x, y, z, w]).as_matrix(), frames[2].Ts_world_foot[0, :3, :3], atol=1e-5
    )
    assert m["feet"]["left"]["visible"] is False and messages[1]["feet"]["left"]["fit"] == 2
    assert list(m["joints"]) == list(skeleton.joint_names)
    assert "sent 3 frames to udp://" in outputs.summary()[0]
    assert "sent 3 frames to the clients of ws://" in outputs.summary()[1]


def test_llt_track_streams_a_real_run_to_several_urls(tmp_path, capsys):
    """`llt track --stream URL --stream URL ...` over a short simulated walk: every frame arrives at every
    receiver and decodes to the poses in track.npz."""
    from training.app.cli import main
    from training.data.session import load_session, save_session, session_skeleton
    from training.data.simulated import simulate_session

    path = tmp_path / "walk.npz"
    save_session(path, simulate_session(21, 0.03, imu=False))  # 54 frames at 30 fps, no IMU
    vmc, vrchat, vmt, udp = OscReceiver(), OscReceiver(), OscReceiver(), UdpReceiver()
    urls = [
        f"vmc://127.0.0.1:{vmc.port}",
        f"vrchat://127.0.0.1:{vrchat.port}",
        f"vmt://127.0.0.1:{vmt.port}",
        f"udp://127.0.0.1:{udp.port}",
    ]
    try:
        args = ["track", str(path), "--out", str(tmp_path / "out"), "--no-video"]
        assert main(args + [a for url in urls for a in ("--stream", url)]) == 0, capsys.readouterr().err
        track = np.load(tmp_path / "out" / "track.npz")
        n = len(track["time"])
        vmc.wait(n), vrchat.wait(8 * n), vmt.wait(3 * n + 3), udp.wait(n)
    finally:
        for rx in (vmc, vrchat, vmt, udp):
            rx.close()
    printed = capsys.readouterr().out
    for url in urls:
        assert f"sent {n} frames to {url}" in printed
    assert n == 54 and len(vmc.datagrams) == n and len(vrchat.datagrams) == 8 * n
    assert len(vmt.datagrams) == 3 * n + 3 and len(udp.data) == n
    skeleton = session_skeleton(load_session(path))
    fk = np.asarray(kin.forward_kinematics(skeleton, track["q"]), np.float64)
    for i in range(n):
        world = vmc_world(vmc.datagrams[i][1])
        p, R = unity_pose_of(track["T_world_waist"][i])
        np.testing.assert_allclose(world["Hips"][0], p, atol=ATOL_M)
        np.testing.assert_allclose(world["Hips"][1], R, atol=ATOL_R)
        ms = [m for _, one in vrchat.datagrams[8 * i : 8 * (i + 1)] for m in one]
        vmt_ms = [m for _, one in vmt.datagrams[3 * i : 3 * (i + 1)] for m in one]
        for f, side in enumerate(("Left", "Right")):
            p, R = unity_pose_of(track["Ts_world_foot"][i, f])
            np.testing.assert_allclose(world[f"{side}Foot"][0], p, atol=ATOL_M)
            np.testing.assert_allclose(world[f"{side}Foot"][1], R, atol=ATOL_R)
            knee = (
                track["T_world_waist"][i].astype(np.float64)
                @ fk[i, skeleton.link_index(f"{side.lower()}_shank")]
            )
            np.testing.assert_allclose(world[f"{side}LowerLeg"][0], unity_pose_of(knee)[0], atol=ATOL_M)
            p_vrc, R_vrc = tracker_messages(ms, f"/tracking/trackers/{2 + f}")
            np.testing.assert_allclose(p_vrc, p, atol=ATOL_M)
            np.testing.assert_allclose(R_vrc, R, atol=ATOL_R)
            args_vmt = vmt_ms[1 + f][2]
            np.testing.assert_allclose(args_vmt[3:6], p, atol=ATOL_M)
            np.testing.assert_allclose(Rotation.from_quat(args_vmt[6:10]).as_matrix(), R, atol=ATOL_R)
        assert abs(vmc.datagrams[i][1][-1][2][0] - track["time"][i]) < 1e-6
        line = json.loads(udp.data[i])
        assert line["frame"] == i
        np.testing.assert_allclose(line["joints"][skeleton.joint_names[3]], track["q"][i, 3], atol=1e-6)


def test_bad_urls_are_named(skeleton, tmp_path, capsys):
    forms = (
        r"--stream: expected vmc://HOST\[:PORT\] \(default port 39539\), "
        r"vrchat://HOST\[:PORT\] \(default 9000\)"
    )
    for url in (
        "udp://host:notaport",
        "tcp://x:1",
        "vmc://",
        "vmc://:39539",
        "vrchat://host name:9000",
        "vmc://host:70000",
        "vmt://host:0",
        "udp://127.0.0.1",
        "ws://127.0.0.1",
        "vmc://127.0.0.1:39539/path",
        "vmc://user@127.0.0.1",
        "127.0.0.1:39539",
    ):
        with pytest.raises(ValueError, match=forms) as err:
            parse_output_url(url)
        assert repr(url) in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(ValueError, match=r"got 'udp://127.0.0.1' \(udp:// needs a port\)$"):
        parse_output_url("udp://127.0.0.1")
    with pytest.raises(ValueError, match=r"\(a URL here has no path\)$"):
        parse_output_url("vmc://127.0.0.1:39539/path")
    assert parse_output_url("vmc://127.0.0.1")[1:3] == ("127.0.0.1", 39539)
    assert parse_output_url("vrchat://[::1]")[1:3] == ("::1", 9000)
    assert parse_output_url("VMT://LocalHost")[:3] == ("vmt", "localhost", 39570)
    for url, message in (
        ("vrchat://127.0.0.1?kneez=1", "unknown option 'kneez'; vrchat:// takes head, head_offset, knees"),
        ("vmc://127.0.0.1?knees=1", "unknown option 'knees'; vmc:// takes no options"),
        ("vrchat://127.0.0.1?knees=2", "option knees must be 0 or 1, got '2'"),
        ("vrchat://127.0.0.1?head_offset=1,2", "option head_offset must be X,Y,Z in metres"),
        ("vrchat://127.0.0.1?head_offset=nan,0,0", "option head_offset must be X,Y,Z in metres"),
        ("vmt://127.0.0.1?index=56", "option index must be 0 to 55, got '56'"),
        ("vmt://127.0.0.1?mode=2", "option mode must be 1 or 7, got '2'"),
        ("vmt://127.0.0.1?index=1&index=2", "option 'index' given twice"),
    ):
        with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")) as err:
            open_outputs([url], skeleton)
        assert err.value.args[0].startswith(f"--stream {url!r}: ")
    with pytest.raises(ValueError, match="--live: expected vmc://"):
        open_outputs(["vmc://:1"], skeleton, argument="--live")
    # a WebSocket port in use; and the outputs opened before a bad one are closed again
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        url = f"ws://127.0.0.1:{busy.getsockname()[1]}"
        with pytest.raises(ValueError, match=f"--stream '{url}': cannot listen on 127.0.0.1:"):
            open_outputs(["vmc://127.0.0.1", url], skeleton)
    # on the command line: one line, exit status 2, before the input is even read
    from training.app.cli import main

    (tmp_path / "walk.npz").write_bytes(b"")  # never read: the URL is refused first
    assert (
        main(["track", str(tmp_path / "walk.npz"), "--out", str(tmp_path / "o"), "--stream", "vmc://:1"]) == 2
    )
    err = capsys.readouterr().err.strip()
    assert err.startswith("llt: error: --stream: expected vmc://HOST[:PORT]") and "\n" not in err


def test_nobody_listening_is_counted_not_raised(skeleton, frames):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nobody listens there
    urls = [f"{scheme}://127.0.0.1:{port}" for scheme in ("vmc", "vrchat", "vmt", "udp")]
    with open_outputs(urls, skeleton) as outputs:
        for i in range(6):
            outputs.send(i, frames[i % 3])
            time.sleep(0.01)  # the ICMP "port unreachable" of one frame refuses the next
    for url, sent, refused in outputs.counts():
        assert sent + refused == 6 and refused >= 2, (url, sent, refused)
    assert all("refused by the network" in line for line in outputs.summary())


def test_a_slow_websocket_client_misses_frames_and_stalls_nothing(skeleton, frames):
    port = free_port()
    outputs = open_outputs([f"ws://127.0.0.1:{port}"], skeleton)
    ws = outputs.outputs[0]
    ws.max_buffer = 1 << 14  # a small limit, so that a few hundred frames overflow it
    slow = socket.socket()  # a WebSocket client that never reads, on a slow link (small buffers)
    slow.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    slow.connect(("127.0.0.1", port))
    slow.sendall(
        b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
    )
    fast: list[str] = []
    try:
        with connect(f"ws://127.0.0.1:{port}/") as reader:
            deadline = time.monotonic() + 10
            while ws.clients < 2 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert ws.clients == 2
            for connection in ws._server.connections:  # the server's end of the slow link
                if connection.remote_address[1] == slow.getsockname()[1]:
                    connection.transport.get_extra_info("socket").setsockopt(
                        socket.SOL_SOCKET, socket.SO_SNDBUF, 4096
                    )
            longest = 0.0
            for i in range(3000):
                t0 = time.perf_counter()
                outputs.send(i, frames[i % 3])
                longest = max(longest, time.perf_counter() - t0)
                if i % 50 == 0:
                    while True:  # the reading client keeps up
                        try:
                            fast.append(reader.recv(timeout=0))
                        except TimeoutError:
                            break
            time.sleep(0.2)
            while True:
                try:
                    fast.append(reader.recv(timeout=0.2))
                except TimeoutError:
                    break
    finally:
        slow.close()
        outputs.close()
    assert ws.refused > 100  # the slow client missed frames
    assert len(fast) == 3000  # the reading one got every frame
    assert ws.sent == 3000 + (3000 - ws.refused)
    assert longest < 0.25  # no send waited for a client (a blocked one would wait for ever)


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
