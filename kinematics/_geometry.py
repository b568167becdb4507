"""Small SO(3)/SE(3) helpers for the leg chain, numerically safe and cheap.

`kinematics/` imports nothing of ours (DESIGN.md), so it keeps its own few helpers instead of using
`llt_jax._rotations`. Batching: every function broadcasts over leading `(*batch, ...)` axes; matrices
act on column vectors; `T_a_b` maps points in frame b to frame a.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike


def safe_norm(x: ArrayLike, axis: int = -1, keepdims: bool = False, eps: float = 1e-12) -> Array:
    """Euclidean norm with a zero (not NaN) gradient at zero (double-`where` on the input)."""
    x = jnp.asarray(x)
    sq = jnp.sum(x * x, axis=axis, keepdims=keepdims)
    tiny = sq <= eps * eps
    return jnp.where(tiny, 0.0, jnp.sqrt(jnp.where(tiny, 1.0, sq)))


def skew(v: ArrayLike) -> Array:
    """The cross-product matrix `[v]x`. Shape: (..., 3) -> (..., 3, 3)."""
    v = jnp.asarray(v)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack([jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1), jnp.stack([-y, x, o], -1)], -2)


def axis_angle_matrix(axis: ArrayLike, angle: ArrayLike) -> Array:
    """Rodrigues: rotation by `angle` about the unit `axis`. Shapes: (..., 3), (...) -> (..., 3, 3).

    Written as `c I + s [a]x + (1 - c) a a^T` with elementwise products only: on CPU, XLA runs batched
    3x3 `dot`s as one tiny GEMM each, many times slower than a fused elementwise loop.
    """
    axis = jnp.asarray(axis)
    angle = jnp.asarray(angle)[..., None, None]
    K = skew(axis)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=K.dtype), K.shape)
    outer = axis[..., :, None] * axis[..., None, :]
    c, s = jnp.cos(angle), jnp.sin(angle)
    return c * eye + s * K + (1.0 - c) * outer


def so3_exp(omega: ArrayLike) -> Array:
    """Rotation matrix of a rotation vector. Shape: (..., 3) -> (..., 3, 3); exact gradient at zero."""
    omega = jnp.asarray(omega)
    theta2 = jnp.sum(omega * omega, axis=-1)
    small = theta2 < 1e-8
    safe_theta2 = jnp.where(small, 1.0, theta2)
    safe_theta = jnp.sqrt(safe_theta2)
    a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(safe_theta) / safe_theta)
    b = jnp.where(small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(safe_theta)) / safe_theta2)
    K = skew(omega)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=K.dtype), K.shape)
    K2 = omega[..., :, None] * omega[..., None, :] - theta2[..., None, None] * eye  # [w]x^2, elementwise
    return eye + a[..., None, None] * K + b[..., None, None] * K2


def so3_log(R: ArrayLike) -> Array:
    """Rotation vector of a rotation matrix. Shape: (..., 3, 3) -> (..., 3).

    Uses `atan2(|s|, c)` with `s = vee(R - R^T) / 2`, which is accurate everywhere except at exactly
    180 degrees, where the axis is undefined anyway; finite values and gradients at the identity.
    """
    R = jnp.asarray(R)
    s = 0.5 * jnp.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1
    )
    c = 0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0)
    sin_theta = safe_norm(s)
    small = sin_theta < 1e-6
    theta = jnp.arctan2(sin_theta, c)
    # theta / sin(theta) -> 1 near the identity; guard the division's input, not only its output.
    scale = jnp.where(small, 1.0 + sin_theta**2 / 6.0, theta / jnp.where(small, 1.0, sin_theta))
    return scale[..., None] * s


def make_transform(R: ArrayLike, t: ArrayLike) -> Array:
    """4x4 homogeneous transform from `R` (..., 3, 3) and `t` (..., 3)."""
    R = jnp.asarray(R)
    t = jnp.asarray(t)
    batch = jnp.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    R = jnp.broadcast_to(R, (*batch, 3, 3))
    t = jnp.broadcast_to(t, (*batch, 3))
    top = jnp.concatenate([R, t[..., :, None]], axis=-1)
    bottom = jnp.broadcast_to(jnp.asarray([0.0, 0.0, 0.0, 1.0], dtype=top.dtype), (*batch, 1, 4))
    return jnp.concatenate([top, bottom], axis=-2)


def invert_transform(T: ArrayLike) -> Array:
    """Inverse of a rigid 4x4 transform. Shape: (..., 4, 4)."""
    T = jnp.asarray(T)
    Rt = jnp.swapaxes(T[..., :3, :3], -1, -2)
    return make_transform(Rt, -(Rt @ T[..., :3, 3:4])[..., 0])


def rot_x(angle: ArrayLike) -> Array:
    """Rotation about +x. Shape: (...) -> (..., 3, 3)."""
    angle = jnp.asarray(angle)
    return axis_angle_matrix(
        jnp.broadcast_to(jnp.asarray([1.0, 0.0, 0.0], angle.dtype), (*angle.shape, 3)), angle
    )


def rot_y(angle: ArrayLike) -> Array:
    """Rotation about +y. Shape: (...) -> (..., 3, 3)."""
    angle = jnp.asarray(angle)
    return axis_angle_matrix(
        jnp.broadcast_to(jnp.asarray([0.0, 1.0, 0.0], angle.dtype), (*angle.shape, 3)), angle
    )


def rot_z(angle: ArrayLike) -> Array:
    """Rotation about +z. Shape: (...) -> (..., 3, 3)."""
    angle = jnp.asarray(angle)
    return axis_angle_matrix(
        jnp.broadcast_to(jnp.asarray([0.0, 0.0, 1.0], angle.dtype), (*angle.shape, 3)), angle
    )


def matvec3(A: Array, v: Array) -> Array:
    """`A @ v` for stacks of small matrices and vectors. Shapes: (..., n, k), (..., k) -> (..., n)."""
    return jnp.sum(A * v[..., None, :], axis=-1)
