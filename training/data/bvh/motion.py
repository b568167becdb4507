"""A BVH clip as ground-truth poses: the same `Motion` the gait simulator produces (`BvhMotion`).

`motion_from_clip` resamples the clip's local poses to the session rate, runs forward kinematics, finds
the legs (`training.data.bvh.joints`), then:

- up axis from the legs (the hip-to-ankle direction) and units from the leg length (metres, centimetres,
  millimetres or inches: the one that makes the hip-to-ankle length nearest 0.8 m), both overridable;
  the file frame is turned to the project's z-up world and the floor height comes from the feet;
- the waist frame is the pelvis joint's frame times a constant rotation found from the hip line (y, left)
  and the mean world up (z), so the heading is the hip line's whatever the skeleton's joint axes are
  (Maya-style Bandai axes included);
- each foot frame is the ankle joint's frame times a constant rotation that makes x point at the toe
  joint and z up while the foot is flat on the floor (found on the stance frames);
- the world is re-anchored: origin on the floor under the waist at frame 0, x its heading;
- segment classes from the heading curve (`training.data.bvh.segments`).

Batching: numpy on the host, vectorised over frames; one clip at a time. Shapes are in `BvhMotion`.
"""

from __future__ import annotations

import dataclasses
import pathlib
from collections.abc import Mapping
from typing import Any

import numpy as np

from kinematics import BvhClip, bvh_forward_kinematics, bvh_local_poses
from kinematics.geometry_np import make_transform, rot_z
from llt_jax.camera import CAMERA_FPS
from training.data.bvh.joints import END_SITE, find_leg_joints
from training.data.bvh.resample import resample_local_poses, resample_times
from training.data.bvh.segments import segment_classes

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254}
NOMINAL_LEG_LENGTH = 0.80  # m, hip joint to ankle joint of an adult (Drillis & Contini: 0.49 x height)

# Height of the toe joint above the floor with a shoe on, foot flat (docs/bvh.md, step 5): the floor lies
# that far below the toe joints' low point. Used only when the file's own zero is not already the floor.
TOE_JOINT_HEIGHT = 0.04


@dataclasses.dataclass(frozen=True, eq=False)
class BvhMotion:
    """A mocap clip as the simulator's `Motion`: ground-truth poses in the z-up world, per session frame.

    T frames at `fps`. World: floor at z = 0, origin under the waist at frame 0, x its heading.
    """

    T_world_waist: np.ndarray
    """Shape: (T, 4, 4). Waist = pelvis frame: x forward, y left, z up."""
    T_world_foot: np.ndarray
    """Shape: (T, 2, 4, 4). Origin at the ankle joint, x toward the toe joint, z up when flat."""
    legs_world: np.ndarray
    """Shape: (T, 2, 3, 3). Hip, knee, ankle joint positions per leg."""
    toes_world: np.ndarray
    """Shape: (T, 2, 3). Toe joint positions."""
    segment: np.ndarray
    """Shape: (T,) int8: 0 stand, 1 straight, 2 turn left, 3 turn right, 4 other."""
    fps: float
    subject: dict[str, Any]
    source: dict[str, Any]

    @property
    def num_frames(self) -> int:
        return int(self.T_world_waist.shape[0])


def _up_rotation(up: str) -> np.ndarray:
    """R_world_file for a file whose up axis is `up` (e.g. '+y'): a proper rotation taking it to +z."""
    sign = -1.0 if up.startswith("-") else 1.0
    axis = "xyz".index(up[-1])
    z = np.zeros(3)
    z[axis] = sign
    x = np.zeros(3)
    x[(axis + 1) % 3] = 1.0
    y = np.cross(z, x)
    return np.stack([x, y, z])  # rows: the world axes in file coordinates


def _detect_up(leg_vectors: np.ndarray) -> str:
    """The file axis (signed) that the ankle-to-hip vectors point along most."""
    mean = np.mean(leg_vectors.reshape(-1, 3), axis=0)
    axis = int(np.argmax(np.abs(mean)))
    return ("+" if mean[axis] > 0 else "-") + "xyz"[axis]


def _detect_units(leg_length_file: float, source: str) -> str:
    best = min(UNITS, key=lambda u: abs(np.log(leg_length_file * UNITS[u] / NOMINAL_LEG_LENGTH)))
    metres = leg_length_file * UNITS[best]
    if not 0.35 <= metres <= 1.4:
        raise ValueError(
            f"{source}: cannot tell the units: the hip-to-ankle length is {leg_length_file:.4g} file units, "
            f"which is no adult leg in {', '.join(UNITS)}; pass the units explicitly (--units)"
        )
    return best


def _mean_rotation(R: np.ndarray) -> np.ndarray:
    """The rotation nearest (Frobenius) to the mean of rotations (N, 3, 3)."""
    U, _, Vt = np.linalg.svd(np.mean(R, axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def _frame_from_xz(x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Rotation (..., 3, 3) with columns x, y = z cross x, z (x orthogonalised against z)."""
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    x = x - np.sum(x * z, -1, keepdims=True) * z
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    return np.stack([x, np.cross(z, x), z], axis=-1)


def motion_from_clip(
    clip: BvhClip,
    fps: float = CAMERA_FPS,
    joints: Mapping[str, str] | None = None,
    units: str = "auto",
    up: str = "auto",
) -> BvhMotion:
    """Turn a parsed BVH clip into ground-truth poses at `fps` (see the module docstring).

    Args:
      clip: from `kinematics.read_bvh`.
      fps: session rate; the clip is resampled (slerp) from its own rate.
      joints: explicit role -> joint name mapping for any of `joints.ROLES` (the rest is found by name).
      units: "auto" (from the leg length) or one of "m", "cm", "mm", "inch".
      up: "auto" (from the legs) or the file's up axis, "+y", "y", "+z", "-z", ...

    Raises ValueError naming the file for unknown joints, unclear units and too-short clips.
    """
    src = clip.source
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    skel = clip.skeleton
    mapping = find_leg_joints(skel, joints, source=src)
    file_fps = clip.fps
    if clip.num_frames < 2:
        raise ValueError(f"{src}: the clip has {clip.num_frames} frame(s); at least 2 are needed")
    times = resample_times(clip.num_frames, file_fps, fps)
    if len(times) < 2:
        raise ValueError(
            f"{src}: the clip lasts {(clip.num_frames - 1) / file_fps:.3f} s, under one frame at {fps} fps"
        )
    R_loc, t_loc = bvh_local_poses(clip)
    if abs(file_fps - fps) > 1e-9:
        R_loc, t_loc = resample_local_poses(R_loc, t_loc, file_fps, times)
    T_file, ends = bvh_forward_kinematics(skel, R_loc, t_loc)

    def point(name: str) -> np.ndarray:
        if name.endswith(END_SITE):
            owner = skel.index(name[: -len(END_SITE)])
            if owner not in skel.end_site_parents:
                raise ValueError(f"{src}: joint {skel.names[owner]!r} has no End Site to use as the toe")
            return ends[:, skel.end_site_parents.index(owner)]
        return T_file[:, skel.index(name), :3, 3]

    sides = ("l", "r")
    hip = np.stack([point(mapping[f"hip_{s}"]) for s in sides], 1)  # (T, 2, 3) file frame and units
    knee = np.stack([point(mapping[f"knee_{s}"]) for s in sides], 1)
    ankle = np.stack([point(mapping[f"ankle_{s}"]) for s in sides], 1)
    toe = np.stack([point(mapping[f"toe_{s}"]) for s in sides], 1)

    # Up axis and units from the legs.
    up_axis = _detect_up(hip - ankle) if up == "auto" else (up if up[0] in "+-" else "+" + up).lower()
    if up_axis not in ("+x", "-x", "+y", "-y", "+z", "-z"):
        raise ValueError(f"up must be 'auto' or one of x, y, z with an optional sign, got {up!r}")
    thigh = np.median(np.linalg.norm(knee - hip, axis=-1))
    shank = np.median(np.linalg.norm(ankle - knee, axis=-1))
    if units == "auto":
        unit = _detect_units(thigh + shank, src)
    elif units in UNITS:
        unit = units
    else:
        raise ValueError(f"units must be 'auto' or one of {', '.join(UNITS)}, got {units!r}")
    scale = UNITS[unit]
    M = _up_rotation(up_axis)  # world <- file

    def to_world(p: np.ndarray) -> np.ndarray:
        return scale * np.einsum("ij,...j->...i", M, p)

    hip, knee, ankle, toe = to_world(hip), to_world(knee), to_world(ankle), to_world(toe)
    pelvis_j = skel.index(mapping["pelvis"])
    p_pelvis = to_world(T_file[:, pelvis_j, :3, 3])
    R_pelvis = M @ T_file[:, pelvis_j, :3, :3]
    ankle_j = [skel.index(mapping[f"ankle_{s}"]) for s in sides]
    R_ankle = np.einsum("ij,tfjk->tfik", M, T_file[:, ankle_j, :3, :3])

    # Floor: the file's zero if the toe joints' low point sits where a shod toe joint does, else from the feet.
    toe_low = float(np.percentile(np.min(toe[..., 2], axis=1), 5))
    floor = toe_low - TOE_JOINT_HEIGHT
    floor = 0.0 if abs(floor) < 0.03 else floor
    for p in (hip, knee, ankle, toe, p_pelvis):
        p[..., 2] -= floor

    # Waist: pelvis frame times a constant rotation from the hip line (y) and the mean world up (z).
    e_z = np.array([0.0, 0.0, 1.0])
    left_pelvis = np.einsum("tji,tj->ti", R_pelvis, hip[:, 0] - hip[:, 1])
    up_pelvis = np.einsum("tji,j->ti", R_pelvis, e_z)
    y_c = np.mean(left_pelvis / np.linalg.norm(left_pelvis, axis=-1, keepdims=True), axis=0)
    z_c = np.mean(up_pelvis, axis=0)
    y_c = y_c / np.linalg.norm(y_c)
    z_c = z_c - np.dot(z_c, y_c) * y_c
    z_c = z_c / np.linalg.norm(z_c)
    C_waist = np.stack([np.cross(y_c, z_c), y_c, z_c], axis=-1)
    R_waist = R_pelvis @ C_waist

    # Feet: ankle frame times a constant rotation: x at the toe joint, z up, on the stance frames.
    C_foot = []
    for f in range(2):
        speed = np.linalg.norm(np.gradient(ankle[:, f], axis=0), axis=-1) + np.linalg.norm(
            np.gradient(toe[:, f], axis=0), axis=-1
        )
        stance = speed <= np.percentile(speed, 25)
        target = _frame_from_xz(
            toe[stance, f] - ankle[stance, f], np.broadcast_to(e_z, (int(stance.sum()), 3))
        )
        C_foot.append(_mean_rotation(np.einsum("tji,tjk->tik", R_ankle[stance, f], target)))
    R_foot = np.stack([R_ankle[:, f] @ C_foot[f] for f in range(2)], axis=1)

    # Re-anchor: origin on the floor under the waist at frame 0, x along its heading.
    x0 = R_waist[0, :, 0]
    yaw0 = np.arctan2(x0[1], x0[0])
    A = rot_z(-yaw0)
    o = np.array([p_pelvis[0, 0], p_pelvis[0, 1], 0.0])

    def anchor(p: np.ndarray) -> np.ndarray:
        return np.einsum("ij,...j->...i", A, p - o)

    T_world_waist = make_transform(A @ R_waist, anchor(p_pelvis))
    T_world_foot = make_transform(np.einsum("ij,tfjk->tfik", A, R_foot), anchor(ankle))
    legs_world = np.stack([anchor(hip), anchor(knee), anchor(ankle)], axis=2)
    toes_world = anchor(toe)
    segment = segment_classes(T_world_waist, fps)

    # Subject: segment lengths in metres; ankle height on flat stance. The skeleton's toe joint does not
    # give the shoe's length, so it follows from the leg as in the simulator (training/sim/subject.py,
    # sample_subject: hip-to-ankle 0.475 x height, shoe = 0.152 x height + 1.5 cm).
    leg_length = float((thigh + shank) * scale)
    ankle_height = float(np.median(np.percentile(ankle[..., 2], 10, axis=0)))
    foot_length = 0.152 * leg_length / 0.475 + 0.015
    subject = {
        "leg_length": leg_length,
        "thigh_length": float(thigh * scale),
        "shank_length": float(shank * scale),
        "hip_width": float(np.median(np.linalg.norm(hip[:, 0] - hip[:, 1], axis=-1))),
        "foot_length": foot_length,
        "shoe_size_eu": round(1.5 * ((foot_length - 0.015) * 100.0 + 1.5) * 2.0) / 2.0,  # Paris points
        "ankle_height": ankle_height,
        "pelvis_height": float(np.median(p_pelvis[:, 2])),
        "body_height": leg_length / 0.475,
        # Hip joints below the waist origin, along the waist's z (the simulator's `hip_drop`).
        "hip_drop": float(-np.median(np.einsum("tji,tfj->tfi", R_waist, hip - p_pelvis[:, None])[..., 2])),
    }
    source = {
        "kind": "bvh",
        "file": pathlib.Path(src).name,
        "path": str(src),
        "joint_mapping": mapping,
        "units": unit,
        "unit_scale": scale,
        "up_axis": up_axis,
        "floor_offset_m": float(floor),
        "file_fps": file_fps,
        "file_frames": clip.num_frames,
        "fps": float(fps),
    }
    return BvhMotion(
        T_world_waist, T_world_foot, legs_world, toes_world, segment, float(fps), subject, source
    )
