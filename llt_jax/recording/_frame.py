"""One RGB-D frame (`Frame`), what every reader offers (`FrameSource`), and the checks every reader runs.

A frame is colour (H, W, 3) uint8 in RGB order, depth aligned to the colour image (H, W) as uint16 in
units of `depth_scale` metres (1 mm by default) or float metres, a timestamp in seconds and the colour
camera's pinhole intrinsics (4,) fx, fy, cx, cy. Bad frames never stop a recording: a frame whose images
are missing, corrupt, of the wrong shape or dtype, of different sizes, without any valid depth, or whose
timestamp does not increase comes out with `problem` set (and `usable` False) so that the tracker skips
it and says why.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from typing import Protocol, runtime_checkable

import numpy as np


@dataclasses.dataclass(frozen=True)
class Frame:
    """One RGB-D frame. `colour`/`depth` are None where the file could not be read."""

    index: int
    timestamp: float
    """Seconds."""
    colour: np.ndarray | None
    """Shape: (H, W, 3) uint8, RGB."""
    depth: np.ndarray | None
    """Shape: (H, W), aligned to colour: uint16 in units of `depth_scale` metres, or float metres."""
    intrinsics: np.ndarray
    """Shape: (4,) float32: fx, fy, cx, cy in pixels."""
    depth_scale: float = 0.001
    floor_normal_camera: np.ndarray | None = None
    """Shape: (3,), the up direction in the camera frame where the recording has an IMU, else None."""
    problem: str = ""
    """Why the frame cannot be used; empty when it can."""

    @property
    def usable(self) -> bool:
        return not self.problem

    def depth_m(self) -> np.ndarray:
        """Depth in metres, float32, 0 where there is no measurement (holes and NaN)."""
        if self.depth is None:
            raise ValueError(f"frame {self.index}: no depth ({self.problem})")
        if self.depth.dtype == np.uint16:
            return self.depth.astype(np.float32) * np.float32(self.depth_scale)
        d = self.depth.astype(np.float32)
        return np.where(np.isfinite(d) & (d > 0), d, np.float32(0))


@runtime_checkable
class FrameSource(Protocol):
    """What every reader offers: iteration over frames, and what is known before the first frame."""

    intrinsics: np.ndarray
    """Shape: (4,) fx, fy, cx, cy."""
    image_size: tuple[int, int]
    """(width, height)."""
    depth_scale: float
    ground_truth: Mapping[str, np.ndarray] | None
    """Ground truth that came with the recording (rendered recordings), else None."""

    def __iter__(self) -> Iterator[Frame]: ...
    def __len__(self) -> int: ...
    def close(self) -> None: ...


def check_frame(
    index: int,
    timestamp: float,
    colour: np.ndarray | None,
    depth: np.ndarray | None,
    image_size: tuple[int, int],
    previous_timestamp: float | None,
) -> str:
    """The reason a frame cannot be used, or "" when it can. Never raises."""
    w, h = image_size
    if colour is None:
        return "colour image missing or unreadable"
    if depth is None:
        return "depth image missing or unreadable"
    if colour.dtype != np.uint8 or colour.ndim != 3 or colour.shape[2] != 3:
        return f"colour must be (H, W, 3) uint8, got {colour.shape} {colour.dtype}"
    if depth.ndim != 2 or depth.dtype not in (np.uint16, np.float32, np.float64):
        return f"depth must be (H, W) uint16 or float, got {depth.shape} {depth.dtype}"
    if colour.shape[:2] != depth.shape:
        return f"colour is {colour.shape[1]}x{colour.shape[0]} but depth is {depth.shape[1]}x{depth.shape[0]}"
    if colour.shape[:2] != (h, w):
        return f"image is {colour.shape[1]}x{colour.shape[0]} but the intrinsics are for {w}x{h}"
    if depth.dtype == np.uint16:
        if not depth.any():
            return "depth is all zero (no valid measurement)"
    elif not np.any(np.isfinite(depth) & (depth > 0)):
        return "depth has no valid measurement"
    if not np.isfinite(timestamp):
        return f"timestamp is {timestamp}"
    if previous_timestamp is not None and timestamp <= previous_timestamp:
        return f"timestamp {timestamp:.6f} s does not increase (previous {previous_timestamp:.6f} s)"
    return ""


def latest(previous: float | None, timestamp: float) -> float | None:
    """The latest timestamp so far: a frame is out of order when it is not after every earlier one."""
    if not np.isfinite(timestamp):
        return previous
    return timestamp if previous is None else max(previous, timestamp)


class SourceBase:
    """What the readers share: the known-before-the-first-frame attributes, `with`, and `_frame`, which
    builds a checked `Frame` (with the recording's floor normal where it has one)."""

    intrinsics: np.ndarray
    image_size: tuple[int, int]
    depth_scale: float = 0.001
    ground_truth: Mapping[str, np.ndarray] | None = None
    floor_normals: np.ndarray | None = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Release what the reader holds open (a file, a pipeline); the in-memory readers hold nothing."""

    def _frame(self, index, timestamp, colour, depth, previous_timestamp, problem="") -> Frame:
        if not problem:
            problem = check_frame(index, timestamp, colour, depth, self.image_size, previous_timestamp)
        normal = None
        if self.floor_normals is not None and index < len(self.floor_normals):
            normal = self.floor_normals[index]
        return Frame(
            index=index,
            timestamp=float(timestamp),
            colour=colour,
            depth=depth,
            intrinsics=self.intrinsics,
            depth_scale=self.depth_scale,
            floor_normal_camera=normal,
            problem=problem,
        )
