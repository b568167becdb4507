"""Real motion capture in: a BVH clip becomes the same `Motion` the gait simulator produces, then a session.

Steps (docs/bvh.md explains each choice):

1. Read the file (`kinematics.read_bvh`: any channel order, 3 or 6 channels, End Sites, position channels
   on every joint) and take every joint's local pose per frame.
2. Resample the local poses from the file's rate to the session rate (25 fps by default): rotations by
   slerp, translations linearly; then forward kinematics of the whole skeleton at the new times.
3. Find the legs and the pelvis by name (`find_leg_joints`: `_L`/`_R` suffixes, `Left`/`Right` prefixes,
   short `l`/`r` prefixes, namespaces such as `mixamorig:`), or take an explicit mapping.
4. Up axis from the legs (the hip-to-ankle direction), units from the leg length (metres, centimetres,
   millimetres or inches: the one that makes the hip-to-ankle length nearest 0.8 m), both overridable.
   The file frame is turned to the project's z-up world; the floor height comes from the feet.
5. The waist frame is the pelvis joint's frame times a constant rotation found from the hip line (y, left)
   and the mean world up (z), so the heading is the hip line's whatever the skeleton's joint axes are
   (Maya-style Bandai axes included). Each foot frame is the ankle joint's frame times a constant rotation
   that makes x point at the toe joint and z up while the foot is flat on the floor (found on the stance
   frames). The world is re-anchored: origin on the floor under the waist at frame 0, x its heading.
6. Segment classes from the heading curve (stand, straight, turn left, turn right, other), not the name.
7. `build_session` (training/data/session.py) puts the same waist camera and markers on it as the simulator.

Batching: numpy on the host, vectorised over frames; one clip at a time.
"""

from __future__ import annotations

import dataclasses
import hashlib
import pathlib
import re
import zlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from kinematics import BvhClip, BvhSkeleton, bvh_forward_kinematics, bvh_local_poses, read_bvh
from kinematics.geometry_np import make_transform, matrix_from_quat, quat_from_matrix, slerp

ROLES = ("pelvis", "hip_l", "knee_l", "ankle_l", "toe_l", "hip_r", "knee_r", "ankle_r", "toe_r")
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254}
NOMINAL_LEG_LENGTH = 0.80  # m, hip joint to ankle joint of an adult (Drillis & Contini: 0.49 x height)
STAND, STRAIGHT, TURN_LEFT, TURN_RIGHT, OTHER = 0, 1, 2, 3, 4

# Normalised base names (lower case, no separators) of each leg role, best first. CMU's LHipJoint sits at
# the pelvis centre, so the thigh names outrank "hip" and "hipjoint".
_LEG_BASES = {
    "hip": ("upperleg", "upleg", "thigh", "femur", "hip", "hipjoint"),
    "knee": ("lowerleg", "leg", "knee", "shin", "calf", "tibia", "loleg", "lowleg"),
    "ankle": ("foot", "ankle"),
    "toe": ("toes", "toebase", "toe", "toejoint", "ball", "toesbase", "toe0"),
}
_PELVIS_BASES = ("hips", "pelvis", "hip", "root", "jointroot", "hipsroot")
_SEP = r"[_\.\s\-:]"


def _base(text: str) -> str:
    return re.sub(r"[_\.\s\-:]", "", text).lower()


def side_and_base(name: str) -> tuple[str | None, str]:
    """Split a joint name into its side ('l', 'r' or None) and normalised base name.

    `UpperLeg_L` -> ('l', 'upperleg'); `LeftUpLeg` -> ('l', 'upleg'); `lHip` -> ('l', 'hip');
    `mixamorig:RightFoot` -> ('r', 'foot'); `R_Knee` -> ('r', 'knee'); `Hips` -> (None, 'hips').
    """
    name = name.split(":")[-1].split("|")[-1].strip()
    m = re.match(r"^(left|right)" + _SEP + r"?(.+)$", name, re.IGNORECASE)
    if m:
        return m.group(1)[0].lower(), _base(m.group(2))
    m = re.match(r"^(.+?)" + _SEP + r"?(left|right)$", name, re.IGNORECASE)
    if m:
        return m.group(2)[0].lower(), _base(m.group(1))
    m = re.match(r"^(.+?)" + _SEP + r"([LlRr])$", name)
    if m:
        return m.group(2).lower(), _base(m.group(1))
    m = re.match(r"^([LlRr])(?:" + _SEP + r"|(?=[A-Z0-9]))(.+)$", name)
    if m:
        return m.group(1).lower(), _base(m.group(2))
    return None, _base(name)


def _ancestors(parents: Sequence[int], j: int) -> list[int]:
    out = []
    while j >= 0:
        out.append(j)
        j = parents[j]
    return out


def find_leg_joints(
    skeleton: BvhSkeleton, mapping: Mapping[str, str] | None = None, source: str = "<clip>"
) -> dict[str, str]:
    """The joints of the pelvis and of both legs: a dict over `ROLES` to joint names.

    Roles given in `mapping` are taken as they are (each must name a joint); the others are found by
    name. The chain hip -> knee -> ankle -> toe must descend the hierarchy; when no toe joint hangs below
    the ankle, the ankle's End Site is the toe point, recorded as `"<ankle>/End Site"`. The pelvis is
    `Hips`, `pelvis`, `Root` (any of these, above both hips), else the hips' lowest common ancestor.

    Raises ValueError naming `source`, the roles it could not find and the joints the file has.
    """
    names, parents = skeleton.names, skeleton.parents
    mapping = dict(mapping or {})
    unknown = [k for k in mapping if k not in ROLES]
    if unknown:
        raise ValueError(
            f"{source}: unknown joint role(s) {unknown} in the mapping; roles are {', '.join(ROLES)}"
        )
    index = {n: i for i, n in enumerate(names)}
    for role, joint in mapping.items():
        owner = joint[: -len(END_SITE)] if role.startswith("toe") and joint.endswith(END_SITE) else joint
        if owner not in index:
            raise ValueError(
                f"{source}: the mapping gives {role}={joint!r}, but the file has no such joint; "
                f"joints: {', '.join(names)}"
            )
    parsed = [side_and_base(n) for n in names]
    found: dict[str, str] = {}
    problems: list[str] = []
    for side in ("l", "r"):
        options: dict[str, list[str]] = {}
        for part, bases in _LEG_BASES.items():
            if f"{part}_{side}" in mapping:
                options[part] = [mapping[f"{part}_{side}"]]
            else:
                cands = sorted(
                    (bases.index(b), i) for i, (s, b) in enumerate(parsed) if s == side and b in bases
                )
                options[part] = [names[i] for _, i in cands]
        chain, problem = _leg_chain(options, skeleton, index)
        if chain is None:
            problems.append(problem.format(side=side))
        else:
            found.update({f"{part}_{side}": joint for part, joint in chain.items()})
    if problems:
        raise ValueError(
            f"{source}: cannot find the legs: {'; '.join(problems)}. "
            f"Conventions found by name: UpperLeg_L/LowerLeg_L/Foot_L/Toes_L, "
            f"LeftUpLeg/LeftLeg/LeftFoot/LeftToeBase, lHip/lKnee/lAnkle/lToeJoint. "
            f"The file's joints: {', '.join(names)}. Map them explicitly, e.g. "
            f"--joints 'hip_l=...,knee_l=...,ankle_l=...,toe_l=...,hip_r=...,knee_r=...,ankle_r=...,toe_r=...'"
        )
    hips = [index[found["hip_l"]], index[found["hip_r"]]]
    common = [a for a in _ancestors(parents, hips[0]) if a in _ancestors(parents, hips[1]) and a not in hips]
    if "pelvis" in mapping:
        found["pelvis"] = mapping["pelvis"]
    else:
        cands = sorted(
            (_PELVIS_BASES.index(b), i) for i, (s, b) in enumerate(parsed) if s is None and b in _PELVIS_BASES
        )
        above = [i for _, i in cands if i in common]
        if above:
            found["pelvis"] = names[above[0]]
        elif common:
            found["pelvis"] = names[common[0]]  # the hips' lowest common ancestor
        else:
            raise ValueError(f"{source}: the two hip joints have no common ancestor to serve as the pelvis")
    return {role: found[role] for role in ROLES}


END_SITE = "/End Site"


def _leg_chain(
    options: dict[str, list[str]], skeleton: BvhSkeleton, index: dict[str, int]
) -> tuple[dict[str, str] | None, str]:
    """The best-ranked hip, knee, ankle, toe that descend one another, or None and what went wrong."""
    parents = skeleton.parents

    def below(child: str, parent: str) -> bool:
        return index[parent] in _ancestors(parents, index[child])[1:]

    empty = [part for part in ("hip", "knee", "ankle") if not options[part]]
    if empty:
        return None, "no " + ", ".join(f"{p}_{{side}}" for p in empty) + " joint"
    for hip in options["hip"]:
        for knee in (k for k in options["knee"] if below(k, hip)):
            for ankle in (a for a in options["ankle"] if below(a, knee)):
                toes = [t for t in options["toe"] if t.endswith(END_SITE) or below(t, ankle)]
                if toes:
                    return {"hip": hip, "knee": knee, "ankle": ankle, "toe": toes[0]}, ""
                if index[ankle] in skeleton.end_site_parents:
                    return {"hip": hip, "knee": knee, "ankle": ankle, "toe": ankle + END_SITE}, ""
                return None, f"no toe_{{side}} joint or End Site below {ankle!r}"
    return None, (
        f"the {{side}} leg's candidates (hip {options['hip']}, knee {options['knee']}, ankle {options['ankle']}) "
        "do not form a chain in the hierarchy"
    )


# ------------------------------------------------------------------------------------------ rotations


def resample_times(n_frames: int, file_fps: float, fps: float) -> np.ndarray:
    """Session times (s) from 0 to the clip's last frame time, every 1 / fps."""
    duration = (n_frames - 1) / file_fps
    n = int(np.floor(duration * fps + 1e-6)) + 1
    return np.arange(n) / fps


def resample_local_poses(
    rotations: np.ndarray, translations: np.ndarray, file_fps: float, times: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Local poses (F, J, 3, 3) and (F, J, 3) sampled at the file rate, resampled at `times` (seconds).

    Rotations are slerped (quaternions), translations interpolated linearly, between the two file frames
    around each time. Exactly on a file frame the file's values are returned.
    """
    F = rotations.shape[0]
    u = np.clip(np.asarray(times) * file_fps, 0.0, F - 1)
    i0 = np.minimum(np.floor(u + 1e-9).astype(np.int64), F - 1)
    w = np.clip(u - i0, 0.0, 1.0)
    w = np.where(w < 1e-9, 0.0, w)
    i1 = np.minimum(i0 + 1, F - 1)
    q = quat_from_matrix(rotations)
    qi = slerp(q[i0], q[i1], np.broadcast_to(w[:, None], q[i0].shape[:-1]))
    R = matrix_from_quat(qi)
    exact = w == 0.0
    R[exact] = rotations[i0[exact]]
    t = translations[i0] + w[:, None, None] * (translations[i1] - translations[i0])
    return R, t


# ---------------------------------------------------------------------------------------- the motion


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


def _box(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average over axis 0, edges padded with the end values."""
    if window <= 1 or len(x) == 0:
        return x
    half = window // 2
    pad = [(half, window - 1 - half)] + [(0, 0)] * (x.ndim - 1)
    c = np.cumsum(np.pad(x, pad, mode="edge"), axis=0)
    c = np.concatenate([np.zeros_like(c[:1]), c], axis=0)
    return (c[window:] - c[:-window]) / window


def heading_curve(
    T_world_waist: np.ndarray, fps: float, window_s: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Unwrapped waist yaw (T,) and its 1-s box average (T,), radians (GAIT-STATS.md's psi and psi-bar)."""
    x = T_world_waist[:, :3, 0]
    yaw = np.unwrap(np.arctan2(x[:, 1], x[:, 0]))
    return yaw, _box(yaw, max(1, int(round(window_s * fps))))


def segment_classes(
    T_world_waist: np.ndarray,
    fps: float,
    turn_rate: float = np.deg2rad(15.0),
    min_turn: float = np.deg2rad(30.0),
    merge_gap_s: float = 0.5,
    stand_speed: float = 0.1,
    window_s: float = 1.0,
) -> np.ndarray:
    """Per-frame classes (T,) int8 from the heading curve and the waist speed (not from a file name).

    The 1-s box-averaged heading's rate above `turn_rate` marks turn frames (sign: left/right); runs of
    one sign separated by less than `merge_gap_s` merge, and runs that turn less than `min_turn` in all
    are straight walking (the stride's yaw sway is about +-8 degrees). Slow frames (1-s average horizontal
    waist speed below `stand_speed`) that are not turning are standing; frames moving more than 60 degrees
    off the heading (backward or sideways) are "other"; the rest are straight.
    """
    n = T_world_waist.shape[0]
    out = np.full(n, STRAIGHT, np.int8)
    if n < 2:
        out[:] = STAND
        return out
    window = max(1, int(round(window_s * fps)))
    _, yaw_bar = heading_curve(T_world_waist, fps, window_s)
    rate = np.gradient(yaw_bar) * fps
    p = T_world_waist[:, :2, 3]
    v = _box(np.gradient(p, axis=0) * fps, window)
    speed = np.linalg.norm(v, axis=-1)
    for sign, label in ((1.0, TURN_LEFT), (-1.0, TURN_RIGHT)):
        mask = sign * rate > turn_rate
        mask = _close_gaps(mask, int(round(merge_gap_s * fps)))
        for a, b in _runs(mask):
            if sign * (yaw_bar[min(b, n - 1)] - yaw_bar[a]) >= min_turn:
                out[a:b] = label
    turning = (out == TURN_LEFT) | (out == TURN_RIGHT)
    c, s = np.cos(yaw_bar), np.sin(yaw_bar)
    along = (c * v[:, 0] + s * v[:, 1]) / np.maximum(speed, 1e-9)
    out[~turning & (speed >= stand_speed) & (along < np.cos(np.deg2rad(60.0)))] = OTHER
    out[~turning & (speed < stand_speed)] = STAND
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def _close_gaps(mask: np.ndarray, max_gap: int) -> np.ndarray:
    mask = mask.copy()
    runs = _runs(mask)
    for (_, b), (a2, _) in zip(runs[:-1], runs[1:], strict=True):
        if a2 - b < max_gap:
            mask[b:a2] = True
    return mask


# Typical height of the toe joint above the floor with a shoe on, flat foot (measured on bandai-walk:
# 0.042 m; GAIT-STATS.md). Used only when the file's own zero is not already the floor.
TOE_JOINT_HEIGHT = 0.04


def motion_from_clip(
    clip: BvhClip,
    fps: float = 25.0,
    joints: Mapping[str, str] | None = None,
    units: str = "auto",
    up: str = "auto",
) -> BvhMotion:
    """Turn a parsed BVH clip into ground-truth poses at `fps` (see the module docstring).

    Args:
      clip: from `kinematics.read_bvh`.
      fps: session rate; the clip is resampled (slerp) from its own rate.
      joints: explicit role -> joint name mapping for any of `ROLES` (the rest is found by name).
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
    c, s = np.cos(-yaw0), np.sin(-yaw0)
    A = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    o = np.array([p_pelvis[0, 0], p_pelvis[0, 1], 0.0])

    def anchor(p: np.ndarray) -> np.ndarray:
        return np.einsum("ij,...j->...i", A, p - o)

    T_world_waist = make_transform(A @ R_waist, anchor(p_pelvis))
    T_world_foot = make_transform(np.einsum("ij,tfjk->tfik", A, R_foot), anchor(ankle))
    legs_world = np.stack([anchor(hip), anchor(knee), anchor(ankle)], axis=2)
    toes_world = anchor(toe)
    segment = segment_classes(T_world_waist, fps)

    # Subject: segment lengths in metres; ankle height on flat stance. The skeleton's toe joint does not
    # give the shoe's length, so it follows from the leg as in the simulator (training/sim/simulator.py,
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


def clip_seed(seed: int, name: str) -> np.random.Generator:
    """The random stream of one clip: from the run's seed and the file name, so order does not matter."""
    return np.random.default_rng([int(seed), zlib.crc32(name.encode("utf-8"))])


def session_from_bvh(
    path: str | pathlib.Path,
    fps: float = 25.0,
    seed: int = 0,
    joints: Mapping[str, str] | None = None,
    units: str = "auto",
    up: str = "auto",
    smoothing_window: int = 0,
    noise=None,
    rig=None,
) -> tuple[dict[str, np.ndarray], BvhMotion]:
    """Read one BVH file and build its session (the simulator's camera, shoe markers and noise model).

    The rig (`sample_rig`) and the shoe template (`shoe_template`, sized from the skeleton) are drawn from
    `clip_seed(seed, file name)`; pass `rig` to fix the camera. Returns the session dict (validated,
    format 1; `training.data.session.save_session` writes it) and the motion.
    """
    from llt_jax._markers import shoe_template
    from training.data.session import build_session, validate_session
    from training.sim.observe import sample_rig

    path = pathlib.Path(path)
    clip = read_bvh(path)
    motion = motion_from_clip(clip, fps=fps, joints=joints, units=units, up=up)
    rng = clip_seed(seed, path.name)
    rig = sample_rig(rng) if rig is None else rig
    template = shoe_template(motion.subject["foot_length"], motion.subject["ankle_height"], rng=rng)
    source = dict(motion.source)
    source["seed"] = int(seed)
    source["sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    session = build_session(
        motion, rig, template, rng, smoothing_window=smoothing_window, source=source, noise=noise
    )
    session["toes_world"] = motion.toes_world.astype(np.float32)
    validate_session(session, name=str(path))
    return session, motion


# ------------------------------------------------------------------------------------------ batches


@dataclasses.dataclass
class ImportReport:
    """What a batch import did: one entry per imported clip, and the skipped files with the reason."""

    imported: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    skipped: list[tuple[str, str]] = dataclasses.field(default_factory=list)
    seconds: float = 0.0

    def summary(self) -> dict[str, Any]:
        from training.data.session import SEGMENT_NAMES

        per_class = {name: 0.0 for name in SEGMENT_NAMES}
        vis = np.zeros(2)
        frames = 0
        for clip in self.imported:
            for name, minutes in clip["minutes_per_segment"].items():
                per_class[name] += minutes
            vis += np.asarray(clip["foot_visible_fraction"]) * clip["frames"]
            frames += clip["frames"]
        return {
            "clips": len(self.imported),
            "frames": frames,
            "minutes": sum(c["minutes"] for c in self.imported),
            "minutes_per_class": per_class,
            "foot_visible_fraction": (vis / max(frames, 1)).tolist(),
            "skipped": [{"file": f, "reason": r} for f, r in self.skipped],
            "seconds": self.seconds,
        }

    def format(self) -> str:
        s = self.summary()
        lines = [
            f"imported {s['clips']} clip(s), {s['frames']} frames, {s['minutes']:.2f} min in {s['seconds']:.1f} s",
            "minutes per class: " + ", ".join(f"{k} {v:.2f}" for k, v in s["minutes_per_class"].items()),
            "frames with a foot fit (>= 2 markers seen): left {:.0%}, right {:.0%}".format(
                *s["foot_visible_fraction"]
            ),
        ]
        if self.skipped:
            lines.append(f"skipped {len(self.skipped)} file(s):")
            lines += [f"  {f}: {r}" for f, r in self.skipped]
        return "\n".join(lines)


def collect_bvh_files(inputs: Sequence[str | pathlib.Path]) -> list[pathlib.Path]:
    """The BVH files named by `inputs`: files as given, folders searched recursively for *.bvh (sorted).

    Raises FileNotFoundError for an input that does not exist.
    """
    files: list[pathlib.Path] = []
    for item in inputs:
        path = pathlib.Path(item)
        if path.is_dir():
            files += sorted(p for p in path.rglob("*") if p.suffix.lower() == ".bvh" and p.is_file())
        elif path.exists():
            files.append(path)
        else:
            raise FileNotFoundError(f"{path}: no such file or folder")
    seen: set[pathlib.Path] = set()
    unique = []
    for f in files:
        key = f.resolve()
        if key not in seen:
            seen.add(key)
            unique.append(f)
    return unique


def _output_name(path: pathlib.Path, taken: set[str]) -> str:
    name = path.stem
    if name in taken:
        name = f"{path.stem}-{hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:8]}"
    taken.add(name)
    return name + ".npz"


def _import_one(job: tuple[str, str, dict[str, Any]]) -> tuple[str, dict[str, Any] | None, str | None]:
    """Import one file (runs in a worker process too). Returns (file, clip info, None) or (file, None, why)."""
    from training.data.session import save_session, session_stats

    src, out, options = job
    try:
        session, _ = session_from_bvh(src, **options)
        save_session(out, session)
    except Exception as err:  # one bad file must not stop the batch: report it and go on
        reason = str(err) if isinstance(err, ValueError | OSError) else f"{type(err).__name__}: {err}"
        # The summary names the file already: "f.bvh:155: truncated ..." -> "line 155: truncated ...".
        if reason.startswith(src):
            reason = re.sub(r"^:(\d+):", r"line \1:", reason[len(src) :]).lstrip(": ")
        return src, None, reason
    stats = session_stats(session)
    visible = (np.asarray(session["marker_visible"]).sum(-1) >= 2).mean(0)
    info = {
        "file": src,
        "session": out,
        "frames": stats["frames"],
        "minutes": stats["minutes"],
        "minutes_per_segment": stats["minutes_per_segment"],
        "foot_visible_fraction": visible.tolist(),
    }
    return src, info, None


def import_files(
    files: Sequence[str | pathlib.Path],
    out_dir: str | pathlib.Path,
    fps: float = 25.0,
    seed: int = 0,
    joints: Mapping[str, str] | None = None,
    units: str = "auto",
    up: str = "auto",
    smoothing_window: int = 0,
    workers: int = 1,
    progress: bool = True,
) -> ImportReport:
    """Import BVH files into session files `out_dir/<file stem>.npz`; bad files are reported and skipped.

    `workers` > 1 imports in that many processes (spawned; each imports JAX and compiles the label
    function once, so it pays off only for large batches on idle cores). Progress is a tqdm bar on
    stderr when `progress`.
    """
    import time

    from tqdm import tqdm

    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    options = {
        "fps": fps,
        "seed": seed,
        "joints": dict(joints) if joints else None,
        "units": units,
        "up": up,
        "smoothing_window": smoothing_window,
    }
    taken: set[str] = set()
    jobs = [(str(f), str(out_dir / _output_name(pathlib.Path(f), taken)), options) for f in files]
    report = ImportReport()
    start = time.perf_counter()
    bar = tqdm(total=len(jobs), desc="import-bvh", unit="clip", disable=not progress)
    results = []
    if workers > 1 and len(jobs) > 1:
        import concurrent.futures
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            for result in pool.map(_import_one, jobs, chunksize=4):
                results.append(result)
                bar.update()
    else:
        for job in jobs:
            results.append(_import_one(job))
            bar.update()
    bar.close()
    for src, info, reason in results:
        if info is None:
            report.skipped.append((src, reason or "unknown error"))
        else:
            report.imported.append(info)
    report.seconds = time.perf_counter() - start
    return report
