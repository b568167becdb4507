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

from ._geometry import axis_angle_matrix, make_transform, matmul3, matvec3
from ._skeleton import Skeleton


def _as_angles(skeleton: Skeleton, q: ArrayLike) -> Array:
    q = jnp.asarray(q)
    if not jnp.issubdtype(q.dtype, jnp.floating):
        q = q.astype(jnp.float32)
    if q.ndim < 1 or q.shape[-1] != skeleton.n_joints:
        raise ValueError(f"q must have shape (*batch, {skeleton.n_joints}) for this skeleton, got {q.shape}")
    return q


def _levels(skeleton: Skeleton) -> tuple[np.ndarray, ...]:
    """Link indices grouped by depth in the tree (both legs' links at one depth are one batched op)."""
    depth = [0] * skeleton.n_links
    for i, p in enumerate(skeleton.parent):
        depth[i] = 0 if p < 0 else depth[p] + 1
    return tuple(
        np.asarray([i for i in range(skeleton.n_links) if depth[i] == d]) for d in range(max(depth) + 1)
    )


def link_rotations_translations(skeleton: Skeleton, q: ArrayLike) -> tuple[Array, Array]:
    """`R_waist_link` (*batch, L, 3, 3) and `t_waist_link` (*batch, L, 3) of every link."""
    q = _as_angles(skeleton, q)
    dtype = q.dtype
    batch = q.shape[:-1]
    offsets = skeleton.T_parent_link.astype(dtype)
    axes = skeleton.joint_axis.astype(dtype)
    link_joint = np.asarray(skeleton.link_joint)
    moving = link_joint >= 0
    # Every link's local rotation (offset, then its joint) in one batched op; fixed links get angle 0.
    axis_link = jnp.where(jnp.asarray(moving)[:, None], axes[np.maximum(link_joint, 0)], 0.0)
    q_link = jnp.where(
        jnp.broadcast_to(jnp.asarray(moving), (*batch, len(moving))), q[..., np.maximum(link_joint, 0)], 0.0
    )
    R_joint = axis_angle_matrix(jnp.broadcast_to(axis_link, (*batch, *axis_link.shape)), q_link)
    R_local = matmul3(jnp.broadcast_to(offsets[:, :3, :3], R_joint.shape), R_joint)  # (*batch, L, 3, 3)
    t_local = offsets[:, :3, 3]
    levels = _levels(skeleton)
    R_levels = [R_local[..., levels[0], :, :]]
    t_levels = [jnp.broadcast_to(t_local[levels[0]], (*batch, len(levels[0]), 3))]
    position = {int(i): (0, k) for k, i in enumerate(levels[0])}
    for d, idx in enumerate(levels[1:], start=1):
        parent_pos = np.asarray([position[skeleton.parent[i]][1] for i in idx])
        R_p = R_levels[d - 1][..., parent_pos, :, :]
        t_p = t_levels[d - 1][..., parent_pos, :]
        R_levels.append(matmul3(R_p, R_local[..., idx, :, :]))
        t_levels.append(t_p + matvec3(R_p, jnp.broadcast_to(t_local[idx], t_p.shape)))
        position.update({int(i): (d, k) for k, i in enumerate(idx)})
    order = np.argsort(np.concatenate(levels))
    R = jnp.concatenate(R_levels, axis=-3)[..., order, :, :]
    t = jnp.concatenate(t_levels, axis=-2)[..., order, :]
    return R, t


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
