"""RealSense recordings (`.bag`, `.db3`) and cameras through pyrealsense2 (the `realsense` extra).

pyrealsense2 is imported when a source is opened, not with this module, and a librealsense that cannot
load (no system libusb-1.0) is reported with what to install. Frames are `Frame`s as every reader's:
colour (H, W, 3) uint8 RGB, depth (H, W) uint16 aligned to the colour pixels.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
from collections.abc import Iterator

import numpy as np

from .._camera import check_intrinsics, project, unproject
from ._frame import Frame, SourceBase, latest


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


class _RealSenseBase(SourceBase):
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


class RealSenseBagSource(SourceBase):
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
                        previous = latest(previous, tc)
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
    v, u = np.nonzero(depth)
    z = depth[v, u].astype(np.float64) * depth_scale
    p = unproject(np.stack([u, v], -1), z, depth_intrinsics) @ T_colour_depth[:3, :3].T
    p = (p + T_colour_depth[:3, 3]) / depth_scale  # back to depth units
    uv, zc = project(p[p[:, 2] > 0], colour_intrinsics)
    uc, vc = np.round(uv).astype(np.int64).T
    w, h = colour_size
    inside = (uc >= 0) & (uc < w) & (vc >= 0) & (vc < h)
    out = np.full(h * w, np.iinfo(np.uint16).max, np.uint16)
    np.minimum.at(out, vc[inside] * w + uc[inside], np.clip(np.round(zc[inside]), 1, 65534).astype(np.uint16))
    out[out == np.iinfo(np.uint16).max] = 0
    return out.reshape(h, w)


class RealSenseLiveSource(_RealSenseBase):
    """An attached RealSense camera, colour and depth at `width` x `height`, `fps`. Untested (the test
    machines have no camera)."""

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
            previous = latest(previous, frame.timestamp)
            i += 1
            yield frame
