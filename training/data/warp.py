"""Time warping and body-size retargeting of motion capture: label-exact augmentations of real walking.

Both change the motion itself, before the camera, markers and labels are put on it, so the labels of the
augmented session are those of the warped motion, computed the usual way, and stay exact:

- **time warping** (`time_warp_clip`) plays a clip `k` times faster: every pose is kept, the clock runs
  `k` times as fast. Cadence, speed and turn rate scale by `k`; step length and path do not. `k` is drawn
  so that the clip's cadence stays within real cadences (`CADENCE_RANGE`, the bandai-walk walks'
  5th-95th percentiles, GAIT-STATS.md).
- **body-size retargeting** (`scale_motion`) scales every length of the motion by `s` about the world's
  origin on the floor: a taller or shorter walker with the same joint angles and cadence. Speed and step
  length scale by `s`; the turn does not. The subject's dimensions scale with it, so the shoe and the
  marker template follow the feet.

`draw_warp` draws both for one clip; `training.data.bvh.batch.session_from_bvh(..., augment=i)` applies the
`i`-th draw, and `llt import-bvh --augment N` writes N augmented copies of every clip.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

CADENCE_RANGE = (1.62, 2.36)
"""Steps per second: the 5th and 95th percentiles of the bandai-walk walks' steady strides (GAIT-STATS.md)."""
TIME_WARP_RANGE = (0.85, 1.15)
"""The widest time warp drawn, whatever the clip's cadence."""
BODY_SCALE_RANGE = (0.9, 1.1)
"""Body-size scales drawn: about 1.55-1.90 m tall for a 1.72 m walker."""

_LENGTH_KEYS = (
    "leg_length",
    "thigh_length",
    "shank_length",
    "hip_width",
    "foot_length",
    "ankle_height",
    "pelvis_height",
    "body_height",
    "hip_drop",
)


def time_warp_clip(clip: Any, factor: float) -> Any:
    """A `kinematics.BvhClip` that plays `factor` times faster (the same frames, a shorter frame time)."""
    if not factor > 0:
        raise ValueError(f"time warp factor must be positive, got {factor}")
    return dataclasses.replace(clip, frame_time=clip.frame_time / factor)


def _scale_poses(T: np.ndarray, s: float) -> np.ndarray:
    T = np.array(T, copy=True)
    T[..., :3, 3] *= s
    return T


def scale_motion(motion: Any, s: float) -> Any:
    """The motion of a walker `s` times as large (same type): every position scaled about the world
    origin (on the floor), rotations kept, the subject's lengths scaled; `source` records `body_scale`."""
    if not s > 0:
        raise ValueError(f"body scale must be positive, got {s}")
    changes: dict[str, Any] = {
        "T_world_waist": _scale_poses(motion.T_world_waist, s),
        "T_world_foot": _scale_poses(motion.T_world_foot, s),
    }
    for name in ("legs_world", "toes_world"):
        value = getattr(motion, name, None)
        if value is not None:
            changes[name] = np.asarray(value) * s
    subject = dict(motion.subject)
    for key in _LENGTH_KEYS:
        if key in subject:
            subject[key] = float(subject[key]) * s
    if "foot_length" in subject and "shoe_size_eu" in subject:  # Paris points, as motion_from_clip
        subject["shoe_size_eu"] = round(1.5 * ((subject["foot_length"] - 0.015) * 100.0 + 1.5) * 2.0) / 2.0
    changes["subject"] = subject
    if isinstance(getattr(motion, "source", None), dict):
        changes["source"] = {**motion.source, "body_scale": float(s)}
    if dataclasses.is_dataclass(motion):
        return dataclasses.replace(motion, **changes)
    return motion._replace(**changes)


def cadence(motion: Any) -> float | None:
    """Steps per second of a walking motion: the strongest frequency of the waist's vertical bob (two
    bobs per stride, one per step) between 1.2 and 3.0 Hz; None where the clip is too short (< 2 s) or
    the waist does not bob (standing: under 2 mm RMS)."""
    z = np.asarray(motion.T_world_waist)[:, 2, 3]
    fps = float(motion.fps)
    n = len(z)
    if n < 2 * fps:
        return None
    z = z - np.polyval(np.polyfit(np.arange(n), z, 1), np.arange(n))
    if np.std(z) < 2e-3:  # under 2 mm of bob: no walking
        return None
    z = z * np.hanning(n)
    pad = 1 << int(np.ceil(np.log2(8 * n)))  # zero-padded for a fine frequency grid
    power = np.abs(np.fft.rfft(z, pad)) ** 2
    freq = np.fft.rfftfreq(pad, 1.0 / fps)
    band = (freq >= 1.2) & (freq <= 3.0)
    if not band.any() or power[band].max() < 1e-3 * power[1:].sum():
        return None
    return float(freq[band][np.argmax(power[band])])


def warp_range(step_rate: float | None) -> tuple[float, float]:
    """The time warps that keep a clip of `step_rate` steps/s within `CADENCE_RANGE` (and within
    `TIME_WARP_RANGE`); the whole `TIME_WARP_RANGE` where the cadence is unknown."""
    lo, hi = TIME_WARP_RANGE
    if step_rate is None:
        return lo, hi
    real = (CADENCE_RANGE[0] / step_rate, CADENCE_RANGE[1] / step_rate)
    if max(lo, real[0]) > min(hi, real[1]):  # a clip outside the real range: only toward the range
        k = float(np.clip(np.clip(1.0, *real), lo, hi))
        return k, k
    return max(lo, real[0]), min(hi, real[1])


def draw_warp(rng: np.random.Generator, step_rate: float | None) -> tuple[float, float]:
    """(time warp, body scale) for a clip of `step_rate` steps/s, uniform in their ranges."""
    lo, hi = warp_range(step_rate)
    return float(rng.uniform(lo, hi)), float(rng.uniform(*BODY_SCALE_RANGE))
