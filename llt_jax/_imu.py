"""IMU fusion for the streaming tracker: gravity, the gyro's yaw and its bias, and the LLT's IMU summary.

A RealSense D435i carries a BMI055 IMU on the camera's board (`T_camera_imu`, DESIGN.md "Data contracts").
Per frame the tracker gets the IMU samples since the previous frame as a fixed-size, masked array
(`MAX_IMU_SAMPLES` rows, built on the host: `ImuPacker.pack` live, `pack_session_imu` for a whole session,
merging samples in order where more arrive), and `imu_step` (pure; the tracker's `stages.ImuFusion`)
does, per frame:

1. **bias**: the gyro is read as still when the frame's samples barely vary about their still run's mean
   and the accelerometer reads about 1 g; a run of still frames longer than `STILL_FRAMES` is averaged
   into the bias (a running mean, capped at `BIAS_MEMORY_S` of samples): the wearer's still standing
   start gives it, and later standstills refine it where they agree with it (`BIAS_AGREE`: a slow bias
   walk), not where the wearer slowly turns while standing;
2. **gravity**: a complementary filter. Up in the IMU frame is the direction of the mean specific force,
   weighted down with time constant `GRAVITY_TAU_S` and turned with the bias-corrected gyro as the body
   turns, after taking away the IMU's acceleration about the waist (the camera's boom swings with the
   pelvis's yaw sway: its tangential and centripetal acceleration, from the gyro and `imu_lever`); the
   walk's own accelerations average out over the strides. It replaces the camera's
   floor-normal guess in the foot fits and the trunk's roll and pitch;
3. **yaw**: the rate at which the bias-corrected gyro turns the waist's forward axis about up
   (`heading_rate`: the labels' heading is that axis's azimuth), integrated over the samples
   (trapezoids): the heading's change between frames; and the rate extrapolated half a frame ahead from a line fitted to the
   frame's samples: the estimate of the turn to the next frame (what the LLT's theta estimates);
4. **summary** (`N_IMU` numbers, the LLT's IMU input stream): in the heading frame of the waist (z up,
   x the waist's forward on the floor) the mean bias-corrected rates about x, y and z, the heading rate
   half a frame ahead (3.), and the mean specific force along x, y and z minus g.

A frame whose newest sample is older than `STALE_S` (or with no sample, or before gravity is known) is
not valid: the tracker falls back to vision only for it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

GRAVITY = 9.81
MAX_IMU_SAMPLES = 16
"""Rows of the per-frame IMU array: a D435i's 200 Hz gyro gives 7 per frame at 30 fps, 14 at 15 fps."""
IMU_COLUMNS = 8
"""Per sample: dt since the previous sample, time relative to the frame, gyro (3), accel (3)."""
N_IMU = 7
"""The LLT's per-frame IMU summary: the mean rates about the heading frame's x, y, z, the heading rate half a
frame ahead, and the specific force along x, y, z minus gravity, scaled (`SUMMARY_SCALE`)."""
STILL_RATE = 0.004
"""rad/s: a still frame's mean stays this close to its still run's mean (the first frame of a run: to a
slow average of the frame means), and its samples within three times this of the frame's mean."""
STILL_ACCEL = 0.3
"""m/s²: ... and the specific force's norm this close to g."""
STILL_FRAMES = 12
"""Still frames in a row before the run counts toward the bias (a turn's reversal is still for a moment)."""
BIAS_MEMORY_S = 60.0
BIAS_AGREE = 0.0015
"""rad/s: a later still run refines the bias only where its mean is this close to the estimate."""
GRAVITY_TAU_S = 10.0
STALE_S = 0.1
SUMMARY_SCALE = np.array([1.0, 1.0, 1.0, 1.0, 0.25, 0.25, 0.25], np.float32)


class ImuState(NamedTuple):
    """The fusion's state from frame to frame (a pytree of fixed shapes)."""

    up: Array
    """Shape: (3,). Unit up direction in the IMU frame (gravity's opposite)."""
    bias: Array
    """Shape: (3,). Gyro bias estimate, rad/s."""
    bias_weight: Array
    """Shape: (). Samples behind the bias estimate (capped)."""
    run_sum: Array
    """Shape: (3,). Sum of the gyro samples of the current still run."""
    run_count: Array
    """Shape: (). Samples in the current still run."""
    run_frames: Array
    """Shape: () int32. Frames in the current still run."""
    slow_rate: Array
    """Shape: (3,). Slow average of the frames' mean gyro readings."""
    rate: Array
    """Shape: (3,). The newest sample's gyro reading (trapezoid integration)."""
    yaw: Array
    """Shape: (). The gyro's heading at the newest sample (radians, unwrapped)."""
    age: Array
    """Shape: (). Seconds from the newest sample to the last frame."""
    ready: Array
    """Shape: () bool. Gravity is known (a frame with samples has been seen)."""
    force_sum: Array
    """Shape: (3,). The time-weighted sum of specific force behind `up` (IMU frame)."""


class ImuFrame(NamedTuple):
    """What `imu_step` gives the tracker for one frame."""

    valid: Array
    """Shape: () bool."""
    up: Array
    """Shape: (3,). Up in the IMU frame after this frame."""
    yaw: Array
    """Shape: (). The gyro's heading at the frame's time."""
    rate_ahead: Array
    """Shape: (). The yaw rate extrapolated to half a frame after this one (rad/s)."""
    summary: Array
    """Shape: (N_IMU,). The LLT's IMU input, scaled (`SUMMARY_SCALE`)."""


def init_imu() -> ImuState:
    z3 = jnp.zeros(3, jnp.float32)
    return ImuState(
        up=jnp.array([0.0, 0.0, 1.0], jnp.float32),
        bias=z3,
        bias_weight=jnp.zeros((), jnp.float32),
        run_sum=z3,
        run_count=jnp.zeros((), jnp.float32),
        run_frames=jnp.zeros((), jnp.int32),
        slow_rate=z3,
        rate=z3,
        yaw=jnp.zeros((), jnp.float32),
        age=jnp.zeros((), jnp.float32),
        ready=jnp.zeros((), bool),
        force_sum=jnp.zeros(3, jnp.float32),
    )


def _normalize(v: Array) -> Array:
    return v / jnp.maximum(jnp.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def heading_axes(up: Array, R_waist_imu: Array) -> Array:
    """(3, 3) rows x, y, z of the waist's heading frame in IMU coordinates: z up, x the waist's forward
    projected on the floor. `R_waist_imu` maps IMU to waist coordinates: its row 0 is the waist's x axis."""
    forward = R_waist_imu[0]
    x = _normalize(forward - jnp.dot(forward, up) * up)
    return jnp.stack([x, jnp.cross(up, x), up])


def heading_rate(omega: Array, up: Array, forward: Array) -> Array:
    """The rate (rad/s) at which the azimuth of the body axis `forward` (its projection on the floor)
    turns about `up` under the angular velocity omega (..., 3), all in IMU coordinates: the labels'
    heading is the waist x axis's azimuth, which a tilted body turns at a rate other than omega . up."""
    x_h = forward - jnp.dot(forward, up) * up
    x_dot = jnp.cross(omega, jnp.broadcast_to(forward, omega.shape))
    return jnp.cross(jnp.broadcast_to(x_h, omega.shape), x_dot) @ up / jnp.maximum(jnp.dot(x_h, x_h), 1e-6)


def imu_step(
    state: ImuState,
    samples: Array,
    mask: Array,
    frame_dt: Array,
    R_waist_imu: Array,
    nominal_dt: Array,
    lever: Array,
) -> tuple[ImuState, ImuFrame]:
    """One frame of fusion. samples (M, 8) (`ImuPacker.pack`), mask (M,) bool, `frame_dt` the time since the
    previous frame (0 for the first), `R_waist_imu` (3, 3) from IMU to waist coordinates
    (`(T_waist_camera @ T_camera_imu)[:3, :3]`), `nominal_dt` 1 / fps, `lever` (3,) the IMU's position
    relative to the waist's origin in IMU axes (`imu_lever`)."""
    # rows not valid, or not finite, are missing: zeroed, so nothing of theirs reaches the state
    mask = mask & jnp.all(jnp.isfinite(samples), axis=-1)
    samples = jnp.where(mask[:, None], samples, 0.0)
    m = mask.astype(jnp.float32)
    count = jnp.sum(m)
    has = count > 0
    dt, t_rel, gyro, accel = samples[:, 0], samples[:, 1], samples[:, 2:5], samples[:, 5:8]
    dt = dt * m
    mean = lambda x: jnp.sum(x * m[:, None], 0) / jnp.maximum(count, 1.0)
    gyro_mean, accel_mean = mean(gyro), mean(accel)

    # 1. still frames and the bias
    spread = jnp.max(jnp.where(mask[:, None], jnp.abs(gyro - gyro_mean[None]), 0.0))
    g_norm = jnp.linalg.norm(accel, axis=-1)
    accel_ok = jnp.all(jnp.where(mask, jnp.abs(g_norm - GRAVITY) < STILL_ACCEL, True))
    # steady: the frame's mean near the still run's so far (the slow average's for a run's first frame)
    reference = jnp.where(
        state.run_count > 0, state.run_sum / jnp.maximum(state.run_count, 1.0), state.slow_rate
    )
    steady = jnp.max(jnp.abs(gyro_mean - reference)) < STILL_RATE
    still = has & (spread < 3 * STILL_RATE) & accel_ok & steady & state.ready
    run_sum = jnp.where(still, state.run_sum + jnp.sum(gyro * m[:, None], 0), 0.0)
    run_count = jnp.where(still, state.run_count + count, 0.0)
    run_frames = jnp.where(still, state.run_frames + 1, 0)
    # The first still run sets the bias; a later one refines it only where it agrees (a slow bias walk),
    # not where it differs by more than BIAS_AGREE (the wearer slowly turning while standing).
    run_mean = run_sum / jnp.maximum(run_count, 1.0)
    agrees = (state.bias_weight == 0) | (jnp.max(jnp.abs(run_mean - state.bias)) < BIAS_AGREE)
    counts = (run_frames >= STILL_FRAMES) & agrees
    # A run that reaches STILL_FRAMES adds all its samples; later still frames add theirs.
    added_sum = jnp.where(run_frames == STILL_FRAMES, run_sum, jnp.sum(gyro * m[:, None], 0))
    added = jnp.where(run_frames == STILL_FRAMES, run_count, count)
    cap = BIAS_MEMORY_S / jnp.maximum(nominal_dt, 1e-3) * jnp.maximum(count, 1.0)
    weight = jnp.where(counts, jnp.minimum(state.bias_weight + added, cap), state.bias_weight)
    bias = jnp.where(
        counts,
        state.bias + (added_sum - added * state.bias) / jnp.maximum(weight, 1.0),
        state.bias,
    )
    slow = jnp.where(
        has,
        jnp.where(state.ready, state.slow_rate + 0.3 * (gyro_mean - state.slow_rate), gyro_mean),
        state.slow_rate,
    )

    # 2. gravity: the mean specific force in the IMU frame, weighted down with time constant GRAVITY_TAU_S
    # and turned with the corrected gyro (a world-fixed vector turns by -omega in the body); the IMU's
    # acceleration about the waist (tangential and centripetal, `lever`) taken away first: a belt
    # camera's boom swings with the pelvis's yaw sway.
    w = (gyro - bias[None]) * m[:, None]
    angle = jnp.sum(w * dt[:, None], 0)
    previous = jnp.concatenate([(state.rate - bias)[None], gyro[:-1] - bias[None]], 0)
    spin_up = jnp.where(
        (dt > 1e-6)[:, None], (gyro - bias[None] - previous) / jnp.maximum(dt, 1e-6)[:, None], 0.0
    )
    spin_up = jnp.where(state.ready, spin_up, 0.0)
    arm = jnp.broadcast_to(lever, w.shape)
    about_waist = jnp.cross(spin_up, arm) + jnp.cross(w, jnp.cross(w, arm))
    force = jnp.sum((accel - about_waist) * (m * dt)[:, None], 0)
    span = jnp.sum(dt)
    turned = state.force_sum - jnp.cross(angle, state.force_sum)
    first = jnp.where(state.ready, 0.0, 1.0)  # the first frame's samples have no dt yet: their mean
    force_sum = jnp.exp(-span / GRAVITY_TAU_S) * turned + force + first * accel_mean * nominal_dt
    force_sum = jnp.where(has, force_sum, state.force_sum)
    up = jnp.where(jnp.linalg.norm(force_sum) > 1e-6, _normalize(force_sum), state.up)

    # 3. yaw: trapezoids over the samples (the first uses the previous frame's newest rate)
    forward = R_waist_imu[0]
    rates = heading_rate(w, up, forward)  # (M,)
    prev_rates = jnp.concatenate([heading_rate((state.rate - bias)[None], up, forward), rates[:-1]])
    yaw_gain = jnp.sum(0.5 * (rates + prev_rates) * dt * jnp.where(state.ready, 1.0, 0.0))
    last = jnp.maximum(jnp.sum(mask.astype(jnp.int32)) - 1, 0)  # the rows in use come first (`ImuPacker`)
    new_rate = jnp.where(has, gyro[last], state.rate)
    yaw = state.yaw + jnp.where(has, yaw_gain, 0.0)
    age = jnp.where(has, -t_rel[last], state.age + frame_dt)
    rate_now = heading_rate((new_rate - bias)[None], up, forward)[0]
    frame_yaw = yaw + rate_now * age  # the heading at the frame's time
    # the rate half a frame ahead, from a line through the frame's samples
    t_mean = jnp.sum(t_rel * m) / jnp.maximum(count, 1.0)
    r_mean = jnp.sum(rates * m) / jnp.maximum(count, 1.0)
    var = jnp.sum(jnp.square(t_rel - t_mean) * m)
    slope = jnp.where(
        count >= 3, jnp.sum((t_rel - t_mean) * (rates - r_mean) * m) / jnp.maximum(var, 1e-12), 0.0
    )
    rate_ahead = jnp.where(has, r_mean + slope * (0.5 * nominal_dt - t_mean), rate_now)

    # 4. the LLT's summary in the waist's heading frame
    axes = heading_axes(up, R_waist_imu)
    mean_rate = axes @ mean(gyro - bias[None])
    force = axes @ accel_mean - jnp.array([0.0, 0.0, GRAVITY])
    summary = jnp.concatenate([mean_rate, rate_ahead[None], force]) * jnp.asarray(SUMMARY_SCALE)
    ready = state.ready | has
    valid = ready & (age <= STALE_S) & has
    new_state = ImuState(
        up=up,
        bias=bias,
        bias_weight=weight,
        run_sum=run_sum,
        run_count=run_count,
        run_frames=run_frames,
        slow_rate=slow,
        rate=new_rate,
        yaw=yaw,
        age=age,
        ready=ready,
        force_sum=force_sum,
    )
    frame = ImuFrame(
        valid=valid,
        up=up,
        yaw=frame_yaw,
        rate_ahead=rate_ahead,
        summary=jnp.where(valid, summary, 0.0),
    )
    return new_state, frame


def imu_lever(T_waist_camera, T_camera_imu) -> np.ndarray:
    """(3,) float32: the IMU's position relative to the waist's origin, in IMU axes."""
    T = np.asarray(T_waist_camera, np.float64) @ np.asarray(T_camera_imu, np.float64)
    return (T[:3, :3].T @ T[:3, 3]).astype(np.float32)


def imu_frames(
    samples: Array, mask: Array, frame_dt: Array, R_waist_imu: Array, nominal_dt: Array, lever: Array
) -> ImuFrame:
    """`imu_step` over a whole recording: samples (T, M, 8), mask (T, M), frame_dt (T,) -> `ImuFrame`
    with a leading time axis (a `lax.scan`: the same numbers as stepping)."""

    def body(state, x):
        s, k, d = x
        return imu_step(state, s, k, d, R_waist_imu, nominal_dt, lever)

    _, out = jax.lax.scan(body, init_imu(), (samples, mask, frame_dt))
    return out


class ImuPacker:
    """Host side: the IMU samples of each frame as the step's fixed-size array (float64 arithmetic).

    `pack(frame_time, imu_time, gyro, accel)` takes the samples that arrived with a frame (times on the
    frames' clock) and returns `(samples (M, 8) float32, mask (M,) bool)`; samples not after the last
    one packed, or not finite, are ignored. More than M samples are merged in order into M (the gyro's
    rates weighted by their time steps, the accelerometer's plain means), each stamped with its group's
    last time. Rows in use come first, as `imu_step` expects."""

    def __init__(self, max_samples: int = MAX_IMU_SAMPLES):
        self.max_samples = max_samples
        self.last_time: float | None = None

    def pack(self, frame_time: float, imu_time, gyro, accel) -> tuple[np.ndarray, np.ndarray]:
        out = np.zeros((self.max_samples, IMU_COLUMNS), np.float32)
        mask = np.zeros(self.max_samples, bool)
        if imu_time is None:
            return out, mask
        t, g, a = check_samples(imu_time, gyro, accel)
        keep = np.isfinite(t) & np.all(np.isfinite(g), -1) & np.all(np.isfinite(a), -1)
        if self.last_time is not None:
            keep &= t > self.last_time
        t, g, a = t[keep], g[keep], a[keep]
        if t.size == 0:
            return out, mask
        order = np.argsort(t, kind="stable")
        t, g, a = t[order], g[order], a[order]
        previous = t[0] if self.last_time is None else self.last_time
        dt = np.diff(t, prepend=previous)
        if t.size > self.max_samples:  # merge into M groups, in order
            groups = np.array_split(np.arange(t.size), self.max_samples)
            w = [np.maximum(dt[i], 1e-9) for i in groups]
            g = np.stack([np.average(g[i], axis=0, weights=wi) for i, wi in zip(groups, w, strict=True)])
            a = np.stack([a[i].mean(0) for i in groups])
            dt = np.array([dt[i].sum() for i in groups])
            t = np.array([t[i[-1]] for i in groups])
        k = t.size
        out[:k, 0] = dt
        out[:k, 1] = t - float(frame_time)
        out[:k, 2:5] = g
        out[:k, 5:8] = a
        mask[:k] = True
        self.last_time = float(t[-1])
        return out, mask


def check_samples(imu_time, gyro, accel, where: str = "IMU samples") -> tuple[np.ndarray, ...]:
    """`imu_time` (K,), `gyro` and `accel` (K, 3) as float64 arrays, or ValueError saying what is wrong."""
    try:
        t = np.asarray(imu_time, np.float64).reshape(-1)
        g, a = np.asarray(gyro, np.float64), np.asarray(accel, np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{where}: imu_time, gyro and accel must be numbers ({err})") from None
    k = t.shape[0]
    for name, x in (("gyro", g), ("accel", a)):
        if x.shape != (k, 3):
            raise ValueError(f"{where}: {name} must be (K, 3) for K = {k} timestamps, got shape {x.shape}")
    return t, g, a


def pack_session_imu(
    frame_times, imu_time, gyro, accel, max_samples: int = MAX_IMU_SAMPLES
) -> tuple[np.ndarray, np.ndarray]:
    """A whole recording's IMU as (T, M, 8), (T, M): frame i gets the samples in (t_{i-1}, t_i] (the first
    frame every sample up to its time), packed as `ImuPacker` packs them for a stream."""
    frame_times = np.asarray(frame_times, np.float64)
    imu_time, gyro, accel = check_samples(imu_time, gyro, accel)
    if imu_time.size > 1 and np.any(np.diff(imu_time) < 0):
        bad = int(np.flatnonzero(np.diff(imu_time) < 0)[0]) + 1
        raise ValueError(f"IMU samples: imu_time goes backwards at sample {bad}")
    ends = np.searchsorted(imu_time, frame_times, side="right")
    starts = np.concatenate([[0], ends[:-1]])
    packer = ImuPacker(max_samples)
    out = np.zeros((len(frame_times), max_samples, IMU_COLUMNS), np.float32)
    mask = np.zeros((len(frame_times), max_samples), bool)
    for i, (a, b) in enumerate(zip(starts, ends, strict=True)):
        if b > a:
            out[i], mask[i] = packer.pack(frame_times[i], imu_time[a:b], gyro[a:b], accel[a:b])
    return out, mask
