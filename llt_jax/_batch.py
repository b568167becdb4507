"""The streaming tracker over a whole recording at once (`track_batch`), equal to stepping it frame by frame.

The same stages as the step (`stages.run_batch`): the fits and the LLT over every window vectorised, the
integration by cumulative sums, and what is sequential (the IMU fusion's filter, the heading recurrence with
the gyro, the feet, their contact lock and the leg IK) in `lax.scan`s. tests/test_tracker.py and
tests/test_imu.py check it against `tracker_step`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from ._imu import MAX_IMU_SAMPLES, pack_session_imu
from ._tracker import Tracker, TrackerFrame, check_frame, frame_of
from .stages import Extrapolate, LegIk, PlantFeet, run_batch

LEG_STAGES = (Extrapolate, PlantFeet, LegIk)
"""What `legs=False` leaves out: the trunk only."""


@functools.partial(jax.jit, static_argnames=("chunk",))
def _batch(tracker: Tracker, markers, marker_visible, normals, times, imu_samples, imu_mask, chunk: int):
    signals = {
        "markers": markers,
        "marker_visible": marker_visible,
        "floor_normal_camera": normals,
        "time": times,
    }
    if imu_samples is not None:
        signals["imu_samples"], signals["imu_mask"] = imu_samples, imu_mask
    return frame_of(tracker, run_batch(tracker.stages, signals, chunk))


def track_batch(
    tracker: Tracker,
    markers: ArrayLike,
    marker_visible: ArrayLike,
    floor_normal_camera: ArrayLike,
    timestamps: ArrayLike,
    *,
    imu: tuple[ArrayLike, ArrayLike, ArrayLike] | None = None,
    chunk: int = 256,
    legs: bool = True,
) -> TrackerFrame:
    """A whole recording at once (offline): (T, 2, 3, 3), (T, 2, 3), (T, 3) or (3,), (T,) -> `TrackerFrame`
    with a leading time axis, equal to stepping `tracker_step` through the frames.

    `imu`: `(imu_time (K,), gyro (K, 3), accel (K, 3))` on the timestamps' clock, for a tracker with IMU
    (None: no sample at all; each frame gets the samples after the previous frame, `pack_session_imu`).
    `chunk` windows go through the LLT together (memory: chunk x N x 2 x 9 floats). `legs=False` skips
    the feet, their contact lock and the leg IK (the neutral stance is returned): the trunk only."""
    markers, marker_visible, normals = check_frame(markers, marker_visible, floor_normal_camera)
    if markers.ndim != 4:
        raise ValueError(f"markers must be (T, 2, 3, 3) for a batch, got {markers.shape}")
    T = markers.shape[0]
    normals = jnp.broadcast_to(normals, (T, 3))
    times = np.asarray(timestamps, np.float64)
    if times.shape != (T,):
        raise ValueError(f"timestamps must be ({T},), got {times.shape}")
    if T and np.any(np.diff(times) < 0):
        bad = int(np.flatnonzero(np.diff(times) < 0)[0]) + 1
        raise ValueError(f"timestamps go backwards at frame {bad} ({times[bad - 1]} -> {times[bad]} s)")
    samples = mask = None
    if imu is not None and not tracker.imu:
        raise ValueError(
            "IMU samples given to a tracker without IMU: make it with make_tracker(..., T_camera_imu=...)"
        )
    if tracker.imu:
        if imu is None:
            samples = np.zeros((T, MAX_IMU_SAMPLES, 8), np.float32)
            mask = np.zeros((T, MAX_IMU_SAMPLES), bool)
        else:
            imu_time, gyro, accel = imu
            samples, mask = pack_session_imu(times, imu_time, gyro, accel)
    if not legs:
        tracker = tracker.without(*(s.name for s in tracker.stages if isinstance(s, LEG_STAGES)))
    return _batch(
        tracker,
        markers,
        marker_visible,
        normals,
        jnp.asarray(times - times[0], jnp.float32),
        samples,
        mask,
        chunk,
    )
