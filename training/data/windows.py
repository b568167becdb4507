"""Training windows from session files, and their augmentation (paper §3.2.3).

Sessions are concatenated into one `Frames` table on the host (numpy); a window is a start index into it
(N consecutive frames of one session, never crossing a session boundary), so a data iterator is just a
permutation of start indices and its position. `gather` cuts a batch of windows out of the table.

Windows carry the raw markers, not features: the model's input is computed inside the jitted step with
`llt_jax.fit_feet` + `llt_jax.features_from_fit`, after `augment` has added marker noise, dropped single
markers (which turns a 3D fit into a planar fit, or hides the foot) and hidden whole feet for bursts of
frames, so training sees the same fits, and the same failures, as inference.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import re
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

import llt_jax

FRAME_KEYS = (
    "markers",
    "marker_visible",
    "floor_normal_camera",
    "template",
    "labels",
    "label_valid",
    "dt",
    "segment",
)


@dataclasses.dataclass(frozen=True)
class Frames:
    """All frames of some sessions, concatenated. F frames in total; S sessions."""

    markers: np.ndarray
    """Shape: (F, 2, 3, 3) float32, camera frame, metres."""
    marker_visible: np.ndarray
    """Shape: (F, 2, 3) bool."""
    floor_normal_camera: np.ndarray
    """Shape: (F, 3) float32."""
    template: np.ndarray
    """Shape: (F, 2, 3, 3) float32 (the session's template, repeated per frame)."""
    labels: np.ndarray
    """Shape: (F, 3) float32, (v_fwd, v_left, theta)."""
    label_valid: np.ndarray
    """Shape: (F,) bool."""
    dt: np.ndarray
    """Shape: (F,) float32 seconds from this frame to the next (1 / fps at the end of a session)."""
    segment: np.ndarray
    """Shape: (F,) int8 motion class."""
    session_start: np.ndarray
    """Shape: (S + 1,) int64 first frame of each session, then F."""
    names: tuple[str, ...]
    """One name per session (its file name)."""

    def __len__(self) -> int:
        return int(self.labels.shape[0])


def frames_from_sessions(sessions: Sequence[dict[str, np.ndarray]], names: Sequence[str]) -> Frames:
    """Concatenate sessions (dicts as `training.data.session.load_session` returns them)."""
    if not sessions:
        raise ValueError("frames_from_sessions: no sessions given")
    parts: dict[str, list[np.ndarray]] = {k: [] for k in FRAME_KEYS}
    starts = [0]
    for s in sessions:
        t = int(s["labels"].shape[0])
        ts = np.asarray(s["timestamps"], np.float64)
        dt = np.full(t, 1.0 / float(s["fps"]), np.float32)
        if t > 1:
            dt[:-1] = np.diff(ts).astype(np.float32)
        parts["markers"].append(np.asarray(s["markers"], np.float32))
        parts["marker_visible"].append(np.asarray(s["marker_visible"], bool))
        parts["floor_normal_camera"].append(np.asarray(s["floor_normal_camera"], np.float32))
        parts["template"].append(np.broadcast_to(np.asarray(s["template"], np.float32), (t, 2, 3, 3)))
        parts["labels"].append(np.asarray(s["labels"], np.float32))
        parts["label_valid"].append(np.asarray(s["label_valid"], bool))
        parts["dt"].append(dt)
        parts["segment"].append(np.asarray(s["segment"], np.int8))
        starts.append(starts[-1] + t)
    arrays = {k: np.concatenate(v, axis=0) for k, v in parts.items()}
    return Frames(**arrays, session_start=np.asarray(starts, np.int64), names=tuple(names))


def window_starts(frames: Frames, window: int, stride: int) -> np.ndarray:
    """Start frames of all windows of `window` frames taken every `stride` frames inside each session."""
    if window < 1 or stride < 1:
        raise ValueError(f"window ({window}) and stride ({stride}) must be positive")
    out = [
        np.arange(a, b - window + 1, stride, dtype=np.int64)
        for a, b in zip(frames.session_start[:-1], frames.session_start[1:], strict=True)
    ]
    return np.concatenate(out) if out else np.zeros(0, np.int64)


def gather(frames: Frames, starts: np.ndarray, window: int) -> dict[str, np.ndarray]:
    """A batch of windows: every frame array cut to (B, window, ...)."""
    idx = np.asarray(starts, np.int64)[:, None] + np.arange(window)[None, :]
    return {k: getattr(frames, k)[idx] for k in FRAME_KEYS}


@dataclasses.dataclass(frozen=True)
class AugmentConfig:
    """Input noise and visibility augmentation. Zero everything to switch it off."""

    marker_noise_m: float = 0.003
    """Std of Gaussian noise added to every marker coordinate (metres)."""
    marker_drop: float = 0.03
    """Probability that a single visible marker is hidden in a frame."""
    foot_burst: float = 0.3
    """Probability, per window and foot, of hiding that foot for one burst of frames."""
    max_burst: int = 25
    """Longest burst, frames."""


def augment(key: Array, batch: dict[str, Array], config: AugmentConfig) -> dict[str, Array]:
    """Noisy markers and fewer visible ones. batch: `gather`'s dict as arrays, (B, N, ...). Pure."""
    k_noise, k_drop, k_burst, k_start, k_len = jax.random.split(key, 5)
    markers = batch["markers"]
    visible = batch["marker_visible"]
    b, n = visible.shape[:2]
    markers = markers + config.marker_noise_m * jax.random.normal(k_noise, markers.shape, markers.dtype)
    visible = visible & (jax.random.uniform(k_drop, visible.shape) >= config.marker_drop)
    burst = jax.random.uniform(k_burst, (b, 1, 2)) < config.foot_burst
    start = jax.random.randint(k_start, (b, 1, 2), 0, n)
    length = jax.random.randint(k_len, (b, 1, 2), 1, max(config.max_burst, 1) + 1)
    t = jnp.arange(n)[None, :, None]
    hidden = burst & (t >= start) & (t < start + length)
    visible = visible & ~hidden[..., None]
    return {**batch, "markers": markers, "marker_visible": visible}


def features_of(batch: dict[str, Any]) -> tuple[Array, Array]:
    """The model's input from markers: features (..., 2, 9) and visible (..., 2), via the rigid fit."""
    fit = llt_jax.fit_feet(
        batch["markers"], batch["marker_visible"], batch["template"], batch["floor_normal_camera"]
    )
    return llt_jax.features_from_fit(fit, batch["floor_normal_camera"])


def load_sessions(
    paths: Sequence[str | os.PathLike],
) -> tuple[list[dict[str, np.ndarray]], list[str], list[str]]:
    """Load every session `.npz` under the given folders (or the given files), sorted by path.

    Returns (sessions, names, errors): a file that does not load is reported in `errors` (its path and
    what is wrong) and skipped. Raises FileNotFoundError for a path that does not exist or holds no `.npz`.
    """
    from training.data.session import load_session

    files: list[pathlib.Path] = []
    for p in map(pathlib.Path, paths):
        if p.is_dir():
            found = sorted(p.rglob("*.npz"))
            if not found:
                raise FileNotFoundError(f"no session files (*.npz) in {p}")
            files += found
        elif p.is_file():
            files.append(p)
        else:
            raise FileNotFoundError(f"session path {p} does not exist")
    sessions, names, errors = [], [], []
    for f in files:
        try:
            sessions.append(load_session(f))
            names.append(str(f))
        except (ValueError, OSError, KeyError) as err:
            errors.append(f"{f}: {err}")
    return sessions, names, errors


def clip_of(name: str) -> str:
    """The clip a session was made from: its name without the augmentation suffixes of `llt import-bvh`
    (`_mirrored`, `_aug<i>`), so that every copy of a clip lands on one side of a split."""
    path = pathlib.PurePath(name)
    stem = re.sub(r"(_mirrored)?(_aug\d+)?$", "", path.stem)
    return str(path.with_name(stem))


def split_by_session(names: Sequence[str], val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Indices of training and validation sessions: whole sessions, never windows of one session on both
    sides, and whole clips (`clip_of`): a clip's mirror image and augmented copies go where the clip goes.
    About `val_fraction` of the sessions validate (at least one clip, never all)."""
    n = len(names)
    if n < 2 or val_fraction <= 0:
        return list(range(n)), []
    clips: dict[str, list[int]] = {}
    for i, name in enumerate(names):
        clips.setdefault(clip_of(name), []).append(i)
    groups = list(clips.values())
    if len(groups) < 2:
        return list(range(n)), []
    target = min(n - 1, max(1, round(val_fraction * n)))
    val: list[int] = []
    for g in np.random.default_rng(seed).permutation(len(groups)):
        if val and len(val) + len(groups[g]) > target:
            continue
        val += groups[g]
        if len(val) >= target:
            break
    val_set = set(val)
    return [i for i in range(n) if i not in val_set], sorted(val)
