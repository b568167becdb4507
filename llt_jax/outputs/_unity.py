"""The one conversion from the tracker's frames to Unity's, used by every OSC output.

Ours (DESIGN.md, "Units and frames"): right-handed, x forward (the world's x = the initial heading), y left,
z up. Unity (and VMC, VRChat, VirtualMotionTracker's `/VMT/Room/Unity`): left-handed, X right, Y up, Z
forward. A point maps by the reflection `M = kinematics.M_UNITY_FROM_OURS`, `(X, Y, Z) = (-y, z, x)`; a
rotation matrix `R` (of ours, acting on our coordinates) becomes `M R M^T` (det M = -1, so the result is a
proper rotation again). Its quaternion: the angle stays and the axis maps as an axial vector, `-M a`, so
`(w, x, y, z)` of ours becomes `(X, Y, Z, W) = (y, -z, -x, w)` in Unity, which writes it x, y, z, w.

Unity's formulas are the usual ones on its coordinates (`Quaternion.Euler(0, 90, 0) * Vector3.forward` is
`Vector3.right`): a positive angle about +Y turns +Z toward +X, clockwise seen from above.

Batching: every function broadcasts over leading axes; float64 in, float64 out.
"""

from __future__ import annotations

import numpy as np

from kinematics import M_UNITY_FROM_OURS

__all__ = [
    "M_UNITY_FROM_OURS",
    "unity_euler_degrees",
    "unity_position",
    "unity_quaternion_xyzw",
    "unity_rotation",
]

# M_UNITY_FROM_OURS as a signed permutation: Unity axis i is sign[i] * our axis axis[i]
_AXIS = np.array([1, 2, 0])
_SIGN = np.array([-1.0, 1.0, 1.0])
assert np.array_equal(M_UNITY_FROM_OURS, _SIGN[:, None] * np.eye(3)[_AXIS])
_SIGNS = _SIGN[:, None] * _SIGN[None, :]


def unity_position(p: np.ndarray) -> np.ndarray:
    """Points or vectors (..., 3) of ours (metres) in Unity's axes: `(X, Y, Z) = (-y, z, x)`."""
    return np.asarray(p, np.float64)[..., _AXIS] * _SIGN


def unity_rotation(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of ours as Unity matrices, `M R M^T` (acting on Unity coordinates)."""
    return np.asarray(R, np.float64)[..., _AXIS[:, None], _AXIS[None, :]] * _SIGNS


def _quaternion_table() -> tuple[np.ndarray, np.ndarray]:
    """The affine map from a rotation matrix's nine entries (row-major) to 20 numbers: the symmetric
    matrix whose row k (ours: w, x, y, z) is `4 q_k q`, each row written in Unity's order x, y, z, w with
    Unity's signs (`(y, -z, -x, w)` of ours), then its diagonal `4 q_k^2` in our order w, x, y, z."""
    # ours: S[k, l] = 4 q_k q_l as coefficients of (m00 m01 m02 m10 m11 m12 m20 m21 m22) plus a constant
    S = np.zeros((4, 4, 10))
    S[0, 0] = [1, 0, 0, 0, 1, 0, 0, 0, 1, 1]  # 1 + m00 + m11 + m22 (w)
    S[1, 1] = [1, 0, 0, 0, -1, 0, 0, 0, -1, 1]  # 1 + m00 - m11 - m22 (x)
    S[2, 2] = [-1, 0, 0, 0, 1, 0, 0, 0, -1, 1]  # 1 - m00 + m11 - m22 (y)
    S[3, 3] = [-1, 0, 0, 0, -1, 0, 0, 0, 1, 1]  # 1 - m00 - m11 + m22 (z)
    S[0, 1] = S[1, 0] = [0, 0, 0, 0, 0, -1, 0, 1, 0, 0]  # m21 - m12
    S[0, 2] = S[2, 0] = [0, 0, 1, 0, 0, 0, -1, 0, 0, 0]  # m02 - m20
    S[0, 3] = S[3, 0] = [0, -1, 0, 1, 0, 0, 0, 0, 0, 0]  # m10 - m01
    S[1, 2] = S[2, 1] = [0, 1, 0, 1, 0, 0, 0, 0, 0, 0]  # m01 + m10
    S[1, 3] = S[3, 1] = [0, 0, 1, 0, 0, 0, 1, 0, 0, 0]  # m02 + m20
    S[2, 3] = S[3, 2] = [0, 0, 0, 0, 0, 1, 0, 1, 0, 0]  # m12 + m21
    unity = S[:, [2, 3, 1, 0]] * np.array([1.0, -1.0, -1.0, 1.0])[None, :, None]
    table = np.concatenate([unity.reshape(16, 10), S[[0, 1, 2, 3], [0, 1, 2, 3]]])  # (20, 10)
    return np.ascontiguousarray(table[:, :9].T), table[:, 9].copy()


_Q_LINEAR, _Q_CONSTANT = _quaternion_table()
# the entries of U = unity_rotation(R) that the Euler angles need, as signed entries of R (row-major):
# -U12 = -m20, U02 = -m10, U10 = -m21, U22 = m00, U11 = m22
_EULER_ENTRIES = np.array([6, 3, 7, 0, 8])
_EULER_SIGNS = np.array([-1.0, -1.0, -1.0, 1.0, 1.0])


def unity_quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of ours as Unity quaternions (..., 4) in Unity's order x, y, z, w
    (w >= 0).

    Shepperd's method (as `kinematics.geometry_np.quat_from_matrix`): each quaternion from the row of the
    symmetric matrix `4 q q^T` with the largest diagonal entry, all of that matrix (already in Unity's order
    and signs) from one matrix product: this runs for every frame of every output."""
    R = np.asarray(R, np.float64)
    shape = R.shape[:-2]
    m = R.reshape(-1, 9)
    n = m.shape[0]
    table = m @ _Q_LINEAR + _Q_CONSTANT  # (N, 20)
    k = table[:, 16:].argmax(axis=1)
    q = table[:, :16].reshape(n, 4, 4)[np.arange(n), k]  # (N, 4): 4 q_k (x, y, z, w) in Unity's
    scale = np.where(q[:, 3] < 0.0, -1.0, 1.0) / np.sqrt((q * q) @ np.ones(4))
    return (q * scale[:, None]).reshape(*shape, 4)


def unity_euler_degrees(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of ours as Unity Euler angles (..., 3): (x, y, z) in degrees, in
    (-180, 180], with Unity's convention (`Quaternion.Euler`, `Transform.eulerAngles`; VRChat's OSC
    trackers): the rotation is `Ry(y) Rx(x) Rz(z)` in Unity's coordinates, i.e. about z first, then x,
    then y. At x = +-90 degrees (gimbal lock) z is 0 and y carries the rest."""
    R = np.asarray(R, np.float64)
    shape = R.shape[:-2]
    u = R.reshape(-1, 9)[:, _EULER_ENTRIES] * _EULER_SIGNS  # -U12, U02, U10, U22, U11
    sx = np.minimum(np.maximum(u[:, 0], -1.0), 1.0)
    angles = np.empty((u.shape[0], 3))
    angles[:, 0] = np.arcsin(sx)
    angles[:, 1:] = np.arctan2(u[:, 1:3], u[:, 3:5])  # y = atan2(U02, U22), z = atan2(U10, U11)
    locked = np.abs(sx) > 1.0 - 1e-9
    if locked.any():
        U = unity_rotation(R.reshape(-1, 3, 3)[locked])
        angles[locked, 1] = np.arctan2(np.where(sx[locked] > 0, U[:, 0, 1], -U[:, 0, 1]), U[:, 0, 0])
        angles[locked, 2] = 0.0
    return np.degrees(angles, out=angles).reshape(*shape, 3)
