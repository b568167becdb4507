"""The streaming tracker over a whole recording at once (`track_batch`), equal to stepping it frame by frame.

The fits and the LLT over every window are vectorised, the integration is by cumulative sums, and what is
sequential (the IMU fusion's filter, the heading recurrence with the gyro, the feet, their contact lock and
the leg IK) runs in `lax.scan`s. tests/test_tracker.py and tests/test_imu.py check it against
`tracker_step`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

import kinematics as kin

from ._imu import MAX_IMU_SAMPLES, imu_frames
from ._tracker import (
    Tracker,
    TrackerFrame,
    _check_frame,
    _features,
    _frame_slots,
    _imu_heading,
    _imu_normal,
    _legs,
    _safe_normal,
    _slot_features,
    _trunk,
    init_state,
)
from ._trajectory import integrate_labels


def _batch_slots(tracker: Tracker, x, x_visible):
    """Every frame's window slots at the model's rate, (M, S, F), (M, S), and the last slot of each frame's
    window (T,): what stepping `_push` frame by frame writes, at global slot indices."""
    T = x.shape[0]
    if tracker.upsample == tracker.downsample:
        return x, x_visible, jnp.arange(T)
    p, q = tracker.upsample, tracker.downsample
    i = jnp.arange(T)
    first, count = _frame_slots(tracker, i)
    prev = jnp.concatenate([jnp.zeros_like(x[:1]), x[:-1]], 0)
    prev_visible = jnp.concatenate([jnp.zeros_like(x_visible[:1]), x_visible[:-1]], 0)
    cand, cand_visible = jax.vmap(functools.partial(_slot_features, tracker))(
        first, i, prev, prev_visible, x, x_visible
    )
    M = (p * (T - 1)) // q + 1
    k = jnp.arange(tracker.max_slots)
    index = jnp.where(k[None] < count[:, None], first[:, None] + k[None], M)  # M: not used, dropped
    slots = jnp.zeros((M, *x.shape[1:]), x.dtype).at[index].set(cand, mode="drop")
    slots_visible = jnp.zeros((M, *x_visible.shape[1:]), bool).at[index].set(cand_visible, mode="drop")
    return slots, slots_visible, (p * i) // q


@functools.partial(jax.jit, static_argnames=("chunk", "legs"))
def _batch(
    tracker: Tracker,
    markers,
    marker_visible,
    normals,
    times,
    imu_samples,
    imu_mask,
    chunk: int,
    legs: bool = True,
):
    n, T = tracker.window, markers.shape[0]
    normal = _safe_normal(tracker, normals)
    dt = jnp.maximum(times[1:] - times[:-1], 0.0)
    imu = None
    if tracker.imu:
        frame_dt = jnp.concatenate([jnp.zeros(1, times.dtype), dt])
        imu = imu_frames(
            imu_samples, imu_mask, frame_dt, tracker.R_waist_imu, 1.0 / tracker.fps, tracker.imu_lever
        )
        normal = _imu_normal(tracker, imu, normal)
    features, visible, fit_kind, T_camera_foot = _features(tracker, markers, marker_visible, normal)
    slots, slots_visible, ends = _batch_slots(tracker, features, visible)
    # The LLT on every frame's window (N - 1 invisible slots before the first, as the stream starts).
    pad = lambda a: jnp.concatenate([jnp.zeros((n - 1, *a.shape[1:]), a.dtype), a], 0)
    padded, padded_visible = pad(slots), pad(slots_visible)
    with_imu = tracker.imu and tracker.model_imu
    if with_imu:
        imu_slots, imu_slots_visible, _ = _batch_slots(tracker, imu.summary[:, None], imu.valid[:, None])
        padded_imu, padded_imu_valid = pad(imu_slots[:, 0]), pad(imu_slots_visible[:, 0])
    offsets = jnp.arange(n)

    def last(end):
        idx = end + offsets
        extra = {"imu": padded_imu[idx][None], "imu_valid": padded_imu_valid[idx][None]} if with_imu else {}
        return tracker.apply_fn(
            tracker.params,
            padded[idx][None],
            padded_visible[idx][None],
            last_only=True,
            **extra,
            **tracker.model_inputs(),
        )[0, -1]

    labels = jax.lax.map(last, ends, batch_size=chunk)
    omega = labels[:, 2] * tracker.model_fps
    if tracker.imu:  # the heading of `_imu_heading`, frame by frame; then the path on those headings

        def turn(carry, x):
            yaw, omega_prev, offset = carry
            d, frame_imu, theta_fps = x
            yaw, omega_t, offset = _imu_heading(tracker, frame_imu, yaw + d * omega_prev, offset, theta_fps)
            return (yaw, omega_t, offset), (yaw, omega_t)

        zero = jnp.zeros((), jnp.float32)
        frame_dt = jnp.concatenate([jnp.zeros(1, times.dtype), dt])
        _, (yaw, omega) = jax.lax.scan(turn, (zero, zero, zero), (frame_dt, imu, omega))
        c, s = jnp.cos(yaw[:-1]), jnp.sin(yaw[:-1])
        steps = dt[:, None] * jnp.stack(
            [c * labels[:-1, 0] - s * labels[:-1, 1], s * labels[:-1, 0] + c * labels[:-1, 1]], -1
        )
        position = jnp.concatenate([jnp.zeros((1, 2), steps.dtype), jnp.cumsum(steps, 0)], 0)
    else:  # frame t moves by frame t-1's estimate over tau_t - tau_{t-1}
        position, yaw = integrate_labels(jnp.stack([labels[:-1, 0], labels[:-1, 1], dt * omega[:-1]], -1), dt)
    T_world_waist = _trunk(tracker, position, yaw, normal)

    def body(carry, x):
        extrapolation, contact, q = carry
        T_cf, vis, t, T_ww = x
        extrapolation, contact, targets, q, planted, seen = _legs(
            tracker, extrapolation, contact, q, T_cf, vis, t, T_ww
        )
        return (extrapolation, contact, q), (targets, q, planted, seen)

    start = init_state(tracker)
    if legs:
        _, (targets, q, planted, seen) = jax.lax.scan(
            body,
            (start.extrapolation, start.contact, start.q),
            (T_camera_foot, visible, times, T_world_waist),
        )
    else:  # the trunk only (evaluation): the neutral stance, no IK
        targets = jnp.broadcast_to(tracker.Ts_neutral, (T, 2, 4, 4))
        q = jnp.broadcast_to(start.q, (T, *start.q.shape))
        planted = jnp.zeros((T, 2), bool)
        seen = targets
    return TrackerFrame(
        time=times,
        labels=labels,
        angular_speed=omega,
        T_world_waist=T_world_waist,
        Ts_waist_foot=targets,
        Ts_world_foot=T_world_waist[:, None] @ kin.foot_poses(tracker.skeleton, q),
        q=q,
        fit_kind=fit_kind,
        marker_visible=marker_visible,
        imu_valid=jnp.zeros(T, bool) if imu is None else imu.valid,
        contact=planted,
        Ts_waist_seen=seen,
    )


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
    markers, marker_visible, normals = _check_frame(markers, marker_visible, floor_normal_camera)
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
            from ._imu import pack_session_imu

            imu_time, gyro, accel = imu
            samples, mask = pack_session_imu(times, imu_time, gyro, accel)
    return _batch(
        tracker,
        markers,
        marker_visible,
        normals,
        jnp.asarray(times - times[0], jnp.float32),
        samples,
        mask,
        chunk,
        legs,
    )
