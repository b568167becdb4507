"""The calibration of a run: one rule (the wearer stands still, else the walking frames give the template),
for recordings at once (`calibrate_from_frames`) and for a live run frame by frame (`GuidedCalibration`)."""

from __future__ import annotations

import collections
import dataclasses
import math
from typing import NamedTuple

import numpy as np

from .. import vision
from .._markers import DEFAULT_COLOURS

MISSING_FRACTION = 0.6
"""A marker seen in fewer than this fraction of the standing window's frames is reported as not seen."""
STILL_RANGE_M = 0.03
"""Metres: a marker that moves more than this within the standing window means the wearer is not still."""
FLOOR_FRACTION = 0.5
"""The floor must be found (a finite floor normal) in at least this fraction of the window's frames."""


class CalibrationError(ValueError):
    """The calibration did not succeed: neither standing nor walking frames gave the template; the message
    says what was missing."""


class CalibratedTemplate(NamedTuple):
    template: np.ndarray
    """Shape: (2, 3, 3) float32: the marker template (metres, each foot's frame)."""
    kind: str
    """How it was made: "standing, first N frames" or "walking frames (...)"."""
    standing_error: str | None
    """Why the standing calibration failed (None where it succeeded)."""


def walking_fallback(
    markers: np.ndarray, visible: np.ndarray, normals: np.ndarray, standing_error: str
) -> np.ndarray:
    """The rule's second half: the template from the frames (those with the floor known) in which a shoe's
    three markers were seen together (`vision.walking_template`), where standing failed (`standing_error`
    says why). Shapes: markers (T, 2, 3, 3), visible (T, 2, 3), normals (T, 3). Raises CalibrationError
    "STANDING_ERROR; from walking frames neither: WHY"."""
    floor_seen = np.isfinite(normals).all(-1)
    try:
        if not floor_seen.any():
            raise ValueError("the floor was never found")
        return vision.walking_template(markers[floor_seen], visible[floor_seen], normals[floor_seen])
    except ValueError as err:
        raise CalibrationError(f"{standing_error}; from walking frames neither: {err}") from None


def calibrate_from_frames(
    markers: np.ndarray,
    visible: np.ndarray,
    normals: np.ndarray,
    standing_frames: int,
    standing_error: str | None = None,
) -> CalibratedTemplate:
    """The one calibration rule over tracked frames: the standing template (`vision.standing_template`,
    paper section 3.2.1) over the first `standing_frames` frames, in which the wearer stands still; where
    that fails (or failed already: `standing_error`, from a caller that tried it while tracking), the
    walking frames' (`walking_fallback`). Shapes as `walking_fallback`'s. Raises CalibrationError naming
    both failures."""
    if standing_error is None:
        try:
            template = vision.standing_template(
                markers[:standing_frames], visible[:standing_frames], normals[:standing_frames]
            )
            return CalibratedTemplate(template, f"standing, first {standing_frames} frames", None)
        except ValueError as err:
            standing_error = str(err)
    template = walking_fallback(markers, visible, normals, standing_error)
    return CalibratedTemplate(template, "walking frames (a marker was hidden while standing)", standing_error)


def marker_label(foot: int, marker: int) -> str:
    """'left toe tip marker (red)' from the colour set's 'left toe tip: red'."""
    name = DEFAULT_COLOURS[3 * foot + marker].name
    where, _, colour = name.partition(":")
    return f"{where.strip()} marker ({colour.strip()})" if colour else f"{where.strip()} marker"


@dataclasses.dataclass
class Calibration:
    """What the guided calibration measured."""

    template: np.ndarray
    """Shape: (2, 3, 3): the marker template (metres, each foot's frame)."""
    floor_normal_camera: np.ndarray
    """Shape: (3,): up in the camera frame while standing (mean over the standing window)."""
    camera_height_m: float | None
    """The camera's height above the floor while standing (metres), None where the depth gave no floor."""
    kind: str
    """How the template was made ("standing, N frames" or "walking frames (...)")."""
    frames: int
    """Frames the calibration looked at."""


class GuidedCalibration:
    """The standing calibration of a live run, frame by frame: `add(frame, detection)` returns the status
    line to show ("stand still: left toe tip marker (red) not seen", "floor not found: ...", "hold
    still", "calibrated") and `result` is set once the last `window` frames (the wearer still, every
    marker seen, the floor found) gave the template. After `timeout_s` of frames without success the
    walking frames seen so far are tried (`walking_fallback`, the rule of `calibrate_from_frames`), else
    `CalibrationError`. `fps`: the frames' rate (how many frames the timeout spans)."""

    def __init__(self, window: int, timeout_s: float = 30.0, fps: float = 30.0):
        if window < 3:
            raise ValueError(f"window: the standing window must have at least 3 frames, got {window}")
        self.window = int(window)
        self.timeout_s = float(timeout_s)
        self._recent: collections.deque = collections.deque(maxlen=self.window)
        self._all: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._keep = int(math.ceil((self.timeout_s + 1.0) * fps))
        self._start: float | None = None
        self._last_depth = None
        self.status = "stand still with both shoes in view"
        self.result: Calibration | None = None

    def add(self, frame, det: vision.Detection) -> str:
        t = float(frame.timestamp)
        if self._start is None and math.isfinite(t):
            self._start = t
        entry = (np.asarray(det.markers), np.asarray(det.marker_visible), np.asarray(det.floor_normal_camera))
        self._recent.append(entry)
        if len(self._all) < self._keep:  # the walking fallback needs no more than the timeout's frames
            self._all.append(entry)
        if frame.usable:
            self._last_depth = (frame.depth_m(), frame.intrinsics)
        self.status = self._check()
        if self.result is None and self._start is not None and t - self._start > self.timeout_s:
            self._fallback()
        return self.status

    def _check(self) -> str:
        markers, visible, normals = (np.stack(a) for a in zip(*self._recent, strict=True))
        n = len(visible)
        floor_seen = np.isfinite(normals).all(-1)
        if floor_seen.mean() < FLOOR_FRACTION:
            return "floor not found: point the camera at the floor in front of your feet"
        seen = visible.mean(0)  # (2, 3)
        missing = [marker_label(f, k) for f in range(2) for k in range(3) if seen[f, k] < MISSING_FRACTION]
        if missing:
            more = f" (and {len(missing) - 2} more)" if len(missing) > 2 else ""
            return f"stand still with both shoes in view: {', '.join(missing[:2])}{more} not seen"
        spread = 0.0
        for f in range(2):
            for k in range(3):
                p = markers[visible[:, f, k], f, k]
                if len(p) > 1:
                    spread = max(spread, float(np.max(np.linalg.norm(p - np.median(p, 0), axis=-1))))
        if spread > STILL_RANGE_M:
            return f"hold still: a marker moved {100 * spread:.0f} cm in the last {n} frames"
        if n < self.window:
            return f"hold still ({n}/{self.window} frames)"
        try:
            template = vision.standing_template(markers, visible, normals[floor_seen])
        except ValueError as err:
            return f"stand still with both shoes in view: {err}"
        self.result = self._finish(template, normals[floor_seen], f"standing, {n} frames")
        return "calibrated"

    def _finish(self, template, normals, kind) -> Calibration:
        up = np.mean(normals, 0)
        up = up / np.linalg.norm(up)
        height = None
        if self._last_depth is not None:
            plane = vision.floor_plane(*self._last_depth, up)
            if plane is not None and math.isfinite(float(plane[3])):
                height = float(plane[3])
        return Calibration(
            np.asarray(template, np.float32), up.astype(np.float32), height, kind, len(self._all)
        )

    def _fallback(self) -> None:
        markers, visible, normals = (np.stack(a) for a in zip(*self._all, strict=True))
        try:
            template = walking_fallback(markers, visible, normals, self.status)
        except CalibrationError as err:
            raise CalibrationError(f"calibration failed after {self.timeout_s:g} s: {err}") from None
        floor_seen = np.isfinite(normals).all(-1)
        self.result = self._finish(template, normals[floor_seen], "walking frames (standing never succeeded)")
        self.status = "calibrated from walking frames"
