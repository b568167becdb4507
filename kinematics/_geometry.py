"""The JAX geometry module: safe numerics, rotations, rigid transforms, the 6D representation, yaw about
the floor, and the structure-of-arrays helpers of the marker fits.

Every package uses this one module (`kinematics` imports nothing of ours, so it lives here and `llt_jax`
re-exports its public names); the NumPy twin for host-side code is `kinematics.geometry_np`.
Batching: every function broadcasts over leading `(*batch, ...)` axes; matrices act on column vectors;
`T_a_b` (4x4) maps points in frame b to frame a.

Safe numerics guard the *input* of the non-smooth operation with the double-`where` trick: guarding only
the output still lets a NaN or inf gradient through the unselected branch (STYLE.md, "Numerics").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

# ------------------------------------------------------------------------------------ safe numerics


def safe_norm(x: ArrayLike, axis: int = -1, keepdims: bool = False, eps: float = 1e-12) -> Array:
    """Euclidean norm with a zero (not NaN) gradient where `x` is zero."""
    x = jnp.asarray(x)
    sq = jnp.sum(x * x, axis=axis, keepdims=keepdims)
    tiny = sq <= eps * eps
    safe_sq = jnp.where(tiny, 1.0, sq)
    return jnp.where(tiny, 0.0, jnp.sqrt(safe_sq))


def safe_normalize(x: ArrayLike, axis: int = -1, eps: float = 1e-12) -> Array:
    """`x / |x|`; where `|x|` is (nearly) zero the result is zero, with finite gradients."""
    x = jnp.asarray(x)
    sq = jnp.sum(x * x, axis=axis, keepdims=True)
    tiny = sq <= eps * eps
    safe_sq = jnp.where(tiny, 1.0, sq)
    return jnp.where(tiny, 0.0, x / jnp.sqrt(safe_sq))


def safe_div(num: ArrayLike, den: ArrayLike, eps: float = 1e-12) -> Array:
    """`num / den`, zero where `|den| <= eps`, with finite gradients."""
    num = jnp.asarray(num)
    den = jnp.asarray(den)
    tiny = jnp.abs(den) <= eps
    safe_den = jnp.where(tiny, 1.0, den)
    return jnp.where(tiny, 0.0, num / safe_den)


def safe_arctan2(y: ArrayLike, x: ArrayLike, eps: float = 1e-12) -> Array:
    """`arctan2(y, x)`, zero at the origin, with finite gradients there."""
    y = jnp.asarray(y)
    x = jnp.asarray(x)
    tiny = (jnp.abs(x) <= eps) & (jnp.abs(y) <= eps)
    safe_x = jnp.where(tiny, 1.0, x)
    safe_y = jnp.where(tiny, 0.0, y)
    return jnp.where(tiny, 0.0, jnp.arctan2(safe_y, safe_x))


def wrap_angle(angle: ArrayLike) -> Array:
    """Wrap radians to [-pi, pi)."""
    angle = jnp.asarray(angle)
    return (angle + jnp.pi) % (2.0 * jnp.pi) - jnp.pi


# ---------------------------------------------------------------------------------------- rotations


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


def _axis_rotation(angle: ArrayLike, axis: int) -> Array:
    angle = jnp.asarray(angle)
    c, s = jnp.cos(angle), jnp.sin(angle)
    zero, one = jnp.zeros_like(angle), jnp.ones_like(angle)
    rows = {
        0: ((one, zero, zero), (zero, c, -s), (zero, s, c)),
        1: ((c, zero, s), (zero, one, zero), (-s, zero, c)),
        2: ((c, -s, zero), (s, c, zero), (zero, zero, one)),
    }[axis]
    return jnp.stack([jnp.stack(r, -1) for r in rows], -2)


def rot_x(angle: ArrayLike) -> Array:
    """Rotation by `angle` radians about +x. Shape: (...) -> (..., 3, 3)."""
    return _axis_rotation(angle, 0)


def rot_y(angle: ArrayLike) -> Array:
    """Rotation by `angle` radians about +y. Shape: (...) -> (..., 3, 3)."""
    return _axis_rotation(angle, 1)


def rot_z(angle: ArrayLike) -> Array:
    """Rotation by `angle` radians about +z. Shape: (...) -> (..., 3, 3)."""
    return _axis_rotation(angle, 2)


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


# --------------------------------------------------------------------------------------- transforms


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
    """Inverse of a rigid 4x4 transform. Shape: (..., 4, 4)."""
    T = jnp.asarray(T)
    Rt = jnp.swapaxes(T[..., :3, :3], -1, -2)
    return make_transform(Rt, -(Rt @ T[..., :3, 3:4])[..., 0])


def planar_pose(T_world_x: ArrayLike) -> tuple[Array, Array]:
    """Floor position (..., 2) and yaw (...) of a 4x4 pose in a z-up frame."""
    T_world_x = jnp.asarray(T_world_x)
    return T_world_x[..., :2, 3], yaw_of(T_world_x[..., :3, :3])


def matvec3(A: Array, v: Array) -> Array:
    """`A @ v` for stacks of small matrices and vectors. Shapes: (..., n, k), (..., k) -> (..., n)."""
    return jnp.sum(A * v[..., None, :], axis=-1)


# ------------------------------------------------ 3-vectors and 3x3 matrices as tuples over the batch
# Structure of arrays: XLA lowers tiny batched matmuls on the CPU to slow library calls; written
# elementwise, a whole marker fit fuses into a few loops over the batch (llt_jax._procrustes).


def soa_dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def soa_sub(u, v):
    return (u[0] - v[0], u[1] - v[1], u[2] - v[2])


def soa_scale(u, s):
    return (u[0] * s, u[1] * s, u[2] * s)


def soa_cross(u, v):
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


def soa_matvec(M, v):
    return tuple(M[i][0] * v[0] + M[i][1] * v[1] + M[i][2] * v[2] for i in range(3))


def soa_matTvec(M, v):
    return tuple(M[0][i] * v[0] + M[1][i] * v[1] + M[2][i] * v[2] for i in range(3))


def soa_normalize(u):
    sq = soa_dot(u, u)
    tiny = sq <= 1e-30
    inv = jax.lax.rsqrt(jnp.where(tiny, 1.0, sq))
    return tuple(jnp.where(tiny, 0.0, c * inv) for c in u)


def soa_floor_axes(n):
    """Floor frame columns (x forward, y left, z = n) for the camera: the optical axis projected."""
    n = soa_normalize(n)
    fx = tuple(-n[2] * n[i] for i in range(3))
    fx = (fx[0], fx[1], fx[2] + 1.0)  # e_z - (n . e_z) n
    alt = (1.0 - n[0] * n[0], -n[0] * n[1], -n[0] * n[2])  # e_x projected, if looking straight along n
    use_alt = soa_dot(fx, fx) < 1e-8
    x = soa_normalize(tuple(jnp.where(use_alt, a, f) for a, f in zip(alt, fx, strict=True)))
    return x, soa_cross(n, x), n


def soa_matrix_from_quat(q):
    qw, qx, qy, qz = q
    return (
        (qw * qw + qx * qx - qy * qy - qz * qz, 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)),
        (2 * (qx * qy + qw * qz), qw * qw - qx * qx + qy * qy - qz * qz, 2 * (qy * qz - qw * qx)),
        (2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), qw * qw - qx * qx - qy * qy + qz * qz),
    )
