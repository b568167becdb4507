"""Segment classes of a walk from its heading curve: stand, straight, turn left, turn right, other.

The classes come from the waist trajectory alone, never from a file name: `heading_curve` is the
unwrapped waist yaw and its box average over about one gait cycle (1 s), which removes the yaw sway of
each stride; `segment_classes` marks turns by the rate of that averaged heading and standing by the
averaged horizontal speed. Input `T_world_waist` (T, 4, 4) at `fps`; outputs are per frame, (T,).
The class numbers are the session format's `segment` (`training.data.session.SEGMENT_NAMES`).
"""

from __future__ import annotations

import numpy as np

from llt_jax.metrics import OTHER, STAND, STRAIGHT, TURN_LEFT, TURN_RIGHT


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
    """Unwrapped waist yaw ψ (T,) and its 1-s box average ψ̄ (T,), radians (docs/bvh.md, step 9)."""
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
    are straight walking (so that the yaw sway within each stride never counts as a turn). Slow frames
    (1-s average horizontal waist speed below `stand_speed`) that are not turning are standing; frames
    moving more than 60 degrees off the heading (backward or sideways) are "other"; the rest are straight.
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
