"""RGB-D recordings: one `FrameSource` interface and its readers and writers (docs/vision.md).

A recording is a sequence of `Frame`s: colour (H, W, 3) uint8 in RGB order, depth aligned to the colour
image (H, W) as uint16 in units of `depth_scale` metres (1 mm by default) or float metres, a timestamp in
seconds and the colour camera's pinhole intrinsics (fx, fy, cx, cy). Readers:

- `FolderSource`: a folder with `intrinsics.json`, `timestamps.txt`, `colour/NNNNNN.png|jpg` and
  `depth/NNNNNN.png` (16-bit), optionally `floor_normal_camera.npy` and `ground_truth.npz`;
- `NpzSource`: one `.npz` with `colour`, `depth`, `timestamps`, `intrinsics`, `depth_scale`;
- `RealSenseBagSource`: a RealSense `.bag` (or `.db3`) through pyrealsense2 (the `realsense` extra);
- `RealSenseLiveSource`: an attached RealSense camera (same interface; thin).

Bad frames never stop a recording: a frame whose images are missing, corrupt, of the wrong shape or
dtype, of different sizes, without any valid depth, or whose timestamp does not increase comes out with
`problem` set (and `usable` False) so that the tracker skips it and says why. What makes a whole
recording unreadable (no intrinsics, no timestamps, a file that is not a recording) raises at open with
a message naming the file and key.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import pathlib
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

INTRINSICS_FILE = "intrinsics.json"
TIMESTAMPS_FILE = "timestamps.txt"
FLOOR_NORMAL_FILE = "floor_normal_camera.npy"
GROUND_TRUTH_FILE = "ground_truth.npz"
_COLOUR_EXTS = (".png", ".jpg", ".jpeg")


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


def _check_intrinsics(value, where: str) -> np.ndarray:
    k = np.asarray(value, dtype=np.float64).reshape(-1)
    if k.shape != (4,) or not np.all(np.isfinite(k)) or k[0] <= 0 or k[1] <= 0:
        raise ValueError(
            f"{where}: intrinsics must be 4 finite numbers fx, fy, cx, cy with fx, fy > 0, got {value!r}"
        )
    return k.astype(np.float32)


class _Base:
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
        pass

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


class FolderSource(_Base):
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
            self.intrinsics = _check_intrinsics(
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
        for i, t in enumerate(self.timestamps):
            bgr = self._read("colour", i, cv2.IMREAD_COLOR)
            colour = None if bgr is None else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            depth = self._read("depth", i, cv2.IMREAD_UNCHANGED)
            frame = self._frame(i, t, colour, depth, previous)
            if frame.usable:
                previous = frame.timestamp
            yield frame


class NpzSource(_Base):
    """A recording in one `.npz` (docs/vision.md, "Single-file format"). Loaded into memory at open."""

    def __init__(self, path: str | os.PathLike):
        self.path = pathlib.Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: recording not found")
        try:
            z = np.load(self.path, allow_pickle=False)
        except (ValueError, OSError) as err:
            raise ValueError(f"{self.path}: not a readable .npz recording: {err}") from err
        with z:
            for key in ("colour", "depth", "timestamps", "intrinsics"):
                if key not in z.files:
                    raise ValueError(f"{self.path}: key '{key}' missing (has {sorted(z.files)})")
            self.colour, self.depth = z["colour"], z["depth"]
            self.timestamps = np.asarray(z["timestamps"], np.float64).reshape(-1)
            self.intrinsics = _check_intrinsics(z["intrinsics"], f"{self.path}: key 'intrinsics'")
            self.depth_scale = float(z["depth_scale"]) if "depth_scale" in z.files else 0.001
            if "floor_normal_camera" in z.files:
                self.floor_normals = z["floor_normal_camera"].astype(np.float32)
            gt = {k[3:]: z[k] for k in z.files if k.startswith("gt.")}
            self.ground_truth = gt or None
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

    def __len__(self) -> int:
        return len(self.timestamps)

    def __iter__(self) -> Iterator[Frame]:
        previous = None
        for i, t in enumerate(self.timestamps):
            frame = self._frame(i, t, self.colour[i], self.depth[i], previous)
            if frame.usable:
                previous = frame.timestamp
            yield frame


class ArraySource(_Base):
    """Frames held in memory (what the renderer returns; also handy in tests)."""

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
    ):
        self.colour, self.depth = colour, depth
        self.timestamps = np.asarray(timestamps, np.float64).reshape(-1)
        self.intrinsics = _check_intrinsics(intrinsics, "ArraySource")
        self.depth_scale = float(depth_scale)
        self.floor_normals = (
            None if floor_normal_camera is None else np.asarray(floor_normal_camera, np.float32)
        )
        self.ground_truth = ground_truth
        self.image_size = (int(colour.shape[2]), int(colour.shape[1]))

    def __len__(self) -> int:
        return len(self.timestamps)

    def __iter__(self) -> Iterator[Frame]:
        previous = None
        for i, t in enumerate(self.timestamps):
            frame = self._frame(i, t, self.colour[i], self.depth[i], previous)
            if frame.usable:
                previous = frame.timestamp
            yield frame


def _import_realsense():
    try:
        import pyrealsense2 as rs
    except ImportError as err:
        raise ImportError(
            "reading RealSense recordings needs pyrealsense2: pip install 'llt-jax[realsense]' "
            f"(and the system's libusb-1.0): {err}"
        ) from err
    return rs


class _RealSenseBase(_Base):
    """Shared by the .bag reader and the live camera: colour aligned to depth through rs.align."""

    def _start(self, rs, config):
        self._rs = rs
        self._pipeline = rs.pipeline()
        self._profile = self._pipeline.start(config)
        self._align = rs.align(rs.stream.color)
        colour_profile = self._profile.get_stream(rs.stream.color).as_video_stream_profile()
        k = colour_profile.get_intrinsics()
        self.intrinsics = _check_intrinsics([k.fx, k.fy, k.ppx, k.ppy], "RealSense colour stream")
        self.image_size = (int(k.width), int(k.height))
        self._colour_format = colour_profile.format()
        depth_sensor = self._profile.get_device().first_depth_sensor()
        self.depth_scale = float(depth_sensor.get_depth_scale())

    def _convert(self, index: int, frames, previous) -> Frame:
        rs = self._rs
        try:
            frames = self._align.process(frames)
            c, d = frames.get_color_frame(), frames.get_depth_frame()
            colour = np.asanyarray(c.get_data()).copy() if c else None
            depth = np.asanyarray(d.get_data()).copy() if d else None
            if colour is not None and self._colour_format == rs.format.bgr8:
                colour = colour[..., ::-1].copy()
            t = frames.get_timestamp() / 1000.0
        except RuntimeError as err:  # a frame librealsense cannot decode
            return self._frame(index, np.nan, None, None, previous, problem=f"librealsense: {err}")
        return self._frame(index, t, colour, depth, previous)

    def close(self) -> None:
        with contextlib.suppress(RuntimeError, AttributeError):
            self._pipeline.stop()


class RealSenseBagSource(_RealSenseBase):
    """A RealSense recording (`.bag`, or `.db3` from librealsense >= 2.58), played back as fast as read."""

    def __init__(self, path: str | os.PathLike, timeout_ms: int = 2000):
        rs = _import_realsense()
        self.path = pathlib.Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: RealSense recording not found")
        config = rs.config()
        try:
            config.enable_device_from_file(str(self.path), repeat_playback=False)
            config.enable_stream(rs.stream.color)
            config.enable_stream(rs.stream.depth)
            self._start(rs, config)
        except RuntimeError as err:
            raise ValueError(f"{self.path}: not a RealSense recording with colour and depth: {err}") from err
        playback = self._profile.get_device().as_playback()
        playback.set_real_time(False)
        self._length = int(playback.get_duration().total_seconds() * 1e6)  # microseconds, for len() hints
        self.timeout_ms = timeout_ms

    def __len__(self) -> int:
        raise TypeError("the number of frames in a .bag is known only after reading it")

    def __iter__(self) -> Iterator[Frame]:
        previous, i = None, 0
        while True:
            ok, frames = self._pipeline.try_wait_for_frames(self.timeout_ms)
            if not ok:
                return
            frame = self._convert(i, frames, previous)
            if frame.usable:
                previous = frame.timestamp
            i += 1
            yield frame


class RealSenseLiveSource(_RealSenseBase):
    """An attached RealSense camera, colour and depth at `width` x `height`, `fps`. Untested here (no camera)."""

    def __init__(self, width: int = 640, height: int = 480, fps: int = 30, serial: str | None = None):
        rs = _import_realsense()
        config = rs.config()
        if serial:
            config.enable_device(serial)
        config.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
        config.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
        try:
            self._start(rs, config)
        except RuntimeError as err:
            raise ValueError(
                f"no RealSense camera could be started ({width}x{height} @ {fps} fps): {err}"
            ) from err

    def __len__(self) -> int:
        raise TypeError("a live camera has no length")

    def __iter__(self) -> Iterator[Frame]:
        previous, i = None, 0
        while True:
            frame = self._convert(i, self._pipeline.wait_for_frames(), previous)
            if frame.usable:
                previous = frame.timestamp
            i += 1
            yield frame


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


# ---------------------------------------------------------------- writers


class RecordingWriter:
    """Write a recording frame by frame, atomically: nothing appears at `path` until `close()` (or the end
    of a `with` block without an exception); an interrupted write leaves no partial recording.

    A path ending with `.npz` gives the single-file format (frames are held in memory until the end);
    any other path a folder (frames go to disk as they come). colour (H, W, 3) uint8 RGB, depth (H, W)
    uint16 in units of `depth_scale` metres. `colour_format` (folder only): ".png" (lossless) or ".jpg".
    """

    def __init__(
        self,
        path: str | os.PathLike,
        intrinsics,
        image_size: tuple[int, int],
        *,
        depth_scale: float = 0.001,
        colour_format: str = ".png",
    ):
        self.path = pathlib.Path(path)
        self.intrinsics = _check_intrinsics(intrinsics, f"{self.path}: intrinsics")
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
    ) -> None:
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
                np.savetxt(self._tmp / TIMESTAMPS_FILE, ts, fmt="%.9f")
                if self.normals:
                    np.save(self._tmp / FLOOR_NORMAL_FILE, np.stack(self.normals))
                if gt:
                    np.savez_compressed(self._tmp / GROUND_TRUTH_FILE, **gt)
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
) -> pathlib.Path:
    """Write a whole recording at once (see `RecordingWriter`): colour (T, H, W, 3) uint8 RGB, depth
    (T, H, W) uint16, timestamps (T,) seconds, optional floor normals (T, 3) and ground truth."""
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
    with RecordingWriter(
        path,
        intrinsics,
        (colour.shape[2], colour.shape[1]),
        depth_scale=depth_scale,
        colour_format=colour_format,
    ) as writer:
        for i in range(len(colour)):
            writer.add(
                colour[i],
                depth[i],
                timestamps[i],
                None if floor_normal_camera is None else floor_normal_camera[i],
            )
        return writer.close(ground_truth)
