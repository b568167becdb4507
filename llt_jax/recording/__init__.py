"""RGB-D recordings: one `FrameSource` interface, its readers and writers (docs/vision.md).

A recording is a sequence of `Frame`s: colour (H, W, 3) uint8 RGB, depth (H, W) aligned to the colour
pixels (uint16 in units of `depth_scale` metres, or float metres), a timestamp in seconds, the colour
camera's intrinsics (4,) fx, fy, cx, cy, optionally the floor normal (3,) in the camera frame, and where
the recording has an IMU its samples since the previous frame (`Frame.imu`, an `ImuSamples`; the source's
`T_camera_imu` is the IMU's pose). Loaded on first use (`llt_jax.recording`): it needs OpenCV, and
pyrealsense2 for RealSense files (imported when one is opened).

    with open_recording(path) as source:   # a folder, a .npz, or a RealSense .bag / .db3
        for frame in source:
            ...
"""

from ._bag_writer import write_realsense_bag as write_realsense_bag
from ._frame import Frame as Frame
from ._frame import FrameSource as FrameSource
from ._frame import ImuSamples as ImuSamples
from ._frame import check_frame as check_frame
from ._frame import check_imu as check_imu
from ._frame import split_imu as split_imu
from ._realsense import RealSenseBagSource as RealSenseBagSource
from ._realsense import RealSenseLiveSource as RealSenseLiveSource
from ._realsense import align_depth as align_depth
from ._realsense import unite_imu as unite_imu
from ._sources import ArraySource as ArraySource
from ._sources import FolderSource as FolderSource
from ._sources import NpzSource as NpzSource
from ._sources import open_recording as open_recording
from ._writer import RecordingWriter as RecordingWriter
from ._writer import write_recording as write_recording
