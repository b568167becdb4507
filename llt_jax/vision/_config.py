"""The front end's settings and what it passes around: `DetectorConfig`, `DetectorState`, `Detection`.

Shapes follow DESIGN.md: per frame, markers (2, 3, 3) in the camera frame (metres), visibility (2, 3),
in (foot, marker) order, left foot first. NumPy only.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from .._markers import DEFAULT_LAYOUT, MARKERS_SHAPE, VISIBLE_SHAPE, MarkerColour


@dataclasses.dataclass(frozen=True)
class DetectorConfig:
    """How the markers are segmented, measured and assigned (defaults for 12 mm spheres, 640x480)."""

    colours: tuple[MarkerColour, ...] = DEFAULT_LAYOUT.colours
    """The six markers' HSV thresholds, in (foot, marker) order."""
    marker_radius: float = 0.012
    """Metres; markers are spheres (or discs) of this radius."""
    depth_offset: float = 0.7
    """The marker's centre lies this many radii behind the median depth of its visible surface
    (0.7 for a sphere seen whole: the median of sqrt(1 - rho^2) over a disc; 0 for flat discs)."""
    coarse_step: int = 4
    """The full frame is searched at 1/coarse_step of the resolution."""
    coarse_relax: float = 0.75
    """Saturation and value floors are multiplied by this in the coarse search (small markers blur)."""
    min_area_px: int = 4
    """Pixels: smaller blobs are speckle."""
    area_ratio: tuple[float, float] = (0.12, 3.5)
    """Blob area / the disc area a marker would cover at the blob's depth."""
    max_elongation: float = 6.0
    """Ratio of the blob's principal axes (motion blur stretches markers)."""
    depth_range: tuple[float, float] = (0.2, 3.0)
    """Metres: depths outside this range are not measurements."""
    min_depth_pixels: int = 3
    """A blob needs at least this many pixels of valid depth."""
    min_depth_fraction: float = 0.15
    """A blob needs valid depth under at least this fraction of its pixels."""
    min_height: float = 0.012
    """Metres above the floor plane below which a blob is taken for floor (markers sit on the shoes)."""
    max_marker_depth: float = 1.8
    """Metres: a waist camera never sees its wearer's shoes further away; farther blobs are not searched."""
    depth_noise_at_1m: float = 0.002
    """Depth noise sigma at 1 m (sigma grows as z^2, RealSense D4xx-like), for the floor test."""
    core_radius: float = 0.6
    """The blob's depth is the median over this fraction of the marker's image radius around its centroid
    (when it holds enough valid depth), else over the nearest cluster of the whole blob."""
    max_core_spread: float = 0.8
    """Radii: the depths in that core span at most this much on a sphere (0.2 r plus noise)."""
    template_tol: float = 0.025
    """Metres: how far a pairwise marker distance may be from the template's."""
    max_speed: float = 8.0
    """m/s: a candidate further than this (times the time since the marker was last seen) from the
    marker's last position loses against one that is nearer."""
    memory_s: float = 0.25
    """Seconds: how long a marker's last position is used for resolving ambiguity."""
    floor_every: int = 30
    """Frames between floor-normal estimates from depth (only without an IMU channel), live and offline."""


DEFAULT_CONFIG = DetectorConfig()
"""The defaults, as the functions' default argument."""


class Detection(NamedTuple):
    """What `track_frame` found in one frame."""

    markers: np.ndarray
    """Shape: (2, 3, 3) float32, camera frame, metres; zeros where not visible."""
    marker_visible: np.ndarray
    """Shape: (2, 3) bool."""
    pixels: np.ndarray
    """Shape: (2, 3, 2) float32: image position (u, v) of each marker; NaN where not visible."""
    ambiguous: np.ndarray
    """Shape: (2, 3) bool: several candidates and none clearly right, so reported invisible."""
    floor_normal_camera: np.ndarray
    """Shape: (3,) float32: the floor's up direction in the camera frame that this frame used (the
    recording's IMU channel, else the last estimate from depth); NaN while none is known."""
    problem: str
    """Why the frame was not used ("" when it was)."""


class DetectorState(NamedTuple):
    """What the front end carries from frame to frame."""

    last_position: np.ndarray
    """Shape: (2, 3, 3) float64; NaN until seen."""
    last_time: np.ndarray
    """Shape: (2, 3) float64 seconds; -inf until seen."""
    floor_normal: np.ndarray | None = None
    """Shape: (3,): the last floor normal estimated from depth (recordings without an IMU), or None."""
    floor_normal_frame: int = -(10**9)
    """The index of the frame that estimate came from."""

    @staticmethod
    def initial() -> DetectorState:
        return DetectorState(np.full(MARKERS_SHAPE, np.nan), np.full(VISIBLE_SHAPE, -np.inf))


def no_detection(problem: str, floor_normal_camera: np.ndarray | None = None) -> Detection:
    """The `Detection` of a frame that could not be used: no markers, NaN-free zeros."""
    return Detection(
        np.zeros(MARKERS_SHAPE, np.float32),
        np.zeros(VISIBLE_SHAPE, bool),
        np.full((*VISIBLE_SHAPE, 2), np.nan, np.float32),
        np.zeros(VISIBLE_SHAPE, bool),
        as_normal(floor_normal_camera),
        problem,
    )


def as_normal(normal: np.ndarray | None) -> np.ndarray:
    """A floor normal as (3,) float32, NaN for None."""
    if normal is None:
        return np.full(3, np.nan, np.float32)
    return np.asarray(normal, np.float32).reshape(3)
