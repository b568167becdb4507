"""The JSON line: one UTF-8 JSON object per frame, terminated by a newline, schema `SCHEMA` (README, "Live
stream"), which `udp://` sends as one datagram and `ws://` as one text message:

    {"schema": "llt-jax/avatar/1", "frame": 12, "t": 0.48,
     "trunk": {"position": [x, y, z], "quaternion_wxyz": [w, x, y, z], "yaw": rad},
     "velocity": {"forward": m/s, "left": m/s, "turn": rad/s},
     "feet": {"left": {"position": [...], "quaternion_wxyz": [...], "visible": true, "fit": 2}, "right": {...}},
     "joints": {"left_hip_rotation": rad, ...}}

Positions are metres in the world frame (right-handed, z up, x = the initial heading), quaternions
w-first; `fit` is 2 for a 3D fit, 1 for a planar fit, 0 when the foot is extrapolated.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import numpy as np

from kinematics.geometry_np import quat_from_matrix

from ..session import json_safe

SCHEMA = "llt-jax/avatar/1"


def frame_message(frame: int, out, joint_names: Sequence[str]) -> dict:
    """The JSON-ready message of one frame of a `llt_jax.TrackerFrame` (numpy or JAX arrays, no time axis)."""
    T = np.asarray(out.T_world_waist, np.float64)
    feet = np.asarray(out.Ts_world_foot, np.float64)
    fit = np.asarray(out.fit_kind)
    labels = np.asarray(out.labels, np.float64)
    q = np.asarray(out.q, np.float64)
    quats = quat_from_matrix(np.concatenate([T[None, :3, :3], feet[:, :3, :3]])).tolist()  # w >= 0
    return {
        "schema": SCHEMA,
        "frame": int(frame),
        "t": float(out.time),
        "trunk": {
            "position": T[:3, 3].tolist(),
            "quaternion_wxyz": quats[0],
            "yaw": float(np.arctan2(T[1, 0], T[0, 0])),
        },
        "velocity": {"forward": float(labels[0]), "left": float(labels[1]), "turn": float(out.angular_speed)},
        "feet": {
            side: {
                "position": feet[f, :3, 3].tolist(),
                "quaternion_wxyz": quats[1 + f],
                "visible": bool(fit[f] > 0),
                "fit": int(fit[f]),
            }
            for f, side in enumerate(("left", "right"))
        },
        "joints": dict(zip(joint_names, q.tolist(), strict=True)),
    }


def json_line(frame: int, out, joint_names: Sequence[str]) -> bytes:
    """`frame_message` as one UTF-8 JSON line (non-finite numbers as null)."""
    text = json.dumps(
        json_safe(frame_message(frame, out, joint_names)), separators=(",", ":"), allow_nan=False
    )
    return (text + "\n").encode()
