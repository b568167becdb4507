"""`StreamingTracker`: the tracker's step for live use, with the host-side bookkeeping around it.

It holds the state, takes timestamps in any epoch, packs each frame's IMU samples (`llt_jax._imu.ImuPacker`)
and runs the OpenCV front end for raw RGB-D frames; the step itself is the tracker's chain of stages (`llt_jax._tracker._step`), jitted
with the tracker's arrays as constants (`_constant_step`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import jax
import numpy as np

from ._imu import ImuPacker
from ._tracker import Tracker, TrackerFrame, _step, canonical, init_state


def _constant_step(tracker: Tracker) -> Callable:
    """The step jitted with the tracker's arrays as constants rather than arguments (XLA folds their
    layouts, which lowers the per-frame latency at batch 1; benchmarks/realtime.py measures it), one per
    `Tracker` object, kept on the object: every `StreamingTracker` of one tracker shares the compiled
    program (a second one compiled it again: a frozen frame of seconds in a live stream), and it goes
    with the tracker when that is collected."""
    step = tracker.__dict__.get("_constant_step")
    if step is None:
        step = jax.jit(functools.partial(_step, tracker))
        object.__setattr__(tracker, "_constant_step", step)  # a cache, not a field of the pytree
    return step


class StreamingTracker:
    """A convenience around `tracker_step` for live use: holds the state, takes timestamps in any epoch
    (float64 on the host; the jitted step sees seconds since the first frame, float32-safe) and runs the
    OpenCV front end (`llt_jax.vision`, loaded on the first `push_frame`) for raw RGB-D frames.

        stream = StreamingTracker(make_tracker(template, T_waist_camera, fps=30))
        for frame in source:                 # llt_jax.recording.FrameSource
            out = stream.push_frame(frame)   # TrackerFrame (JAX arrays), None for a late frame
    """

    def __init__(self, tracker: Tracker, vision_config: Any = None):
        self.tracker = tracker
        self.state = init_state(tracker)
        self._step = _constant_step(tracker)
        self._template = np.asarray(tracker.template)  # for the front end's checks, copied once
        self.origin: float | None = None
        self.last_time: float | None = None  # seconds since `origin`, float64 on the host
        self.dropped = 0
        self._vision_config = vision_config
        self._vision_state = None
        self.last_detection = None
        self._imu_packer = ImuPacker()
        self._imu_pending: list = []

    @property
    def vision_config(self):
        """The front end's `vision.DetectorConfig` (its defaults unless given)."""
        if self._vision_config is None:
            from . import vision

            self._vision_config = vision.DetectorConfig()
        return self._vision_config

    @property
    def vision_state(self):
        """The front end's `vision.DetectorState`, carried from frame to frame."""
        if self._vision_state is None:
            from . import vision

            self._vision_state = vision.DetectorState.initial()
        return self._vision_state

    @vision_state.setter
    def vision_state(self, state) -> None:
        self._vision_state = state

    def push_markers(
        self, markers, marker_visible, floor_normal_camera, timestamp: float, imu: Any = None
    ) -> TrackerFrame | None:
        """One frame of markers (2, 3, 3), visibility (2, 3), floor normal (3,) and its timestamp; for a
        tracker with IMU, `imu`: the IMU samples that came with the frame (a `recording.ImuSamples` or a
        `(time (K,), gyro (K, 3), accel (K, 3))` tuple on the timestamps' clock; None: none came).

        Returns the frame's `TrackerFrame` (JAX arrays), or None for a frame whose timestamp is earlier
        than the last one's (it is dropped and counted in `dropped`; an equal timestamp is a zero step)."""
        timestamp = float(timestamp)
        if imu is not None and not self.tracker.imu:
            raise ValueError(
                "IMU samples given to a tracker without IMU: make it with make_tracker(..., T_camera_imu=...)"
            )
        if imu is not None and not isinstance(imu, tuple):
            imu = (imu.time, imu.gyro, imu.accel)
        if imu is not None:  # kept until a frame is stepped: a dropped frame's samples go to the next
            self._imu_pending.append(imu)
        if self.origin is None:
            self.origin = timestamp
        t = timestamp - self.origin
        if self.last_time is not None and t < self.last_time:
            self.dropped += 1
            return None
        self.last_time = t
        extra = ()
        if self.tracker.imu:
            pending, self._imu_pending = self._imu_pending, []
            if len(pending) > 1:  # a dropped frame's samples, then this frame's
                from ._imu import check_samples

                parts = [check_samples(*p) for p in pending]
                pending = [tuple(np.concatenate([p[k] for p in parts]) for k in range(3))]
            extra = self._imu_packer.pack(timestamp, *(pending[0] if pending else (None, None, None)))
        self.state, out = self._step(
            self.state, *canonical(markers, marker_visible, floor_normal_camera, t), *extra
        )
        return out

    def push_frame(self, frame) -> TrackerFrame | None:
        """One RGB-D `Frame`: the vision front end (markers and the floor normal it used, NaN while none is
        known: then the step takes the mount's), then `push_markers`. An unusable frame counts as a frame
        with no markers seen (the trunk coasts, the feet are extrapolated)."""
        from . import vision

        det, self.vision_state = vision.track_frame(
            frame, self.vision_state, self.vision_config, self._template
        )
        self.last_detection = det
        return self.push_markers(
            det.markers,
            det.marker_visible,
            det.floor_normal_camera,
            frame.timestamp,
            getattr(frame, "imu", None),
        )

    def track_frames(self, frames: Iterable) -> Iterator[tuple[Any, Any, TrackerFrame | None]]:
        """Track RGB-D `Frame`s as fast as they come, pipelined: the OpenCV front end of each frame runs
        while the jitted step of the one before is still computing (JAX dispatches it asynchronously),
        so a frame costs about the larger of the two rather than their sum on a machine with two cores
        or more. Yields `(frame, detection, TrackerFrame on the host or None for a late frame)` in
        order, the same results as `push_frame` frame by frame. It runs one frame ahead: while a frame
        is yielded, `state` and `last_detection` are already the next frame's, and a loop that stops
        early has stepped one frame more than it was given."""
        import jax

        pending = None
        for frame in frames:
            out = self.push_frame(frame)  # dispatched: its step runs during the next frame's front end
            if pending is not None:
                yield pending[0], pending[1], None if pending[2] is None else jax.device_get(pending[2])
            pending = (frame, self.last_detection, out)
        if pending is not None:
            yield pending[0], pending[1], None if pending[2] is None else jax.device_get(pending[2])
