"""One RGB-D frame (`Frame`), what every reader offers (`FrameSource`), and the checks every reader runs.

A frame is colour (H, W, 3) uint8 in RGB order, depth aligned to the colour image (H, W) as uint16 in
units of `depth_scale` metres (1 mm by default) or float metres, a timestamp in seconds and the colour
camera's pinhole intrinsics (4,) fx, fy, cx, cy. Bad frames never stop a recording: a frame whose images
are missing, corrupt, of the wrong shape or dtype, of different sizes, without any valid depth, or whose
timestamp does not increase comes out with `problem` set (and `usable` False) so that the tracker skips
it and says why.

IMU (DESIGN.md, "Data contracts"): a recording with an IMU holds its samples (`ImuSamples`: time on the
frames' clock, gyro, accel) and `T_camera_imu`; each frame carries the samples whose time lies in
(the latest earlier frame timestamp, its own timestamp] (`split_imu`, `imu_until`): the first frame every
sample up to its timestamp, a frame whose time does not increase none; samples after the last frame are
dropped. A bad IMU block is a corrupt file: `check_imu` raises naming the file and the key.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from typing import Protocol, runtime_checkable

import numpy as np

IMU_KEYS = ("imu_time", "gyro", "accel", "T_camera_imu")
"""The IMU's keys in every format (DESIGN.md, "Data contracts"); they come together."""


@dataclasses.dataclass(frozen=True)
class ImuSamples:
    """IMU samples, K of them (read-only arrays)."""

    time: np.ndarray
    """Shape: (K,) float64 seconds, the same clock as the frames' timestamps, non-decreasing."""
    gyro: np.ndarray
    """Shape: (K, 3) float32 rad/s, angular velocity in the IMU frame."""
    accel: np.ndarray
    """Shape: (K, 3) float32 m/s^2, specific force in the IMU frame (at rest +9.81 along up)."""

    # no __len__: an ImuSamples with K = 0 must not read as false beside None ("no IMU")

    def slice(self, start: int, stop: int) -> ImuSamples:
        return ImuSamples(self.time[start:stop], self.gyro[start:stop], self.accel[start:stop])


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
    imu: ImuSamples | None = None
    """The IMU samples of (previous frame's timestamp, this one's]; None when the recording has no IMU,
    K = 0 when it has one but no sample fell in that interval."""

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
    T_camera_imu: np.ndarray | None
    """Shape: (4, 4) float32, the IMU's pose in the camera frame; None when the recording has no IMU."""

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
    T_camera_imu: np.ndarray | None = None
    imu: ImuSamples | None = None
    """All the recording's IMU samples (checked), where they are known at open; else None."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Release what the reader holds open (a file, a pipeline); the in-memory readers hold nothing."""

    def _imu_per_frame(self, timestamps: np.ndarray) -> list[ImuSamples | None]:
        """`self.imu` split over the frames' `timestamps` (all None without IMU)."""
        if self.imu is None:
            return [None] * len(timestamps)
        return split_imu(timestamps, self.imu.time, self.imu.gyro, self.imu.accel)

    def _frame(self, index, timestamp, colour, depth, previous_timestamp, problem="", imu=None) -> Frame:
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
            imu=imu,
        )


def check_imu(imu_time, gyro, accel, T_camera_imu, where: str) -> tuple[ImuSamples, np.ndarray]:
    """The IMU arrays as read-only copies (float64 time, float32 gyro, accel, T_camera_imu), or a
    ValueError naming `where` (the file) and the key: shapes (K,), (K, 3), (K, 3), (4, 4), numbers only,
    finite, time non-decreasing, T_camera_imu a rigid transform."""
    arrays = {}
    for key, value, dtype in (
        ("imu_time", imu_time, np.float64),
        ("gyro", gyro, np.float32),
        ("accel", accel, np.float32),
        ("T_camera_imu", T_camera_imu, np.float32),
    ):
        if value is None:
            raise ValueError(f"{where}: key '{key}' is missing (IMU keys come together: {IMU_KEYS})")
        a = np.asarray(value)
        if a.dtype.kind not in "iuf":
            raise ValueError(f"{where}: key '{key}' must hold real numbers, got dtype {a.dtype}")
        arrays[key] = np.array(a, dtype)  # a copy: the caller's array stays writeable
    k = arrays["imu_time"].shape[0] if arrays["imu_time"].ndim == 1 else -1
    for key, shape in (("imu_time", (k,)), ("gyro", (k, 3)), ("accel", (k, 3)), ("T_camera_imu", (4, 4))):
        if k < 0 or arrays[key].shape != shape:
            want = {"imu_time": "(K,)", "gyro": "(K, 3)", "accel": "(K, 3)", "T_camera_imu": "(4, 4)"}[key]
            got = arrays[key].shape
            raise ValueError(
                f"{where}: key '{key}' must be {want} (K = {max(k, 0)} samples), got shape {got}"
            )
        if not np.all(np.isfinite(arrays[key])):
            raise ValueError(f"{where}: key '{key}' contains NaN or infinite values")
    if k > 1 and np.any(np.diff(arrays["imu_time"]) < 0):
        bad = int(np.flatnonzero(np.diff(arrays["imu_time"]) < 0)[0]) + 1
        raise ValueError(f"{where}: key 'imu_time' goes backwards at sample {bad}")
    T = arrays["T_camera_imu"].astype(np.float64)
    R = T[:3, :3]
    rigid = np.allclose(T[3], [0, 0, 0, 1]) and np.allclose(R @ R.T, np.eye(3), atol=1e-4)
    if not rigid or np.linalg.det(R) < 0:
        raise ValueError(f"{where}: key 'T_camera_imu' is not a rigid transform (rotation and translation)")
    for a in arrays.values():
        a.flags.writeable = False
    return ImuSamples(arrays["imu_time"], arrays["gyro"], arrays["accel"]), arrays["T_camera_imu"]


def split_imu(frame_times, imu_time, gyro, accel) -> list[ImuSamples]:
    """Frame i's samples, those with time in (max(frame_times[:i]), frame_times[i]]: the first frame gets
    every sample up to its time, a frame whose time is not after every earlier one (or not finite) none,
    and samples after the last frame none. `imu_time` must be non-decreasing (`check_imu`)."""
    t = np.asarray(frame_times, np.float64).reshape(-1)
    bounds = np.maximum.accumulate(np.where(np.isfinite(t), t, -np.inf))
    stop = np.searchsorted(np.asarray(imu_time), bounds, side="right")
    start = np.concatenate([[0], stop]).astype(np.int64)[:-1]
    imu = ImuSamples(np.asarray(imu_time), np.asarray(gyro), np.asarray(accel))
    return [imu.slice(a, b) for a, b in zip(start.tolist(), stop.tolist(), strict=True)]


def imu_until(imu: ImuSamples, previous_timestamp: float | None, timestamp: float) -> ImuSamples:
    """One frame's samples as `split_imu` gives them, for readers that see the frames one by one:
    those after `previous_timestamp` (the latest earlier frame's, None for the first frame) up to
    `timestamp`."""
    start = 0 if previous_timestamp is None else int(np.searchsorted(imu.time, previous_timestamp, "right"))
    later = np.isfinite(timestamp) and (previous_timestamp is None or timestamp > previous_timestamp)
    stop = int(np.searchsorted(imu.time, timestamp, "right")) if later else start
    return imu.slice(start, stop)
