"""The readers of recordings on disk or in memory, and `open_recording`, which picks one for a path.

- `FolderSource`: a folder with `intrinsics.json`, `timestamps.txt`, `colour/NNNNNN.png|jpg` and
  `depth/NNNNNN.png` (16-bit), optionally `floor_normal_camera.npy` (T, 3), `ground_truth.npz` and
  `imu.npz` (`imu_time`, `gyro`, `accel`, `T_camera_imu`);
- `NpzSource`: one `.npz` with `colour` (T, H, W, 3), `depth` (T, H, W), `timestamps` (T,), `intrinsics`
  (4,), `depth_scale`, optionally the same four IMU keys;
- `ArraySource`: arrays already in memory (what the renderer returns), IMU arrays as keywords;
- a RealSense `.bag` / `.db3` goes to `RealSenseBagSource` (`_realsense`, loads pyrealsense2 on open).

What makes a whole recording unreadable (no intrinsics, no timestamps, a file that is not a recording)
raises at open with a message naming the file and key; a bad frame comes out with `Frame.problem` set.
"""

from __future__ import annotations

import json
import os
import pathlib
import zipfile
from collections.abc import Iterator, Mapping

import cv2
import numpy as np

from .._camera import check_intrinsics
from ._frame import IMU_KEYS, Frame, FrameSource, SourceBase, check_imu, latest
from ._realsense import RealSenseBagSource

INTRINSICS_FILE = "intrinsics.json"
TIMESTAMPS_FILE = "timestamps.txt"
FLOOR_NORMAL_FILE = "floor_normal_camera.npy"
GROUND_TRUTH_FILE = "ground_truth.npz"
IMU_FILE = "imu.npz"
_COLOUR_EXTS = (".png", ".jpg", ".jpeg")


class _InMemory(SourceBase):
    """A source whose `colour`, `depth` and `timestamps` are arrays already in memory."""

    def __len__(self) -> int:
        return len(self.timestamps)

    def __iter__(self) -> Iterator[Frame]:
        previous = None
        imu = self._imu_per_frame(self.timestamps)
        for i, t in enumerate(self.timestamps):
            frame = self._frame(i, t, self.colour[i], self.depth[i], previous, imu=imu[i])
            previous = latest(previous, frame.timestamp)
            yield frame


def _read_imu(source: SourceBase, arrays: Mapping[str, np.ndarray], where: str) -> None:
    """Set `source.imu` and `source.T_camera_imu` from the IMU keys of `arrays`, where it has any."""
    if any(k in arrays for k in IMU_KEYS):
        source.imu, source.T_camera_imu = check_imu(*(arrays.get(k) for k in IMU_KEYS), where)


class FolderSource(SourceBase):
    """A recording folder (docs/vision.md, "Folder format")."""

    def __init__(self, path: str | os.PathLike):
        self.path = pathlib.Path(path)
        if not self.path.is_dir():
            raise FileNotFoundError(f"{self.path}: recording folder not found")
        intr_path = self.path / INTRINSICS_FILE
        if not intr_path.is_file():
            raise FileNotFoundError(f"{intr_path}: missing (a recording folder needs its camera intrinsics)")
        try:
            meta = json.loads(intr_path.read_text())
            self.intrinsics = check_intrinsics(
                [meta["fx"], meta["fy"], meta["cx"], meta["cy"]], str(intr_path)
            )
            self.image_size = (int(meta["width"]), int(meta["height"]))
        except (json.JSONDecodeError, KeyError, TypeError) as err:
            raise ValueError(
                f"{intr_path}: expected JSON with fx, fy, cx, cy, width, height (and optional depth_scale): {err}"
            ) from err
        self.depth_scale = float(meta.get("depth_scale", 0.001))
        ts_path = self.path / TIMESTAMPS_FILE
        if not ts_path.is_file():
            raise FileNotFoundError(f"{ts_path}: missing (one timestamp in seconds per frame)")
        try:
            self.timestamps = np.atleast_1d(np.loadtxt(ts_path, dtype=np.float64, ndmin=1))
        except ValueError as err:
            raise ValueError(f"{ts_path}: not one number per line: {err}") from err
        normal_path = self.path / FLOOR_NORMAL_FILE
        if normal_path.is_file():
            self.floor_normals = np.load(normal_path, allow_pickle=False).astype(np.float32)
        gt_path = self.path / GROUND_TRUTH_FILE
        if gt_path.is_file():
            with np.load(gt_path, allow_pickle=False) as z:
                self.ground_truth = {k: z[k] for k in z.files}
        imu_path = self.path / IMU_FILE
        if imu_path.is_file():
            try:
                with np.load(imu_path, allow_pickle=False) as z:
                    arrays = {k: z[k] for k in z.files}
            except (ValueError, OSError, zipfile.BadZipFile) as err:
                raise ValueError(f"{imu_path}: not a readable .npz of IMU samples: {err}") from err
            if not any(k in arrays for k in IMU_KEYS):
                raise ValueError(f"{imu_path}: no IMU keys {IMU_KEYS} (it has {sorted(arrays)})")
            _read_imu(self, arrays, str(imu_path))

    def __len__(self) -> int:
        return len(self.timestamps)

    def _read(self, kind: str, index: int, flags: int) -> np.ndarray | None:
        exts = _COLOUR_EXTS if kind == "colour" else (".png",)
        for ext in exts:
            p = self.path / kind / f"{index:06d}{ext}"
            if p.is_file():
                return cv2.imread(str(p), flags)  # None for a corrupt file
        return None

    def __iter__(self) -> Iterator[Frame]:
        previous = None
        imu = self._imu_per_frame(self.timestamps)
        for i, t in enumerate(self.timestamps):
            bgr = self._read("colour", i, cv2.IMREAD_COLOR)
            colour = None if bgr is None else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            depth = self._read("depth", i, cv2.IMREAD_UNCHANGED)
            frame = self._frame(i, t, colour, depth, previous, imu=imu[i])
            previous = latest(previous, frame.timestamp)
            yield frame


class NpzSource(_InMemory):
    """A recording in one `.npz` (docs/vision.md, "Single-file format"). Loaded into memory at open."""

    def __init__(self, path: str | os.PathLike):
        self.path = pathlib.Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: recording not found")
        if not zipfile.is_zipfile(self.path):
            raise ValueError(f"{self.path}: not a .npz recording (not a zip archive)")
        try:
            z = np.load(self.path, allow_pickle=False)
        except (ValueError, OSError) as err:
            raise ValueError(f"{self.path}: not a readable .npz recording: {err}") from err
        with z:
            for key in ("colour", "depth", "timestamps", "intrinsics"):
                if key not in z.files:
                    raise ValueError(
                        f"{self.path}: read as an RGB-D recording (colour, depth, timestamps, intrinsics), "
                        f"but key '{key}' is missing (it has {sorted(z.files)})"
                    )
            self.colour, self.depth = z["colour"], z["depth"]
            self.timestamps = np.asarray(z["timestamps"], np.float64).reshape(-1)
            self.intrinsics = check_intrinsics(z["intrinsics"], f"{self.path}: key 'intrinsics'")
            self.depth_scale = float(z["depth_scale"]) if "depth_scale" in z.files else 0.001
            if "floor_normal_camera" in z.files:
                self.floor_normals = z["floor_normal_camera"].astype(np.float32)
            gt = {k[3:]: z[k] for k in z.files if k.startswith("gt.")}
            self.ground_truth = gt or None
            _read_imu(self, {k: z[k] for k in IMU_KEYS if k in z.files}, str(self.path))
        if self.colour.ndim != 4 or self.depth.ndim != 3:
            raise ValueError(
                f"{self.path}: 'colour' must be (T, H, W, 3) and 'depth' (T, H, W), "
                f"got {self.colour.shape} and {self.depth.shape}"
            )
        if not (len(self.colour) == len(self.depth) == len(self.timestamps)):
            raise ValueError(
                f"{self.path}: 'colour', 'depth' and 'timestamps' have {len(self.colour)}, "
                f"{len(self.depth)} and {len(self.timestamps)} frames"
            )
        self.image_size = (int(self.colour.shape[2]), int(self.colour.shape[1]))


class ArraySource(_InMemory):
    """Frames held in memory (what the renderer returns; also handy in tests). IMU: `imu_time` (K,),
    `gyro`, `accel` (K, 3) and `T_camera_imu` (4, 4) together, or none of them."""

    def __init__(
        self,
        colour: np.ndarray,
        depth: np.ndarray,
        timestamps: np.ndarray,
        intrinsics,
        *,
        depth_scale: float = 0.001,
        floor_normal_camera: np.ndarray | None = None,
        ground_truth: Mapping[str, np.ndarray] | None = None,
        imu_time: np.ndarray | None = None,
        gyro: np.ndarray | None = None,
        accel: np.ndarray | None = None,
        T_camera_imu: np.ndarray | None = None,
    ):
        self.colour, self.depth = colour, depth
        self.timestamps = np.asarray(timestamps, np.float64).reshape(-1)
        self.intrinsics = check_intrinsics(intrinsics, "ArraySource")
        self.depth_scale = float(depth_scale)
        self.floor_normals = (
            None if floor_normal_camera is None else np.asarray(floor_normal_camera, np.float32)
        )
        self.ground_truth = ground_truth
        self.image_size = (int(colour.shape[2]), int(colour.shape[1]))
        given = dict(imu_time=imu_time, gyro=gyro, accel=accel, T_camera_imu=T_camera_imu)
        _read_imu(self, {k: v for k, v in given.items() if v is not None}, "ArraySource")


def open_recording(path: str | os.PathLike) -> FrameSource:
    """The reader for `path`: a folder, a `.npz`, or a RealSense `.bag` / `.db3`."""
    p = pathlib.Path(path)
    if p.is_dir():
        return FolderSource(p)
    if not p.exists():
        raise FileNotFoundError(f"{p}: recording not found")
    suffix = p.suffix.lower()
    if suffix == ".npz":
        return NpzSource(p)
    if suffix in (".bag", ".db3"):
        return RealSenseBagSource(p)
    raise ValueError(f"{p}: unknown recording format '{suffix}' (expected a folder, .npz, .bag or .db3)")
