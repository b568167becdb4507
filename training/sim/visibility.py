"""How well the waist camera sees the feet: the figures of a marker layout and a mount on a set of motions.

What the tracker needs from the camera is a foot fitted in consecutive frames (a "pair": at least two of a
shoe's markers seen in frame t and in frame t+1, so the foot's motion between them is known), a 3-marker
fit often (a 2-marker fit assumes the foot is flat, which it is not during heel and toe roll-over), and all
six markers in view while the wearer stands (the standing calibration, paper section 3.2.1). `figures`
measures these on one observation; `standing_calibration_ok` says whether the first second of a motion
calibrates. NumPy, over frames.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from llt_jax.metrics import STAND


def _runs(mask: np.ndarray) -> np.ndarray:
    """Lengths of the runs of True in a 1-D bool array."""
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return edges[1::2] - edges[::2]


def figures(marker_visible: np.ndarray, segment: np.ndarray) -> dict[str, float]:
    """Visibility figures of one observation.

    marker_visible (T, 2, 3) bool; segment (T,) int8 (`llt_jax._metrics` codes). Walking frames are those
    not standing. Returns fractions in [0, 1]: `pair` (walking frames with a foot fitted in this frame and
    the next), `three` (walking frames with a 3-marker fit of at least one foot), `fitted` (walking frames
    with any foot fitted), `stand_all_six` (standing frames with all six markers seen; NaN without
    standing frames), `gap_median_frames` (median length of the walking runs without a pair) and the frame
    counts they rest on.
    """
    visible = np.asarray(marker_visible, bool)
    segment = np.asarray(segment)
    counts = visible.sum(-1)  # (T, 2)
    fitted = counts >= 2
    pair = np.zeros(len(visible), bool)
    pair[:-1] = np.any(fitted[:-1] & fitted[1:], axis=-1)
    walking = segment != STAND
    walking[-1:] = False  # the last frame has no next one
    standing = segment == STAND
    gaps = _runs(walking & ~pair)
    n_walk = int(walking.sum())
    return {
        "pair": float(pair[walking].mean()) if n_walk else float("nan"),
        "three": float(np.any(counts == 3, -1)[walking].mean()) if n_walk else float("nan"),
        "fitted": float(np.any(fitted, -1)[walking].mean()) if n_walk else float("nan"),
        "stand_all_six": float(visible[standing].all(axis=(-1, -2)).mean())
        if standing.any()
        else float("nan"),
        "gap_median_frames": float(np.median(gaps)) if len(gaps) else 0.0,
        "walking_frames": n_walk,
        "standing_frames": int(standing.sum()),
    }


def standing_calibration_ok(
    marker_visible: np.ndarray, fps: float, seconds: float = 1.0, min_frames: int = 3
) -> bool:
    """Whether the first `seconds` see every marker in at least `min_frames` frames (what
    `llt_jax.calibrate_template` needs)."""
    n = max(min_frames, int(round(seconds * fps)))
    return bool(np.all(np.asarray(marker_visible[:n], bool).sum(0) >= min_frames))


def pooled(per_motion: list[Mapping[str, float]]) -> dict[str, float]:
    """Frame-weighted means of `figures` over several motions."""
    out: dict[str, float] = {}
    walk = np.array([f["walking_frames"] for f in per_motion], float)
    stand = np.array([f["standing_frames"] for f in per_motion], float)
    for key in ("pair", "three", "fitted", "gap_median_frames"):
        vals = np.array([f[key] for f in per_motion], float)
        ok = np.isfinite(vals) & (walk > 0)
        out[key] = float(np.sum(vals[ok] * walk[ok]) / np.sum(walk[ok])) if ok.any() else float("nan")
    vals = np.array([f["stand_all_six"] for f in per_motion], float)
    ok = np.isfinite(vals) & (stand > 0)
    out["stand_all_six"] = (
        float(np.sum(vals[ok] * stand[ok]) / np.sum(stand[ok])) if ok.any() else float("nan")
    )
    out["walking_frames"] = int(walk.sum())
    out["standing_frames"] = int(stand.sum())
    return out
