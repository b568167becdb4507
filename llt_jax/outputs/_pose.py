"""One tracker frame as the poses the OSC outputs send: VMC bones, trackers, all in Unity's frames.

`LegChain` is the skeleton's leg chain on the host (numpy forward kinematics of the joint angles `q`,
the same chain as `kinematics.forward_kinematics`), read once when an output opens. `unity_pose` turns one
`llt_jax.TrackerFrame` (numpy arrays, no time axis) into a `UnityPose`, converting with `_unity` only.

The VMC bones are Unity `HumanBodyBones` with LOCAL poses: each bone's position and rotation in its parent
bone's frame, where the identity rotation is the normalized T-pose of a VRM model (every bone's axes
parallel to the avatar's root: X right, Y up, Z forward). At zero joint angles our skeleton stands upright
with straight legs and flat feet and every link frame parallel to the waist's (kinematics._skeleton), which
for the legs is that T-pose: the local rotations are the chain's own relative rotations, converted.

- Root (`/VMC/Ext/Root/Pos`): the floor point under the waist, turned by the waist's heading (yaw) only.
- Hips: the waist frame (the belt, `T_world_waist`), relative to the root: position `(0, height, 0)`,
  rotation the waist's pitch and roll.
- UpperLeg, LowerLeg, Foot: the skeleton's thigh, shank and foot links (the hip's three joints make the
  UpperLeg's rotation, the ankle's two the Foot's), positions at the hip, knee and ankle joint centres.
- Toes: the skeleton's toe link where it has one (`template_skeleton(with_toes=True)`); otherwise the
  identity rotation (toes in line with the foot) at the ball of the foot, `BALL_FRACTION` of the way from
  the heel point to the toe tip point of `skeleton.points_foot`.

Trackers (VRChat, VirtualMotionTracker), world poses in Unity's axes: the hip tracker is the waist frame
(a tracker on the belt, where the camera is), the feet are the avatar's feet (`Ts_world_foot`: the ankle
joint, x toward the toes), the knees are the knee joint centres with the shank's rotation, and the head is
`head_offset` from the waist in its heading frame (yaw only: x forward, y left, z up), looking level along
the heading.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from kinematics import Skeleton

from ._unity import unity_euler_degrees, unity_position, unity_quaternion_xyzw

VMC_BONES = (
    "Hips",
    "LeftUpperLeg",
    "RightUpperLeg",
    "LeftLowerLeg",
    "RightLowerLeg",
    "LeftFoot",
    "RightFoot",
    "LeftToes",
    "RightToes",
)
"""The Unity `HumanBodyBones` names the VMC output sends, in the order of `UnityPose.bone_*`."""

TRACKERS = ("hip", "left_foot", "right_foot", "left_knee", "right_knee", "head")
"""The order of `UnityPose.tracker_*`."""

DEFAULT_HEAD_OFFSET = (0.08, 0.0, 0.63)
"""Metres from the waist (belt) to the head (between the eyes) in the waist's heading frame: an average
adult (stature about 1.74 m, eyes about 1.63 m above the floor, the belt about 1.0 m)."""

BALL_FRACTION = 0.77
"""The ball of the foot (toe joint) from the heel point toward the toe tip: the template's toe joint
(kinematics._skeleton: ball 0.55, heel 0.22 of the foot length from the ankle)."""

_SIDES = ("left", "right")


class UnityPose(NamedTuple):
    """One frame in Unity's axes (left-handed, X right, Y up, Z forward; metres; quaternions x, y, z, w)."""

    time: float
    """Seconds (the tracker's timestamp)."""
    root_position: np.ndarray
    """Shape: (3,). The VMC root: the floor point under the waist, in the world."""
    root_quaternion: np.ndarray
    """Shape: (4,). The VMC root's rotation: the waist's heading (about Y only)."""
    bone_positions: np.ndarray
    """Shape: (9, 3). `VMC_BONES` positions in their parent bone's frame (Hips: in the root's)."""
    bone_quaternions: np.ndarray
    """Shape: (9, 4). `VMC_BONES` rotations relative to their parent bone (identity = T-pose)."""
    tracker_positions: np.ndarray
    """Shape: (6, 3). `TRACKERS` positions in the world."""
    tracker_quaternions: np.ndarray
    """Shape: (6, 4). `TRACKERS` rotations in the world."""
    tracker_euler_degrees: np.ndarray
    """Shape: (6, 3). `TRACKERS` rotations as Unity Euler angles (x, y, z), degrees
    (`unity_euler_degrees`)."""
    feet_seen: np.ndarray
    """Shape: (2,) bool. Whether each foot was seen this frame (`fit_kind > 0`)."""


def _skew(v: np.ndarray) -> np.ndarray:
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = np.zeros_like(x)
    return np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(*v.shape[:-1], 3, 3)


class LegChain:
    """The skeleton's two legs as bone chains, with numpy forward kinematics (built once per output).

    Needs the template's leg links, `{left,right}_{thigh,shank}` and the feet (`skeleton.feet`), with
    mirrored legs (the same number of links in each bone on both sides).

    Everything that does not change from frame to frame is folded here into two affine maps, so that a
    frame's eight local bone poses take a handful of numpy operations (`local_transforms`): the joint angles
    to the arguments of one `sin` (`1`, `sin q` and `cos q` for every link), and those to every link
    transform of every bone's chain (Rodrigues' formula with the link's fixed offset), padded with the
    identity to the longest chain, which one batched product per step composes."""

    def __init__(self, skeleton: Skeleton):
        names = skeleton.link_names
        needed = [f"{side}_{part}" for side in _SIDES for part in ("thigh", "shank")]
        missing = [n for n in needed if n not in names]
        if missing:
            raise ValueError(
                f"the VMC and VRChat outputs need the template's leg links; the skeleton lacks {missing}"
            )
        T = np.asarray(skeleton.T_parent_link, np.float64)
        offset_R, offset_t = T[:, :3, :3], T[:, :3, 3]
        K = _skew(np.asarray(skeleton.joint_axis, np.float64))
        self.n_joints = skeleton.n_joints
        self.has_toes = all(f"{side}_toe" in names for side in _SIDES)
        bone_links = [
            (skeleton.link_index(f"{side}_thigh"), skeleton.link_index(f"{side}_shank"), skeleton.feet[i])
            for i, side in enumerate(_SIDES)
        ]
        if self.has_toes:
            bone_links = [
                (*b, skeleton.link_index(f"{side}_toe")) for b, side in zip(bone_links, _SIDES, strict=True)
            ]
        # per bone (UpperLeg, LowerLeg, Foot[, Toes]): the (left, right) link pairs from the parent bone
        # (exclusive) down to the bone (inclusive)
        self.chains: list[list[np.ndarray]] = []
        for k in range(len(bone_links[0])):
            pair = []
            for side in range(2):
                parent = 0 if k == 0 else bone_links[side][k - 1]
                path = skeleton.ancestors(bone_links[side][k])
                if parent not in path:
                    raise ValueError(f"link {names[bone_links[side][k]]} does not hang from {names[parent]}")
                pair.append(path[path.index(parent) + 1 :])
            if len(pair[0]) != len(pair[1]):
                left, right = ([names[i] for i in links] for links in pair)
                raise ValueError(f"the legs are not mirrored: {left} against {right}")
            self.chains.append([np.array(step) for step in zip(*pair, strict=True)])
        heel, tip = (np.asarray(skeleton.points_foot, np.float64)[:, i] for i in (0, 1))
        self.ball = heel + BALL_FRACTION * (tip - heel)
        """Shape: (2, 3). The ball of each foot in its foot frame (the Toes bone without a toe link)."""

        # every link transform as an affine function of c = (1, sin q_j, cos q_j) of its joint j:
        # R = offset_R (I + sin K + (1 - cos) K^2) (Rodrigues) = (offset_R + offset_R K^2) + sin offset_R K
        # - cos offset_R K^2, translation offset_t; a fixed link: R = offset_R (its sin and cos unused)
        n_links = len(names)
        link_joint = np.asarray(skeleton.link_joint)
        coefficients = np.zeros((n_links, 4, 4, 3))  # (link, row, column, coefficient of c)
        constant = np.zeros((n_links, 4, 4))
        constant[:, :3, :3] = offset_R
        constant[:, :3, 3] = offset_t
        constant[:, 3, 3] = 1.0
        for link, j in enumerate(link_joint):
            if j >= 0:
                RK, RK2 = offset_R[link] @ K[j], offset_R[link] @ K[j] @ K[j]
                coefficients[link, :3, :3] = np.stack([RK2, RK, -RK2], axis=-1)
        # the arguments of sin: (pi/2, q_j, q_j + pi/2) per link (sin(pi/2) is exactly 1)
        angle_map = np.zeros((n_links, 3, self.n_joints))
        angle_offset = np.tile([np.pi / 2, 0.0, np.pi / 2], (n_links, 1))
        for link, j in enumerate(link_joint):
            if j >= 0:
                angle_map[link, 1:, j] = 1.0
        self._angle_map = angle_map.reshape(3 * n_links, self.n_joints)
        self._angle_offset = angle_offset.reshape(-1)
        # per step (the longest chain's length) and per bone and side (UpperLeg left, right, LowerLeg, ...):
        # a link's transform, or a constant one (the identity that pads a shorter chain; the ball of the
        # foot for the Toes without a toe link)
        chains = [[[int(step[side]) for step in bone] for side in range(2)] for bone in self.chains]
        eye = np.eye(4)
        if not self.has_toes:
            chains.append([[("ball", side)] for side in range(2)])
        n_steps = max(len(c) for bone in chains for c in bone)
        linear = np.zeros((n_steps, 2 * len(chains), 4, 4, n_links, 3))
        bias = np.broadcast_to(eye, (n_steps, 2 * len(chains), 4, 4)).copy()
        for b, bone in enumerate(chains):
            for side, chain in enumerate(bone):
                for step, link in enumerate(chain):
                    slot = (step, 2 * b + side)
                    if isinstance(link, tuple):  # the ball of the foot
                        bias[slot][:3, 3] = self.ball[side]
                    else:
                        linear[slot][..., link, :] = coefficients[link]
                        bias[slot] = constant[link]
        self._n_steps = n_steps
        self._n_bones = 2 * len(chains)
        self._linear = np.ascontiguousarray(linear.reshape(-1, 3 * n_links))
        self._bias = bias.reshape(-1)

    def local_transforms(self, q: np.ndarray) -> np.ndarray:
        """The leg bones relative to their parent bones, in our axes: (8, 4, 4) homogeneous transforms
        (metres) of UpperLeg (in the waist frame), LowerLeg, Foot, Toes (in the parent bone's), each left
        then right. `q`: (J,) joint angles, radians."""
        q = np.asarray(q)
        if q.shape != (self.n_joints,):
            raise ValueError(f"q must be ({self.n_joints},), got {q.shape}")
        c = np.sin(self._angle_map @ q + self._angle_offset)  # (1, sin q, cos q) per link
        steps = (self._linear @ c + self._bias).reshape(self._n_steps, self._n_bones, 4, 4)
        T = steps[0]
        for step in steps[1:]:
            T = T @ step
        return T

    def local_poses(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The leg bones relative to their parent bones, in our axes: rotations (4, 2, 3, 3) and positions
        (4, 2, 3) (metres) of UpperLeg (in the waist frame), LowerLeg, Foot, Toes (in the parent bone's),
        left and right. `q`: (J,) joint angles, radians."""
        T = self.local_transforms(q).reshape(4, 2, 4, 4)
        return T[..., :3, :3], T[..., :3, 3]


def unity_pose(out, chain: LegChain, head_offset=DEFAULT_HEAD_OFFSET) -> UnityPose:
    """The `UnityPose` of one `llt_jax.TrackerFrame` (numpy arrays, no time axis).

    `head_offset`: (3,) metres, the head from the waist in its heading frame (x forward, y left, z up).

    One stack of 16 poses (root, the nine bones, the six trackers) goes through one conversion each to
    Unity's positions, quaternions and (trackers) Euler angles; the waist's heading is plain float math."""
    T = np.asarray(out.T_world_waist)
    r00, r01, r02, px, r10, r11, r12, py, r20, r21, r22, pz = T.ravel()[:12].tolist()
    norm = math.hypot(r00, r10)  # the heading (yaw) of the waist's x axis: (cos, sin)
    c, s = (r00 / norm, r10 / norm) if norm != 0.0 else (1.0, 0.0)
    ox, oy, oz = (float(v) for v in head_offset)
    yaw_frames = np.array(
        [
            *(c, -s, 0.0, px, s, c, 0.0, py, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0),  # root: under the waist
            # Hips: the waist relative to the root, (0, 0, height)
            *(c * r00 + s * r10, c * r01 + s * r11, c * r02 + s * r12, 0.0),
            *(c * r10 - s * r00, c * r11 - s * r01, c * r12 - s * r02, 0.0),
            *(r20, r21, r22, pz, 0.0, 0.0, 0.0, 1.0),
            # head: the offset in the waist's heading frame, looking level
            *(c, -s, 0.0, px + c * ox - s * oy, s, c, 0.0, py + s * ox + c * oy),
            *(0.0, 0.0, 1.0, pz + oz, 0.0, 0.0, 0.0, 1.0),
        ]
    ).reshape(3, 4, 4)
    local = chain.local_transforms(out.q)  # (8, 4, 4): UpperLeg, LowerLeg, Foot, Toes; left, right
    knees = T @ (local[0:2] @ local[2:4])  # the shank frames in the world
    # root, Hips, 8 leg bones; trackers: hip, feet, knees, head
    poses = np.concatenate([yaw_frames[:2], local, T[None], out.Ts_world_foot, knees, yaw_frames[2:]])
    poses = poses.astype(np.float64, copy=False)
    quaternions = unity_quaternion_xyzw(poses[:, :3, :3])
    positions = unity_position(poses[:, :3, 3])
    return UnityPose(
        time=float(out.time),
        root_position=positions[0],
        root_quaternion=quaternions[0],
        bone_positions=positions[1:10],
        bone_quaternions=quaternions[1:10],
        tracker_positions=positions[10:],
        tracker_quaternions=quaternions[10:],
        tracker_euler_degrees=unity_euler_degrees(poses[10:, :3, :3]),
        feet_seen=np.asarray(out.fit_kind) > 0,
    )
