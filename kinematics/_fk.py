"""Forward kinematics and the geometric Jacobian of the feet.

Batching: joint angles `q` are (*batch, J); outputs lead with the same batch axes. Everything is pure and
traceable (jit, vmap, grad, jvp). The computation runs in the floating dtype of `q` (float32 or float64).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from ._geometry import axis_angle_matrix, make_transform, matvec3
from ._skeleton import Skeleton


def _as_angles(skeleton: Skeleton, q: ArrayLike) -> Array:
    q = jnp.asarray(q)
    if not jnp.issubdtype(q.dtype, jnp.floating):
        q = q.astype(jnp.float32)
    if q.ndim < 1 or q.shape[-1] != skeleton.n_joints:
        raise ValueError(f"q must have shape (*batch, {skeleton.n_joints}) for this skeleton, got {q.shape}")
    return q


def link_rotations_translations(skeleton: Skeleton, q: ArrayLike) -> tuple[Array, Array]:
    """`R_waist_link` (*batch, L, 3, 3) and `t_waist_link` (*batch, L, 3) of every link.

    One pass over the links (parents come first); measured on CPU, this plain walk beats a depth-by-depth
    walk whose gathers cost more than they batch.
    """
    q = _as_angles(skeleton, q)
    dtype = q.dtype
    batch = q.shape[:-1]
    offsets = skeleton.T_parent_link.astype(dtype)
    axes = skeleton.joint_axis.astype(dtype)
    R_joint = axis_angle_matrix(jnp.broadcast_to(axes, (*batch, *axes.shape)), q)  # (*batch, J, 3, 3)
    Rs, ts = [], []
    rotated = skeleton.rotated_offsets or (True,) * skeleton.n_links
    for i, (p, j) in enumerate(zip(skeleton.parent, skeleton.link_joint, strict=True)):
        if j >= 0 and not rotated[i]:
            R_local = R_joint[..., j, :, :]  # identity offset rotation: skip the product
        else:
            R_local = jnp.broadcast_to(offsets[i, :3, :3], (*batch, 3, 3))
            if j >= 0:
                R_local = R_local @ R_joint[..., j, :, :]
        t_off = jnp.broadcast_to(offsets[i, :3, 3], (*batch, 3))
        if p < 0:
            R, t = R_local, t_off
        else:
            R, t = Rs[p] @ R_local, ts[p] + matvec3(Rs[p], t_off)
        Rs.append(R)
        ts.append(t)
    return jnp.stack(Rs, axis=-3), jnp.stack(ts, axis=-2)


@jax.jit
def forward_kinematics(skeleton: Skeleton, q: ArrayLike) -> Array:
    """`Ts_waist_link`: the pose of every link in the waist (root) frame.

    Shape: q (*batch, J) -> (*batch, L, 4, 4).
    """
    R, t = link_rotations_translations(skeleton, q)
    return make_transform(R, t)


@jax.jit
def foot_poses(skeleton: Skeleton, q: ArrayLike) -> Array:
    """`Ts_waist_foot`: the two foot frames in the waist frame. Shape: (*batch, J) -> (*batch, 2, 4, 4)."""
    R, t = link_rotations_translations(skeleton, q)
    feet = np.asarray(skeleton.feet)
    return make_transform(R[..., feet, :, :], t[..., feet, :])


def _ancestor_mask(skeleton: Skeleton) -> np.ndarray:
    """(2, J) float mask: 1 where joint j moves foot e."""
    mask = np.zeros((2, skeleton.n_joints), np.float32)
    for e, foot in enumerate(skeleton.feet):
        for link in skeleton.ancestors(foot):
            if skeleton.link_joint[link] >= 0:
                mask[e, skeleton.link_joint[link]] = 1.0
    return mask


def foot_jacobian(skeleton: Skeleton, R: Array, t: Array) -> Array:
    """Geometric Jacobian of both feet in the waist frame, from FK's `R`, `t` of every link.

    Rows are (left linear, left angular, right linear, right angular), 3 each; columns are joints.
    Shape: (*batch, L, 3, 3), (*batch, L, 3) -> (*batch, 12, J).
    """
    jl = np.asarray(skeleton.joint_link)
    axes = skeleton.joint_axis.astype(R.dtype)
    z = jnp.einsum("...jab,jb->...ja", R[..., jl, :, :], axes)  # world axes (*batch, J, 3)
    o = t[..., jl, :]  # joint origins
    mask = jnp.asarray(_ancestor_mask(skeleton), R.dtype)
    blocks = []
    for e, foot in enumerate(skeleton.feet):
        p = t[..., foot, None, :]
        m = jnp.broadcast_to(mask[e, :, None], z.shape)
        lin = jnp.cross(z, p - o) * m
        ang = z * m
        blocks += [jnp.swapaxes(lin, -1, -2), jnp.swapaxes(ang, -1, -2)]
    return jnp.concatenate(blocks, axis=-2)
