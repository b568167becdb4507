"""The independent reference the outputs' tests hold `llt_jax.outputs` to (imported by the tests, not
collected: no test_ prefix): synthetic tracker frames with known poses, and the conversion to Unity's axes
written out here (`B`) with rotations through scipy, independently of the package's `_unity`."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

import kinematics as kin
import llt_jax as L
from llt_jax.outputs import VMC_BONES

# Unity from ours, written from the axes: X = right = -(our y, left), Y = up = our z, Z = forward = our x.
B = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
ATOL_M = 1e-4  # float32 poses sent as OSC float32
ATOL_R = 1e-4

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


def example_frames(skeleton) -> list[L.TrackerFrame]:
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
