"""The camera model: a pinhole depth camera rigid on the waist (rig, mount, intrinsics, projection).

The one place for the camera: the simulator, the renderer, the vision front end, the video and the
commands all build rigs, mounts and projections here. NumPy (host side). Frames as in DESIGN.md: the
camera has OpenCV axes (x right, y down, z along the optical axis); `T_waist_camera` maps camera
coordinates to the waist frame (x forward, y left, z up). Intrinsics are `(fx, fy, cx, cy)` in pixels, named
as `Intrinsics` where they cross the API and a (4,) array in files.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from kinematics.geometry_np import rot_y, rot_z

PORTRAIT_ROLL_DEG = -90.0
"""The default mount's roll: the camera on its side, image x toward the toes and image y to the wearer's
right, so that the sensor's wide field (90 degrees on the default camera, a D455's colour sensor:
`D455_FOV_DEG`) spans the walking direction rather than the width of the stance (docs/simulator.md, "The
waist camera", has the visibility this buys)."""


class Mount(NamedTuple):
    """Where the camera sits on the waist: pitched `pitch_down_deg` down, `forward_m` in front of the
    pelvis (the hip-joint centre), turned `roll_deg` about its optical axis."""

    pitch_down_deg: float
    forward_m: float
    roll_deg: float = PORTRAIT_ROLL_DEG

    def transform(self) -> np.ndarray:
        """`T_waist_camera` (4, 4) float64 of this mount."""
        return mount_transform(self.pitch_down_deg, self.forward_m, roll_deg=self.roll_deg)

    def text(self) -> str:
        """The command line's `PITCH,FORWARD,ROLL` form."""
        return f"{self.pitch_down_deg:g},{self.forward_m:g},{self.roll_deg:g}"

    @staticmethod
    def parse(text: str, what: str = "mount") -> Mount:
        """`PITCH_DEG,FORWARD_M[,ROLL_DEG]` (roll defaults to `PORTRAIT_ROLL_DEG`), checked: pitch 0-90
        degrees, forward within 0.5 m, roll within 180 degrees. Errors name `what` (the command line passes
        its flag, `--mount`)."""
        try:
            values = [float(v) for v in text.split(",")]
            if len(values) not in (2, 3):
                raise ValueError
        except ValueError:
            raise ValueError(
                f"{what}: expected PITCH_DEG,FORWARD_M[,ROLL_DEG] such as 85,0.18,-90, got {text!r}"
            ) from None
        pitch, forward, roll = values if len(values) == 3 else (*values, PORTRAIT_ROLL_DEG)
        if not (0.0 <= pitch <= 90.0 and -0.5 <= forward <= 0.5 and -180.0 <= roll <= 180.0):
            raise ValueError(
                f"{what}: pitch must be 0-90 degrees, forward within 0.5 m and roll within 180 degrees, "
                f"got {text!r}"
            )
        return Mount(pitch, forward, roll)


DEFAULT_MOUNT = Mount(pitch_down_deg=85.0, forward_m=0.35, roll_deg=PORTRAIT_ROLL_DEG)
"""The default mount: 0.35 m in front of the hip joints (a 0.27 m boom in front of the belt line, which is
about 0.08 m ahead of the hip joints), pitched 85 degrees down, on its side. Chosen by the visibility
study (docs/visibility.md): nearer the body, the wearer's knees and shins hide the feet in most walking
frames. Used where a recording does not know its mount."""

CAMERA_FPS = 30.0
"""The frame rate sessions, recordings and the shipped model use by default: a RealSense camera's default
(it has 15, 30, 60 and 90 fps modes, no 25)."""

D455_FOV_DEG = (90.0, 65.0)
"""The RealSense D455's colour field of view (horizontal, vertical), the default camera."""


def mount_transform(
    pitch_down_deg: float = DEFAULT_MOUNT.pitch_down_deg,
    forward: float = DEFAULT_MOUNT.forward_m,
    lateral: float = 0.0,
    height: float = 0.0,
    roll_deg: float = DEFAULT_MOUNT.roll_deg,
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
    R = rot_z(np.deg2rad(yaw_deg)) @ rot_y(np.deg2rad(pitch_down_deg)) @ R_level @ rot_z(np.deg2rad(roll_deg))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = (forward, lateral, height)
    return T


class Intrinsics(NamedTuple):
    """A pinhole camera's intrinsics in pixels: focal lengths `fx`, `fy` and principal point `cx`, `cy`.

    The named form in which intrinsics cross the API (`CameraRig.pinhole`, `project`, the renderer);
    files keep the (4,) array `intrinsics` in this order (`as_array`; `Intrinsics.of` reads one back,
    checked). Being a tuple, it also passes wherever a (4,) array-like is taken."""

    fx: float
    fy: float
    cx: float
    cy: float

    @staticmethod
    def of(value, where: str = "intrinsics") -> Intrinsics:
        """`Intrinsics` of a (4,) array-like `(fx, fy, cx, cy)` (or an `Intrinsics`), checked: a ValueError
        naming `where` and what is wrong."""
        return Intrinsics(*(float(v) for v in _checked_intrinsics(value, where)))

    def as_array(self, dtype=np.float64) -> np.ndarray:
        """The (4,) array `(fx, fy, cx, cy)`, as session and recording files hold it."""
        return np.array(self, dtype=dtype)


def _checked_intrinsics(value, where: str) -> np.ndarray:
    k = np.asarray(value, dtype=np.float64).reshape(-1)
    if k.shape != (4,) or not np.all(np.isfinite(k)) or k[0] <= 0 or k[1] <= 0:
        raise ValueError(
            f"{where}: intrinsics must be 4 finite numbers fx, fy, cx, cy with fx, fy > 0, got {value!r}"
        )
    return k


def check_intrinsics(value, where: str) -> np.ndarray:
    """`(fx, fy, cx, cy)` as float32 (4,), or a ValueError naming `where` and what is wrong."""
    return _checked_intrinsics(value, where).astype(np.float32)


def project(p_camera: np.ndarray, intrinsics: Intrinsics | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (..., 2) and depth z (...) of points (..., 3) in the camera frame; `intrinsics` an
    `Intrinsics` or its (4,) array.

    Points on the camera plane (|z| <= 1e-9) are projected as if at z = 1e-9 (far outside the image);
    callers that draw must drop z <= 0 themselves."""
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    z = p_camera[..., 2]
    safe_z = np.where(np.abs(z) > 1e-9, z, 1e-9)
    u = fx * p_camera[..., 0] / safe_z + cx
    v = fy * p_camera[..., 1] / safe_z + cy
    return np.stack([u, v], axis=-1), z


def unproject(uv: np.ndarray, z: np.ndarray, intrinsics: Intrinsics | np.ndarray) -> np.ndarray:
    """Points (..., 3) in the camera frame from pixels (..., 2) and depth (...); `intrinsics` an
    `Intrinsics` or its (4,) array."""
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    x = (uv[..., 0] - cx) * z / fx
    y = (uv[..., 1] - cy) * z / fy
    return np.stack([x, y, z], axis=-1)


def intrinsics_from_fov(h_fov_deg: float, v_fov_deg: float, width: int, height: int) -> np.ndarray:
    """`(fx, fy, cx, cy)` of a centred pinhole with the given fields of view (degrees) and image size."""
    fx = 0.5 * width / np.tan(0.5 * np.deg2rad(h_fov_deg))
    fy = 0.5 * height / np.tan(0.5 * np.deg2rad(v_fov_deg))
    return np.array([fx, fy, 0.5 * width, 0.5 * height])


@dataclasses.dataclass(frozen=True)
class CameraRig:
    """A pinhole depth camera rigid on the waist.

    Fields: `intrinsics` (4,) fx, fy, cx, cy in pixels; `image_size` (2,) int width, height;
    `depth_range` (2,) metres, valid depth; `T_waist_camera` (4, 4) the mount, or None where it is not
    known yet (a live camera before its calibration; only the preview takes such a rig).
    """

    intrinsics: np.ndarray
    image_size: np.ndarray
    depth_range: np.ndarray
    T_waist_camera: np.ndarray | None

    @staticmethod
    def from_fov(
        h_fov_deg: float = D455_FOV_DEG[0],
        v_fov_deg: float = D455_FOV_DEG[1],
        width: int = 640,
        height: int = 480,
        depth_range: tuple[float, float] = (0.2, 3.0),
        T_waist_camera: np.ndarray | None = None,
    ) -> CameraRig:
        """A centred pinhole with the given fields of view (degrees) at the given image size."""
        return CameraRig(
            intrinsics=intrinsics_from_fov(h_fov_deg, v_fov_deg, width, height),
            image_size=np.array([width, height], dtype=np.int64),
            depth_range=np.array(depth_range, dtype=np.float64),
            T_waist_camera=mount_transform() if T_waist_camera is None else np.asarray(T_waist_camera, float),
        )

    @staticmethod
    def default(
        pitch_down_deg: float = DEFAULT_MOUNT.pitch_down_deg,
        forward: float = DEFAULT_MOUNT.forward_m,
        height: float = 0.0,
        roll_deg: float = DEFAULT_MOUNT.roll_deg,
    ) -> CameraRig:
        """RealSense D455-like: 640x480, 90 x 65 degree colour field of view, depth 0.2-3 m, on the
        default mount (`DEFAULT_MOUNT`). `from_fov(69, 42)` is a D435/D435i (non-square pixels at
        640x480); docs/visibility.md compares the two.
        """
        return CameraRig.from_fov(
            T_waist_camera=mount_transform(pitch_down_deg, forward, 0.0, height, roll_deg=roll_deg)
        )

    @property
    def pinhole(self) -> Intrinsics:
        """The intrinsics, named."""
        return Intrinsics(*(float(v) for v in self.intrinsics))

    def project(self, p_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (..., 2) and depth z (...) of points (..., 3) in the camera frame."""
        return project(p_camera, self.intrinsics)

    def unproject(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Points (..., 3) in the camera frame from pixels (..., 2) and depth (...)."""
        return unproject(uv, z, self.intrinsics)
