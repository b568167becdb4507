"""What the waist camera sees: a RealSense-like depth camera rigid on the waist, looking down at the shoes.

This module knows nothing about how the body moves. It takes poses (any `Motion`-like object with
`T_world_waist` (T, 4, 4), `T_world_foot` (T, 2, 4, 4), `legs_world` (T, 2, 3, 3) = hip, knee, ankle per
leg, and `fps`) and returns what the camera would report: marker positions in the camera frame, which of
them were found, and the IMU floor normal. The procedural walker (`training.simulator`) and real motion
capture (BVH import) both go through `observe`.

Public API (signatures are kept stable; others build on them):

- `CameraRig(intrinsics, image_size, depth_range, T_waist_camera)`: frozen dataclass, numpy arrays.
  `CameraRig.default(pitch_down_deg=85.0, forward=0.18, height=0.0, roll_deg=-90.0)` is the D435-like
  default (640x480, 69 x 42 degree colour field of view, depth 0.2-3 m, 0.10 m in front of the belt, which
  is 0.18 m in front of the pelvis origin, on its side so that the wide field spans the walking direction);
  `CameraRig.from_fov(h_fov_deg, v_fov_deg, ...)` builds other pinholes; `rig.project(p_camera)`.
- `sample_rig(rng, base=None, pitch_down_deg=85.0, forward=0.18, roll_deg=-90.0) -> CameraRig`: per-session jitter of mount pitch/roll/yaw (a few degrees),
  offset (centimetres) and intrinsics (about 1 %).
- `shoe_template(foot_length=0.26, ankle_height=0.09, rng=None, jitter=0.004) -> (2, 3, 3)` marker
  positions in each foot frame (marker 0 toe box, 1 lateral mid-foot, 2 heel; left/right mirrored in y).
- `marker_normals() -> (2, 3, 3)` the outward surface normal of each marker in its foot frame.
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

# Marker indices, the same on both shoes (notes/common.md, "Marker layout per shoe").
TOE, LATERAL, HEEL = 0, 1, 2

PORTRAIT_ROLL_DEG = -90.0
"""The default mount's roll: the camera on its side, image x toward the toes and image y to the wearer's
right, so that the sensor's wide (69 degree) field spans the walking direction rather than the width of
the stance. Measured on simulated walks with the full noise model: a foot fitted in 45 % of frames
instead of 29 %, neither foot in 24 % instead of 47 % (docs/simulator.md, "The waist camera")."""


class PosesLike(Protocol):
    """Anything with the poses `observe` needs: `training.simulator.Motion` or a BVH-built one."""

    T_world_waist: np.ndarray  # (T, 4, 4)
    T_world_foot: np.ndarray  # (T, 2, 4, 4)
    legs_world: np.ndarray | None  # (T, 2, 3, 3) hip, knee, ankle per leg, or None (no leg occlusion)
    fps: float


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def mount_transform(
    pitch_down_deg: float = 85.0,
    forward: float = 0.18,
    lateral: float = 0.0,
    height: float = 0.0,
    roll_deg: float = PORTRAIT_ROLL_DEG,
    yaw_deg: float = 0.0,
) -> np.ndarray:
    """`T_waist_camera` (4, 4) of a camera `forward` m in front of the pelvis, optical axis pitched down.

    The camera's OpenCV axes: z along the optical axis (forward tilted down by `pitch_down_deg`). With
    `roll_deg=0` x points to the wearer's right and y down the image (landscape: the wide field spans
    left-right); the default roll of -90 degrees (`PORTRAIT_ROLL_DEG`) turns the camera on its side about
    the optical axis: x toward the toes, y to the wearer's right. Yaw turns about the waist's z.
    """
    # Camera looking straight forward: x_c = -y_waist (right), y_c = -z_waist (down), z_c = x_waist.
    R_level = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    # Pitching down is a positive rotation about the waist's +y axis (x forward tips toward -z).
    R = (
        _rot_z(np.deg2rad(yaw_deg))
        @ _rot_y(np.deg2rad(pitch_down_deg))
        @ R_level
        @ _rot_z(np.deg2rad(roll_deg))
    )
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = (forward, lateral, height)
    return T


@dataclasses.dataclass(frozen=True)
class CameraRig:
    """A pinhole depth camera rigid on the waist.

    Fields: `intrinsics` (4,) fx, fy, cx, cy in pixels; `image_size` (2,) int width, height;
    `depth_range` (2,) metres, valid depth; `T_waist_camera` (4, 4) the mount.
    """

    intrinsics: np.ndarray
    image_size: np.ndarray
    depth_range: np.ndarray
    T_waist_camera: np.ndarray

    @staticmethod
    def from_fov(
        h_fov_deg: float = 69.0,
        v_fov_deg: float = 42.0,
        width: int = 640,
        height: int = 480,
        depth_range: tuple[float, float] = (0.2, 3.0),
        T_waist_camera: np.ndarray | None = None,
    ) -> CameraRig:
        """A centred pinhole with the given fields of view (degrees) at the given image size."""
        fx = 0.5 * width / np.tan(0.5 * np.deg2rad(h_fov_deg))
        fy = 0.5 * height / np.tan(0.5 * np.deg2rad(v_fov_deg))
        return CameraRig(
            intrinsics=np.array([fx, fy, 0.5 * width, 0.5 * height]),
            image_size=np.array([width, height], dtype=np.int64),
            depth_range=np.array(depth_range, dtype=np.float64),
            T_waist_camera=mount_transform() if T_waist_camera is None else np.asarray(T_waist_camera, float),
        )

    @staticmethod
    def default(
        pitch_down_deg: float = 85.0,
        forward: float = 0.18,
        height: float = 0.0,
        roll_deg: float = PORTRAIT_ROLL_DEG,
    ) -> CameraRig:
        """RealSense D435-like: 640x480, 69 x 42 degree colour field of view, depth 0.2-3 m.

        The issue fixes the field of view at the D435 colour sensor's 69 x 42 degrees; at 640x480 that
        means non-square pixels (fx 466, fy 625). Use `from_fov(55, 42)` for square ones.
        The mount: `forward` is measured from the waist frame's origin, the pelvis (hip-joint centre),
        not from the belly: 0.10 m of suspension in front of the belt plus about 0.08 m from the hip
        joints to the belt line. Pitched 85 degrees down, the standing feet's toe and lateral markers
        are in view; the heels are seen only when the foot is ahead of the body (the paper, section 6).
        The camera is on its side (`roll_deg`, see `PORTRAIT_ROLL_DEG`).
        """
        return CameraRig.from_fov(
            T_waist_camera=mount_transform(pitch_down_deg, forward, 0.0, height, roll_deg=roll_deg)
        )

    def project(self, p_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (..., 2) and depth z (...) of points (..., 3) in the camera frame."""
        fx, fy, cx, cy = self.intrinsics
        z = p_camera[..., 2]
        safe_z = np.where(np.abs(z) > 1e-9, z, 1e-9)
        u = fx * p_camera[..., 0] / safe_z + cx
        v = fy * p_camera[..., 1] / safe_z + cy
        return np.stack([u, v], axis=-1), z

    def unproject(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Points (..., 3) in the camera frame from pixels (..., 2) and depth (...)."""
        fx, fy, cx, cy = self.intrinsics
        x = (uv[..., 0] - cx) * z / fx
        y = (uv[..., 1] - cy) * z / fy
        return np.stack([x, y, z], axis=-1)


def sample_rig(
    rng: np.random.Generator,
    base: CameraRig | None = None,
    pitch_down_deg: float = 85.0,
    forward: float = 0.18,
    roll_deg: float = PORTRAIT_ROLL_DEG,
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
    fx, fy, cx, cy = base.intrinsics
    scale = 1.0 + rng.uniform(-0.015, 0.015)
    intrinsics = np.array([fx * scale, fy * scale, cx + rng.uniform(-6, 6), cy + rng.uniform(-6, 6)])
    return CameraRig(intrinsics, base.image_size.copy(), base.depth_range.copy(), T)


def shoe_template(
    foot_length: float = 0.26,
    ankle_height: float = 0.09,
    rng: np.random.Generator | None = None,
    jitter: float = 0.004,
) -> np.ndarray:
    """Marker positions (2, 3, 3) in each foot's frame (origin at the ankle joint, x to the toes, y left).

    Marker 0 sits on top of the toe box, marker 1 on the outer (lateral) side of the mid-foot (left shoe
    +y, right shoe -y), marker 2 high on the back of the heel counter. `foot_length` is the shoe's length
    (heel to toe tip, m), `ankle_height` the ankle joint's height above the floor with the shoe on.
    With `rng`, each marker moves by up to `jitter` m per axis (markers are stuck on by hand).
    """
    L, h = float(foot_length), float(ankle_height)
    left = np.array(
        [
            [0.55 * L, 0.0, -h + 0.055],  # toe box, near the front
            [0.30 * L, 0.050, -h + 0.045],  # lateral mid-foot (5th metatarsal), upper edge of the sole
            [-0.22 * L, 0.0, -h + 0.075],  # back of the heel counter, high
        ]
    )
    template = np.stack([left, left * np.array([1.0, -1.0, 1.0])])
    if rng is not None:
        template = template + rng.uniform(-jitter, jitter, size=template.shape)
    return template


def marker_normals() -> np.ndarray:
    """Outward unit normals (2, 3, 3) of the shoe surface under each marker, in the foot frame."""
    left = np.array([[0.45, 0.0, 0.89], [0.0, 0.71, 0.71], [-0.70, 0.0, 0.71]])
    left /= np.linalg.norm(left, axis=-1, keepdims=True)
    return np.stack([left, left * np.array([1.0, -1.0, 1.0])])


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
    thigh_radius: float = 0.06
    shank_radius: float = 0.045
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


def _invert(T: np.ndarray) -> np.ndarray:
    R = T[..., :3, :3]
    Rt = np.swapaxes(R, -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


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
    m = markers_camera.reshape(T, 6, 1, 3)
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
    return np.any(d < radius, axis=-1).reshape(T, 2, 3)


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
    if T_world_waist.shape != (n, 4, 4) or T_world_foot.shape != (n, 2, 4, 4) or template.shape != (2, 3, 3):
        raise ValueError(
            f"observe: expected T_world_waist (T,4,4), T_world_foot (T,2,4,4), template (2,3,3); got "
            f"{T_world_waist.shape}, {T_world_foot.shape}, {template.shape}"
        )
    fps = float(motion.fps)

    T_camera_world = _invert(T_world_waist @ np.asarray(rig.T_waist_camera, np.float64))  # (T, 4, 4)
    T_camera_foot = T_camera_world[:, None] @ T_world_foot  # (T, 2, 4, 4)
    R_cf, t_cf = T_camera_foot[..., :3, :3], T_camera_foot[..., :3, 3]
    markers = np.einsum("tfij,fmj->tfmi", R_cf, template) + t_cf[:, :, None, :]  # (T, 2, 3, 3)
    normals = np.einsum("tfij,fmj->tfmi", R_cf, marker_normals())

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
    lost = rng.random((n, 2, 3)) < noise.dropout
    lost |= _burst_mask(rng, n, 2, noise.burst_rate_hz / fps, noise.burst_mean_frames)[:, :, None]
    lost |= _burst_mask(rng, n, 1, noise.global_burst_rate_hz / fps, noise.burst_mean_frames)[:, :, None]
    if noise.blur_max_drop > 0.0 and n > 1:
        speed_px = np.linalg.norm(np.gradient(uv, axis=0), axis=-1) * fps  # pixels per second
        blur_px = speed_px * noise.exposure_s
        p_blur = np.clip((blur_px - noise.blur_free_px) / noise.blur_scale_px, 0.0, noise.blur_max_drop)
        lost |= rng.random((n, 2, 3)) < p_blur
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
