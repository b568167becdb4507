"""From an RGB-D recording to a session: the vision front end over every frame, the standing
calibration, and the session dict that `llt markers` writes and `llt track` runs (docs/vision.md).

`session_from_recording` reads the recording (a folder, `.npz` or RealSense file) and returns the
session with what was tracked; it prints nothing (the commands do). Shapes: T frames, markers
(T, 2, 3, 3) in the camera frame, visibility (T, 2, 3), floor normals (T, 3), the template (2, 3, 3).
"""

from __future__ import annotations

import itertools
import json
import os
from collections.abc import Callable, Iterable
from typing import NamedTuple

import numpy as np

from llt_jax import live, vision
from llt_jax.camera import mount_transform
from llt_jax.live import fps_guess
from llt_jax.markers import MarkerColour
from llt_jax.recording import Frame, open_recording
from llt_jax.session import NO_TRUTH_KEYS, imu_arrays, make_session

Progress = Callable[[Iterable[Frame], int | None], Iterable[Frame]]
"""Wraps the frames as they are read (a progress bar); gets the number of frames where it is known."""


class StandingCalibrationError(ValueError):
    """The standing calibration over the first frames failed (some marker was not seen often enough)."""


class RecordingSession(NamedTuple):
    session: dict[str, np.ndarray]
    """The session arrays (`training.data.session` format) of the frames kept."""
    tracked: vision.TrackedRecording
    """What the front end found in every frame of the recording."""
    keep: np.ndarray
    """Shape: (T,) bool: the frames the session holds (time must increase)."""
    ground_truth: dict[str, np.ndarray]
    """What came with a rendered recording (empty for a real one)."""
    template: np.ndarray
    """Shape: (2, 3, 3): the marker template the recording was checked with."""


def calibrate_recording_colours(recording: str | os.PathLike, frames: int) -> tuple[MarkerColour, ...]:
    """The six markers' HSV thresholds learnt from the first `frames` frames (`vision.calibrate_colours`)."""
    with open_recording(recording) as source:
        return vision.calibrate_colours(itertools.islice(iter(source), frames), vision.DetectorConfig())


def session_from_recording(
    recording: str | os.PathLike,
    *,
    config: vision.DetectorConfig | None = None,
    standing_seconds: float = 1.0,
    template: np.ndarray | None = None,
    progress: Progress | None = None,
    warn: Callable[[str], None] | None = None,
) -> RecordingSession:
    """Track every frame of `recording` into a session.

    Without `template` the first `standing_seconds` (the wearer stands still) give it through
    `vision.standing_template`, and it checks the rest of the recording; where a marker was hidden while
    standing, the walking frames in which all three markers of a shoe were seen give it instead
    (`vision.walking_template`; the session's `source` says which), and `StandingCalibrationError` is
    raised when neither can. Raises ValueError where the recording gives no floor normal (no IMU channel
    and no floor in the depth). `config`: the front end's settings (its defaults when None); `warn`
    gets one line for each of the first ten unusable frames (and one for the rest), before the session
    is built."""
    config = vision.DetectorConfig() if config is None else config
    with open_recording(recording) as source:
        try:
            total = len(source)
        except TypeError:
            total = None
        imu_parts: list = []

        def with_imu(frames):  # the IMU samples that come with the frames, kept for the session
            for frame in frames:
                if getattr(frame, "imu", None) is not None:
                    imu_parts.append(frame.imu)
                yield frame

        frames: Iterable[Frame] = with_imu(source if progress is None else progress(source, total))
        T_camera_imu = getattr(source, "T_camera_imu", None)
        standing_frames = None
        make_template = None
        if template is None:
            standing_frames = max(3, int(round(standing_seconds * fps_guess(source))))

            standing_error: list[str] = []

            def make_template(markers, visible, normals):
                try:
                    return vision.standing_template(markers, visible, normals)
                except ValueError as err:  # go on without the template check; walking frames may give it
                    standing_error.append(str(err))
                    return None

        tracked = vision.track_recording(
            frames, config, template=template, template_after=standing_frames, make_template=make_template
        )
        calibration = "given"
        if template is None:
            try:  # the one rule (llt_jax.live): the standing frames, else the walking frames
                calibrated = live.calibrate_from_frames(
                    tracked.markers,
                    tracked.marker_visible,
                    tracked.floor_normal_camera,
                    standing_frames,
                    standing_error[0] if standing_error else None,
                )
            except live.CalibrationError as err:
                raise StandingCalibrationError(
                    f"{recording}: standing calibration over the first {standing_frames} frames failed: {err}"
                ) from None
            template, calibration = calibrated.template, calibrated.kind
            if calibrated.standing_error is not None and warn is not None:
                warn(
                    f"{recording}: standing calibration failed ({calibrated.standing_error}); template from "
                    "walking frames"
                )
        gt = dict(source.ground_truth or {})
        image_size = np.asarray(source.image_size, np.int32)
        intrinsics = np.asarray(source.intrinsics, np.float32)

    if warn is not None:
        for index, problem in tracked.problems[:10]:
            warn(f"  frame {index}: {problem}")
        if len(tracked.problems) > 10:
            warn(f"  ... and {len(tracked.problems) - 10} more unusable frames")

    # a session needs strictly increasing timestamps: frames whose time went backwards are left out
    t = tracked.timestamps
    keep = np.isfinite(t)
    last = -np.inf
    for i in range(len(t)):
        if keep[i] and t[i] <= last:
            keep[i] = False
        elif keep[i]:
            last = t[i]
    if not np.all(np.isfinite(tracked.floor_normal_camera[keep])):
        raise ValueError(f"{recording}: no floor normal (no IMU channel, and no floor found in the depth)")
    n = int(keep.sum())
    fps = float(1.0 / np.median(np.diff(t[keep]))) if n > 1 else 30.0
    truth = {k[len("session.") :]: v for k, v in gt.items() if k.startswith("session.")}
    per_frame = {"T_world_waist", "T_world_foot", "labels", "label_valid", "segment", "legs_world"}
    known = {
        k: truth[k][keep] if k in per_frame else truth[k]
        for k in (*NO_TRUTH_KEYS, "legs_world")
        if k in truth
    }
    source_info = {
        "generator": "llt markers",
        "recording": str(recording),
        "ground_truth": bool(truth),
        "frames_left_out": int((~keep).sum()),
        "unusable_frames": len(tracked.problems),
        "template": calibration,
        "from": json.loads(str(truth.get("source", "{}"))) if truth else {},
    }
    session = make_session(
        fps=fps,
        timestamps=t[keep],
        markers=tracked.markers[keep],
        marker_visible=tracked.marker_visible[keep],
        floor_normal_camera=tracked.floor_normal_camera[keep],
        template=template,
        intrinsics=intrinsics,
        image_size=image_size,
        # a real recording does not know its mount: the default rig's (`llt track --mount` replaces it)
        T_waist_camera=truth.get("T_waist_camera", mount_transform()) if truth else mount_transform(),
        depth_range=truth.get("depth_range", config.depth_range),
        source=source_info,
        imu=imu_arrays(imu_parts, T_camera_imu),
        truth=known,  # a rendered recording's ground truth; a real one has none (label_valid all False)
    )
    return RecordingSession(session, tracked, keep, gt, template)
