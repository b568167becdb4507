"""Left-right mirroring of a motion: a label-exact augmentation for training on real motion capture.

The world is reflected in its x-z plane (y -> -y) and the feet and legs swap sides, so a left turn becomes
a right turn of a mirror-image walker. Rotations `R` become `M R M` with `M = diag(1, -1, 1)`, still proper
rotations, and every frame keeps its meaning (x forward or toward the toes, y left, z up). The labels of
the mirrored trunk are exactly `(v_fwd, -v_left, -theta)` of the original (tests/test_mirror.py), and the
segment classes swap turn left and turn right. Works on the simulator's `Motion` and on `BvhMotion`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from llt_jax.metrics import TURN_LEFT, TURN_RIGHT

_M4 = np.diag([1.0, -1.0, 1.0, 1.0])
_M3 = np.array([1.0, -1.0, 1.0])


def mirror_poses(T: np.ndarray) -> np.ndarray:
    """`M T M` of 4x4 poses (..., 4, 4) in the world frame."""
    return _M4 @ T @ _M4


def mirror_segments(segment: np.ndarray) -> np.ndarray:
    """Segment classes (T,) with turn left and turn right swapped."""
    segment = np.asarray(segment)
    out = segment.copy()
    out[segment == TURN_LEFT] = TURN_RIGHT
    out[segment == TURN_RIGHT] = TURN_LEFT
    return out


def mirror_motion(motion: Any) -> Any:
    """The mirror image of a `Motion`-like dataclass or NamedTuple (same type): trunk poses reflected, feet,
    legs and toes reflected and swapped left <-> right, turns swapped; `source` (where present) records
    `"mirrored": true`."""
    changes: dict[str, Any] = {
        "T_world_waist": mirror_poses(np.asarray(motion.T_world_waist)),
        "T_world_foot": mirror_poses(np.asarray(motion.T_world_foot))[:, ::-1].copy(),
        "segment": mirror_segments(motion.segment),
    }
    for name in ("legs_world", "toes_world"):
        value = getattr(motion, name, None)
        if value is not None:
            changes[name] = (np.asarray(value) * _M3)[:, ::-1].copy()
    if hasattr(motion, "contact") and motion.contact is not None:
        changes["contact"] = np.asarray(motion.contact)[:, ::-1].copy()
    if isinstance(getattr(motion, "source", None), dict):
        changes["source"] = {**motion.source, "mirrored": True}
    if dataclasses.is_dataclass(motion):
        return dataclasses.replace(motion, **changes)
    return motion._replace(**changes)
