"""Writing recordings: `RecordingWriter` (frame by frame) and `write_recording` (a whole one at once).

Either format `_sources` reads: a folder (PNG or JPEG colour, 16-bit PNG depth) or one `.npz`. Writes
are atomic: a temporary folder or file beside the target, then a rename, so an interrupted write leaves
no partial recording. colour (H, W, 3) uint8 RGB, depth (H, W) uint16 in units of `depth_scale` metres,
optional floor normals (3,) per frame, ground-truth arrays and IMU samples (`imu_time`, `gyro`, `accel`
with `T_camera_imu`: `imu.npz` in a folder, the same keys in a `.npz`).
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import tempfile
from collections.abc import Mapping

import cv2
import numpy as np

from .._camera import check_intrinsics
from ._frame import ImuSamples, check_imu
from ._sources import FLOOR_NORMAL_FILE, GROUND_TRUTH_FILE, IMU_FILE, INTRINSICS_FILE, TIMESTAMPS_FILE


class RecordingWriter:
    """Write a recording frame by frame, atomically: nothing appears at `path` until `close()` (or the end
    of a `with` block without an exception); an interrupted write leaves no partial recording.

    A path ending with `.npz` gives the single-file format (frames are held in memory until the end);
    any other path a folder (frames go to disk as they come). colour (H, W, 3) uint8 RGB, depth (H, W)
    uint16 in units of `depth_scale` metres. `colour_format` (folder only): ".png" (lossless) or ".jpg".

    IMU: give `T_camera_imu` (4, 4) and the recording has one; its samples come with `add_imu` (chunks in
    time order) or with each frame (`add(..., imu=frame.imu)`), and are written at `close()` (K = 0 when
    none came).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        intrinsics,
        image_size: tuple[int, int],
        *,
        depth_scale: float = 0.001,
        colour_format: str = ".png",
        T_camera_imu: np.ndarray | None = None,
    ):
        self.path = pathlib.Path(path)
        self.intrinsics = check_intrinsics(intrinsics, f"{self.path}: intrinsics")
        self.T_camera_imu = None
        if T_camera_imu is not None:
            empty = np.zeros((0, 3), np.float32)
            self.T_camera_imu = check_imu(np.zeros(0), empty, empty, T_camera_imu, str(self.path))[1]
        self._imu: list[ImuSamples] = []
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.depth_scale = float(depth_scale)
        if colour_format not in (".png", ".jpg"):
            raise ValueError(f"{self.path}: colour_format must be '.png' or '.jpg', got {colour_format!r}")
        self.colour_format = colour_format
        self.npz = self.path.suffix.lower() == ".npz"
        self.timestamps: list[float] = []
        self.normals: list[np.ndarray] = []
        self._colour: list[np.ndarray] = []
        self._depth: list[np.ndarray] = []
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = pathlib.Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", dir=self.path.parent))
        if not self.npz:
            (self._tmp / "colour").mkdir()
            (self._tmp / "depth").mkdir()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def add(
        self,
        colour: np.ndarray,
        depth: np.ndarray,
        timestamp: float,
        floor_normal_camera: np.ndarray | None = None,
        imu: ImuSamples | None = None,
    ) -> None:
        """One frame; `imu`: the IMU samples that came with it (e.g. `Frame.imu`), see `add_imu`."""
        w, h = self.image_size
        i = len(self.timestamps)
        if colour.dtype != np.uint8 or colour.shape != (h, w, 3):
            raise ValueError(
                f"{self.path}: frame {i}: colour must be ({h}, {w}, 3) uint8, got {colour.shape} {colour.dtype}"
            )
        if depth.dtype != np.uint16 or depth.shape != (h, w):
            raise ValueError(
                f"{self.path}: frame {i}: depth must be ({h}, {w}) uint16, got {depth.shape} {depth.dtype}"
            )
        if (floor_normal_camera is None) != (not self.normals) and i > 0:
            raise ValueError(f"{self.path}: frame {i}: give floor_normal_camera for every frame or for none")
        if imu is not None:
            self.add_imu(imu.time, imu.gyro, imu.accel)
        self.timestamps.append(float(timestamp))
        if floor_normal_camera is not None:
            self.normals.append(np.asarray(floor_normal_camera, np.float32).reshape(3))
        if self.npz:
            self._colour.append(colour)
            self._depth.append(depth)
        else:
            ok = cv2.imwrite(
                str(self._tmp / "colour" / f"{i:06d}{self.colour_format}"),
                cv2.cvtColor(colour, cv2.COLOR_RGB2BGR),
            )
            ok &= cv2.imwrite(str(self._tmp / "depth" / f"{i:06d}.png"), depth)
            if not ok:
                raise OSError(f"{self.path}: frame {i} could not be written")

    def add_imu(self, imu_time: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> None:
        """Append IMU samples (K,) seconds, (K, 3) rad/s, (K, 3) m/s^2; chunks in time order."""
        if self.T_camera_imu is None:
            raise ValueError(f"{self.path}: IMU samples need the writer's T_camera_imu (the IMU's pose)")
        imu, _ = check_imu(imu_time, gyro, accel, self.T_camera_imu, str(self.path))
        last = next((c.time[-1] for c in reversed(self._imu) if len(c.time)), None)
        if last is not None and len(imu.time) and imu.time[0] < last:
            raise ValueError(
                f"{self.path}: key 'imu_time' goes backwards: a chunk starts at {imu.time[0]:.6f} s, "
                f"before the last sample written ({last:.6f} s)"
            )
        self._imu.append(imu)

    def _imu_arrays(self) -> dict[str, np.ndarray]:
        if self.T_camera_imu is None:
            return {}
        return {
            "imu_time": np.concatenate([np.zeros(0)] + [c.time for c in self._imu]),
            "gyro": np.concatenate([np.zeros((0, 3), np.float32)] + [c.gyro for c in self._imu]),
            "accel": np.concatenate([np.zeros((0, 3), np.float32)] + [c.accel for c in self._imu]),
            "T_camera_imu": np.asarray(self.T_camera_imu),
        }

    def close(self, ground_truth: Mapping[str, np.ndarray] | None = None) -> pathlib.Path:
        """Finish the recording (with optional ground truth arrays) and move it into place."""
        if self._tmp is None:
            return self.path
        gt = {k: np.asarray(v) for k, v in (ground_truth or {}).items()}
        try:
            ts = np.asarray(self.timestamps, np.float64)
            if self.npz:
                w, h = self.image_size
                arrays = {
                    "colour": np.stack(self._colour) if self._colour else np.zeros((0, h, w, 3), np.uint8),
                    "depth": np.stack(self._depth) if self._depth else np.zeros((0, h, w), np.uint16),
                    "timestamps": ts,
                    "intrinsics": self.intrinsics,
                    "depth_scale": np.float32(self.depth_scale),
                }
                if self.normals:
                    arrays["floor_normal_camera"] = np.stack(self.normals)
                arrays.update({f"gt.{k}": v for k, v in gt.items()})
                arrays.update(self._imu_arrays())
                tmp = self._tmp / "recording.npz"
                with open(tmp, "wb") as f:
                    np.savez_compressed(f, **arrays)
                os.replace(tmp, self.path)
                shutil.rmtree(self._tmp)
            else:
                k = self.intrinsics
                meta = {"fx": float(k[0]), "fy": float(k[1]), "cx": float(k[2]), "cy": float(k[3])}
                meta.update(width=self.image_size[0], height=self.image_size[1], depth_scale=self.depth_scale)
                (self._tmp / INTRINSICS_FILE).write_text(json.dumps(meta, indent=2) + "\n")
                # repr: the exact float64 back, so an IMU sample at a frame's time stays that frame's
                (self._tmp / TIMESTAMPS_FILE).write_text("".join(f"{t!r}\n" for t in ts.tolist()))
                if self.normals:
                    np.save(self._tmp / FLOOR_NORMAL_FILE, np.stack(self.normals))
                if gt:
                    np.savez_compressed(self._tmp / GROUND_TRUTH_FILE, **gt)
                if self.T_camera_imu is not None:
                    np.savez_compressed(self._tmp / IMU_FILE, **self._imu_arrays())
                _replace_dir(self._tmp, self.path)
        except BaseException:
            self.abort()
            raise
        self._tmp = None
        return self.path

    def abort(self) -> None:
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None


def _replace_dir(tmp: pathlib.Path, path: pathlib.Path) -> None:
    """Move the finished folder `tmp` to `path`, replacing an old recording there."""
    if path.exists():
        if not path.is_dir():
            raise FileExistsError(f"{path}: exists and is not a recording folder")
        old = path.with_name(f".{path.name}.old")
        if old.exists():
            shutil.rmtree(old)
        os.replace(path, old)
        os.replace(tmp, path)
        shutil.rmtree(old)
    else:
        os.replace(tmp, path)


def write_recording(
    path: str | os.PathLike,
    colour: np.ndarray,
    depth: np.ndarray,
    timestamps: np.ndarray,
    intrinsics,
    *,
    depth_scale: float = 0.001,
    floor_normal_camera: np.ndarray | None = None,
    ground_truth: Mapping[str, np.ndarray] | None = None,
    colour_format: str = ".png",
    imu_time: np.ndarray | None = None,
    gyro: np.ndarray | None = None,
    accel: np.ndarray | None = None,
    T_camera_imu: np.ndarray | None = None,
) -> pathlib.Path:
    """Write a whole recording at once (see `RecordingWriter`): colour (T, H, W, 3) uint8 RGB, depth
    (T, H, W) uint16, timestamps (T,) seconds, optional floor normals (T, 3), ground truth and IMU
    (`imu_time` (K,), `gyro`, `accel` (K, 3) and `T_camera_imu` (4, 4): all four or none)."""
    colour, depth = np.asarray(colour), np.asarray(depth)
    timestamps = np.asarray(timestamps, np.float64)
    if colour.ndim != 4 or depth.ndim != 3:
        raise ValueError(
            f"write_recording: colour must be (T, H, W, 3) and depth (T, H, W), got {colour.shape} and {depth.shape}"
        )
    if not (len(colour) == len(depth) == len(timestamps)):
        raise ValueError(
            f"write_recording: {len(colour)} colour, {len(depth)} depth frames and {len(timestamps)} timestamps"
        )
    imu = None
    if any(v is not None for v in (imu_time, gyro, accel, T_camera_imu)):
        imu, T_camera_imu = check_imu(imu_time, gyro, accel, T_camera_imu, f"write_recording({path})")
    with RecordingWriter(
        path,
        intrinsics,
        (colour.shape[2], colour.shape[1]),
        depth_scale=depth_scale,
        colour_format=colour_format,
        T_camera_imu=T_camera_imu,
    ) as writer:
        if imu is not None:
            writer.add_imu(imu.time, imu.gyro, imu.accel)
        for i in range(len(colour)):
            writer.add(
                colour[i],
                depth[i],
                timestamps[i],
                None if floor_normal_camera is None else floor_normal_camera[i],
            )
        return writer.close(ground_truth)
