"""A simulated RealSense D435i IMU (a Bosch BMI055) on the waist camera: gyroscope and accelerometer.

From the camera's trajectory (the simulator's or a BVH clip's, at the frame rate) to IMU samples at the
sensor's own rates, with the errors of a consumer MEMS IMU:

1. the IMU's pose `T_world_imu = T_world_camera @ T_camera_imu` at every frame; its rotation is interpolated
   by `scipy.spatial.transform.RotationSpline` (a C2 cubic spline through every frame's rotation: the angular
   rate and acceleration are continuous, and integrating the rate gives every frame's rotation back, which
   `tests/test_imu.py` checks to 0.1 degree per minute), its position by a cubic spline;
2. the true gyro reading is the spline's angular rate in the IMU frame; the true accelerometer reading the
   specific force `R_world_imuᵀ (a_world - g)` with `g = (0, 0, -9.81)`: at rest it points up;
3. each axis is read as `(1 + scale) * true + bias(t) + white noise`: a per-session scale error and bias,
   a bias random walk, white noise of the datasheet's density times the square root of the rate;
4. samples are taken at the sensors' rates (gyro 200 Hz and accelerometer 250 Hz, the D435i's defaults, each
   with its own phase) and stamped with a little timestamp jitter; like librealsense's
   `unite_imu_method = linear_interpolation` (what realsense-ros publishes), the accelerometer is then
   linearly interpolated to the gyro's timestamps, so that one sample holds both (DESIGN.md: `imu_time`,
   `gyro`, `accel`).

`rest_until` makes the IMU read "at rest" before a time (a standing start prepended to a clip: the pose is
held, so the true rate and acceleration are zero there, whatever the spline would make of the jump).

Defaults (`ImuConfig`) and where they come from are in docs/simulator.md, "IMU".
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

GRAVITY = 9.81
"""m/s². DESIGN.md: at rest the accelerometer reads +9.81 along the up axis."""

D435I_T_CAMERA_IMU = np.array(
    [
        [1.0, 0.0, 0.0, 0.0302],
        [0.0, 1.0, 0.0, -0.0074],
        [0.0, 0.0, 1.0, -0.0160],
        [0.0, 0.0, 0.0, 1.0],
    ],
    np.float32,
)
"""The IMU's pose in the depth camera's frame on a D435i: the inverse of the extrinsic from depth to accel
that `rs-enumerate-devices -c` reports (which maps depth points into the accelerometer's frame: translation
about (-0.0302, 0.0074, 0.0160) m, no rotation; librealsense gives motion data in axes aligned with the
depth camera's)."""


@dataclasses.dataclass(frozen=True)
class ImuConfig:
    """The simulated IMU's rates and errors (per axis; BMI055 datasheet figures where it gives them)."""

    gyro_hz: float = 200.0
    accel_hz: float = 250.0
    gyro_noise: float = math.radians(0.014)
    """rad/s/√Hz (BMI055: 0.014 °/s/√Hz)."""
    accel_noise: float = 150e-6 * GRAVITY
    """m/s²/√Hz (BMI055: 150 µg/√Hz)."""
    gyro_bias: float = math.radians(0.3)
    """Std of the per-session gyro bias, rad/s (BMI055: zero-rate offset up to ±1 °/s before calibration)."""
    accel_bias: float = 0.05
    """Std of the per-session accelerometer bias, m/s² (about 5 mg; BMI055: up to ±70 mg uncalibrated)."""
    gyro_bias_walk: float = 5e-6
    """Gyro bias random walk, rad/s per √s."""
    accel_bias_walk: float = 1e-4
    """Accelerometer bias random walk, m/s² per √s."""
    scale: float = 0.005
    """Std of the per-axis scale error (0.5 %)."""
    jitter_s: float = 2e-4
    """Std of the timestamp jitter, seconds."""

    @classmethod
    def ideal(cls, **changes) -> ImuConfig:
        """No errors at all (the rates kept): the true angular rate and specific force."""
        zero = dict(
            gyro_noise=0.0,
            accel_noise=0.0,
            gyro_bias=0.0,
            accel_bias=0.0,
            gyro_bias_walk=0.0,
            accel_bias_walk=0.0,
            scale=0.0,
            jitter_s=0.0,
        )
        return dataclasses.replace(cls(), **{**zero, **changes})


def _sample_times(t0: float, t1: float, hz: float, rng: np.random.Generator) -> np.ndarray:
    """Regular sample times at `hz` inside [t0, t1], with a random phase."""
    step = 1.0 / hz
    start = t0 + rng.uniform(0.0, step)
    return start + step * np.arange(max(int(math.floor((t1 - start) / step)) + 1, 0))


def _errors(
    true: np.ndarray, times: np.ndarray, noise: float, bias: float, walk: float, scale: float, hz: float, rng
) -> np.ndarray:
    """`(1 + scale) * true + bias(t) + white noise` per axis (K, 3)."""
    k = true.shape[0]
    gain = 1.0 + scale * rng.standard_normal(3)
    dt = np.diff(times, prepend=times[:1])
    drift = np.cumsum(walk * np.sqrt(dt)[:, None] * rng.standard_normal((k, 3)), axis=0)
    offset = bias * rng.standard_normal(3) + drift
    return true * gain + offset + noise * math.sqrt(hz) * rng.standard_normal((k, 3))


def simulate_imu(
    T_world_camera: np.ndarray,
    times: np.ndarray,
    rng: np.random.Generator,
    config: ImuConfig | None = None,
    T_camera_imu: np.ndarray | None = None,
    rest_until: float | None = None,
) -> dict[str, np.ndarray]:
    """IMU samples of a camera moving along `T_world_camera` (T, 4, 4) at frame `times` (T,) seconds.

    Returns the session's IMU arrays: `imu_time` (K,) float64 (the gyro's timestamps, inside the frames'
    time span), `gyro` (K, 3) float32 rad/s and `accel` (K, 3) float32 m/s² in the IMU frame, and
    `T_camera_imu` (4, 4) float32 (the D435i's by default).
    """
    from scipy.interpolate import CubicSpline
    from scipy.spatial.transform import Rotation, RotationSpline

    config = ImuConfig() if config is None else config
    T_camera_imu = D435I_T_CAMERA_IMU if T_camera_imu is None else np.asarray(T_camera_imu, np.float32)
    T = np.asarray(T_world_camera, np.float64) @ T_camera_imu.astype(np.float64)
    times = np.asarray(times, np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or times.shape != T.shape[:1] or len(times) < 2:
        raise ValueError(
            f"simulate_imu: poses (T, 4, 4) and times (T,) with T >= 2, got {T.shape}, {times.shape}"
        )
    rotations = Rotation.from_matrix(T[:, :3, :3])
    spin = RotationSpline(times, rotations)
    path = CubicSpline(times, T[:, :3, 3], axis=0)

    def true_values(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rate = spin(t, 1)  # (K, 3) in the body (IMU) frame
        R = spin(t).as_matrix()  # (K, 3, 3) IMU to world
        force_world = path(t, 2) + np.array([0.0, 0.0, GRAVITY])
        if rest_until is not None:
            rest = t < rest_until
            rate = np.where(rest[:, None], 0.0, rate)
            force_world = np.where(rest[:, None], [0.0, 0.0, GRAVITY], force_world)
            R = np.where(rest[:, None, None], spin(np.asarray([rest_until]))[0].as_matrix()[None], R)
        return rate, np.einsum("kji,kj->ki", R, force_world)

    t_gyro = _sample_times(times[0], times[-1], config.gyro_hz, rng)
    t_accel = _sample_times(times[0], times[-1], config.accel_hz, rng)
    gyro_true, _ = true_values(t_gyro)
    _, accel_true = true_values(t_accel)
    c = config
    gyro = _errors(gyro_true, t_gyro, c.gyro_noise, c.gyro_bias, c.gyro_bias_walk, c.scale, c.gyro_hz, rng)
    accel = _errors(
        accel_true, t_accel, c.accel_noise, c.accel_bias, c.accel_bias_walk, c.scale, c.accel_hz, rng
    )
    # The timestamps the driver stamps (jittered, still in order), then the accelerometer at the gyro's.
    stamp_gyro = np.sort(t_gyro + c.jitter_s * rng.standard_normal(t_gyro.shape))
    stamp_accel = np.sort(t_accel + c.jitter_s * rng.standard_normal(t_accel.shape))
    accel_at_gyro = np.stack([np.interp(stamp_gyro, stamp_accel, accel[:, i]) for i in range(3)], -1)
    inside = (stamp_gyro >= times[0]) & (stamp_gyro <= times[-1])
    return {
        "imu_time": stamp_gyro[inside],
        "gyro": gyro[inside].astype(np.float32),
        "accel": accel_at_gyro[inside].astype(np.float32),
        "T_camera_imu": np.asarray(T_camera_imu, np.float32),
    }
