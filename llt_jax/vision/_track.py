"""Tracking: one frame (`track_frame`, live and offline alike) and a whole recording (`track_recording`).

The floor normal is decided here, once per frame, on one schedule: the recording's IMU channel where the
frame has one, else an estimate from depth every `DetectorConfig.floor_every` frames (carried in
`DetectorState`). Each `Detection` says which normal its frame used, and the streaming tracker and
`track_recording` both take that one. Per frame: markers (2, 3, 3), visibility (2, 3), normal (3,); a
recording stacks them along a leading time axis T.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import NamedTuple

import numpy as np

from ..recording import Frame
from ._assign import choose
from ._candidates import candidates, colour_tables
from ._config import DEFAULT_CONFIG, Detection, DetectorConfig, DetectorState, as_normal, no_detection
from ._floor import estimate_floor_normal, floor_plane


def _floor_normal(frame: Frame, depth_m: np.ndarray, state: DetectorState, config: DetectorConfig):
    """(the normal this frame uses or None, the state's estimate, the frame it came from)."""
    if frame.floor_normal_camera is not None:
        return frame.floor_normal_camera, state.floor_normal, state.floor_normal_frame
    normal, normal_frame = state.floor_normal, state.floor_normal_frame
    if normal is None or frame.index - normal_frame >= config.floor_every:
        estimate = estimate_floor_normal(depth_m, frame.intrinsics)
        if estimate is not None:
            normal, normal_frame = estimate, frame.index
    return normal, normal, normal_frame


def track_frame(
    frame: Frame,
    state: DetectorState,
    config: DetectorConfig = DEFAULT_CONFIG,
    template: np.ndarray | None = None,
) -> tuple[Detection, DetectorState]:
    """Markers in one frame, and the state for the next. `template` (2, 3, 3): the shoes' marker template,
    whose distances check the markers found (None: no check).

    An unusable frame gives no markers and the state unchanged, with `Detection.problem` saying why; its
    floor normal is the IMU's or the last estimate."""
    if not frame.usable:
        imu = frame.floor_normal_camera
        return no_detection(frame.problem, state.floor_normal if imu is None else imu), state
    tables = colour_tables(config.colours, config.coarse_relax)
    depth_m = frame.depth_m()
    normal, estimate, estimate_frame = _floor_normal(frame, depth_m, state, config)
    floor = None if normal is None else floor_plane(depth_m, frame.intrinsics, normal)
    cands = candidates(frame.colour, depth_m, frame.intrinsics, tables, config, floor)
    markers, visible, pixels, ambiguous = choose(cands, state, frame.timestamp, template, config)
    det = Detection(
        markers.astype(np.float32), visible, pixels.astype(np.float32), ambiguous, as_normal(normal), ""
    )
    return det, DetectorState(
        last_position=np.where(visible[..., None], markers, state.last_position),
        last_time=np.where(visible, frame.timestamp, state.last_time),
        floor_normal=estimate,
        floor_normal_frame=estimate_frame,
    )


class TrackedRecording(NamedTuple):
    markers: np.ndarray
    """Shape: (T, 2, 3, 3) float32."""
    marker_visible: np.ndarray
    """Shape: (T, 2, 3) bool."""
    pixels: np.ndarray
    """Shape: (T, 2, 3, 2) float32."""
    ambiguous: np.ndarray
    """Shape: (T, 2, 3) bool."""
    timestamps: np.ndarray
    """Shape: (T,) float64."""
    floor_normal_camera: np.ndarray
    """Shape: (T, 3) float32: each frame's `Detection.floor_normal_camera`; frames before the first known
    normal take the first one (offline only: a live tracker cannot look ahead). NaN where none is known."""
    problems: list[tuple[int, str]]
    """(frame index, why) of every frame that could not be used."""


def track_recording(
    frames: Iterable[Frame],
    config: DetectorConfig = DEFAULT_CONFIG,
    template: np.ndarray | None = None,
    template_after: int | None = None,
    make_template: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray | None] | None = None,
) -> TrackedRecording:
    """Track every frame. Unusable frames are kept (no markers, NaN-free zeros) and listed in `problems`.

    With `make_template` (a function of the markers (t, 2, 3, 3), visibility (t, 2, 3) and floor normals
    (t, 3) tracked so far that returns a template or None) called once `template_after` frames are in,
    the template's distances check the rest of the recording (standing calibration, docs/vision.md)."""
    state = DetectorState.initial()
    detections: list[Detection] = []
    times: list[float] = []
    problems: list[tuple[int, str]] = []
    for frame in frames:
        det, state = track_frame(frame, state, config, template)
        if det.problem:
            problems.append((frame.index, det.problem))
        detections.append(det)
        times.append(frame.timestamp)
        if make_template is not None and template is None and len(detections) == template_after:
            template = make_template(
                np.stack([d.markers for d in detections]),
                np.stack([d.marker_visible for d in detections]),
                np.stack([d.floor_normal_camera for d in detections]),
            )
    if not detections:
        raise ValueError("track_recording: the recording has no frames")
    normals = np.stack([d.floor_normal_camera for d in detections])
    first = np.flatnonzero(np.all(np.isfinite(normals), -1))
    if len(first):  # frames before the first normal estimate take the first one
        normals[: first[0]] = normals[first[0]]
    return TrackedRecording(
        np.stack([d.markers for d in detections]),
        np.stack([d.marker_visible for d in detections]),
        np.stack([d.pixels for d in detections]),
        np.stack([d.ambiguous for d in detections]),
        np.asarray(times),
        normals,
        problems,
    )
