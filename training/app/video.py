"""The tracker's video (OpenCV, numpy): the camera's view with markers and fitted foot axes, a third-person
stick figure, and the paper's "dashboard" (forward direction, velocity arrow, turn arrow; Figure 6).

Panels are drawn with OpenCV primitives (a few milliseconds per frame, so an hour of video stays cheap);
`VideoWriter` writes MPEG-4 (`mp4v`) to a temporary file and renames it when closed (atomic).
"""

from __future__ import annotations

import os
import pathlib
from collections.abc import Sequence

import cv2
import numpy as np

from llt_jax.camera import project

PANEL_H = 480
AXIS_LENGTH = 0.06  # metres, drawn foot axes
_FOOT_COLOURS = ((255, 140, 0), (0, 160, 255))  # RGB: left orange, right blue


def _project(p_camera: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
    """Pixels (..., 2) of camera-frame points; NaN for points less than 1 mm in front of the camera."""
    uv, z = project(p_camera, intrinsics)
    return np.where((z > 1e-3)[..., None], uv, np.nan)


def _pt(uv) -> tuple[int, int] | None:
    if not np.all(np.isfinite(uv)) or np.any(np.abs(uv) > 1e5):
        return None
    return int(round(float(uv[0]))), int(round(float(uv[1])))


def _quarter_turns(T_waist_camera: np.ndarray) -> int:
    """Counter-clockwise quarter turns (for `np.rot90`) that bring the wearer's forward to the image's up."""
    forward = T_waist_camera[:3, :3].T @ np.array([1.0, 0.0, 0.0])  # in the camera frame
    fx, fy = forward[0], forward[1]  # image right, image down
    if abs(fx) >= abs(fy):
        return 1 if fx > 0 else 3  # right -> up: one turn counter-clockwise
    return 0 if fy < 0 else 2


def camera_panel(
    colour: np.ndarray | None,
    intrinsics: np.ndarray,
    image_size: Sequence[int],
    markers: np.ndarray,
    marker_visible: np.ndarray,
    T_camera_foot: np.ndarray,
    fit_kind: np.ndarray,
    T_waist_camera: np.ndarray | None = None,
) -> np.ndarray:
    """The camera's view (RGB, PANEL_H high): the colour frame (or a dark canvas for marker-only sessions)
    with the detected markers circled and each fitted foot's x (red), y (green), z (blue) axes.

    With `T_waist_camera` the view is turned by quarter turns so that the wearer's forward points up the
    panel (a camera mounted on its side records forward along the image's x)."""
    w, h = (int(v) for v in image_size)
    img = np.full((h, w, 3), 40, np.uint8) if colour is None else np.ascontiguousarray(colour).copy()
    for f in range(2):
        for k in range(3):
            if marker_visible[f, k]:
                uv = _pt(_project(markers[f, k], intrinsics))
                if uv is not None:
                    cv2.circle(img, uv, 9, _FOOT_COLOURS[f], 2, cv2.LINE_AA)
        if fit_kind[f] > 0:
            origin = T_camera_foot[f, :3, 3]
            o = _pt(_project(origin, intrinsics))
            for a, c in enumerate(((230, 40, 40), (40, 200, 40), (60, 90, 255))):
                tip = _pt(_project(origin + AXIS_LENGTH * T_camera_foot[f, :3, a], intrinsics))
                if o is not None and tip is not None:
                    cv2.line(img, o, tip, c, 3, cv2.LINE_AA)
    if T_waist_camera is not None:
        img = np.ascontiguousarray(np.rot90(img, _quarter_turns(np.asarray(T_waist_camera, np.float64))))
        h, w = img.shape[:2]
    label = "camera view" + ("" if colour is not None else " (markers only)")
    cv2.putText(img, label, (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
    if h != PANEL_H:
        img = cv2.resize(img, (int(round(w * PANEL_H / h)), PANEL_H), interpolation=cv2.INTER_AREA)
    return img


def stick_panel(
    points_world: np.ndarray,
    segments: Sequence[tuple[int, int]],
    trail_world: np.ndarray,
    truth_trail: np.ndarray | None = None,
    heading: float = 0.0,
    size: int = PANEL_H,
) -> np.ndarray:
    """A third-person view of the avatar from behind-left, following the trunk and its heading (radians)
    (points (P, 3), world, z up; point 0 is the trunk). Floor grid every 0.5 m; the walked path in orange
    (the truth in grey)."""
    img = np.full((size, size, 3), 250, np.uint8)
    centre = points_world[0].copy()
    centre[2] = 0.0
    # a camera behind-left of the trunk's heading, 1.5 m up, looking 0.6 m above the floor under the trunk
    c, s = np.cos(heading), np.sin(heading)
    eye = centre + np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.array([-2.2, 1.2, 1.5])
    target = centre + np.array([0.0, 0.0, 0.6])
    fwd = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd])  # world -> camera (OpenCV axes)
    f = 1.2 * size

    def proj(p):
        c = (np.asarray(p) - eye) @ R.T
        z = np.where(c[..., 2] > 0.1, c[..., 2], np.nan)
        return np.stack([f * c[..., 0] / z + size / 2, f * c[..., 1] / z + size / 2], -1)

    g = np.arange(-4.0, 4.01, 0.5)
    gx, gy = np.floor(centre[0] / 0.5) * 0.5, np.floor(centre[1] / 0.5) * 0.5
    for v in g:
        for a, b in (((gx + v, gy - 4, 0), (gx + v, gy + 4, 0)), ((gx - 4, gy + v, 0), (gx + 4, gy + v, 0))):
            line = proj(np.linspace(a, b, 16))
            pts = [_pt(p) for p in line]
            for p, q in zip(pts[:-1], pts[1:], strict=True):
                if p is not None and q is not None:
                    cv2.line(img, p, q, (215, 215, 215), 1, cv2.LINE_AA)
    for trail, colour in ((truth_trail, (150, 150, 150)), (trail_world, (255, 140, 0))):
        if trail is not None and len(trail) > 1:
            pts = proj(np.concatenate([trail[:, :2], np.zeros((len(trail), 1))], 1))
            ok = np.all(np.isfinite(pts), -1)
            if ok.sum() > 1:
                cv2.polylines(img, [pts[ok].astype(np.int32)], False, colour, 2, cv2.LINE_AA)
    uv = proj(points_world)
    for a, b in segments:
        p, q = _pt(uv[a]), _pt(uv[b])
        if p is None or q is None:
            continue
        cv2.line(img, p, q, (30, 30, 30), 4, cv2.LINE_AA)
    for p in uv:
        q = _pt(p)
        if q is not None:
            cv2.circle(img, q, 4, (200, 30, 30), -1, cv2.LINE_AA)
    cv2.putText(
        img, "avatar (third person)", (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA
    )
    return img


def dashboard_panel(
    labels: np.ndarray,
    angular_speed: float,
    time: float,
    truth: tuple[float, float, float] | None = None,
    foot_visible: Sequence[bool] = (True, True),
    width: int = 360,
) -> np.ndarray:
    """The paper's dashboard, egocentric and seen from above: forward direction (up), the velocity arrow
    (v_fwd, v_left), the turn arrow (an arc whose length is the angular speed), and the figures."""
    img = np.full((PANEL_H, width, 3), 20, np.uint8)
    c = (width // 2, 230)
    cv2.circle(img, c, 120, (70, 70, 70), 1, cv2.LINE_AA)
    cv2.arrowedLine(img, c, (c[0], c[1] - 150), (120, 120, 120), 1, cv2.LINE_AA, tipLength=0.06)
    scale = 80.0  # pixels per m/s

    def arrow(v_fwd, v_left, colour, thick):
        tip = (int(c[0] - scale * v_left), int(c[1] - scale * v_fwd))
        cv2.arrowedLine(img, c, tip, colour, thick, cv2.LINE_AA, tipLength=0.15)

    def arc(omega, colour, radius, thick):
        sweep = float(np.clip(np.degrees(omega), -180, 180))  # deg/s drawn as degrees of arc
        if abs(sweep) < 1:
            return
        # angles in image coordinates: -90 is up (forward); a left turn sweeps counter-clockwise
        cv2.ellipse(img, c, (radius, radius), 0, -90, -90 - sweep, colour, thick, cv2.LINE_AA)
        end = np.radians(-90 - sweep)
        tip = (int(c[0] + radius * np.cos(end)), int(c[1] + radius * np.sin(end)))
        cv2.circle(img, tip, 6, colour, -1, cv2.LINE_AA)

    if truth is not None:
        arrow(truth[0], truth[1], (150, 150, 150), 2)
        arc(truth[2], (150, 150, 150), 128, 2)
    arrow(float(labels[0]), float(labels[1]), (255, 170, 40), 4)
    arc(angular_speed, (80, 220, 120), 110, 5)
    speed = float(np.hypot(labels[0], labels[1]))
    lines = [
        f"t = {time:6.2f} s",
        f"speed  {speed:4.2f} m/s",
        f"turn   {np.degrees(angular_speed):+6.1f} deg/s",
    ]
    if truth is not None:
        lines += [f"true   {np.hypot(truth[0], truth[1]):4.2f} m/s  {np.degrees(truth[2]):+6.1f} deg/s"]
    lines += ["feet seen: " + " ".join(n for n, v in zip(("L", "R"), foot_visible, strict=True) if v)]
    for i, text in enumerate(lines):
        cv2.putText(
            img, text, (14, 390 + 20 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (235, 235, 235), 1, cv2.LINE_AA
        )
    cv2.putText(
        img,
        "dashboard (grey: truth)",
        (10, 24),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.6,
        (235, 235, 235),
        1,
        cv2.LINE_AA,
    )
    return img


class VideoWriter:
    """MPEG-4 video from RGB frames, written to a temporary file and renamed on `close` (atomic)."""

    def __init__(self, path: str | os.PathLike, fps: float):
        self.path = pathlib.Path(path)
        if self.path.suffix.lower() != ".mp4":
            raise ValueError(f"video path must end in .mp4, got {self.path.name!r}")
        self.tmp = self.path.with_name(f".{self.path.stem}.tmp.mp4")
        self.fps = float(fps)
        self._writer: cv2.VideoWriter | None = None
        self.frames = 0

    def add(self, rgb: np.ndarray) -> None:
        if self._writer is None:
            h, w = rgb.shape[:2]
            self._writer = cv2.VideoWriter(str(self.tmp), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (w, h))
            if not self._writer.isOpened():
                raise RuntimeError(f"OpenCV cannot write MPEG-4 video to {self.tmp}")
            self._size = (w, h)
        if (rgb.shape[1], rgb.shape[0]) != self._size:
            rgb = cv2.resize(rgb, self._size)
        self._writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        self.frames += 1

    def close(self) -> pathlib.Path:
        if self._writer is None:
            raise ValueError(f"no frames were written to {self.path}")
        self._writer.release()
        os.replace(self.tmp, self.path)
        return self.path

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        elif self._writer is not None:
            self._writer.release()
            self.tmp.unlink(missing_ok=True)


def compose(*panels: np.ndarray) -> np.ndarray:
    """Panels side by side (all PANEL_H high)."""
    return np.concatenate(
        [p if p.shape[0] == PANEL_H else cv2.resize(p, (p.shape[1], PANEL_H)) for p in panels], 1
    )
