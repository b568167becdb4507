"""The avatar: lower body from the IK angles, a rigid upper body following the trunk, placed in the world.

Export goes through the project's BVH writer (`kinematics._bvh.write_bvh`); rendering is a matplotlib
stick figure (`render_stick_figure`). Both take joint angles (T, J) and the waist trajectory
`T_world_waist` (T, 4, 4) (e.g. integrated from the network's velocities).

BVH axes. The file is right-handed Y-up with the character facing +Z, the common BVH convention that
Blender's importer (Forward -Z / Up Y defaults aside, it reads any axes) and Unity's importers expect:
`X_file = y` (left), `Y_file = z` (up), `Z_file = x` (forward), i.e. `v_file = M v` with the cyclic
permutation M = [[0,1,0],[0,0,1],[1,0,0]] (det +1, so rotations map as `M R M^T`). Units: centimetres
(`scale=100`). Unity itself is left-handed Y-up (X right, Y up, Z forward): from our frames
`(x_u, y_u, z_u) = (-y, z, x)`, a reflection, so positions map by that matrix and a rotation quaternion
(w, x, y, z) of ours becomes (w, y, -z, -x) in Unity (the axis flips with the handedness, the angle
stays); docs/kinematics.md has the derivation and a C# snippet.
"""

from __future__ import annotations

import os
import pathlib

import numpy as np
from jax.typing import ArrayLike

from ._atomic import atomic_path
from ._bvh import BvhSkeleton
from ._bvh_write import write_bvh
from ._fk import forward_kinematics
from ._skeleton import SIDES, Skeleton

M_FILE_FROM_OURS = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
"""`v_file = M v_ours` for the BVH file's Y-up axes."""

M_UNITY_FROM_OURS = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
"""`v_unity = M v_ours` for Unity's left-handed Y-up axes (det -1)."""

_BVH_LEG = {"thigh": "UpLeg", "shank": "Leg", "foot": "Foot"}

# Rigid upper body, as fractions of the leg length (hip centre to floor), in the waist frame (z up).
_UPPER = (  # name, parent, offset / leg_length
    ("Spine", "Hips", (0.0, 0.0, 0.11)),
    ("Chest", "Spine", (0.0, 0.0, 0.22)),
    ("Neck", "Chest", (0.0, 0.0, 0.24)),
    ("Head", "Neck", (0.0, 0.0, 0.10)),
    ("LeftArm", "Chest", (0.0, 0.20, 0.20)),
    ("LeftForeArm", "LeftArm", (0.0, 0.0, -0.31)),
    ("LeftHand", "LeftForeArm", (0.0, 0.0, -0.28)),
    ("RightArm", "Chest", (0.0, -0.20, 0.20)),
    ("RightForeArm", "RightArm", (0.0, 0.0, -0.31)),
    ("RightHand", "RightForeArm", (0.0, 0.0, -0.28)),
)
_UPPER_ENDS = (("Head", (0.0, 0.0, 0.20)), ("LeftHand", (0.0, 0.0, -0.09)), ("RightHand", (0.0, 0.0, -0.09)))


def _require_legs(skeleton: Skeleton) -> None:
    needed = [f"{s}_{p}" for s in SIDES for p in _BVH_LEG]
    missing = [n for n in needed if n not in skeleton.link_names]
    if missing:
        raise ValueError(f"the avatar needs the template's leg links; missing {missing}")


def _leg_length(skeleton: Skeleton) -> float:
    T0 = np.asarray(forward_kinematics(skeleton, np.asarray(skeleton.q_neutral)), np.float64)
    hip = T0[skeleton.link_index("left_thigh"), :3, 3]
    sole = T0[skeleton.feet[0]] @ np.append(np.asarray(skeleton.points_foot[0, 0], np.float64), 1.0)
    return float(hip[2] - sole[2])


def avatar_bvh_skeleton(skeleton: Skeleton) -> tuple[BvhSkeleton, list[str | None]]:
    """The BVH hierarchy of the avatar (file axes, metres) and, per BVH joint, the skeleton link whose
    rotation it carries (None: rigid upper body)."""
    _require_legs(skeleton)
    T0 = np.asarray(forward_kinematics(skeleton, np.asarray(skeleton.q_neutral)), np.float64)
    names, parents, offsets, links = ["Hips"], [-1], [np.zeros(3)], ["pelvis"]
    M = M_FILE_FROM_OURS
    ends_parent, ends_offset = [], []
    for side in SIDES:
        prefix = side.capitalize()
        parent, parent_link = 0, "pelvis"
        for part, bvh in _BVH_LEG.items():
            link = f"{side}_{part}"
            T_parent, T_child = T0[skeleton.link_index(parent_link)], T0[skeleton.link_index(link)]
            offset = T_parent[:3, :3].T @ (T_child[:3, 3] - T_parent[:3, 3])
            names.append(prefix + bvh)
            parents.append(parent)
            offsets.append(M @ offset)
            links.append(link)
            parent, parent_link = len(names) - 1, link
        e = 0 if side == "left" else 1
        toe = np.asarray(skeleton.points_foot[e, 1], np.float64)
        ends_parent.append(parent)
        ends_offset.append(M @ toe)
    length = _leg_length(skeleton)
    for name, parent, offset in _UPPER:
        names.append(name)
        parents.append(names.index(parent))
        offsets.append(M @ (np.asarray(offset) * length))
        links.append(None)
    for name, offset in _UPPER_ENDS:
        ends_parent.append(names.index(name))
        ends_offset.append(M @ (np.asarray(offset) * length))
    bvh = BvhSkeleton(
        tuple(names), tuple(parents), np.stack(offsets), tuple(ends_parent), np.stack(ends_offset)
    )
    return bvh, links


def avatar_local_rotations(
    skeleton: Skeleton, q: ArrayLike, T_world_waist: ArrayLike
) -> tuple[BvhSkeleton, np.ndarray, np.ndarray]:
    """The avatar's BVH skeleton, local rotations (T, K, 3, 3) and root positions (T, 3), file axes, metres."""
    q = np.asarray(q, np.float64)
    T_world_waist = np.asarray(T_world_waist, np.float64)
    if q.ndim != 2 or q.shape[1] != skeleton.n_joints:
        raise ValueError(f"q must be (T, {skeleton.n_joints}), got {q.shape}")
    if T_world_waist.shape != (q.shape[0], 4, 4):
        raise ValueError(f"T_world_waist must be ({q.shape[0]}, 4, 4), got {T_world_waist.shape}")
    bvh, links = avatar_bvh_skeleton(skeleton)
    Ts = np.asarray(forward_kinematics(skeleton, q), np.float64)  # (T, L, 4, 4) in the waist frame
    M = M_FILE_FROM_OURS
    R_world = np.empty((q.shape[0], bvh.num_joints, 3, 3))
    for k, link in enumerate(links):
        if k == 0:
            R_world[:, k] = T_world_waist[:, :3, :3]
        elif link is None:
            R_world[:, k] = R_world[:, bvh.parents[k]]  # rigid: follows its parent, hence the trunk
        else:
            R_world[:, k] = T_world_waist[:, :3, :3] @ Ts[:, skeleton.link_index(link), :3, :3]
    local = np.empty_like(R_world)
    for k, p in enumerate(bvh.parents):
        local[:, k] = R_world[:, k] if p < 0 else np.swapaxes(R_world[:, p], -1, -2) @ R_world[:, k]
    local_file = M @ local @ M.T
    root = T_world_waist[:, :3, 3] @ M.T
    return bvh, local_file, root


def export_avatar_bvh(
    path: str | os.PathLike,
    skeleton: Skeleton,
    q: ArrayLike,
    T_world_waist: ArrayLike,
    fps: float,
    *,
    scale: float = 100.0,
) -> pathlib.Path:
    """Write the avatar animation as BVH (Y-up, facing +Z, centimetres by default; module docstring).

    Args:
      path: output file (written atomically by the BVH writer).
      skeleton: the leg chain (template layout).
      q: (T, J) joint angles from IK.
      T_world_waist: (T, 4, 4) the trunk's world trajectory (world z up).
      fps: frame rate.
      scale: file units per metre.
    """
    bvh, local, root = avatar_local_rotations(skeleton, q, T_world_waist)
    return write_bvh(path, bvh, local, root, fps, rotation_order="ZXY", scale=scale)


def avatar_world_points(
    skeleton: Skeleton, q: ArrayLike, T_world_waist: ArrayLike
) -> tuple[np.ndarray, list]:
    """Points (T, P, 3) in the world and the segments (pairs of point indices) of the stick figure."""
    bvh, local, root = avatar_local_rotations(skeleton, q, T_world_waist)
    from ._bvh import bvh_forward_kinematics

    F = local.shape[0]
    translations = np.broadcast_to(bvh.offsets, (F, bvh.num_joints, 3)).copy()
    translations[:, 0] = root
    T_file, ends = bvh_forward_kinematics(bvh, local, translations)
    pts_file = np.concatenate([T_file[..., :3, 3], ends], axis=1)
    pts = pts_file @ M_FILE_FROM_OURS  # back to our axes: v = M^T v_file
    segments = [(k, p) for k, p in enumerate(bvh.parents) if p >= 0]
    segments += [(bvh.num_joints + e, p) for e, p in enumerate(bvh.end_site_parents)]
    # The heel: a point behind each ankle on the sole.
    heels = []
    for e, side in enumerate(SIDES):
        foot = bvh.names.index(side.capitalize() + "Foot")
        heel_file = M_FILE_FROM_OURS @ np.asarray(skeleton.points_foot[e, 0], np.float64)
        R = np.eye(3)[None].repeat(F, 0)
        heels.append(T_file[:, foot, :3, 3] + np.einsum("fab,b->fa", T_file[:, foot, :3, :3] @ R, heel_file))
        segments += [(pts.shape[1] + e, foot), (pts.shape[1] + e, bvh.num_joints + e)]
    pts = np.concatenate([pts, np.stack(heels, 1) @ M_FILE_FROM_OURS], axis=1)
    return pts, segments


def render_stick_figure(
    path: str | os.PathLike,
    skeleton: Skeleton,
    q: ArrayLike,
    T_world_waist: ArrayLike,
    fps: float,
    *,
    follow: bool = True,
    stride: int = 1,
    dpi: int = 80,
) -> pathlib.Path:
    """Render the avatar as an animated stick figure to `.gif` (Pillow) or `.mp4` (needs ffmpeg).

    `follow` keeps the camera on the trunk; `stride` renders every n-th frame. Returns the path.
    """
    # A Figure with its own Agg canvas: no pyplot, so the caller's backend (a notebook's) is left alone.
    from matplotlib import animation
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = pathlib.Path(path)
    if path.suffix.lower() not in (".gif", ".mp4"):
        raise ValueError(f"render_stick_figure writes .gif or .mp4, not {path.name!r}")
    pts, segments = avatar_world_points(skeleton, q, T_world_waist)
    pts = pts[::stride]
    fig = Figure(figsize=(4, 4), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d")
    lines = [
        ax.plot([], [], [], "-", lw=2, color="tab:blue" if "Left" in str(i) else "k")[0] for i in segments
    ]
    trail = ax.plot([], [], [], "-", lw=1, color="tab:orange")[0]
    half = 1.0

    def draw(f):
        P = pts[f]
        cx, cy = (P[0, 0], P[0, 1]) if follow else (pts[:, 0, 0].mean(), pts[:, 0, 1].mean())
        for line, (a, b) in zip(lines, segments, strict=True):
            line.set_data_3d([P[a, 0], P[b, 0]], [P[a, 1], P[b, 1]], [P[a, 2], P[b, 2]])
        trail.set_data_3d(pts[: f + 1, 0, 0], pts[: f + 1, 0, 1], np.zeros(f + 1))
        ax.set_xlim(cx - half, cx + half)
        ax.set_ylim(cy - half, cy + half)
        ax.set_zlim(0.0, 2.0 * half)
        return [*lines, trail]

    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ani = animation.FuncAnimation(fig, draw, frames=len(pts), interval=1000.0 * stride / fps, blit=False)
    writer = (
        animation.PillowWriter(fps=fps / stride)
        if path.suffix.lower() == ".gif"
        else animation.FFMpegWriter(fps=fps / stride)
    )
    with atomic_path(path) as tmp:
        ani.save(tmp, writer=writer)
    return path
