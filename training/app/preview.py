"""The browser preview (`--view`): what the tracker sees and estimates, live, in a web page (viser).

`Preview(skeleton, camera)` starts a viser server (a three.js client served from the wheel, scene graph and
GUI panels driven from Python) and `Preview.update(frame, colour=..., markers=..., status=...)` is called
once per frame by `llt live --view` and `llt track --view` (a live run assigns `preview.skeleton` and
`preview.camera` once its calibration gives them). The page shows:

- the 3D view (right): the stick avatar (`kinematics.avatar_world_points`) on a floor grid, its trail (the
  waist's path on the floor), a shoe on each foot's IK target coloured by how the foot was found (green:
  3D fit, amber: planar fit, red: not seen, extrapolated), the detected markers and the waist camera's
  frustum; with "follow the avatar" (a switch in the left column) the view moves and turns with the
  wearer, seen from behind-left, and without it the world stays put;
- the left column, above: forward and left speed, turn (deg/s) and time; the calibration status, the
  frame's latency, the frame rate and the fraction of frames that saw each foot;
- the left column, below: the camera's view with the detected markers circled and the fitted feet's axes,
  next to the paper's dashboard (velocity and turn arrows), both drawn by `training.app.video` as in
  track.mp4.

`update` never blocks the tracker: it keeps the waist's path, decides by the clock whether the scene
(`scene_hz`) or the image (`image_hz`) is due, and hands copies of what is due to a drawing thread that
updates the existing scene and GUI handles (no node is added after the start, so the server's backlog for
late-joining browsers stays the size of one frame). Frames that arrive while a drawing is under way
replace each other: the page shows the newest.

The camera is the camera model's rig (`llt_jax.CameraRig`; `preview_camera` makes one from intrinsics, an
image size and a mount that may not be known yet). The page itself (scene graph, GUI, the camera view |
dashboard image, the panels' text) is built by `training.app.preview_page`.

Units: metres, seconds; the world is the tracker's (z up, x = the initial heading); markers and camera
poses are in the camera frame (OpenCV axes) as `llt_jax` gives them.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import socket
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

import kinematics as kin
from llt_jax.markers import VISIBLE_SHAPE
from training.app import preview_page as page

if TYPE_CHECKING:
    import viser

    import llt_jax as L

DEFAULT_PORT = 8080
STATUS_KEYS = ("calibration", "latency_ms", "fps", "feet_seen")
"""The keys `Preview.update`'s `status` may hold (all optional)."""

_MARKER_COLOURS = ((255, 140, 0), (0, 160, 255))  # RGB: left, right (as in track.mp4)
_FOLLOW_TAU_S = 0.7  # time constant of the followed heading
_TRAIL_HZ = 5.0  # the trail is the largest array sent; its newest 5 cm do not need 30 updates a second


def preview_camera(
    intrinsics: np.ndarray, image_size: Sequence[int], T_waist_camera: np.ndarray | None = None
) -> L.CameraRig:
    """The waist camera as the preview takes it, an `llt_jax.CameraRig`, from what a recording or a session
    knows: intrinsics (4,), image size (width, height) and the mount, None until a calibration gives it.
    The preview does not read the depth range; the rig gets the default camera's."""
    from llt_jax import CameraRig

    return CameraRig(
        np.asarray(intrinsics, np.float64),
        np.asarray(image_size, np.int64),
        CameraRig.default().depth_range,
        None if T_waist_camera is None else np.asarray(T_waist_camera, np.float64),
    )


@dataclasses.dataclass
class _Work:
    """What the drawing thread draws next. The colour image and the markers are copies (a camera reuses its
    buffers); the tracker's arrays are new every frame and kept as they are."""

    frame: dict[str, np.ndarray] | None = None
    status: dict[str, Any] = dataclasses.field(default_factory=dict)
    markers: tuple[np.ndarray, np.ndarray] | None = None  # (2, 3, 3) camera frame, (2, 3) bool
    picture: page.Picture | None = None  # the camera view | dashboard image is due
    trail: np.ndarray | None = None  # (N, 3) world
    trail_only: bool = False  # flush(): the newest trail after the last frame was drawn


def _check_port(host: str, port: int) -> None:
    """Raise a one-line OSError when (host, port) cannot be listened on (viser would silently take the
    next port, and the URL the user was told would show nothing)."""
    if port == 0:
        return
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as err:
        raise OSError(f"--view: cannot listen on {host}: {err.strerror}") from None
    for family, kind, proto, _, address in infos:
        with socket.socket(family, kind, proto) as s:
            # as asyncio's server does, so a port in TIME_WAIT after an earlier run still counts as free
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(address)
            except OSError:
                raise OSError(_port_in_use(host, port)) from None


def _port_in_use(host: str, port: int) -> str:
    return f"--view: port {port} on {host} is in use; pass --view-port with a free port (0: any free port)"


@contextlib.contextmanager
def _quiet():
    """viser prints a banner and "Server stopped" with rich; the commands print one line with the URL."""
    with contextlib.redirect_stdout(io.StringIO()):
        yield


class Preview:
    """A browser preview of the tracker, served at `url` (see the module docstring).

    Args:
      skeleton: the leg chain the tracker solves (`training.data.session.session_skeleton(session)`,
        `tracker.skeleton`); None: the template body until one is assigned to `preview.skeleton` (a live
        run knows it after the calibration).
      camera: the waist camera, an `llt_jax.CameraRig` (its intrinsics, image size and mount; the mount
        None until a calibration gives it: the camera view is then not turned, and neither the camera nor
        the markers are placed in the 3D view); None until it is known (assign `preview.camera` later).
        Without it the page shows the avatar and the dashboard but no camera view.
      host, port: where to listen; 127.0.0.1 keeps the camera's images on this machine, 0.0.0.0 serves the
        network. Port 0 takes any free port.
      image_hz: at most this many camera/dashboard images a second (JPEG).
      scene_hz: at most this many scene and figure updates a second.
      trail_spacing: metres between the trail's points; trail_points: how many are kept (the oldest go).
    """

    def __init__(
        self,
        skeleton: kin.Skeleton | None = None,
        camera: L.CameraRig | None = None,
        *,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        image_hz: float = 10.0,
        scene_hz: float = 30.0,
        trail_spacing: float = 0.05,
        trail_points: int = 4000,
    ):
        if image_hz <= 0 or scene_hz <= 0:
            raise ValueError(f"image_hz and scene_hz must be > 0, got {image_hz} and {scene_hz}")
        _check_port(host, int(port))
        import viser

        with _quiet():
            server = viser.ViserServer(host=host, port=int(port), label="llt preview", verbose=False)
        if port and server.get_port() != port:  # taken between the check and the bind: viser took another
            with _quiet():
                server.stop()
            raise OSError(_port_in_use(host, int(port)))
        self.server: viser.ViserServer = server
        self.host = host
        self.port = server.get_port()
        self.skeleton = skeleton  # the property: the template body for None
        self.camera = camera
        self._image_period = 1.0 / image_hz
        self._scene_period = 1.0 / scene_hz
        self._trail_spacing = float(trail_spacing)
        self._trail = np.zeros((int(trail_points), 3))
        self._trail_n = 0
        self._trail_changed = False
        self._last_scene = self._last_image = self._last_trail = -np.inf
        self._frames = 0
        self._feet_seen = np.zeros(2)
        self._last_time: float | None = None
        self._dt: float | None = None
        self._segments: np.ndarray | None = None
        self._skipped: _Work | None = None
        self._T_world_waist = np.eye(4)
        self._view_yaw: float | None = None
        self._view_time = 0.0
        try:
            self.handles = page.build_page(server, [page.shoe_box(self.skeleton, e) for e in range(2)])
        except BaseException:
            with _quiet():
                server.stop()
            raise

        self._cv = threading.Condition()
        self._work: _Work | None = None
        self._busy = False
        self._stop = False
        self._error: BaseException | None = None
        self.frames_drawn = 0
        """Scene updates drawn so far."""
        self.images_drawn = 0
        """Images sent so far."""
        self._thread = threading.Thread(target=self._run, name="llt-preview", daemon=True)
        self._thread.start()

    @property
    def skeleton(self) -> kin.Skeleton:
        """The leg chain the avatar and the shoes are drawn with (assignable, e.g. after a calibration)."""
        return self._skeleton

    @skeleton.setter
    def skeleton(self, skeleton: kin.Skeleton | None) -> None:
        self._skeleton = kin.template_skeleton() if skeleton is None else skeleton
        self._skeleton_changed = True

    @property
    def url(self) -> str:
        """The page's address (localhost for a server on all interfaces)."""
        host = "localhost" if self.host in ("0.0.0.0", "::", "") else self.host
        return f"http://{host}:{self.port}"

    # ---- the scene and the GUI, built once -------------------------------------------------------------

    # ---- the caller's side: cheap ----------------------------------------------------------------------

    def update(
        self,
        frame: L.TrackerFrame | None = None,
        *,
        colour: np.ndarray | None = None,
        markers: np.ndarray | None = None,
        marker_visible: np.ndarray | None = None,
        status: Mapping[str, Any] | None = None,
    ) -> None:
        """Show one frame; returns at once (the drawing happens in the preview's thread).

        Args:
          frame: the tracker's output for the frame (numpy arrays); None while calibrating.
          colour: (H, W, 3) uint8 RGB camera image, or None (a marker-only session: a dark canvas).
          markers: (2, 3, 3) detected markers (left/right; toe tip, medial ball, lateral ball), camera
            frame, metres.
          marker_visible: (2, 3) bool; by default the frame's `marker_visible`.
          status: any of `STATUS_KEYS`: "calibration" (text), "latency_ms" (this frame's latency),
            "fps" (frame rate), "feet_seen" ((2,) fraction of frames that saw each foot, 0..1). Without
            "fps" and "feet_seen" the preview derives them from the frames' times and fit kinds.
        """
        status = dict(status or {})
        unknown = set(status) - set(STATUS_KEYS)
        if unknown:
            raise ValueError(f"Preview.update: unknown status keys {sorted(unknown)}; known: {STATUS_KEYS}")
        now = time.monotonic()
        fields = None
        if frame is not None:
            fields = {k: np.asarray(v) for k, v in frame._asdict().items() if v is not None}
            self._count(fields)
        if "fps" not in status and self._dt:
            status["fps"] = 1.0 / self._dt
        if "feet_seen" not in status and self._frames:
            status["feet_seen"] = self._feet_seen / self._frames
        work = _Work(frame=fields, status=status)
        if markers is not None:
            vis = marker_visible if marker_visible is not None else (fields or {}).get("marker_visible")
            vis = np.isfinite(markers).all(-1) if vis is None else vis
            work.markers = (np.array(markers, np.float64), np.array(vis, bool))
        scene_due = now - self._last_scene >= self._scene_period
        image_due = (colour is not None or markers is not None or fields is not None) and (
            now - self._last_image >= self._image_period
        )
        if not (scene_due or image_due):
            self._skipped = work  # flush() draws it if no later frame comes
            return
        self._skipped = None
        if image_due:
            colour = (
                None if colour is None else np.array(colour, np.uint8)
            )  # a copy: camera buffers are reused
            work.picture = page.Picture(colour, work.markers, fields)
            self._last_image = now
        if self._trail_changed and now - self._last_trail >= 1.0 / _TRAIL_HZ:
            self._take_trail(work, now)
        self._last_scene = now
        self._submit(work)

    def _take_trail(self, work: _Work, now: float) -> None:
        work.trail = self._trail[: self._trail_n].copy()
        self._trail_changed = False
        self._last_trail = now

    def _submit(self, work: _Work) -> None:
        with self._cv:
            pending = self._work
            if pending is not None and work.trail_only:  # a newer trail for the frame not drawn yet
                pending.trail = work.trail
                work = pending
            elif pending is not None:  # not drawn yet: keep its picture and trail if this one has none
                work.picture = work.picture or pending.picture
                work.trail = pending.trail if work.trail is None else work.trail
            self._work = work
            self._cv.notify()

    def _count(self, fields: Mapping[str, np.ndarray]) -> None:
        """The running figures and the trail, from every frame (not only the drawn ones)."""
        self._frames += 1
        self._feet_seen += np.asarray(fields["fit_kind"]).reshape(2) > 0
        t = float(fields["time"])
        if self._last_time is not None and t > self._last_time:
            dt = t - self._last_time
            self._dt = dt if self._dt is None else 0.9 * self._dt + 0.1 * dt
        self._last_time = t
        p = np.asarray(fields["T_world_waist"], np.float64)[:3, 3]
        n = self._trail_n
        if n and np.hypot(*(p[:2] - self._trail[n - 1, :2])) < self._trail_spacing:
            return
        if n == len(self._trail):  # full: drop the oldest quarter
            keep = len(self._trail) * 3 // 4
            self._trail[:keep] = self._trail[n - keep : n]
            n = keep
        self._trail[n] = (p[0], p[1], 0.005)
        self._trail_n = n + 1
        self._trail_changed = True

    def flush(self, timeout: float = 10.0) -> bool:
        """Wait until everything passed to `update` is drawn, the last frame included where the throttle
        skipped it (its scene and figures; the image stays the last one sent). False on timeout; re-raises
        a drawing error."""
        deadline = time.monotonic() + timeout
        skipped, self._skipped = self._skipped, None
        if skipped is None and self._trail_changed:
            skipped = _Work(trail_only=True)
        if skipped is not None:
            if self._trail_changed:
                self._take_trail(skipped, time.monotonic())
            self._submit(skipped)
        with self._cv:
            while (self._work is not None or self._busy) and self._error is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
        if self._error is not None:
            raise RuntimeError(f"the preview stopped drawing: {self._error!r}") from self._error
        return True

    def close(self) -> None:
        """Stop drawing and serving (idempotent)."""
        with self._cv:
            if self._stop:
                return
            self._stop = True
            self._cv.notify_all()
        self._thread.join(timeout=10.0)
        with _quiet():
            self.server.stop()

    def __enter__(self) -> Preview:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- the drawing thread ----------------------------------------------------------------------------

    def _run(self) -> None:
        try:
            # the first avatar (neutral stance at the origin) compiles forward kinematics here, not in the
            # tracker's first update
            self._draw(_Work(frame=None))
        except Exception as err:  # the tracker goes on; flush() reports it
            self._fail(err)
            return
        while True:
            with self._cv:
                while self._work is None and not self._stop:
                    self._cv.wait()
                if self._stop:
                    return
                work, self._work, self._busy = self._work, None, True
            try:
                self._draw(work)
            except Exception as err:
                self._fail(err)
                return
            finally:
                with self._cv:
                    self._busy = False
                    self._cv.notify_all()

    def _fail(self, err: BaseException) -> None:
        print(f"llt: preview: drawing failed, the page stops updating: {err!r}", file=sys.stderr)
        with self._cv:
            self._error = err
            self._cv.notify_all()

    def _draw(self, work: _Work) -> None:
        h = self.handles
        f = work.frame
        with self.server.atomic():
            if work.trail is not None and len(work.trail) > 1:
                h.trail.points = np.stack([work.trail[:-1], work.trail[1:]], 1)
                h.trail.visible = True
            if work.trail_only:
                return
            if self._skeleton_changed:
                self._skeleton_changed = False
                self._segments = None
                for side, box in enumerate(h.feet):
                    for key, value in page.shoe_box(self.skeleton, side).items():
                        setattr(box, key, value)
            if f is not None:
                self._T_world_waist = np.asarray(f["T_world_waist"], np.float64)
            T_world_waist = self._T_world_waist  # without a frame (calibrating): where the last one was
            if f is not None or self.frames_drawn == 0:  # the first: the neutral stance at the origin
                q = np.asarray(self.skeleton.q_neutral if f is None else f["q"], np.float64)
                self._draw_avatar(q, T_world_waist)
            if f is not None:
                self._draw_feet(f, T_world_waist)
                h.dashboard.content = page.dashboard_text(f)
            self._place_world(T_world_waist)
            camera = self.camera
            if camera is not None and camera.T_waist_camera is not None:
                T_world_camera = T_world_waist @ np.asarray(camera.T_waist_camera, np.float64)
                self._draw_markers(work.markers, T_world_camera)
                w, hgt = (float(v) for v in camera.image_size)
                h.frustum.fov = float(2 * np.arctan2(hgt / 2, camera.pinhole.fy))
                h.frustum.aspect = w / hgt
                h.frustum.position = T_world_camera[:3, 3]
                h.frustum.wxyz = page.wxyz(T_world_camera[:3, :3])
                h.frustum.visible = True
            h.status.content = page.status_text(work.status)
        if work.picture is not None:
            h.image.image = page.panel_image(work.picture, self.camera)
            self.images_drawn += 1
        self.frames_drawn += 1

    def _place_world(self, T_world_waist: np.ndarray) -> None:
        """Following, the world is turned and moved so that the avatar stands at the origin facing +x (the
        initial view looks at it from behind-left); its heading is smoothed so the gait's trunk sway does
        not rock the floor."""
        h = self.handles
        if not h.follow.value:
            h.world.position, h.world.wxyz = (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)
            self._view_yaw = None
            return
        yaw = float(np.arctan2(T_world_waist[1, 0], T_world_waist[0, 0]))
        now = time.monotonic()
        if self._view_yaw is None:
            self._view_yaw = yaw
        else:
            alpha = 1.0 - np.exp(-(now - self._view_time) / _FOLLOW_TAU_S)
            self._view_yaw += alpha * float(np.angle(np.exp(1j * (yaw - self._view_yaw))))
        self._view_time = now
        c, s = np.cos(-self._view_yaw), np.sin(-self._view_yaw)
        x, y = T_world_waist[0, 3], T_world_waist[1, 3]
        h.world.wxyz = (np.cos(-self._view_yaw / 2), 0.0, 0.0, np.sin(-self._view_yaw / 2))
        h.world.position = (-(c * x - s * y), -(s * x + c * y), 0.0)

    def _draw_avatar(self, q: np.ndarray, T_world_waist: np.ndarray) -> None:
        points, segments = kin.avatar_world_points(self.skeleton, q[None], T_world_waist[None])
        if self._segments is None:
            self._segments = np.asarray(segments, np.int64)
        self.handles.avatar.points = points[0][self._segments]
        self.handles.joints.points = points[0]

    def _draw_feet(self, f: Mapping[str, np.ndarray], T_world_waist: np.ndarray) -> None:
        h = self.handles
        Ts = T_world_waist @ np.asarray(f["Ts_waist_foot"], np.float64)  # (2, 4, 4) IK targets
        kinds = np.asarray(f["fit_kind"]).reshape(2)
        for side in range(2):
            h.foot_frames[side].position = Ts[side, :3, 3]
            h.foot_frames[side].wxyz = page.wxyz(Ts[side, :3, :3])
            h.foot_frames[side].visible = True
            h.feet[side].color = page.FIT_COLOURS.get(int(kinds[side]), page.FIT_COLOURS[0])

    def _draw_markers(
        self, markers: tuple[np.ndarray, np.ndarray] | None, T_world_camera: np.ndarray
    ) -> None:
        h = self.handles
        if markers is None or not markers[1].any():
            h.markers.visible = False
            return
        p_camera, visible = markers
        p_world = p_camera @ T_world_camera[:3, :3].T + T_world_camera[:3, 3]  # (2, 3, 3)
        colours = np.broadcast_to(np.array(_MARKER_COLOURS, np.uint8)[:, None], (*VISIBLE_SHAPE, 3))  # RGB
        h.markers.points = p_world[visible]
        h.markers.colors = colours[visible]
        h.markers.visible = True
