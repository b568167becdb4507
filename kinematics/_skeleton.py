"""The lower-body skeleton as an immutable pytree, and the template average body.

A skeleton is a tree of links. Link 0 is the root (the waist/pelvis frame: x forward, y left, z up).
Every other link `i` hangs from `parent[i]` through a fixed offset `T_parent_link[i]` followed by at most
one revolute joint about `joint_axis` (in link i's own frame, through its origin), exactly as URDF and
pytorch-kinematics model a chain; a 3-DoF hip is three links with zero offsets between them. Arrays are
data (differentiable, e.g. for body-size calibration); names and the tree's shape are static metadata, so
`jit` retraces only when the structure changes.

Template leg (per side, from the pelvis): hip rotation (z), hip abduction (x), hip flexion (y), knee
flexion (y), ankle dorsiflexion (y), ankle inversion (x), optional toe extension (y). Axes are signed so
that a positive angle is the motion the joint is named after on both legs (flexion, abduction, internal
rotation, dorsiflexion, inversion). At zero angles the subject stands upright, legs straight, feet flat;
every link frame is then parallel to the waist frame. The foot link's frame is the foot frame of
DESIGN.md: origin at the ankle joint, x toward the toes, y left, z up when flat.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

LEG_JOINTS = (
    "hip_rotation",
    "hip_abduction",
    "hip_flexion",
    "knee_flexion",
    "ankle_dorsiflexion",
    "ankle_inversion",
)
"""The six joints of one leg, root to tip, as the analytic IK expects them (names get a side prefix)."""

SIDES = ("left", "right")

# Canonical axes of the six leg joints (hip z-x-y, knee y, ankle y-x: the classic humanoid leg that
# has a closed-form IK, Kajita et al., "Introduction to Humanoid Robotics", 2014, section 2.5).
CANONICAL_AXES = np.array(
    [[0, 0, 1], [1, 0, 0], [0, 1, 0], [0, 1, 0], [0, 1, 0], [1, 0, 0]],
    dtype=np.float32,
)

# Human ranges of motion in degrees (AAOS norms, rounded). The knee stops at 0: no hyperextension.
JOINT_LIMITS_DEG = {
    "hip_rotation": (-45.0, 45.0),
    "hip_abduction": (-30.0, 45.0),
    "hip_flexion": (-30.0, 120.0),
    "knee_flexion": (0.0, 150.0),
    "ankle_dorsiflexion": (-50.0, 40.0),  # weight-bearing (lunge) dorsiflexion reaches ~40
    "ankle_inversion": (-25.0, 35.0),
    "toe_extension": (-40.0, 70.0),
}

# Signed axes in the link frame so that positive = the named motion (left leg at +y, right at -y).
_AXES = {
    ("left", "hip_rotation"): (0.0, 0.0, -1.0),
    ("right", "hip_rotation"): (0.0, 0.0, 1.0),
    ("left", "hip_abduction"): (1.0, 0.0, 0.0),
    ("right", "hip_abduction"): (-1.0, 0.0, 0.0),
    ("left", "hip_flexion"): (0.0, -1.0, 0.0),
    ("right", "hip_flexion"): (0.0, -1.0, 0.0),
    ("left", "knee_flexion"): (0.0, 1.0, 0.0),
    ("right", "knee_flexion"): (0.0, 1.0, 0.0),
    ("left", "ankle_dorsiflexion"): (0.0, -1.0, 0.0),
    ("right", "ankle_dorsiflexion"): (0.0, -1.0, 0.0),
    ("left", "ankle_inversion"): (-1.0, 0.0, 0.0),
    ("right", "ankle_inversion"): (1.0, 0.0, 0.0),
    ("left", "toe_extension"): (0.0, -1.0, 0.0),
    ("right", "toe_extension"): (0.0, -1.0, 0.0),
}

# Template proportions (Winter, "Biomechanics and Motor Control of Human Movement", table 4.1, segment
# lengths as fractions of stature H): thigh 0.245 H, shank 0.246 H, foot 0.152 H. leg_length is the
# project's (the simulator's and the BVH importer's subject field): hip joint centre to ankle joint,
# thigh + shank. The shod ankle height and the belt above the hips follow the simulator's middle values.
_THIGH_FRACTION = 0.245 / 0.491
ANKLE_HEIGHT_PER_LEG = 0.095 / 0.85  # shod ankle height as a fraction of leg_length
HIP_DROP = 0.06  # hip joint centres below the waist (belt) origin, metres
_HEEL_PER_FOOT = 0.22  # heel behind the ankle, fraction of foot length
_BALL_PER_FOOT = 0.55  # ball of the foot (toe joint) ahead of the ankle


class BodyDims(NamedTuple):
    """A subject's dimensions, metres. Defaults are an average adult (stature about 1.74 m)."""

    leg_length: float = 0.85
    """Hip joint centre to ankle joint (thigh + shank)."""
    hip_width: float = 0.18
    """Distance between the two hip joint centres."""
    foot_length: float = 0.265
    """Heel to toe tip (shod)."""


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Skeleton:
    """A kinematic tree of links with revolute joints (see the module docstring)."""

    T_parent_link: Array
    """Shape: (L, 4, 4). Fixed offset of each link in its parent's frame (identity for the root)."""
    joint_axis: Array
    """Shape: (J, 3). Unit joint axis in the frame of the link the joint moves."""
    lower: Array
    """Shape: (J,). Lower joint limits, radians."""
    upper: Array
    """Shape: (J,). Upper joint limits, radians."""
    q_neutral: Array
    """Shape: (J,). The neutral stance (standing), radians."""
    points_foot: Array
    """Shape: (2, 2, 3). Heel and toe-tip points of each foot in its foot frame (for drawing, contact)."""
    link_names: tuple[str, ...] = dataclasses.field(metadata=dict(static=True))
    parent: tuple[int, ...] = dataclasses.field(metadata=dict(static=True))
    """Parent link index of each link; -1 for the root. Parents come before their children."""
    link_joint: tuple[int, ...] = dataclasses.field(metadata=dict(static=True))
    """Index of the joint that moves each link, or -1 for a fixed link."""
    joint_names: tuple[str, ...] = dataclasses.field(metadata=dict(static=True))
    feet: tuple[int, int] = dataclasses.field(metadata=dict(static=True))
    """Link indices of the left and right foot frames (the IK end effectors)."""
    legs: tuple[tuple[int, ...], ...] | None = dataclasses.field(metadata=dict(static=True))
    """Per side, the joint indices of LEG_JOINTS in that order; None when the chain has another layout
    (then IK starts from the neutral stance or the warm start instead of the analytic guess)."""
    rotated_offsets: tuple[bool, ...] = dataclasses.field(metadata=dict(static=True), default=())
    """Per link, whether its fixed offset rotates (False: a pure translation, so FK skips a 3x3 product).
    Empty means every offset may rotate. Calibration changes translations only, which keeps it valid."""

    @property
    def n_links(self) -> int:
        return len(self.link_names)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def joint_link(self) -> tuple[int, ...]:
        """Index of the link each joint moves."""
        out = [0] * self.n_joints
        for i, j in enumerate(self.link_joint):
            if j >= 0:
                out[j] = i
        return tuple(out)

    def ancestors(self, link: int) -> tuple[int, ...]:
        """Links from the root to `link`, inclusive."""
        path = [link]
        while self.parent[path[-1]] >= 0:
            path.append(self.parent[path[-1]])
        return tuple(reversed(path))

    def joint_index(self, name: str) -> int:
        if name not in self.joint_names:
            raise KeyError(f"no joint named {name!r}; joints are {self.joint_names}")
        return self.joint_names.index(name)

    def link_index(self, name: str) -> int:
        if name not in self.link_names:
            raise KeyError(f"no link named {name!r}; links are {self.link_names}")
        return self.link_names.index(name)


def validate_structure(link_names, parent, link_joint, joint_names, feet) -> None:
    """Raise ValueError naming what is wrong with a skeleton's static structure."""
    L = len(link_names)
    if not (len(parent) == len(link_joint) == L):
        raise ValueError(
            f"parent ({len(parent)}) and link_joint ({len(link_joint)}) need one entry per link ({L})"
        )
    if parent[0] != -1 or any(p < 0 or p >= i for i, p in enumerate(parent) if i > 0):
        raise ValueError(
            f"links must be ordered parents-first with link 0 the only root; parents are {parent}"
        )
    used = sorted(j for j in link_joint if j >= 0)
    if used != list(range(len(joint_names))):
        raise ValueError(f"every joint must move exactly one link; link_joint is {link_joint}")
    if len(feet) != 2 or not all(0 <= f < L for f in feet):
        raise ValueError(f"feet must be two link indices, got {feet}")


def template_skeleton(dims: BodyDims | None = None, with_toes: bool = False) -> Skeleton:
    """The template average body scaled to `dims` (default: `BodyDims()`): pelvis and two 6-DoF legs
    (7 with toes)."""
    dims = BodyDims() if dims is None else BodyDims(*dims)
    leg, width, foot = (float(v) for v in dims)
    for name, value in zip(BodyDims._fields, dims, strict=True):
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"BodyDims.{name} must be a positive length in metres, got {value}")
    thigh = _THIGH_FRACTION * leg
    return _build_template(thigh, leg - thigh, width, HIP_DROP, foot, ANKLE_HEIGHT_PER_LEG * leg, with_toes)


def skeleton_from_subject(subject: dict, with_toes: bool = False) -> Skeleton:
    """The template body with a subject's measured dimensions (the session/simulator `subject` fields
    `thigh_length`, `shank_length`, `hip_width`, `hip_drop`, `foot_length`, `ankle_height`, metres; a missing
    field falls back to `leg_length` proportions or the template's value)."""
    leg = float(subject.get("leg_length", BodyDims().leg_length))
    thigh = float(subject.get("thigh_length", _THIGH_FRACTION * leg))
    shank = float(subject.get("shank_length", leg - thigh))
    values = dict(
        thigh=thigh,
        shank=shank,
        hip_width=float(subject.get("hip_width", BodyDims().hip_width)),
        hip_drop=float(subject.get("hip_drop", HIP_DROP)),
        foot_length=float(subject.get("foot_length", BodyDims().foot_length)),
        ankle_height=float(subject.get("ankle_height", ANKLE_HEIGHT_PER_LEG * (thigh + shank))),
    )
    for name, value in values.items():
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"subject field for {name} must be a positive length in metres, got {value}")
    return _build_template(*values.values(), with_toes)


def _build_template(thigh, shank, width, hip_drop, foot, ankle_height, with_toes) -> Skeleton:

    names, parent, link_joint, offsets, joint_names, axes, limits = (
        ["pelvis"],
        [-1],
        [-1],
        [np.eye(4)],
        [],
        [],
        [],
    )
    feet, legs = [], []

    def add(link, par, offset_xyz, joint=None, side=None):
        T = np.eye(4)
        T[:3, 3] = offset_xyz
        names.append(link)
        parent.append(par)
        offsets.append(T)
        if joint is None:
            link_joint.append(-1)
        else:
            link_joint.append(len(joint_names))
            joint_names.append(f"{side}_{joint}")
            axes.append(_AXES[(side, joint)])
            limits.append(np.radians(JOINT_LIMITS_DEG[joint]))
        return len(names) - 1

    for side, sign in zip(SIDES, (1.0, -1.0), strict=True):
        first_joint = len(joint_names)
        i = add(f"{side}_hip_rotation", 0, (0.0, sign * width / 2, -hip_drop), "hip_rotation", side)
        i = add(f"{side}_hip_abduction", i, (0.0, 0.0, 0.0), "hip_abduction", side)
        i = add(f"{side}_thigh", i, (0.0, 0.0, 0.0), "hip_flexion", side)
        i = add(f"{side}_shank", i, (0.0, 0.0, -thigh), "knee_flexion", side)
        i = add(f"{side}_ankle", i, (0.0, 0.0, -shank), "ankle_dorsiflexion", side)
        i = add(f"{side}_foot", i, (0.0, 0.0, 0.0), "ankle_inversion", side)
        feet.append(i)
        legs.append(tuple(range(first_joint, first_joint + 6)))
        if with_toes:
            add(f"{side}_toe", i, (_BALL_PER_FOOT * foot, 0.0, -ankle_height), "toe_extension", side)

    points = np.array(
        [[-_HEEL_PER_FOOT * foot, 0.0, -ankle_height], [(1 - _HEEL_PER_FOOT) * foot, 0.0, -ankle_height]]
    )
    limits = np.asarray(limits)
    return Skeleton(
        T_parent_link=jnp.asarray(np.stack(offsets), jnp.float32),
        joint_axis=jnp.asarray(np.asarray(axes), jnp.float32),
        lower=jnp.asarray(limits[:, 0], jnp.float32),
        upper=jnp.asarray(limits[:, 1], jnp.float32),
        q_neutral=jnp.zeros(len(joint_names), jnp.float32),
        points_foot=jnp.asarray(np.stack([points, points]), jnp.float32),
        link_names=tuple(names),
        parent=tuple(parent),
        link_joint=tuple(link_joint),
        joint_names=tuple(joint_names),
        feet=(feet[0], feet[1]),
        legs=tuple(legs),
        rotated_offsets=(False,) * len(names),
    )


class LegGeometry(NamedTuple):
    """The calibratable dimensions of the two legs (left = 0, right = 1), metres."""

    hip_offset: Array
    """Shape: (2, 3). Hip joint centre in the waist frame."""
    thigh_length: Array
    """Shape: (2,). Hip joint centre to knee joint."""
    shank_length: Array
    """Shape: (2,). Knee joint to ankle joint."""


def _leg_links(skeleton: Skeleton) -> tuple[tuple[int, int, int], ...]:
    """Per side: (hip link, knee link, ankle link) indices; the hip link is the first joint's link."""
    if skeleton.legs is None:
        raise ValueError("this skeleton has no leg table (Skeleton.legs is None); it cannot be calibrated")
    jl = skeleton.joint_link
    return tuple((jl[leg[0]], jl[leg[3]], jl[leg[4]]) for leg in skeleton.legs)


def leg_geometry(skeleton: Skeleton) -> LegGeometry:
    """Read the hip offsets and segment lengths of a skeleton with a leg table.

    The hip offset is the hip link's translation composed through its (fixed) ancestors; the thigh and
    shank lengths are the norms of the knee and ankle links' offsets.
    """
    hips, thighs, shanks = [], [], []
    for hip, knee, ankle in _leg_links(skeleton):
        T = jnp.eye(4, dtype=skeleton.T_parent_link.dtype)
        for link in skeleton.ancestors(hip)[1:]:
            T = T @ skeleton.T_parent_link[link]
        hips.append(T[:3, 3])
        thighs.append(jnp.linalg.norm(skeleton.T_parent_link[knee, :3, 3]))
        shanks.append(jnp.linalg.norm(skeleton.T_parent_link[ankle, :3, 3]))
    return LegGeometry(jnp.stack(hips), jnp.stack(thighs), jnp.stack(shanks))


def with_leg_geometry(skeleton: Skeleton, geometry: LegGeometry) -> Skeleton:
    """A copy of `skeleton` with the given hip offsets and segment lengths (differentiable).

    Segment directions are kept; only their lengths change. The hip link's own offset is set so that
    the hip centre lands at `hip_offset` given its fixed ancestors.
    """
    T = skeleton.T_parent_link
    dtype = T.dtype
    for side, (hip, knee, ankle) in enumerate(_leg_links(skeleton)):
        T_waist_parent = jnp.eye(4, dtype=dtype)
        for link in skeleton.ancestors(hip)[1:-1]:
            T_waist_parent = T_waist_parent @ T[link]
        R, t = T_waist_parent[:3, :3], T_waist_parent[:3, 3]
        T = T.at[hip, :3, 3].set(R.T @ (jnp.asarray(geometry.hip_offset[side], dtype) - t))
        for link, length in ((knee, geometry.thigh_length[side]), (ankle, geometry.shank_length[side])):
            d = T[link, :3, 3]
            T = T.at[link, :3, 3].set(d / jnp.linalg.norm(d) * jnp.asarray(length, dtype))
    return dataclasses.replace(skeleton, T_parent_link=T)


def sample_angles(skeleton: Skeleton, key: Array, shape: tuple[int, ...] = (), margin: float = 0.0) -> Array:
    """Joint angles drawn uniformly inside the limits shrunk by `margin` radians on each side.

    Shape: (*shape, J), float32.
    """
    lower = skeleton.lower + margin
    upper = skeleton.upper - margin
    u = jax.random.uniform(key, (*shape, skeleton.n_joints), jnp.float32)
    n = len(shape)
    lower = jnp.broadcast_to(lower.reshape((1,) * n + (-1,)), u.shape)
    upper = jnp.broadcast_to(upper.reshape((1,) * n + (-1,)), u.shape)
    return lower + u * (upper - lower)
