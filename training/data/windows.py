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
import functools
import math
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
    rates: tuple[float, ...] = ()
    """Camera rates (fps) below the data's whose windows are emulated (`emulate_rates`): a window is
    turned into what the tracker's resampling (`llt_jax.resampling`) makes of a camera at one of these
    rates, so that the model learns the interpolated slots of a 15 or 25 fps camera. () = off."""
    rate_fraction: float = 0.5
    """Probability, per window, of one of `rates` (drawn evenly); the rest stay at the data's rate."""

    def __post_init__(self):
        # a JSON round trip gives a list; a static jit argument must be hashable
        object.__setattr__(self, "rates", tuple(float(r) for r in self.rates))
        if any(not (math.isfinite(r) and r > 0) for r in self.rates):
            raise ValueError(f"AugmentConfig: rates must be positive frame rates, got {self.rates}")
        if not 0.0 <= self.rate_fraction <= 1.0:
            raise ValueError(f"AugmentConfig: rate_fraction must be in [0, 1], got {self.rate_fraction}")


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


RATE_LAG = 1
"""Slots an emulated window lags its data by (`emulate_rate`): the camera's newest frame may lie up to a
model frame after the window's last slot, so that frame is read from the data's last frame."""


def rate_patterns(rates: Sequence[float], data_fps: float) -> tuple[tuple[int, int], ...]:
    """The `llt_jax.resampling` (p, q) of each camera rate for a model at `data_fps`, for the rates the
    tracker upsamples (p > q); a rate at or above the data's (every k-th frame, or frame for slot) needs
    no emulation and is left out. Raises for a rate below half the data's (p > q + 1)."""
    out = []
    for r in rates:
        p, q = llt_jax.resampling(r, data_fps)
        if p > q + 1:  # the camera-rate target of the newest frame would reach past the window's data
            raise ValueError(
                f"--rates: {r:g} fps cannot be emulated from {data_fps:g} fps data (the lowest is half the "
                "data's rate, at most one emulated slot between two camera frames)"
            )
        if p > q and (p, q) not in out:
            out.append((p, q))
    return tuple(out)


@functools.cache
def _rate_tables(p: int, q: int, n: int) -> dict[str, np.ndarray]:
    """Index tables of `emulate_rate`, (q, n) per phase (the newest frame's index mod q) and slot: the
    data positions of the two camera frames each slot is made from (lo, hi, fraction between them, for
    each frame) and the slot's fraction w of the way from the earlier frame to the later one."""
    tables = {k: np.zeros((q, n), np.int32) for k in ("lo_a", "hi_a", "lo_b", "hi_b")}
    tables.update({k: np.zeros((q, n), np.float32) for k in ("f_a", "f_b", "w")})
    # (q, n, n): the camera-rate target of each slot, the mean of the data's labels (each held over its
    # frame interval [d, d + 1)) over one camera frame interval from the frame that adds the slot
    tables["target"] = np.zeros((q, n, n), np.float32)
    edges = np.arange(n + 1, dtype=np.float64)
    for phase in range(q):
        i = phase + q * (n + 8)  # the newest frame (any large index of this phase)
        top = (p * i) // q  # the window's newest slot (`_frame_slots`)
        base = (top - n + 1 + RATE_LAG) * q  # data index d sits at slot position d + base / q
        for k in range(n):
            m = top - n + 1 + k
            b = -((-m * q) // p)  # the frame that adds slot m: ceil(m q / p)
            tables["w"][phase, k] = (m * q - (b - 1) * p) / p
            for tag, j in (("a", b - 1), ("b", b)):
                lo, rest = divmod(j * p - base, q)  # frame j at data position lo + rest / q
                if lo < 0:
                    lo, rest = 0, 0
                tables[f"lo_{tag}"][phase, k] = min(lo, n - 1)
                tables[f"hi_{tag}"][phase, k] = min(lo + 1, n - 1)
                tables[f"f_{tag}"][phase, k] = rest / q
            start = tables["lo_b"][phase, k] + tables["f_b"][phase, k]
            stop = min(start + p / q, n)
            overlap = np.clip(np.minimum(edges[1:], stop) - np.maximum(edges[:-1], start), 0.0, None)
            tables["target"][phase, k] = overlap / overlap.sum()
    return tables


def emulate_rate(x: Array, visible: Array, p: int, q: int, phase: Array) -> tuple[Array, Array]:
    """What the tracker's window would hold for a camera at p / q times fewer frames than the data.

    x (B, N, S, F), visible (B, N, S): windows at the model's rate (features of both feet, S = 2, or the
    IMU stream, S = 1); phase (B,) int in [0, q): the newest camera frame's index mod q. The camera's
    frames are read from the data at their times (linear between the two data frames around one where
    both saw the foot, else the nearer one), then each slot is made from the two frames around it by the
    tracker's own rule (`llt_jax.slot_rule`). The window lags the data by `RATE_LAG` slots
    (its labels must be shifted alike: `emulate_rates`). Exact where the camera's frames fall on data
    frames (15 fps for a 30 fps model), for the feet: at 25 fps the camera's frames between data frames
    are interpolated, and the IMU stream's per-frame summaries (means over a camera frame's own samples
    in the tracker) are approximated by those of the data's frames. The oldest slots, whose earlier
    frame falls before the data window, read the data's first frame instead."""
    from llt_jax import slot_rule

    tables = _rate_tables(p, q, x.shape[1])
    t = {k: jnp.asarray(v)[phase] for k, v in tables.items() if k != "target"}  # (B, N) each

    def take(index):
        rows = jnp.arange(x.shape[0])[:, None]
        return x[rows, index], visible[rows, index]

    def frame(tag):
        (x_lo, v_lo), (x_hi, v_hi) = take(t[f"lo_{tag}"]), take(t[f"hi_{tag}"])
        f = t[f"f_{tag}"][..., None]  # (B, N, 1)
        nearer_lo = f <= 0.5
        x_near = jnp.where(nearer_lo[..., None], x_lo, x_hi)
        v_near = jnp.where(nearer_lo, v_lo, v_hi)
        lerp = x_lo + (x_hi - x_lo) * f[..., None]
        both = (v_lo & v_hi) | (f == 0.0) & v_lo
        return jnp.where(both[..., None], jnp.where((f == 0.0)[..., None], x_lo, lerp), x_near), v_near

    (prev, prev_visible), (this, this_visible) = frame("a"), frame("b")
    return slot_rule(t["w"][..., None], prev, prev_visible, this, this_visible)


def emulate_rates(
    key: Array,
    inputs: tuple,
    targets: tuple,
    patterns: tuple[tuple[int, int], ...],
    fraction: float,
    camera_targets: bool = False,
) -> tuple[tuple, tuple, Array]:
    """Each window of a batch, with probability `fraction`, as a camera at one of `patterns`' rates
    (`rate_patterns`) would give it to the tracker (`emulate_rate`), and its targets lagged alike.

    inputs: (features (B, N, 2, 9), visible (B, N, 2), imu (B, N, K) or None, imu_valid (B, N) or None);
    targets: (labels (B, N, 3), label_valid (B, N), dt (B, N)). Returns both, same shapes, and each
    window's camera frame interval in model frames (B,) (1 where not emulated, p / q where emulated).
    The slots an emulated window lags by have no valid label. With `camera_targets` (a model with
    `LLTConfig.rate_input`) an emulated slot's label is the camera's: the mean of the data's labels over
    one camera frame interval from the frame that adds the slot (`_rate_tables`), as the session's
    labels at that rate are defined; else the data's label of the slot itself."""
    feats, vis, imu, imu_valid = inputs
    labels, valid, dt = targets
    b = feats.shape[0]
    if not patterns or fraction <= 0.0:
        return inputs, targets, jnp.ones(b, jnp.float32)
    k_use, k_which, k_phase = jax.random.split(key, 3)
    use = jax.random.uniform(k_use, (b,)) < fraction
    which = jax.random.randint(k_which, (b,), 0, len(patterns))
    out_f, out_v, out_i, out_iv = feats, vis, imu, imu_valid
    out_labels, out_valid = labels, valid
    interval = jnp.ones(b, jnp.float32)
    for c, (p, q) in enumerate(patterns):
        pick = use & (which == c)
        phase = jax.random.randint(jax.random.fold_in(k_phase, c), (b,), 0, q)
        f, v = emulate_rate(feats, vis, p, q, phase)
        out_f = jnp.where(pick[:, None, None, None], f, out_f)
        out_v = jnp.where(pick[:, None, None], v, out_v)
        interval = jnp.where(pick, p / q, interval)
        if imu is not None:
            i, iv = emulate_rate(imu[:, :, None], imu_valid[:, :, None], p, q, phase)
            out_i = jnp.where(pick[:, None, None], i[:, :, 0], out_i)
            out_iv = jnp.where(pick[:, None], iv[:, :, 0], out_iv)
        if camera_targets:
            weights = jnp.asarray(_rate_tables(p, q, feats.shape[1])["target"])[phase]  # (B, N, N)
            mean = jnp.einsum("bkj,bjc->bkc", weights, labels)
            ok = ~jnp.any((weights > 0) & ~valid[:, None, :], axis=-1)
            out_labels = jnp.where(pick[:, None, None], mean, out_labels)
            out_valid = jnp.where(pick[:, None], ok, out_valid)

    def lag(x):  # the first slots repeat the first frame's (their labels are marked not valid)
        shifted = jnp.concatenate([x[:, :RATE_LAG], x[:, :-RATE_LAG]], axis=1)
        return jnp.where(use.reshape((b,) + (1,) * (x.ndim - 1)), shifted, x)

    first = jnp.arange(valid.shape[1])[None, :] < RATE_LAG
    if camera_targets:  # the tables' targets are already at the slots' places
        out_labels = jnp.where(use[:, None, None], out_labels, labels)
        out_valid = jnp.where(use[:, None], out_valid & ~first, valid)
    else:
        out_labels, out_valid = lag(labels), lag(valid) & ~(use[:, None] & first)
    return (out_f, out_v, out_i, out_iv), (out_labels, out_valid, lag(dt)), interval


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
