"""Writing a RealSense recording (`.bag`, or `.db3` where librealsense writes ROS 2 bags only).

`write_realsense_bag` replays frames through librealsense's software device into its own recorder, so
the file is what `realsense-viewer` or `rs-record` would write for a camera with a colour and a depth
stream (depth already aligned to the colour pixels: one intrinsics for both) and, where the frames
carry IMU samples, a motion module with gyro and accel streams (a D435i's). `llt render --out
walk.bag` uses it; `llt live --playback walk.bag` plays such a file back.
"""

from __future__ import annotations

import os
import pathlib
import time
from collections.abc import Callable, Iterable

import numpy as np

from .._camera import Intrinsics
from ._frame import Frame
from ._realsense import _import_realsense

RECORDER_PAUSE_S = 0.004
"""Seconds to wait after each frame: librealsense's recorder writes on the SDK's own threads and, on a
busy machine, drops frames that arrive faster than it writes them."""


def write_realsense_bag(
    path: str | os.PathLike,
    frames: Iterable[Frame],
    image_size: tuple[int, int],
    intrinsics,
    *,
    fps: int = 30,
    depth_scale: float = 0.001,
    imu: bool = False,
    progress: Callable[[Iterable[Frame]], Iterable[Frame]] | None = None,
) -> pathlib.Path:
    """Write `frames` (colour (H, W, 3) uint8 RGB, depth (H, W) uint16 in `depth_scale` metres, aligned to
    the colour pixels) as a RealSense recording at `path` and return the path written: `path` itself,
    or the same name with `.db3` where this librealsense writes ROS 2 bags only (>= 2.58 may). `imu`:
    add gyro (200 Hz) and accel (250 Hz) streams fed from each frame's `Frame.imu` samples (rad/s and
    m/s^2, in the IMU's axes; librealsense records no `T_camera_imu` from a software device: the reader
    takes it from the streams' extrinsics, identity here). Frames without colour or depth are skipped.
    The file appears only when the recorder is released at the end; a failure leaves a partial file,
    which is removed."""
    rs = _import_realsense()
    path = pathlib.Path(path)
    if path.suffix not in (".bag", ".db3"):
        raise ValueError(f"{path}: a RealSense recording must end with .bag or .db3")
    try:
        return _write(rs, path, frames, image_size, intrinsics, fps, depth_scale, imu, progress)
    except RuntimeError as err:
        if ".db3" not in str(err) or path.suffix == ".db3":
            raise
    return _write(
        rs, path.with_suffix(".db3"), frames, image_size, intrinsics, fps, depth_scale, imu, progress
    )


def _write(rs, path, frames, image_size, intrinsics, fps, depth_scale, imu, progress) -> pathlib.Path:
    w, h = (int(v) for v in image_size)
    fx, fy, cx, cy = Intrinsics.of(intrinsics, "write_realsense_bag: intrinsics")
    dev = rs.software_device()
    intr = rs.intrinsics()
    intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = w, h, fx, fy, cx, cy
    intr.model, intr.coeffs = rs.distortion.none, [0.0] * 5
    sensors, profiles = [], []
    for uid, (name, stream, fmt, bpp) in enumerate(
        [("Depth", rs.stream.depth, rs.format.z16, 2), ("Color", rs.stream.color, rs.format.rgb8, 3)]
    ):
        sensor = dev.add_sensor(name)
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid, vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = (
            stream, 0, uid, w, h, int(fps), bpp, fmt
        )  # fmt: skip
        vs.intrinsics = intr
        profiles.append(sensor.add_video_stream(vs))
        sensors.append(sensor)
    sensors[0].add_read_only_option(rs.option.depth_units, float(depth_scale))
    motion_sensor, motion_profiles = None, {}
    if imu:
        motion_sensor = dev.add_sensor("Motion Module")
        for uid, (name, stream, rate) in enumerate(
            [("gyro", rs.stream.gyro, 200), ("accel", rs.stream.accel, 250)]
        ):
            ms = rs.motion_stream()
            ms.type, ms.index, ms.uid, ms.fps, ms.fmt = stream, 0, 2 + uid, rate, rs.format.motion_xyz32f
            mi = rs.motion_device_intrinsic()
            mi.data = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]
            mi.noise_variances, mi.bias_variances = [0] * 3, [0] * 3
            ms.intrinsics = mi
            motion_profiles[name] = motion_sensor.add_motion_stream(ms)
    dev.create_matcher(rs.matchers.default)
    path.parent.mkdir(parents=True, exist_ok=True)
    recorder = rs.recorder(str(path), dev)
    queue = rs.frame_queue(64)
    ok = False
    try:
        for sensor, profile in zip(sensors, profiles, strict=True):
            sensor.open(profile)
            sensor.start(queue)
        if motion_sensor is not None:
            motion_sensor.open(list(motion_profiles.values()))
            motion_sensor.start(queue)
        number = {"gyro": 0, "accel": 0}
        alive: list = []  # the last frames' pixel buffers: the SDK reads them on its own threads
        for i, frame in enumerate(frames if progress is None else progress(frames)):
            if frame.colour is None or frame.depth is None or not np.isfinite(frame.timestamp):
                continue
            t_ms = float(frame.timestamp) * 1000.0
            if motion_sensor is not None and frame.imu is not None:  # samples before the frame, in order
                for k in range(len(frame.imu.time)):
                    for name, data in (("gyro", frame.imu.gyro[k]), ("accel", frame.imu.accel[k])):
                        f, v = rs.software_motion_frame(), rs.vector()
                        v.x, v.y, v.z = (float(x) for x in data)
                        f.data, f.timestamp = v, float(frame.imu.time[k]) * 1000.0
                        f.domain, f.frame_number = rs.timestamp_domain.hardware_clock, number[name]
                        f.profile = motion_profiles[name].as_motion_stream_profile()
                        motion_sensor.on_motion_frame(f)
                        number[name] += 1
            depth = np.ascontiguousarray(frame.depth, np.uint16)
            colour = np.ascontiguousarray(frame.colour, np.uint8)
            alive = [*alive[-16:], depth, colour]
            for sensor, profile, pixels, bpp in zip(sensors, profiles, (depth, colour), (2, 3), strict=True):
                f = rs.software_video_frame()
                f.pixels, f.bpp, f.stride = pixels, bpp, bpp * w
                f.timestamp, f.domain, f.frame_number = t_ms, rs.timestamp_domain.hardware_clock, i
                f.profile = profile.as_video_stream_profile()
                sensor.on_video_frame(f)
            time.sleep(RECORDER_PAUSE_S)
        time.sleep(0.3)  # let the last frames reach the recorder on the SDK's threads
        for sensor in sensors + ([motion_sensor] if motion_sensor is not None else []):
            sensor.stop()
            sensor.close()
        ok = True
    finally:
        del recorder  # the recorder writes its file when released
        if not ok:
            path.unlink(missing_ok=True)
    return path
