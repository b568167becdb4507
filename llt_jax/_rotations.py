"""Rotations and rigid transforms: the 6D representation, yaw about the floor normal, SE(2)/SE(3) helpers.

Batching: every function broadcasts over leading `(*batch, ...)` axes. Matrices act on column vectors;
`T_a_b` (4x4) maps points in frame b to frame a. jaxlie supplies the SO(3) exponential and logarithm.
"""

from __future__ import annotations

import jax.numpy as jnp
import jaxlie
from jax import Array
from jax.typing import ArrayLike

from ._numerics import safe_arctan2, safe_normalize


def rot6d_from_matrix(R: ArrayLike) -> Array:
    """The 6D representation of Zhou et al. (CVPR 2019): the first two columns, stacked.

    Shape: (..., 3, 3) -> (..., 6) = (R[:, 0], R[:, 1]).
    """
    R = jnp.asarray(R)
    return jnp.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def matrix_from_rot6d(r6: ArrayLike) -> Array:
    """Gram-Schmidt of the two 3-vectors of a 6D representation into a rotation matrix.

    Shape: (..., 6) -> (..., 3, 3). Degenerate inputs (zero or parallel vectors) give finite values
    and finite gradients, not NaN.
    """
    r6 = jnp.asarray(r6)
    a1, a2 = r6[..., 0:3], r6[..., 3:6]
    b1 = safe_normalize(a1)
    b2 = safe_normalize(a2 - jnp.sum(b1 * a2, axis=-1, keepdims=True) * b1)
    b3 = jnp.cross(b1, b2)
    return jnp.stack([b1, b2, b3], axis=-1)


def rot_z(yaw: ArrayLike) -> Array:
    """Rotation by `yaw` radians about +z. Shape: (...) -> (..., 3, 3)."""
    yaw = jnp.asarray(yaw)
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    zero, one = jnp.zeros_like(yaw), jnp.ones_like(yaw)
    return jnp.stack(
        [jnp.stack([c, -s, zero], -1), jnp.stack([s, c, zero], -1), jnp.stack([zero, zero, one], -1)], -2
    )


def rot_2d(angle: ArrayLike) -> Array:
    """2x2 rotation. Shape: (...) -> (..., 2, 2)."""
    angle = jnp.asarray(angle)
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.stack([jnp.stack([c, -s], -1), jnp.stack([s, c], -1)], -2)


def floor_frame(normal: ArrayLike, forward: ArrayLike = (0.0, 0.0, 1.0)) -> Array:
    """A rotation whose z axis is the floor normal and whose x axis is `forward` projected on the floor.

    In the camera frame (OpenCV axes) the default `forward` is the optical axis, so the floor frame is
    x forward, y left, z up, like the heading frame. Shape: normal (..., 3) -> (..., 3, 3).
    If `forward` is parallel to the normal, the camera x axis is used instead.
    """
    n = safe_normalize(jnp.asarray(normal))
    f = jnp.broadcast_to(jnp.asarray(forward, dtype=n.dtype), n.shape)
    f_proj = f - jnp.sum(f * n, axis=-1, keepdims=True) * n
    alt = jnp.broadcast_to(jnp.asarray([1.0, 0.0, 0.0], dtype=n.dtype), n.shape)
    alt_proj = alt - jnp.sum(alt * n, axis=-1, keepdims=True) * n
    use_alt = jnp.sum(f_proj * f_proj, axis=-1, keepdims=True) < 1e-8
    x = safe_normalize(jnp.where(use_alt, alt_proj, f_proj))
    y = jnp.cross(n, x)
    return jnp.stack([x, y, n], axis=-1)


def yaw_of(R: ArrayLike, normal: ArrayLike | None = None, forward: ArrayLike = (0.0, 0.0, 1.0)) -> Array:
    """Yaw of a rotation about the floor normal: the angle of its x axis projected on the floor.

    With `normal=None` the frame is z-up (the world) and this is `atan2(R[1, 0], R[0, 0])`. With a normal
    (e.g. the floor normal in the camera frame) the angle is measured in `floor_frame(normal, forward)`.
    Shape: (..., 3, 3) -> (...).
    """
    R = jnp.asarray(R)
    x = R[..., :, 0]
    if normal is None:
        return safe_arctan2(x[..., 1], x[..., 0])
    F = floor_frame(normal, forward)
    return safe_arctan2(jnp.sum(x * F[..., :, 1], -1), jnp.sum(x * F[..., :, 0], -1))


def make_transform(R: ArrayLike, t: ArrayLike) -> Array:
    """Homogeneous 4x4 from a rotation (..., 3, 3) and a translation (..., 3)."""
    R = jnp.asarray(R)
    t = jnp.asarray(t, dtype=R.dtype)
    batch = jnp.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    R = jnp.broadcast_to(R, (*batch, 3, 3))
    t = jnp.broadcast_to(t, (*batch, 3))
    top = jnp.concatenate([R, t[..., :, None]], axis=-1)
    bottom = jnp.broadcast_to(jnp.asarray([0.0, 0.0, 0.0, 1.0], dtype=R.dtype), (*batch, 1, 4))
    return jnp.concatenate([top, bottom], axis=-2)


def invert_transform(T: ArrayLike) -> Array:
    """Inverse of a rigid 4x4 transform (uses the rotation's transpose)."""
    T = jnp.asarray(T)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = jnp.swapaxes(R, -1, -2)
    return make_transform(Rt, -jnp.einsum("...ij,...j->...i", Rt, t))


def transform_points(T: ArrayLike, p: ArrayLike) -> Array:
    """Apply a 4x4 transform to points. T (..., 4, 4), p (..., 3) -> (..., 3)."""
    T = jnp.asarray(T)
    p = jnp.asarray(p)
    return jnp.einsum("...ij,...j->...i", T[..., :3, :3], p) + T[..., :3, 3]


def se2_from_xy_yaw(xy: ArrayLike, yaw: ArrayLike) -> Array:
    """3x3 homogeneous SE(2) from a position (..., 2) and yaw (...)."""
    xy = jnp.asarray(xy)
    R = rot_2d(yaw)
    batch = jnp.broadcast_shapes(R.shape[:-2], xy.shape[:-1])
    top = jnp.concatenate(
        [jnp.broadcast_to(R, (*batch, 2, 2)), jnp.broadcast_to(xy, (*batch, 2))[..., None]], -1
    )
    bottom = jnp.broadcast_to(jnp.asarray([0.0, 0.0, 1.0], dtype=top.dtype), (*batch, 1, 3))
    return jnp.concatenate([top, bottom], axis=-2)


def planar_pose(T_world_x: ArrayLike) -> tuple[Array, Array]:
    """Floor position (..., 2) and yaw (...) of a 4x4 pose in a z-up frame."""
    T_world_x = jnp.asarray(T_world_x)
    return T_world_x[..., :2, 3], yaw_of(T_world_x[..., :3, :3])


def rotation_angle(R: ArrayLike) -> Array:
    """Angle (radians, in [0, pi]) of a rotation matrix, via jaxlie's SO(3) logarithm. (..., 3, 3) -> (...)."""
    R = jnp.asarray(R)
    log = jaxlie.SO3.from_matrix(R).log()
    return jnp.linalg.norm(log, axis=-1)


def rotation_between(R_a: ArrayLike, R_b: ArrayLike) -> Array:
    """Angle of `R_a^T R_b`: the geodesic distance between two rotations. (..., 3, 3) -> (...)."""
    R_a = jnp.asarray(R_a)
    R_b = jnp.asarray(R_b)
    return rotation_angle(jnp.swapaxes(R_a, -1, -2) @ R_b)


def so3_exp(omega: ArrayLike) -> Array:
    """Rotation matrix of an axis-angle vector (jaxlie's exponential). (..., 3) -> (..., 3, 3)."""
    return jaxlie.SO3.exp(jnp.asarray(omega)).as_matrix()
