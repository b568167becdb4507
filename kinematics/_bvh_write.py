"""BVH (Biovision Hierarchy) writer: a skeleton and its joint rotations to a file any BVH reader opens.

The reader and the conventions (local transforms, intrinsic Euler channels) are in `kinematics._bvh`.
"""

from __future__ import annotations

import os
import pathlib
from collections.abc import Sequence

import numpy as np

from ._atomic import atomic_write
from ._bvh import POSITION_CHANNELS, BvhSkeleton
from .geometry_np import euler_from_matrix


def _fmt(x: np.ndarray, precision: int) -> np.ndarray:
    x = np.where(np.abs(x) < 0.5 * 10.0**-precision, 0.0, x)  # no "-0.000000"
    return x


def format_bvh(
    skeleton: BvhSkeleton,
    rotations: np.ndarray,
    root_positions: np.ndarray,
    fps: float,
    *,
    rotation_order: str | Sequence[str] = "ZXY",
    position_channels: str = "root",
    translations: np.ndarray | None = None,
    scale: float = 1.0,
    precision: int = 6,
) -> str:
    """The text of a BVH file for a skeleton and its motion; see `write_bvh` for the arguments."""
    rotations = np.asarray(rotations, dtype=np.float64)
    root_positions = np.asarray(root_positions, dtype=np.float64)
    J = skeleton.num_joints
    if rotations.ndim != 4 or rotations.shape[1:] != (J, 3, 3):
        raise ValueError(f"write_bvh: rotations must be (F, {J}, 3, 3), got {rotations.shape}")
    F = rotations.shape[0]
    if root_positions.shape != (F, 3):
        raise ValueError(f"write_bvh: root_positions must be ({F}, 3), got {root_positions.shape}")
    if not fps > 0:
        raise ValueError(f"write_bvh: fps must be positive, got {fps}")
    if position_channels not in ("root", "all"):
        raise ValueError(f"write_bvh: position_channels must be 'root' or 'all', got {position_channels!r}")
    orders = [rotation_order] * J if isinstance(rotation_order, str) else list(rotation_order)
    if len(orders) != J:
        raise ValueError(f"write_bvh: {len(orders)} rotation orders for {J} joints")
    orders = [o.upper() for o in orders]
    for o in orders:
        if sorted(o) != ["X", "Y", "Z"]:
            raise ValueError(f"write_bvh: rotation order {o!r} must use X, Y and Z once each")
    if translations is None:
        translations = np.broadcast_to(skeleton.offsets, (F, J, 3))
    translations = np.asarray(translations, dtype=np.float64)
    if translations.shape != (F, J, 3):
        raise ValueError(f"write_bvh: translations must be ({F}, {J}, 3), got {translations.shape}")
    translations = translations.copy()
    for j, p in enumerate(skeleton.parents):
        if p < 0:
            translations[:, j] = root_positions

    has_pos = [p < 0 or position_channels == "all" for p in skeleton.parents]
    out: list[str] = ["HIERARCHY"]
    children = [skeleton.children(j) for j in range(J)]
    ends_of = {j: [] for j in range(J)}
    for e, p in enumerate(skeleton.end_site_parents):
        ends_of[p].append(skeleton.end_site_offsets[e])

    def vec(v: np.ndarray) -> str:
        v = _fmt(np.asarray(v) * scale, precision)
        return " ".join(f"{x:.{precision}f}" for x in v)

    def emit(j: int, depth: int) -> None:
        pad = "\t" * depth
        kind = "ROOT" if skeleton.parents[j] < 0 else "JOINT"
        out.append(f"{pad}{kind} {skeleton.names[j]}")
        out.append(f"{pad}{{")
        out.append(f"{pad}\tOFFSET {vec(skeleton.offsets[j])}")
        chans = (list(POSITION_CHANNELS) if has_pos[j] else []) + [f"{a}rotation" for a in orders[j]]
        out.append(f"{pad}\tCHANNELS {len(chans)} {' '.join(chans)}")
        for k in children[j]:
            emit(k, depth + 1)
        for off in ends_of[j]:
            out.append(f"{pad}\tEnd Site")
            out.append(f"{pad}\t{{")
            out.append(f"{pad}\t\tOFFSET {vec(off)}")
            out.append(f"{pad}\t}}")
        out.append(f"{pad}}}")

    for j, p in enumerate(skeleton.parents):
        if p < 0:
            emit(j, 0)

    # Motion columns in hierarchy (depth-first) order, which is the file order of the joints.
    order_of_joints: list[int] = []

    def visit(j: int) -> None:
        order_of_joints.append(j)
        for k in children[j]:
            visit(k)

    for j, p in enumerate(skeleton.parents):
        if p < 0:
            visit(j)
    columns = []
    for j in order_of_joints:
        if has_pos[j]:
            columns.append(translations[:, j] * scale)
        columns.append(euler_from_matrix(rotations[:, j], orders[j]))
    table = _fmt(np.concatenate(columns, axis=1), precision)
    out.append("MOTION")
    out.append(f"Frames: {F}")
    out.append(f"Frame Time: {1.0 / fps:.{max(precision, 8)}f}")
    fmt = f"%.{precision}f"
    body = "\n".join(" ".join(fmt % x for x in row) for row in table)
    return "\n".join(out) + "\n" + body + ("\n" if F else "")


def write_bvh(
    path: str | os.PathLike,
    skeleton: BvhSkeleton,
    rotations: np.ndarray,
    root_positions: np.ndarray,
    fps: float,
    *,
    rotation_order: str | Sequence[str] = "ZXY",
    position_channels: str = "root",
    translations: np.ndarray | None = None,
    scale: float = 1.0,
    precision: int = 6,
) -> pathlib.Path:
    """Write a skeleton and its motion as a BVH file (atomically: a temporary file, then a rename).

    The coordinates are written as given: the caller chooses the file's axes (most tools expect Y up) and
    its unit through `scale` (e.g. 100 to write metres as centimetres, 1 / 0.0254 for inches).

    Args:
      path: output file.
      skeleton: joint names, parents (parents before children), OFFSETs (J, 3) and End Sites, in the
        caller's units (multiplied by `scale` when written).
      rotations: (F, J, 3, 3) local rotation of each joint relative to its parent (`p_parent = R @ p + t`).
      root_positions: (F, 3) position of the root joint(s) in the caller's units.
      fps: frames per second (written as `Frame Time: 1 / fps`).
      rotation_order: the rotation channel order, e.g. "ZXY" (the default, as Bandai/Maya), "ZYX" (CMU),
        "XYZ"; one string for all joints or one per joint.
      position_channels: "root" (3 position + 3 rotation channels on the root, 3 rotation channels
        elsewhere: the common dialect) or "all" (6 channels on every joint; the position channels then
        carry `translations`, and OFFSET stays the rest value).
      translations: (F, J, 3) per-frame local translations for `position_channels="all"`; by default the
        OFFSETs. The root's entries are replaced by `root_positions`.
      scale: unit factor applied to OFFSETs and positions on writing.
      precision: decimals written for every number.

    Returns:
      the path written.
    """
    text = format_bvh(
        skeleton,
        rotations,
        root_positions,
        fps,
        rotation_order=rotation_order,
        position_channels=position_channels,
        translations=translations,
        scale=scale,
        precision=precision,
    )
    path = pathlib.Path(path)
    with atomic_write(path, "w", encoding="utf-8") as f:
        f.write(text)
    return path
