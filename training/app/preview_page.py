"""The preview's page (`training.app.preview`): its scene graph and GUI, built once, the camera view |
dashboard image and the panels' text. Functions of what they draw, no state: the `Preview` keeps that."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import cv2
import numpy as np

import kinematics as kin
from llt_jax.markers import MARKERS_SHAPE, N_MARKERS_TOTAL, VISIBLE_SHAPE

if TYPE_CHECKING:
    import viser

    import llt_jax as L

FIT_COLOURS = {2: (40, 180, 60), 1: (240, 170, 20), 0: (220, 40, 40)}  # RGB: 3D fit, planar fit, not seen
SHOE_WIDTH, SHOE_HEIGHT = 0.09, 0.04  # metres, the drawn shoe boxes
PANEL_WIDTH = 560  # CSS pixels: the camera view | dashboard image is 720 x 480 for a portrait mount


@dataclasses.dataclass(frozen=True)
class PreviewHandles:
    """The viser handles the preview updates (read them to see what the page shows)."""

    world: Any
    """FrameHandle `/world`: the tracker's world; following, turned and moved so that the avatar stands at
    the origin facing +x."""
    avatar: Any
    """LineSegmentsHandle: the stick figure's segments, points (S, 2, 3) in the world."""
    joints: Any
    """PointCloudHandle: the stick figure's points (P, 3)."""
    foot_frames: tuple[Any, Any]
    """FrameHandles: the feet's IK targets (left, right), posed in the world, with their axes."""
    feet: tuple[Any, Any]
    """BoxHandles: a shoe on each IK target (heel to toe long), coloured by how the foot was found."""
    markers: Any
    """PointCloudHandle: the detected markers in the world (hidden when none is seen)."""
    trail: Any
    """LineSegmentsHandle: the waist's path on the floor."""
    frustum: Any
    """CameraFrustumHandle: the waist camera (hidden until the camera's mount is known)."""
    image: Any
    """GuiImageHandle: camera view | dashboard."""
    dashboard: Any
    """GuiMarkdownHandle: speeds, turn and time."""
    status: Any
    """GuiMarkdownHandle: calibration, latency, frame rate, feet seen."""
    follow: Any
    """GuiCheckboxHandle: keep the avatar in the middle of the view."""


class Picture(NamedTuple):
    """One frame's camera view | dashboard: the colour image with that frame's markers and feet."""

    colour: np.ndarray | None  # (H, W, 3) uint8 RGB
    markers: tuple[np.ndarray, np.ndarray] | None
    frame: dict[str, np.ndarray] | None


def wxyz(R: np.ndarray) -> np.ndarray:
    from viser import transforms as vtf

    return vtf.SO3.from_matrix(np.asarray(R, np.float64)).wxyz


def build_page(server: viser.ViserServer, shoes: Sequence[Mapping[str, Any]]) -> PreviewHandles:
    """The scene and the GUI, built once (no node is added later): `shoes` are the left and right
    `shoe_box`es. Over 80 lines as a list of the page's nodes, top to bottom, and their settings."""
    server.gui.configure_theme(show_share_button=False, control_width="medium")
    server.initial_camera.position = (-1.8, 1.4, 1.35)
    server.initial_camera.look_at = (0.3, 0.0, 0.5)
    scene = server.scene
    world = scene.add_frame("/world", show_axes=False)
    scene.add_grid(
        "/world/floor",
        width=40.0,
        height=40.0,
        plane="xy",
        cell_size=0.5,
        section_size=1.0,
        infinite_grid=True,
        fade_distance=25.0,
    )
    avatar = scene.add_line_segments("/world/avatar", np.zeros((1, 2, 3)), (30, 30, 30), thickness=0.025)
    joints = scene.add_point_cloud(
        "/world/avatar_joints",
        np.zeros((1, 3)),
        (200, 30, 30),
        point_size=0.025,
        point_shape="circle",
        precision="float32",
    )
    foot_frames = tuple(
        scene.add_frame(f"/world/foot_{side}", axes_length=0.08, axes_radius=0.005, visible=False)
        for side in ("left", "right")
    )
    feet = tuple(
        scene.add_box(f"/world/foot_{side}/shoe", FIT_COLOURS[0], **shoe)
        for shoe, side in zip(shoes, ("left", "right"), strict=True)
    )
    markers = scene.add_point_cloud(
        "/world/markers",
        np.zeros((N_MARKERS_TOTAL, 3)),
        np.zeros((N_MARKERS_TOTAL, 3), np.uint8),
        point_size=0.022,
        point_shape="circle",
        precision="float32",
        visible=False,
    )
    trail = scene.add_line_segments(
        "/world/trail", np.zeros((1, 2, 3)), (255, 140, 0), thickness=0.02, visible=False
    )
    frustum = scene.add_camera_frustum(
        "/world/camera", fov=1.0, aspect=4 / 3, scale=0.12, color=(90, 90, 90), visible=False
    )

    gui = server.gui
    # one column on the left: the figures above, camera view | dashboard below; the 3D view beside it
    gui.main_panel.dock_left()
    gui.main_panel.set_width(PANEL_WIDTH)
    panel = gui.add_panel()
    with panel.add_tab("camera view | dashboard"):
        image = gui.add_image(np.full((240, 480, 3), 40, np.uint8), jpeg_quality=80)
    panel.dock_below(gui.main_panel)
    gui.add_markdown("**Dashboard**")
    dashboard = gui.add_markdown(dashboard_text(None))
    gui.add_markdown("**Status**")
    status = gui.add_markdown(status_text({}))
    follow = gui.add_checkbox("follow the avatar", initial_value=True)
    gui.add_markdown(
        "Feet: <span style='color:#28b43c'>■</span> 3D fit · <span style='color:#f0aa14'>■</span> "
        "planar fit · <span style='color:#dc2828'>■</span> not seen (extrapolated). "
        "Orange line: the waist's path."
    )
    return PreviewHandles(
        world=world,
        avatar=avatar,
        joints=joints,
        foot_frames=foot_frames,
        feet=feet,
        markers=markers,
        trail=trail,
        frustum=frustum,
        image=image,
        dashboard=dashboard,
        status=status,
        follow=follow,
    )


def shoe_box(skeleton: kin.Skeleton, side: int) -> dict[str, Any]:
    """A shoe-sized box in the foot's frame: heel to toe long, standing on the sole's line."""
    heel, toe = np.asarray(skeleton.points_foot, np.float64)[side]
    length = float(np.linalg.norm(toe - heel))
    x = (toe - heel) / length
    y = np.cross([0.0, 0.0, 1.0], x)
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    return dict(
        dimensions=(length, SHOE_WIDTH, SHOE_HEIGHT),
        position=(heel + toe) / 2 + z * SHOE_HEIGHT / 2,
        wxyz=wxyz(np.stack([x, y, z], 1)),
    )


def panel_image(picture: Picture, camera: L.CameraRig | None) -> np.ndarray:
    """camera view | dashboard (RGB, `video.PANEL_H` high), as in track.mp4."""
    from training.app import video as V

    f = picture.frame
    labels = np.zeros(3) if f is None else np.asarray(f["labels"], np.float64)
    omega = 0.0 if f is None else float(f["angular_speed"])
    t = 0.0 if f is None else float(f["time"])
    seen = (False, False) if f is None else tuple(bool(k > 0) for k in np.asarray(f["fit_kind"]).reshape(2))
    dash = V.dashboard_panel(labels, omega, t, None, seen)
    # its title names the truth's grey arrows, which the preview does not draw
    cv2.rectangle(dash, (0, 0), (dash.shape[1], 34), (20, 20, 20), -1)
    cv2.putText(dash, "dashboard", (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (235, 235, 235), 1, cv2.LINE_AA)
    if camera is None:
        return dash
    if picture.markers is None:
        markers, visible = np.zeros(MARKERS_SHAPE), np.zeros(VISIBLE_SHAPE, bool)
    else:
        markers, visible = picture.markers
    T_waist_camera = None if camera.T_waist_camera is None else np.asarray(camera.T_waist_camera, np.float64)
    if f is None or T_waist_camera is None:
        T_camera_foot, fit_kind = np.broadcast_to(np.eye(4), (2, 4, 4)), np.zeros(2, int)
    else:
        seen = f.get("Ts_waist_seen", f["Ts_waist_foot"])  # as fitted, before a planted foot is held
        T_camera_foot = np.linalg.inv(T_waist_camera) @ np.asarray(seen, np.float64)
        fit_kind = np.asarray(f["fit_kind"]).reshape(2)
    cam = V.camera_panel(
        picture.colour,
        np.asarray(camera.intrinsics, np.float64),
        camera.image_size,
        markers,
        visible,
        T_camera_foot,
        fit_kind,
        T_waist_camera,
    )
    return V.compose(cam, dash)


def dashboard_text(f: Mapping[str, np.ndarray] | None) -> str:
    if f is None:
        return "waiting for the tracker's first frame"
    v_fwd, v_left = (float(v) for v in np.asarray(f["labels"])[:2])
    turn = float(np.degrees(float(f["angular_speed"])))
    return (
        "| | |\n|:--|--:|\n"
        f"| forward | {v_fwd:+.2f} m/s |\n"
        f"| left | {v_left:+.2f} m/s |\n"
        f"| turn | {turn:+.1f} °/s |\n"
        f"| time | {float(f['time']):.2f} s |"
    )


def status_text(status: Mapping[str, Any]) -> str:
    calibration = str(status.get("calibration") or "").replace("|", "\\|")  # a table cell
    latency = status.get("latency_ms")
    fps = status.get("fps")
    seen = status.get("feet_seen")
    rows = [
        f"| calibration | {calibration if calibration else '—'} |",
        f"| latency | {'—' if latency is None else f'{float(latency):.1f} ms'} |",
        f"| frame rate | {'—' if fps is None else f'{float(fps):.1f} fps'} |",
    ]
    if seen is None:
        rows.append("| feet seen | — |")
    else:
        left, right = (float(v) for v in np.asarray(seen, np.float64).reshape(2))
        rows.append(f"| feet seen | L {100 * left:.0f} % · R {100 * right:.0f} % |")
    return "| | |\n|:--|--:|\n" + "\n".join(rows)
