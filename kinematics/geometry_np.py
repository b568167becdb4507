"""Rotations and rigid transforms in NumPy, for host-side code (simulation, BVH import, rendering, I/O).

The JAX twin is `kinematics._geometry` (re-exported by `llt_jax`); this is the one NumPy module, so that
every host-side package builds rotations, quaternions and inverse transforms the same way. Batching: every
function broadcasts over leading `(*batch, ...)` axes; float64 unless the input says otherwise. Matrices
act on column vectors; `T_a_b` (4x4) maps points in frame b to frame a. Quaternions are `wxyz`.
"""

from __future__ import annotations

import numpy as np


def axis_rotation(axis: int, angle_rad: np.ndarray | float) -> np.ndarray:
    """Rotation by `angle_rad` about coordinate axis `axis` (0 x, 1 y, 2 z). Shape: (...) -> (..., 3, 3)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    R = np.zeros(np.shape(angle_rad) + (3, 3))
    i, j = (axis + 1) % 3, (axis + 2) % 3
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


AXIS_INDEX = {"X": 0, "Y": 1, "Z": 2}
"""Coordinate axis names (as in BVH rotation channels and Euler orders) and their indices."""


def matrix_from_euler(angles_deg: np.ndarray, order: str) -> np.ndarray:
    """Rotation matrices from intrinsic Euler angles in degrees, as BVH rotation channels mean them.

    `order` names the axes in channel order ("ZXY": `Rz(a0) @ Rx(a1) @ Ry(a2)`); any length from 0 to 3.
    Shape: (..., len(order)) -> (..., 3, 3).
    """
    angles = np.deg2rad(np.asarray(angles_deg, dtype=np.float64))
    if angles.shape[-1:] != (len(order),):
        raise ValueError(f"matrix_from_euler: {angles.shape[-1]} angles for order {order!r}")
    R = np.broadcast_to(np.eye(3), angles.shape[:-1] + (3, 3)).copy()
    for k, axis in enumerate(order.upper()):
        R = R @ axis_rotation(AXIS_INDEX[axis], angles[..., k])
    return R


def euler_from_matrix(R: np.ndarray, order: str) -> np.ndarray:
    """Intrinsic Euler angles in degrees (three distinct axes, e.g. "ZXY") with `matrix_from_euler(a, order) == R`.

    The middle angle lies in [-90, 90]; at gimbal lock (middle angle +-90) the last angle is set to 0.
    Shape: (..., 3, 3) -> (..., 3).
    """
    order = order.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise ValueError(f"euler_from_matrix: order must use X, Y and Z once each, got {order!r}")
    R = np.asarray(R, dtype=np.float64)
    i, j, k = (AXIS_INDEX[a] for a in order)
    # Cyclic orders (XYZ, YZX, ZXY) have sign +1, the others -1 (the sign of the permutation).
    s = 1.0 if (j - i) % 3 == 1 else -1.0
    sin_b = np.clip(s * R[..., i, k], -1.0, 1.0)
    b = np.arcsin(sin_b)
    a = np.arctan2(-s * R[..., j, k], R[..., k, k])
    c = np.arctan2(-s * R[..., i, j], R[..., i, i])
    # Gimbal lock: only a + c (or a - c) is defined; put it all in a.
    locked = np.abs(sin_b) > 1.0 - 1e-12
    if np.any(locked):
        a_locked = np.arctan2(s * R[..., k, j], R[..., j, j])
        a = np.where(locked, a_locked, a)
        c = np.where(locked, 0.0, c)
    return np.rad2deg(np.stack([a, b, c], axis=-1))


def rot_x(angle_rad: np.ndarray | float) -> np.ndarray:
    """Rotation about +x. Shape: (...) -> (..., 3, 3)."""
    return axis_rotation(0, angle_rad)


def rot_y(angle_rad: np.ndarray | float) -> np.ndarray:
    """Rotation about +y. Shape: (...) -> (..., 3, 3)."""
    return axis_rotation(1, angle_rad)


def rot_z(angle_rad: np.ndarray | float) -> np.ndarray:
    """Rotation about +z. Shape: (...) -> (..., 3, 3)."""
    return axis_rotation(2, angle_rad)


def rot_2d(angle_rad: np.ndarray | float) -> np.ndarray:
    """2x2 rotation. Shape: (...) -> (..., 2, 2)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def rpy_matrix(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """`Rz(yaw) @ Ry(pitch) @ Rx(roll)` in closed form. Shapes: (...) each -> (..., 3, 3)."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    R = np.empty(np.shape(yaw) + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 homogeneous transforms from rotations (..., 3, 3) and translations (..., 3)."""
    R, t = np.asarray(R), np.asarray(t)
    batch = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(batch + (4, 4), dtype=np.result_type(R, t, np.float64))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid 4x4 transforms (..., 4, 4), through the rotation's transpose."""
    R = T[..., :3, :3]
    Rt = np.swapaxes(R, -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def transform_points(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply 4x4 transforms (..., 4, 4) to points (..., 3)."""
    return np.einsum("...ij,...j->...i", T[..., :3, :3], p) + T[..., :3, 3]


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) wxyz of rotation matrices (..., 3, 3) (Shepperd's method, w >= 0)."""
    R = np.asarray(R, dtype=np.float64)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    trace = m00 + m11 + m22
    cand = np.stack([trace, m00, m11, m22], axis=-1)
    k = np.argmax(cand, axis=-1)
    # Each branch divides by its largest component, so none divides by a small number.
    w = np.sqrt(np.maximum(1.0 + trace, 0.0)) * 0.5
    x = np.sqrt(np.maximum(1.0 + m00 - m11 - m22, 0.0)) * 0.5
    y = np.sqrt(np.maximum(1.0 - m00 + m11 - m22, 0.0)) * 0.5
    z = np.sqrt(np.maximum(1.0 - m00 - m11 + m22, 0.0)) * 0.5
    r21, r12 = R[..., 2, 1], R[..., 1, 2]
    r02, r20 = R[..., 0, 2], R[..., 2, 0]
    r10, r01 = R[..., 1, 0], R[..., 0, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        b0 = np.stack([w, (r21 - r12) / (4 * w), (r02 - r20) / (4 * w), (r10 - r01) / (4 * w)], -1)
        b1 = np.stack([(r21 - r12) / (4 * x), x, (r01 + r10) / (4 * x), (r02 + r20) / (4 * x)], -1)
        b2 = np.stack([(r02 - r20) / (4 * y), (r01 + r10) / (4 * y), y, (r12 + r21) / (4 * y)], -1)
        b3 = np.stack([(r10 - r01) / (4 * z), (r02 + r20) / (4 * z), (r12 + r21) / (4 * z), z], -1)
    q = np.select([k[..., None] == i for i in range(4)], [b0, b1, b2, b3])
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) wxyz (normalised first)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Spherical interpolation of unit quaternions (..., 4) by weights (...) in [0, 1], shortest arc."""
    dot = np.sum(q0 * q1, axis=-1)
    q1 = np.where(dot[..., None] < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_t = np.sin(theta)
    small = sin_t < 1e-9
    safe = np.where(small, 1.0, sin_t)
    a = np.where(small, 1.0 - w, np.sin((1.0 - w) * theta) / safe)
    b = np.where(small, w, np.sin(w * theta) / safe)
    q = a[..., None] * q0 + b[..., None] * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)
