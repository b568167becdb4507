"""What the waist camera sees: a RealSense-like depth camera rigid on the waist, looking down at the shoes.

This module knows nothing about how the body moves. It takes poses (any `Motion`-like object with
`T_world_waist` (T, 4, 4), `T_world_foot` (T, 2, 4, 4), `legs_world` (T, 2, 3, 3) = hip, knee, ankle per
leg, and `fps`) and returns what the camera would report: marker positions in the camera frame, which of
them were found, and the IMU floor normal. The procedural walker (`training.sim.simulator`) and real motion
capture (BVH import, `training.data.bvh`) both go through `observe`. The camera itself (rig, mount,
intrinsics, projection) is `llt_jax._camera`, the marker layout (template, normals) `llt_jax._markers`;
this module adds what varies per session and what the sensor gets wrong.

Public API:

- `sample_rig(rng, base=None, pitch_down_deg, forward, roll_deg) -> CameraRig`: per-session jitter of the
  mount (`llt_jax.DEFAULT_MOUNT` by default) in pitch/roll/yaw (a few degrees), offset (centimetres) and
  intrinsics (about 1 %).
- `segment_distance(p0, p1, q0, q1)` and `leg_occlusion(markers_camera, legs_camera, thigh_radius,
  shank_radius)`: which markers a thigh or shank hides from the camera.
- `ObservationNoise(...)`: frozen dataclass of the visibility and noise model parameters.
- `observe(motion, template, rig, rng, noise=None) -> Observation(markers (T, 2, 3, 3) float32,
  marker_visible (T, 2, 3) bool, floor_normal_camera (T, 3) float32, markers_ideal (T, 2, 3, 3) float32,
  in_view (T, 2, 3) bool)`. Invisible markers hold zeros in `markers`.

Batching: numpy, vectorised over frames (no per-frame Python loop); float64 inside, float32 out.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple, Protocol

import numpy as np

from kinematics.geometry_np import invert_transform
from llt_jax.camera import DEFAULT_MOUNT, CameraRig, Intrinsics, mount_transform
from llt_jax.markers import (
    DEFAULT_LAYOUT,
    MARKERS_SHAPE,
    N_FEET,
    N_MARKERS_TOTAL,
    VISIBLE_SHAPE,
    MarkerLayout,
    marker_normals,
    shape_text,
)

THIGH_RADIUS_M = 0.08
SHANK_RADIUS_M = 0.055
"""The leg capsules of the occlusion model (and of the renderer's trousers): anthropometric means for
adults, a mid-thigh circumference near 50 cm and a calf near 37 cm tapering to about 22 cm at the ankle,
in trousers. Thinner legs than these made every visibility figure optimistic."""


class PosesLike(Protocol):
    """Anything with the poses `observe` needs: `training.sim.simulator.Motion` or a BVH-built one."""

    T_world_waist: np.ndarray  # (T, 4, 4)
    T_world_foot: np.ndarray  # (T, 2, 4, 4)
    legs_world: np.ndarray | None  # (T, 2, 3, 3) hip, knee, ankle per leg, or None (no leg occlusion)
    fps: float


def sample_rig(
    rng: np.random.Generator,
    base: CameraRig | None = None,
    pitch_down_deg: float = DEFAULT_MOUNT.pitch_down_deg,
    forward: float = DEFAULT_MOUNT.forward_m,
    roll_deg: float = DEFAULT_MOUNT.roll_deg,
) -> CameraRig:
    """A rig for one session: the mount and the intrinsics jittered around the default.

    Mount: pitch +-4 degrees, roll and yaw +-2 degrees, forward offset +-2 cm, lateral +-1 cm, height
    +-2 cm (uniform). Intrinsics: focal lengths +-1.5 %, principal point +-6 px. `base` supplies the image
    size, depth range and nominal focal lengths (D435-like default).
    """
    base = CameraRig.default() if base is None else base
    T = mount_transform(
        pitch_down_deg=pitch_down_deg + rng.uniform(-4.0, 4.0),
        forward=forward + rng.uniform(-0.02, 0.02),
        lateral=rng.uniform(-0.01, 0.01),
        height=rng.uniform(-0.02, 0.02),
        roll_deg=roll_deg + rng.uniform(-2.0, 2.0),
        yaw_deg=rng.uniform(-2.0, 2.0),
    )
    k = base.pinhole
    scale = 1.0 + rng.uniform(-0.015, 0.015)
    intrinsics = Intrinsics(k.fx * scale, k.fy * scale, k.cx + rng.uniform(-6, 6), k.cy + rng.uniform(-6, 6))
    intrinsics = intrinsics.as_array()
    return CameraRig(intrinsics, base.image_size.copy(), base.depth_range.copy(), T)


@dataclasses.dataclass(frozen=True)
class ObservationNoise:
    """The visibility and noise model. Defaults are RealSense D435-like at 640x480 (see docs/simulator.md).

    Visibility: `min_facing_cos` (cosine between a marker's normal and the direction to the camera below
    which it is on the far side of the shoe); `thigh_radius`, `shank_radius` (m, leg capsules);
    `dropout` (independent per-marker misses); `burst_rate_hz`, `burst_mean_frames` (per-foot loss bursts:
    lighting, the colour threshold failing); `global_burst_rate_hz` (both feet at once); `exposure_s`,
    `blur_free_px`, `blur_scale_px`, `blur_max_drop` (motion blur: drop probability grows with the
    marker's image motion during the exposure).
    Noise: `pixel_sigma` (px, blob centroid); `depth_sigma_at_1m` (m; sigma = this * z**2, stereo
    quantisation); `depth_sigma_floor` (m); `depth_outlier_prob`, `depth_outlier_sigma` (flying pixels
    at blob edges); `imu_sigma_deg`, `imu_bias_deg` (floor normal noise, per frame and per session).
    """

    min_facing_cos: float = 0.1
    thigh_radius: float = THIGH_RADIUS_M
    shank_radius: float = SHANK_RADIUS_M
    dropout: float = 0.03
    burst_rate_hz: float = 0.12
    burst_mean_frames: float = 5.0
    global_burst_rate_hz: float = 0.03
    exposure_s: float = 0.010
    blur_free_px: float = 6.0
    blur_scale_px: float = 80.0
    blur_max_drop: float = 0.5
    pixel_sigma: float = 0.5
    depth_sigma_at_1m: float = 0.003
    depth_sigma_floor: float = 0.0005
    depth_outlier_prob: float = 0.005
    depth_outlier_sigma: float = 0.03
    imu_sigma_deg: float = 0.2
    imu_bias_deg: float = 0.3

    @staticmethod
    def ideal() -> ObservationNoise:
        """Geometry only: no noise, no random losses (visibility from view, depth, facing, occlusion)."""
        return ObservationNoise(
            dropout=0.0,
            burst_rate_hz=0.0,
            global_burst_rate_hz=0.0,
            blur_max_drop=0.0,
            pixel_sigma=0.0,
            depth_sigma_at_1m=0.0,
            depth_sigma_floor=0.0,
            depth_outlier_prob=0.0,
            imu_sigma_deg=0.0,
            imu_bias_deg=0.0,
        )


class Observation(NamedTuple):
    """What the camera reports, per frame.

    markers (T, 2, 3, 3) float32, camera frame, noisy, zeros where invisible; marker_visible (T, 2, 3)
    bool; floor_normal_camera (T, 3) float32 unit up vector in the camera frame (IMU); markers_ideal
    (T, 2, 3, 3) float32, exact marker positions; in_view (T, 2, 3) bool, visibility from geometry
    alone (image, depth range, facing, leg occlusion) before random losses.
    """

    markers: np.ndarray
    marker_visible: np.ndarray
    floor_normal_camera: np.ndarray
    markers_ideal: np.ndarray
    in_view: np.ndarray


def segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Shortest distance between segments [p0, p1] and [q0, q1]; broadcasts over leading axes (..., 3).

    Ericson, Real-Time Collision Detection, 5.1.9 (clamped closest points).
    """
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = np.sum(d1 * d1, -1)
    e = np.sum(d2 * d2, -1)
    b = np.sum(d1 * d2, -1)
    c = np.sum(d1 * r, -1)
    f = np.sum(d2 * r, -1)
    a_safe = np.maximum(a, 1e-12)
    e_safe = np.maximum(e, 1e-12)
    denom = a * e - b * b
    s = np.where(denom > 1e-12, np.clip((b * f - c * e) / np.maximum(denom, 1e-12), 0.0, 1.0), 0.0)
    t = (b * s + f) / e_safe
    s = np.where(
        t < 0.0, np.clip(-c / a_safe, 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / a_safe, 0.0, 1.0), s)
    )
    t = np.clip(t, 0.0, 1.0)
    diff = (p0 + d1 * s[..., None]) - (q0 + d2 * t[..., None])
    return np.linalg.norm(diff, axis=-1)


def leg_occlusion(
    markers_camera: np.ndarray,
    legs_camera: np.ndarray,
    thigh_radius: float,
    shank_radius: float,
) -> np.ndarray:
    """Which markers are hidden behind a leg, seen from the camera origin.

    markers_camera (T, 2, 3, 3); legs_camera (T, 2, 3, 3) hip, knee, ankle per leg, camera frame.
    A marker is hidden when the line of sight from the optical centre to it passes through a capsule
    (thigh: hip-knee, shank: knee-ankle) of either leg. The last 1.5 cm before the marker are not tested
    and the shank stops 4 cm above the ankle, so a marker on the shoe is not hidden by the leg it is on
    merely by sitting next to it (the shoe's own surface is handled by the facing test).
    Returns (T, 2, 3) bool, True = occluded.
    """
    T = markers_camera.shape[0]
    m = markers_camera.reshape(T, N_MARKERS_TOTAL, 1, 3)
    dist = np.linalg.norm(m, axis=-1, keepdims=True)
    m_end = m * np.maximum(dist - 0.015, 0.0) / np.maximum(dist, 1e-9)
    hip, knee, ankle = legs_camera[:, :, 0], legs_camera[:, :, 1], legs_camera[:, :, 2]
    shank_dir = knee - ankle
    shank_len = np.linalg.norm(shank_dir, axis=-1, keepdims=True)
    ankle_top = ankle + shank_dir * np.minimum(0.04 / np.maximum(shank_len, 1e-9), 0.5)
    starts = np.concatenate([hip, knee], axis=1)[:, None]  # (T, 1, 4, 3): thigh L, R, shank L, R
    ends = np.concatenate([knee, ankle_top], axis=1)[:, None]
    radius = np.array([thigh_radius, thigh_radius, shank_radius, shank_radius])
    d = segment_distance(np.zeros_like(m_end), m_end, starts, ends)  # (T, 6, 4)
    return np.any(d < radius, axis=-1).reshape(T, *VISIBLE_SHAPE)


def _burst_mask(
    rng: np.random.Generator, n_frames: int, n_tracks: int, rate_per_frame: float, mean_len: float
):
    """(n_frames, n_tracks) bool: True inside loss bursts (Poisson starts, geometric lengths)."""
    if rate_per_frame <= 0.0 or n_frames == 0:
        return np.zeros((n_frames, n_tracks), bool)
    counts = rng.poisson(rate_per_frame * n_frames, size=n_tracks)
    delta = np.zeros((n_frames + 1, n_tracks), np.int64)
    for track, k in enumerate(counts):  # one iteration per track (2 feet), not per frame
        starts = rng.integers(0, n_frames, size=k)
        lengths = rng.geometric(1.0 / max(mean_len, 1.0), size=k)
        np.add.at(delta[:, track], starts, 1)
        np.add.at(delta[:, track], np.minimum(starts + lengths, n_frames), -1)
    return np.cumsum(delta[:-1], axis=0) > 0


def observe(
    motion: PosesLike,
    template: np.ndarray,
    rig: CameraRig,
    rng: np.random.Generator,
    noise: ObservationNoise | None = None,
    layout: MarkerLayout = DEFAULT_LAYOUT,
) -> Observation:
    """Simulate the waist camera over a whole motion.

    Args:
      motion: poses per frame: `T_world_waist` (T, 4, 4), `T_world_foot` (T, 2, 4, 4) (foot frame at the
        ankle joint), `legs_world` (T, 2, 3, 3) hip, knee, ankle positions per leg (None: no leg
        occlusion), `fps`.
      template: (2, 3, 3) marker positions in each foot frame (`shoe_template`).
      rig: the camera (`CameraRig`, e.g. from `sample_rig`).
      rng: numpy Generator; the only source of randomness.
      noise: the visibility and noise model; `ObservationNoise()` by default, `ObservationNoise.ideal()`
        for geometry only.
      layout: the marker layout `template` was made from (its surface normals decide facing).

    A marker is visible when it projects inside the image, lies within `rig.depth_range`, faces the
    camera, is not behind a thigh or shank of either leg, and survives random dropouts, loss bursts and
    motion blur. Visible markers get RealSense-like noise: pixel noise on the image position and depth
    noise with sigma proportional to z**2, plus rare depth outliers.
    """
    noise = ObservationNoise() if noise is None else noise
    T_world_waist = np.asarray(motion.T_world_waist, np.float64)
    T_world_foot = np.asarray(motion.T_world_foot, np.float64)
    template = np.asarray(template, np.float64)
    n = T_world_waist.shape[0]
    feet_shape = (n, N_FEET, 4, 4)
    if (
        T_world_waist.shape != (n, 4, 4)
        or T_world_foot.shape != feet_shape
        or template.shape != MARKERS_SHAPE
    ):
        raise ValueError(
            f"observe: expected T_world_waist (T,4,4), T_world_foot (T,{N_FEET},4,4), template "
            f"{shape_text(*MARKERS_SHAPE)}; got {T_world_waist.shape}, {T_world_foot.shape}, {template.shape}"
        )
    fps = float(motion.fps)

    T_world_camera = T_world_waist @ np.asarray(rig.T_waist_camera, np.float64)
    T_camera_world = invert_transform(T_world_camera)  # (T, 4, 4)
    T_camera_foot = T_camera_world[:, None] @ T_world_foot  # (T, 2, 4, 4)
    R_camera_foot, t_camera_foot = T_camera_foot[..., :3, :3], T_camera_foot[..., :3, 3]
    # marker centres (T, 2, 3, 3) and normals in the camera frame
    markers = np.einsum("tfij,fmj->tfmi", R_camera_foot, template) + t_camera_foot[:, :, None, :]
    normals = np.einsum("tfij,fmj->tfmi", R_camera_foot, marker_normals(layout))

    uv, z = rig.project(markers)
    width, height = np.asarray(rig.image_size, np.float64)
    in_image = (z > 1e-6) & (uv[..., 0] >= 0) & (uv[..., 0] <= width - 1) & (uv[..., 1] >= 0)
    in_image &= uv[..., 1] <= height - 1
    in_depth = (z >= rig.depth_range[0]) & (z <= rig.depth_range[1])
    to_camera = -markers / np.maximum(np.linalg.norm(markers, axis=-1, keepdims=True), 1e-9)
    facing = np.sum(normals * to_camera, axis=-1) > noise.min_facing_cos
    in_view = in_image & in_depth & facing
    legs_world = getattr(motion, "legs_world", None)
    if legs_world is not None:
        legs_world = np.asarray(legs_world, np.float64)
        legs_camera = np.einsum("tij,tlkj->tlki", T_camera_world[:, :3, :3], legs_world)
        legs_camera = legs_camera + T_camera_world[:, None, None, :3, 3]
        in_view &= ~leg_occlusion(markers, legs_camera, noise.thigh_radius, noise.shank_radius)

    # Random losses: independent misses, per-foot and global bursts, motion blur.
    lost = rng.random((n, *VISIBLE_SHAPE)) < noise.dropout
    lost |= _burst_mask(rng, n, N_FEET, noise.burst_rate_hz / fps, noise.burst_mean_frames)[:, :, None]
    lost |= _burst_mask(rng, n, 1, noise.global_burst_rate_hz / fps, noise.burst_mean_frames)[:, :, None]
    if noise.blur_max_drop > 0.0 and n > 1:
        speed_px = np.linalg.norm(np.gradient(uv, axis=0), axis=-1) * fps  # pixels per second
        blur_px = speed_px * noise.exposure_s
        p_blur = np.clip((blur_px - noise.blur_free_px) / noise.blur_scale_px, 0.0, noise.blur_max_drop)
        lost |= rng.random((n, *VISIBLE_SHAPE)) < p_blur
    visible = in_view & ~lost

    # RealSense-like noise on what was found: pixel noise, depth sigma ~ z**2, rare outliers.
    uv_noisy = uv + rng.normal(0.0, 1.0, uv.shape) * noise.pixel_sigma
    z_sigma = noise.depth_sigma_at_1m * z**2 + noise.depth_sigma_floor
    z_noisy = z + rng.normal(0.0, 1.0, z.shape) * z_sigma
    outlier = rng.random(z.shape) < noise.depth_outlier_prob
    z_noisy = z_noisy + outlier * rng.normal(0.0, 1.0, z.shape) * noise.depth_outlier_sigma
    measured = rig.unproject(uv_noisy, z_noisy)
    measured = np.where(visible[..., None], measured, 0.0)

    # IMU: the floor normal (world up) in the camera frame, with a per-session bias and per-frame noise.
    up = T_camera_world[:, :3, 2].copy()  # R_camera_world @ e_z
    bias = rng.normal(0.0, 1.0, 3) * np.deg2rad(noise.imu_bias_deg)
    up = up + bias + rng.normal(0.0, 1.0, up.shape) * np.deg2rad(noise.imu_sigma_deg)
    up /= np.linalg.norm(up, axis=-1, keepdims=True)

    return Observation(
        markers=measured.astype(np.float32),
        marker_visible=visible,
        floor_normal_camera=up.astype(np.float32),
        markers_ideal=markers.astype(np.float32),
        in_view=in_view,
    )
