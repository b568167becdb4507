"""Robot descriptions in, through pytorch-kinematics: URDF (and MJCF where mujoco is installed) are parsed
once on the host into the JAX `Skeleton` pytree; the template body can be written out as URDF.

pytorch-kinematics composes each frame as `T_world_parent @ link_offset @ joint_offset @ R(axis, q)`, which
is exactly `Skeleton`'s model with `T_parent_link = link_offset @ joint_offset`; joint angles keep
pytorch-kinematics' joint order (`chain.get_joint_parameter_names()`), so the same `q` drives both.
"""

from __future__ import annotations

import math
import os
import pathlib
from importlib import resources

import jax.numpy as jnp
import numpy as np

from ._skeleton import LEG_JOINTS, SIDES, Skeleton, template_skeleton, validate_structure

TEMPLATE_URDF = "template_legs.urdf"
"""File name of the shipped URDF of the template body (package data of `kinematics`)."""


def template_urdf_path() -> pathlib.Path:
    """Path of the shipped URDF of the template body (default `BodyDims`, no toes)."""
    return pathlib.Path(str(resources.files("kinematics").joinpath("data", TEMPLATE_URDF)))


def _read(source: str | os.PathLike, what: str) -> str:
    text = str(source)
    if text.lstrip().startswith("<"):
        return text
    path = pathlib.Path(source)
    if not path.is_file():
        raise FileNotFoundError(f"{what} file not found: {path}")
    return path.read_text()


def skeleton_from_chain(chain, feet: tuple[str, str] = ("left_foot", "right_foot")) -> Skeleton:
    """Convert a pytorch-kinematics `Chain` (any tree of revolute and fixed joints) into a `Skeleton`.

    `feet` names the two frames that IK drives (left, right). When the joints carry the template's names
    (`left_hip_rotation`, ...; see `LEG_JOINTS`), the leg table for the analytic initial guess is set.
    """
    import torch

    names = chain.get_frame_names(exclude_fixed=False)
    joint_names = list(chain.get_joint_parameter_names())
    link_names, parent, link_joint, offsets = [], [], [], []
    axes = np.zeros((len(joint_names), 3))
    lower = np.full(len(joint_names), -math.pi)
    upper = np.full(len(joint_names), math.pi)

    def matrix(transform) -> np.ndarray:
        if transform is None:
            return np.eye(4)
        return transform.get_matrix().detach().to(torch.float64).cpu().numpy().reshape(4, 4)

    def visit(frame, parent_index: int) -> None:
        index = len(link_names)
        link_names.append(frame.name.strip("\n"))
        parent.append(parent_index)
        if parent_index < 0:
            offsets.append(np.eye(4))  # the root is the reference frame
        else:
            offsets.append(matrix(frame.link.offset) @ matrix(frame.joint.offset))
        joint = frame.joint
        if joint.joint_type == "fixed" or parent_index < 0:
            link_joint.append(-1)
        elif joint.joint_type == "revolute":
            j = joint_names.index(joint.name)
            link_joint.append(j)
            axes[j] = joint.axis.detach().cpu().numpy()
            if joint.limits is not None:
                lower[j], upper[j] = joint.limits
        else:
            raise ValueError(
                f"joint {joint.name!r} is {joint.joint_type}; only revolute and fixed joints are supported"
            )
        for child in frame.children:
            visit(child, index)

    visit(chain.find_frame(names[0]), -1)
    for foot in feet:
        if foot not in link_names:
            raise ValueError(f"foot frame {foot!r} not in the chain; frames are {link_names}")
    foot_idx = (link_names.index(feet[0]), link_names.index(feet[1]))
    legs = None
    wanted = [[f"{side}_{j}" for j in LEG_JOINTS] for side in SIDES]
    if all(n in joint_names for leg in wanted for n in leg):
        legs = tuple(tuple(joint_names.index(n) for n in leg) for leg in wanted)
    validate_structure(link_names, parent, link_joint, joint_names, foot_idx)
    template = template_skeleton()
    return Skeleton(
        T_parent_link=jnp.asarray(np.stack(offsets), jnp.float32),
        joint_axis=jnp.asarray(axes / np.linalg.norm(axes, axis=-1, keepdims=True), jnp.float32),
        lower=jnp.asarray(lower, jnp.float32),
        upper=jnp.asarray(upper, jnp.float32),
        q_neutral=jnp.asarray(np.clip(0.0, lower, upper), jnp.float32),
        points_foot=template.points_foot,
        link_names=tuple(link_names),
        parent=tuple(parent),
        link_joint=tuple(link_joint),
        joint_names=tuple(joint_names),
        feet=foot_idx,
        legs=legs,
        rotated_offsets=tuple(bool(np.abs(T[:3, :3] - np.eye(3)).max() > 1e-12) for T in offsets),
    )


def skeleton_from_urdf(
    urdf: str | os.PathLike, feet: tuple[str, str] = ("left_foot", "right_foot")
) -> Skeleton:
    """Load a leg chain from a URDF file path or URDF text through pytorch-kinematics (once, on the host)."""
    import pytorch_kinematics as pk

    text = _read(urdf, "URDF")
    try:
        chain = pk.build_chain_from_urdf(text)
    except Exception as err:  # the XML parser's own exceptions vary; name the input
        raise ValueError(f"could not parse URDF {str(urdf)[:80]!r}: {err}") from err
    return skeleton_from_chain(chain, feet)


def skeleton_from_mjcf(
    mjcf: str | os.PathLike, feet: tuple[str, str] = ("left_foot", "right_foot")
) -> Skeleton:
    """Load a leg chain from MJCF through pytorch-kinematics; needs the optional `mujoco` package, which
    pytorch-kinematics uses to parse MJCF."""
    try:
        import mujoco  # noqa: F401
    except ImportError as err:
        raise ImportError(
            "MJCF loading needs the mujoco package (pip install mujoco); URDF works without it"
        ) from err
    import pytorch_kinematics as pk

    return skeleton_from_chain(pk.build_chain_from_mjcf(_read(mjcf, "MJCF")), feet)


def skeleton_to_urdf(skeleton: Skeleton, name: str = "llt_template_legs") -> str:
    """URDF text of a skeleton: one link per skeleton link, one revolute (or fixed) joint per link.

    Offsets are written as xyz + rpy (fixed-axis roll-pitch-yaw, URDF's convention).
    """
    T = np.asarray(skeleton.T_parent_link, np.float64)
    lines = [f'<robot name="{name}">']
    for link in skeleton.link_names:
        lines.append(f'  <link name="{link}"/>')
    for i in range(1, skeleton.n_links):
        R, t = T[i, :3, :3], T[i, :3, 3]
        pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
        roll = math.atan2(R[2, 1], R[2, 2])
        yaw = math.atan2(R[1, 0], R[0, 0])
        origin = f'<origin xyz="{t[0]:.9g} {t[1]:.9g} {t[2]:.9g}" rpy="{roll:.9g} {pitch:.9g} {yaw:.9g}"/>'
        j = skeleton.link_joint[i]
        parent = skeleton.link_names[skeleton.parent[i]]
        child = skeleton.link_names[i]
        if j < 0:
            lines.append(f'  <joint name="{child}_fixed" type="fixed">')
        else:
            lines.append(f'  <joint name="{skeleton.joint_names[j]}" type="revolute">')
        lines.append(f'    <parent link="{parent}"/>')
        lines.append(f'    <child link="{child}"/>')
        lines.append(f"    {origin}")
        if j >= 0:
            a = np.asarray(skeleton.joint_axis[j], np.float64)
            lo, hi = float(skeleton.lower[j]), float(skeleton.upper[j])
            lines.append(f'    <axis xyz="{a[0]:.9g} {a[1]:.9g} {a[2]:.9g}"/>')
            lines.append(f'    <limit lower="{lo:.9g}" upper="{hi:.9g}" effort="300" velocity="10"/>')
        lines.append("  </joint>")
    lines.append("</robot>")
    return "\n".join(lines) + "\n"
