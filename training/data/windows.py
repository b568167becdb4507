"""Training windows from session files, and their augmentation (paper §3.2.3).

Sessions are concatenated into one `Frames` table on the host (numpy); a window is a start index into it
(N consecutive frames of one session, never crossing a session boundary), so a data iterator is just a
permutation of start indices and its position. `gather` cuts a batch of windows out of the table.

Windows carry the raw markers, not features: the model's input is computed inside the jitted step with
`llt_jax.fit_feet` + `llt_jax.features_from_fit`, after `augment` has added marker noise, dropped single
markers (which turns a 3D fit into a planar fit, or hides the foot) and hidden whole feet for bursts of
frames, so training sees the same fits, and the same failures, as inference.

With `imu=True` (a model with IMU inputs, `LLTConfig.imu`), each session's IMU samples go through the
tracker's own fusion (`llt_jax._imu.imu_frames`, causal, frame by frame) once, at load: the table gets the
per-frame IMU summary, its validity and gravity's up in the camera frame (which replaces the floor normal
in the fits where the IMU is valid, as in the tracker); `augment` hides the IMU for bursts of frames and
whole windows, so that the model also learns to do without it.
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
    imu_summary: np.ndarray | None = None
    """Shape: (F, N_IMU) float32, the tracker's per-frame IMU summary (`imu=True`; else None)."""
    imu_valid: np.ndarray | None = None
    """Shape: (F,) bool."""
    imu_up_camera: np.ndarray | None = None
    """Shape: (F, 3) float32, gravity's up in the camera frame from the IMU fusion."""

    @property
    def keys(self) -> tuple[str, ...]:
        """The per-frame arrays a window carries."""
        return FRAME_KEYS + (IMU_KEYS if self.imu_summary is not None else ())

    def __len__(self) -> int:
        return int(self.labels.shape[0])


IMU_KEYS = ("imu_summary", "imu_valid", "imu_up_camera")
_IMU_BUCKET = 512


def session_imu(session: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tracker's IMU fusion over one session: per-frame summary (T, N_IMU), valid (T,) and up in the
    camera frame (T, 3); all invalid for a session without IMU."""
    from llt_jax import _imu

    t = int(np.asarray(session["labels"]).shape[0])
    if "imu_time" not in session:
        return np.zeros((t, _imu.N_IMU), np.float32), np.zeros(t, bool), np.zeros((t, 3), np.float32)
    times = np.asarray(session["timestamps"], np.float64)
    samples, mask = _imu.pack_session_imu(times, session["imu_time"], session["gyro"], session["accel"])
    frame_dt = np.diff(times, prepend=times[0]).astype(np.float32)
    pad = -t % _IMU_BUCKET  # a few compiled lengths for sessions of many lengths; the scan is causal
    samples = np.concatenate([samples, np.zeros((pad, *samples.shape[1:]), np.float32)])
    mask = np.concatenate([mask, np.zeros((pad, mask.shape[1]), bool)])
    frame_dt = np.concatenate([frame_dt, np.zeros(pad, np.float32)])
    T_ci = np.asarray(session["T_camera_imu"], np.float64)
    R_waist_imu = (np.asarray(session["T_waist_camera"], np.float64)[:3, :3] @ T_ci[:3, :3]).astype(
        np.float32
    )
    lever = _imu.imu_lever(session["T_waist_camera"], T_ci)
    out = _imu_frames(samples, mask, frame_dt, R_waist_imu, np.float32(1.0 / float(session["fps"])), lever)
    up_camera = np.asarray(out.up[:t]) @ T_ci[:3, :3].T.astype(np.float32)
    return np.asarray(out.summary[:t]), np.asarray(out.valid[:t]), up_camera.astype(np.float32)


_imu_frames = jax.jit(llt_jax._imu.imu_frames)  # compiled on first use, once per session length bucket


def frames_from_sessions(
    sessions: Sequence[dict[str, np.ndarray]], names: Sequence[str], imu: bool = False
) -> Frames:
    """Concatenate sessions (dicts as `training.data.session.load_session` returns them); with `imu`, with
    each session's IMU fusion (`session_imu`)."""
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
    if imu:
        fused = [session_imu(s) for s in sessions]
        for i, key in enumerate(IMU_KEYS):
            arrays[key] = np.concatenate([f[i] for f in fused], axis=0)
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
    return {k: getattr(frames, k)[idx] for k in frames.keys}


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
    imu_burst: float = 0.2
    """Probability, per window, of hiding the IMU for one burst of frames (windows with IMU data)."""
    imu_off: float = 0.15
    """Probability, per window, of no IMU at all (the model must also do without)."""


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
    out = {**batch, "markers": markers, "marker_visible": visible}
    if "imu_valid" in batch:
        k_imu, k_off, k_istart, k_ilen = jax.random.split(jax.random.fold_in(key, 1), 4)
        burst = jax.random.uniform(k_imu, (b, 1)) < config.imu_burst
        start = jax.random.randint(k_istart, (b, 1), 0, n)
        length = jax.random.randint(k_ilen, (b, 1), 1, max(config.max_burst, 1) + 1)
        t = jnp.arange(n)[None, :]
        off = jax.random.uniform(k_off, (b, 1)) < config.imu_off
        out["imu_valid"] = batch["imu_valid"] & ~(burst & (t >= start) & (t < start + length)) & ~off
    return out


def features_of(batch: dict[str, Any]) -> tuple[Array, Array]:
    """The model's input from markers: features (..., 2, 9) and visible (..., 2), via the rigid fit (in the
    floor frame of gravity's up where the batch has valid IMU data, as the tracker fits)."""
    normal = batch["floor_normal_camera"]
    if "imu_valid" in batch:
        normal = jnp.where(batch["imu_valid"][..., None], batch["imu_up_camera"], normal)
    fit = llt_jax.fit_feet(batch["markers"], batch["marker_visible"], batch["template"], normal)
    return llt_jax.features_from_fit(fit, normal)


def imu_inputs(batch: dict[str, Any]) -> tuple[Array | None, Array | None]:
    """The model's IMU input stream (..., N_IMU) and its validity (...,), or (None, None) without IMU."""
    if "imu_valid" not in batch:
        return None, None
    return batch["imu_summary"], batch["imu_valid"]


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
