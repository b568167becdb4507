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

from ._camera import check_intrinsics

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


def _latest(previous: float | None, timestamp: float) -> float | None:
    """The latest timestamp so far: a frame is out of order when it is not after every earlier one."""
    if not np.isfinite(timestamp):
        return previous
    return timestamp if previous is None else max(previous, timestamp)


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


class _InMemory(_Base):
    """A source whose `colour`, `depth` and `timestamps` are arrays already in memory."""

    def __len__(self) -> int:
        return len(self.timestamps)

    def __iter__(self) -> Iterator[Frame]:
        previous = None
        for i, t in enumerate(self.timestamps):
            frame = self._frame(i, t, self.colour[i], self.depth[i], previous)
            previous = _latest(previous, frame.timestamp)
            yield frame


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
            previous = _latest(previous, frame.timestamp)
            yield frame


class NpzSource(_InMemory):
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
            self.intrinsics = check_intrinsics(z["intrinsics"], f"{self.path}: key 'intrinsics'")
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


class ArraySource(_InMemory):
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
        self.intrinsics = check_intrinsics(intrinsics, "ArraySource")
        self.depth_scale = float(depth_scale)
        self.floor_normals = (
            None if floor_normal_camera is None else np.asarray(floor_normal_camera, np.float32)
        )
        self.ground_truth = ground_truth
        self.image_size = (int(colour.shape[2]), int(colour.shape[1]))


def _import_realsense():
    try:
        import pyrealsense2 as rs
    except ImportError as err:
        if "libusb" in str(err):
            raise ImportError(
                "pyrealsense2 is installed but cannot load librealsense: install the system's libusb-1.0 "
                "(Debian/Ubuntu: apt-get install libusb-1.0-0; macOS: brew install libusb)"
            ) from None
        raise ImportError(
            f"reading RealSense recordings needs pyrealsense2: pip install 'llt-jax[realsense]' ({err})"
        ) from None
    return rs


def _same_camera(rs, depth_profile, colour_profile) -> bool:
    """Whether depth already lies on the colour pixels: same intrinsics and no (known) offset between them."""
    a, b = depth_profile.get_intrinsics(), colour_profile.get_intrinsics()
    same = (a.width, a.height, a.fx, a.fy, a.ppx, a.ppy) == (b.width, b.height, b.fx, b.fy, b.ppx, b.ppy)
    try:
        e = depth_profile.get_extrinsics_to(colour_profile)
    except RuntimeError:  # no extrinsics recorded: nothing to re-project with
        return same
    return same and np.allclose(e.rotation, np.eye(3).ravel()) and np.allclose(e.translation, 0.0)


class _RealSenseBase(_Base):
    """Shared by the .bag reader and the live camera: colour aligned to depth through rs.align."""

    def _start(self, rs, config):
        self._rs = rs
        self._pipeline = rs.pipeline()
        self._profile = self._pipeline.start(config)
        colour_profile = self._profile.get_stream(rs.stream.color).as_video_stream_profile()
        depth_profile = self._profile.get_stream(rs.stream.depth).as_video_stream_profile()
        k = colour_profile.get_intrinsics()
        # depth is re-projected into the colour camera (rs.align) unless the two are one camera already
        self._align = None if _same_camera(rs, depth_profile, colour_profile) else rs.align(rs.stream.color)
        self.intrinsics = check_intrinsics([k.fx, k.fy, k.ppx, k.ppy], "RealSense colour stream")
        self.image_size = (int(k.width), int(k.height))
        self._colour_format = colour_profile.format()
        depth_sensor = self._profile.get_device().first_depth_sensor()
        self.depth_scale = float(depth_sensor.get_depth_scale())

    def _convert(self, index: int, frames, previous) -> Frame:
        rs = self._rs
        try:
            if self._align is not None:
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


class RealSenseBagSource(_Base):
    """A RealSense recording (`.bag`, or `.db3` from librealsense >= 2.58), read frame by frame.

    The file is played back through the SDK's playback device, not in real time (so no frame is
    dropped), and colour and depth frames are paired by timestamp. Depth is re-projected onto the colour
    pixels with the recorded intrinsics and extrinsics (what `rs.align` does) unless the two streams are
    one camera already; lens distortion is ignored (D400 depth has none and its colour very little)."""

    def __init__(self, path: str | os.PathLike, timeout_ms: int = 1000):
        rs = _import_realsense()
        self._rs = rs
        self.path = pathlib.Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: RealSense recording not found")
        try:
            self._device = rs.context().load_device(str(self.path))
        except RuntimeError as err:
            raise ValueError(f"{self.path}: not a RealSense recording with colour and depth: {err}") from err
        self._playback = self._device.as_playback()
        self._playback.set_real_time(False)
        found = {}
        for sensor in self._device.query_sensors():
            for profile in sensor.get_stream_profiles():
                kind = profile.stream_type()
                if kind in (rs.stream.depth, rs.stream.color) and kind not in found:
                    found[kind] = (sensor, profile.as_video_stream_profile())
        for kind, name in ((rs.stream.depth, "depth"), (rs.stream.color, "colour")):
            if kind not in found:
                raise ValueError(
                    f"{self.path}: not a RealSense recording with colour and depth: no {name} stream"
                )
        (self._depth_sensor, self._depth_profile), (self._colour_sensor, self._colour_profile) = (
            found[rs.stream.depth],
            found[rs.stream.color],
        )
        k = self._colour_profile.get_intrinsics()
        self.intrinsics = check_intrinsics([k.fx, k.fy, k.ppx, k.ppy], f"{self.path}: colour stream")
        self.image_size = (int(k.width), int(k.height))
        kd = self._depth_profile.get_intrinsics()
        self._depth_intrinsics = np.array([kd.fx, kd.fy, kd.ppx, kd.ppy], np.float64)
        self._depth_size = (int(kd.width), int(kd.height))
        try:
            e = self._depth_profile.get_extrinsics_to(self._colour_profile)
            self._T_colour_depth = np.eye(4)
            self._T_colour_depth[:3, :3] = np.asarray(e.rotation, np.float64).reshape(3, 3).T  # column-major
            self._T_colour_depth[:3, 3] = e.translation
        except RuntimeError:
            self._T_colour_depth = np.eye(4)
        self._aligned = _same_camera(rs, self._depth_profile, self._colour_profile)
        try:
            self.depth_scale = float(self._depth_sensor.as_depth_sensor().get_depth_scale())
        except RuntimeError:
            self.depth_scale = 0.001
        self._bgr = self._colour_profile.format() == rs.format.bgr8
        self.timeout_ms = timeout_ms
        self._pair_tol = 0.5 / max(float(self._colour_profile.fps()), 1.0)

    def __len__(self) -> int:
        raise TypeError("the number of frames in a RealSense recording is known only after reading it")

    def __iter__(self) -> Iterator[Frame]:
        rs = self._rs
        queue = rs.frame_queue(1024, keep_frames=True)
        sensors = [(self._depth_sensor, self._depth_profile), (self._colour_sensor, self._colour_profile)]
        if self._depth_sensor == self._colour_sensor:
            sensors = [(self._depth_sensor, [self._depth_profile, self._colour_profile])]
        for sensor, profile in sensors:
            sensor.open(profile)
            sensor.start(queue)
        depth_q: list[tuple[float, np.ndarray | None]] = []
        colour_q: list[tuple[float, np.ndarray | None]] = []
        previous, index, idle = None, 0, 0
        try:
            while True:
                ok, f = queue.try_wait_for_frame(self.timeout_ms)
                if not ok:
                    if self._playback.current_status() == rs.playback_status.stopped:
                        idle += 1
                        if idle >= 2:  # stopped, and nothing arrived for two waits: the end
                            break
                    continue
                idle = 0
                t = f.get_timestamp() / 1000.0
                try:
                    data = np.asanyarray(f.get_data()).copy()
                except RuntimeError:
                    data = None
                (depth_q if f.get_profile().stream_type() == rs.stream.depth else colour_q).append((t, data))
                while depth_q and colour_q:
                    (td, d), (tc, c) = depth_q[0], colour_q[0]
                    if abs(td - tc) <= self._pair_tol:
                        depth_q.pop(0)
                        colour_q.pop(0)
                        yield self._pair(index, tc, c, d, previous)
                        previous = _latest(previous, tc)
                        index += 1
                    elif td < tc:
                        depth_q.pop(0)  # a depth frame without its colour frame
                    else:
                        colour_q.pop(0)
        finally:
            for sensor, _ in sensors:
                with contextlib.suppress(RuntimeError):
                    sensor.stop()
                with contextlib.suppress(RuntimeError):
                    sensor.close()

    def _pair(self, index, t, colour, depth, previous) -> Frame:
        if colour is not None and self._bgr:
            colour = colour[..., ::-1].copy()
        if depth is not None and not self._aligned:
            depth = align_depth(
                depth,
                self._depth_intrinsics,
                self._T_colour_depth,
                self.intrinsics,
                self.image_size,
                self.depth_scale,
            )
        return self._frame(index, t, colour, depth, previous)


def align_depth(
    depth: np.ndarray,
    depth_intrinsics,
    T_colour_depth: np.ndarray,
    colour_intrinsics,
    colour_size: tuple[int, int],
    depth_scale: float = 0.001,
) -> np.ndarray:
    """Depth (H_d, W_d) uint16 re-projected onto the colour camera's pixels (colour_size = (W, H)),
    nearest surface kept where several depth pixels land on one colour pixel; 0 where none does.
    T_colour_depth (4, 4) maps depth-camera points to colour-camera points, in metres."""
    fx, fy, cx, cy = (float(v) for v in depth_intrinsics)
    v, u = np.nonzero(depth)
    z = depth[v, u].astype(np.float64) * depth_scale
    p = np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], -1) @ T_colour_depth[:3, :3].T
    p = (p + T_colour_depth[:3, 3]) / depth_scale  # back to depth units
    fxc, fyc, cxc, cyc = (float(v) for v in colour_intrinsics)
    w, h = colour_size
    zc = p[:, 2]
    ok = zc > 0
    uc = np.round(fxc * p[ok, 0] / zc[ok] + cxc).astype(np.int64)
    vc = np.round(fyc * p[ok, 1] / zc[ok] + cyc).astype(np.int64)
    zc = zc[ok]
    inside = (uc >= 0) & (uc < w) & (vc >= 0) & (vc < h)
    out = np.full(h * w, np.iinfo(np.uint16).max, np.uint16)
    np.minimum.at(out, vc[inside] * w + uc[inside], np.clip(np.round(zc[inside]), 1, 65534).astype(np.uint16))
    out[out == np.iinfo(np.uint16).max] = 0
    return out.reshape(h, w)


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
            previous = _latest(previous, frame.timestamp)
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
        self.intrinsics = check_intrinsics(intrinsics, f"{self.path}: intrinsics")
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
