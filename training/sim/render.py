"""Synthetic RGB-D rendering of a session: what the waist camera would record (docs/vision.md).

`render_session(session, config)` ray-casts, for every frame, a textured floor, the two shoes
(ellipsoids), the trouser legs (capsules from hip to knee to just above the ankle) and the six markers
(shaded spheres centred on the template's marker positions), then adds what a RealSense-like camera adds:
auto-exposure and lighting changes, sensor noise, motion blur where a foot moves fast during the exposure,
and a depth image with distance-dependent noise, quantisation to 1 mm and holes (zeros) at depth edges
and at random. Ground truth goes with it: marker centres in the camera frame, how many pixels of each
marker are visible, the foot poses.

Everything is computed from the session's arrays (the camera frame of DESIGN.md): marker centres from
`T_world_foot`, `T_world_waist`, `T_waist_camera` and `template`; legs from `legs_world` when the
session has it, else from a two-link leg between the hip (waist +- half the hip width) and the ankle.
The floor is the world plane z = 0.

This module is the frame and session API and the motion blur; the scene and its ray casting are
`training.sim.raycast`, materials, floor texture and exposure `training.sim.shading`, the depth image's
degradations `training.sim.depth_noise`.

Public API: `RenderConfig`, `RenderedFrame`, `render_frames(session, config) -> Iterator[RenderedFrame]`,
`render_session(session, config, progress=False) -> dict`, `ground_truth(session, marker_pixels,
marker_disc_pixels, config) -> dict`, `camera_geometry(session) -> dict` and
`session_window(session, start_s=0.0, seconds=None) -> dict` (the session format's, `llt_jax.session`).

Batching: one frame at a time (numpy and OpenCV); each object is ray-cast only inside its projected
bounding box, so a frame costs what the objects cover rather than every ray against every object.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator, Mapping
from typing import NamedTuple

import numpy as np

from kinematics.geometry_np import invert_transform, transform_points
from llt_jax.camera import Intrinsics, project, unproject
from llt_jax.markers import DEFAULT_LAYOUT, VISIBLE_SHAPE, MarkerColour, shoe_shape
from llt_jax.session import session_window as session_window
from training.sim.depth_noise import depth_camera
from training.sim.observe import SHANK_RADIUS_M, THIGH_RADIUS_M
from training.sim.raycast import Hits, Scene, cast_floor, cast_foot, cast_legs, depth_of
from training.sim.shading import exposure_gain, floor_texture, hsv_rgb, shade

_N_COLOURS = int(np.prod(VISIBLE_SHAPE))  # one colour per marker, in (foot, marker) order


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """What the renderer draws and how the camera degrades it. Defaults: a D435-like camera indoors."""

    marker_radius: float = 0.012
    """Sphere radius of each marker, metres."""
    colours: tuple[MarkerColour, ...] = DEFAULT_LAYOUT.colours
    """Marker colours in (foot, marker) order, 6 entries (the marker layout's, `DEFAULT_LAYOUT.colours`)."""
    exposure_s: float = 0.012
    """Colour exposure time; 0 turns motion blur off."""
    blur_free_px: float = 1.5
    """Image motion during the exposure below which a foot is drawn sharp."""
    max_blur_samples: int = 8
    lighting_changes: bool = True
    """Slow exposure drift, sudden auto-exposure steps and a moving light."""
    colour_noise: float = 2.5
    """Gaussian sensor noise, in 8-bit levels."""
    depth_sigma_at_1m: float = 0.0015
    """Depth noise sigma = this * z**2 (stereo), metres."""
    depth_edge_threshold: float = 0.025
    """A jump in depth between neighbours larger than this (m) makes a hole band at the edge."""
    depth_edge_width: int = 2
    depth_dropout: float = 0.01
    """Fraction of pixels that lose their depth at random (in small clumps)."""
    floor_texture_m: float = 4.0
    """Side of the (tiled) floor texture in metres."""
    thigh_radius: float = THIGH_RADIUS_M
    thigh_start: float = 0.35
    """The trouser thigh is drawn from this fraction of the way from hip to knee."""
    shank_radius: float = SHANK_RADIUS_M
    """Trouser legs (capsules); the same radii as training.sim.observe's occlusion model. The shank stops
    4 cm above the ankle, inside the shoe's top."""
    seed: int = 0


class RenderedFrame(NamedTuple):
    """One rendered frame and how much of each marker it shows."""

    colour: np.ndarray
    """Shape: (H, W, 3) uint8 RGB."""
    depth: np.ndarray
    """Shape: (H, W) uint16 millimetres, 0 = no measurement."""
    marker_pixels: np.ndarray
    """Shape: (2, 3) int: pixels in which each marker is the nearest surface (at the frame time)."""
    marker_disc_pixels: np.ndarray
    """Shape: (2, 3) float: area (px) the marker's disc would cover unoccluded, pi (f r / z)^2."""


def _lerp_pose(T_a: np.ndarray, T_b: np.ndarray, w: float) -> np.ndarray:
    """Pose between T_a and T_b (w in [0, 1]): translation lerped, rotation lerped and re-orthonormalised.

    Not `geometry_np.slerp`: the motion blur samples were drawn with this (nearest rotation to the
    elementwise blend), and the rendered frames stay as they were."""
    T = (1 - w) * T_a + w * T_b
    U, _, Vt = np.linalg.svd(T[..., :3, :3])
    T[..., :3, :3] = U @ Vt
    return T


def camera_geometry(session: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Camera-frame ground truth of every frame: markers (T, 2, 3, 3), T_camera_foot (T, 2, 4, 4),
    legs (T, 2, 3, 3) hip/knee/ankle, floor plane (T, 4) as (n, d) with n . p + d = 0 and n up."""
    T_waist_camera = session["T_waist_camera"].astype(np.float64)
    T_world_camera = session["T_world_waist"].astype(np.float64) @ T_waist_camera
    T_camera_world = invert_transform(T_world_camera)  # (T, 4, 4)
    T_camera_foot = T_camera_world[:, None] @ session["T_world_foot"].astype(np.float64)  # (T, 2, 4, 4)
    template = session["template"].astype(np.float64)
    markers = transform_points(T_camera_foot[:, :, None], template[None])  # (T, 2, 3, 3)
    if "legs_world" in session:
        legs_world = session["legs_world"].astype(np.float64)
    else:
        legs_world = _synthetic_legs(session)
    legs = transform_points(T_camera_world[:, None, None], legs_world)
    n = T_camera_world[:, :3, 2]  # world z in the camera frame
    # the floor passes through the world origin
    d = T_camera_world[:, 2, 3] * 0.0 - np.einsum("ti,ti->t", n, T_camera_world[:, :3, 3])
    return {
        "markers": markers,
        "T_camera_foot": T_camera_foot,
        "legs": legs,
        "floor": np.concatenate([n, d[:, None]], 1),
    }


def _synthetic_legs(session: Mapping[str, np.ndarray]) -> np.ndarray:
    """Hip, knee, ankle (T, 2, 3, 3) in the world from the waist and foot poses: a two-link leg."""
    subject = {}
    if "subject" in session:
        try:
            subject = json.loads(str(session["subject"]))
        except json.JSONDecodeError:
            subject = {}
    hip_width = float(subject.get("hip_width", 0.18))
    T_world_waist = session["T_world_waist"].astype(np.float64)
    T_world_foot = session["T_world_foot"].astype(np.float64)
    side = np.array([[0.0, 0.5, -0.05], [0.0, -0.5, -0.05]]) * np.array([1.0, hip_width, 1.0])
    hip = transform_points(T_world_waist[:, None], side[None])  # (T, 2, 3)
    ankle = T_world_foot[:, :, :3, 3]
    forward = np.broadcast_to(T_world_waist[:, None, :3, 0], hip.shape)
    axis = ankle - hip
    dist = np.linalg.norm(axis, axis=-1, keepdims=True)
    # each leg segment is half the shortest usual hip-ankle distance (a little more): knees are nearly
    # straight when standing and bend in swing; a longer reach than that straightens the leg. (The subject's
    # leg_length may be measured differently, so it is not used.)
    half = 0.51 * float(np.percentile(dist, 5))
    u = axis / np.maximum(dist, 1e-9)
    perp = forward - np.sum(forward * u, -1, keepdims=True) * u
    perp /= np.maximum(np.linalg.norm(perp, axis=-1, keepdims=True), 1e-9)
    bend = np.sqrt(np.maximum(half**2 - (0.5 * dist) ** 2, 0.0))
    knee = hip + 0.5 * axis + bend * perp
    return np.stack([hip, knee, ankle], axis=2)


def _foot_motion(scene: Scene, geo, i: int, f: int, half: float):
    """Image motion (px) of foot f's markers during the exposure, and the region it sweeps."""
    K = scene.K
    ends = [_at(geo, i, s)[1][f] for s in (-half, half)]
    uv = []
    for m in ends:
        p_camera = m.copy()
        p_camera[:, 2] = np.maximum(m[:, 2], 1e-3)  # no division by zero for a marker at the lens
        uv.append(project(p_camera, K)[0])
    motion = float(np.max(np.linalg.norm(uv[1] - uv[0], axis=-1)))
    pts = np.concatenate(uv)
    zmin = float(min(e[:, 2].min() for e in ends))
    if not np.isfinite(motion) or zmin <= 0.05:
        return 0.0, None
    pad = K.fx * 0.2 / zmin
    x0, x1 = int(max(0, pts[:, 0].min() - pad)), int(min(scene.shape[1], pts[:, 0].max() + pad))
    y0, y1 = int(max(0, pts[:, 1].min() - pad)), int(min(scene.shape[0], pts[:, 1].max() + pad))
    if x0 >= x1 or y0 >= y1:
        return motion, None
    return motion, (slice(y0, y1), slice(x0, x1))


def _at(geo, i: int, s: float):
    """Camera-frame feet and markers at frame time i + s (s in frames, |s| <= 1), interpolated."""
    T = len(geo["markers"])
    j = min(i + 1, T - 1) if s >= 0 else max(i - 1, 0)
    w = abs(s)
    T_camera_foot = _lerp_pose(geo["T_camera_foot"][i].copy(), geo["T_camera_foot"][j].copy(), w)
    return T_camera_foot, (1 - w) * geo["markers"][i] + w * geo["markers"][j]


def _render_one(scene: Scene, geo, i: int, cfg: RenderConfig, light, T_world_camera, fps):
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        return _render_one_inner(scene, geo, i, cfg, light, T_world_camera, fps)


def _render_one_inner(scene: Scene, geo, i: int, cfg: RenderConfig, light, T_world_camera, fps):
    """Colour (linear), depth z and object ids of frame i.

    Motion blur: a foot whose markers move more than `blur_free_px` during the exposure (centred on the
    frame time) is drawn at several poses interpolated between the neighbouring frames and averaged
    over what lies behind it (the floor and legs, drawn sharp). Depth and ids are at the frame time."""
    full = (slice(0, scene.shape[0]), slice(0, scene.shape[1]))
    half = 0.5 * cfg.exposure_s * fps
    blurred = {}
    for f in range(2):
        if cfg.exposure_s > 0:
            motion, region = _foot_motion(scene, geo, i, f, half)
            if motion > cfg.blur_free_px and region is not None:
                blurred[f] = (int(np.clip(np.ceil(motion / 1.5), 2, cfg.max_blur_samples)), region)
    T_camera_foot, markers, legs = geo["T_camera_foot"][i], geo["markers"][i], geo["legs"][i]
    r = cfg.marker_radius
    hits = Hits(scene.dirs)
    cast_legs(scene, hits, *full, legs, cfg.thigh_start, cfg.thigh_radius, cfg.shank_radius)
    for f in range(2):
        if f not in blurred:
            cast_foot(scene, hits, *full, f, T_camera_foot[f], markers[f], r)
    cast_floor(hits, geo["floor"][i])
    rgb = shade(scene, hits, light, T_world_camera)
    # the blurred feet: sharp at the frame time for depth and ids, averaged over the exposure for colour
    background_t = hits.t.copy()
    for f, (n, (ys, xs)) in blurred.items():
        acc = np.zeros(rgb[ys, xs].shape, np.float32)
        back_rgb, back_t = rgb[ys, xs], background_t[ys, xs]
        for s in np.linspace(-half, half, n):
            T_camera_foot_s, markers_s = _at(geo, i, float(s))
            sub = Hits(scene.dirs[ys, xs])
            cast_foot(scene, sub, ys, xs, f, T_camera_foot_s[f], markers_s[f], r)
            front = sub.t < back_t
            if front.any():
                sub_rgb = shade(scene, sub, light, T_world_camera)
                acc += np.where(front[..., None], sub_rgb, back_rgb)
            else:
                acc += back_rgb
        rgb[ys, xs] = acc / n
    for f in blurred:
        cast_foot(scene, hits, *full, f, T_camera_foot[f], markers[f], r)
    return rgb, depth_of(hits), hits.obj


def render_frames(
    session: Mapping[str, np.ndarray], config: RenderConfig = RenderConfig()
) -> Iterator[RenderedFrame]:
    """Render every frame of `session` (see the module docstring), one at a time."""
    if len(config.colours) != _N_COLOURS:
        raise ValueError(
            f"RenderConfig.colours must hold {_N_COLOURS} marker colours, got {len(config.colours)}"
        )
    rng = np.random.default_rng(config.seed)
    marker_rgb = np.stack([hsv_rgb(c.hue, c.saturation, c.value) for c in config.colours])
    K = Intrinsics.of(session["intrinsics"], "render_frames: session['intrinsics']")
    w, h = (int(v) for v in session["image_size"])
    depth_range = session["depth_range"].astype(np.float64)
    fps = float(session["fps"])
    times = session["timestamps"].astype(np.float64)
    geo = camera_geometry(session)
    T_waist_camera = session["T_waist_camera"].astype(np.float64)
    Ts_world_camera = session["T_world_waist"].astype(np.float64) @ T_waist_camera  # (T, 4, 4)
    u, v = np.meshgrid(np.arange(w) + 0.0, np.arange(h) + 0.0)
    dirs = unproject(np.stack([u, v], -1), np.ones_like(u), K)  # (H, W, 3): the ray through each pixel
    dirs = (dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)).astype(np.float32)
    template = session["template"].astype(np.float64)
    ankle_height = float(np.clip(np.percentile(session["T_world_foot"][:, :, 2, 3], 5), 0.05, 0.14))
    subject = json.loads(str(session.get("subject", "{}")) or "{}")
    foot_length = float(subject.get("foot_length", 0.26))
    shapes = [shoe_shape(template[f], ankle_height, foot_length) for f in range(2)]
    shoe_palette = np.array([[0.92, 0.92, 0.9], [0.25, 0.25, 0.27], [0.55, 0.55, 0.58], [0.38, 0.35, 0.5]])
    trouser_palette = np.array(
        [[0.2, 0.25, 0.45], [0.12, 0.12, 0.13], [0.55, 0.48, 0.35], [0.35, 0.35, 0.38]]
    )
    shoe = shoe_palette[rng.integers(len(shoe_palette))]
    scene = Scene(
        K=K,
        shape=(h, w),
        dirs=dirs,
        texture=floor_texture(rng, config.colours).astype(np.float32),
        tex_scale=1024 / config.floor_texture_m,
        shoe=np.stack(shapes),
        marker_rgb=marker_rgb.reshape(*VISIBLE_SHAPE, 3),  # (foot, marker, rgb)
        shoe_rgb=np.stack([shoe, shoe]),
        trouser_rgb=trouser_palette[rng.integers(len(trouser_palette))],
    )
    duration = times[-1] - times[0] + 1e-9
    n_steps = max(1, int(duration / 4.0))
    steps = np.stack([times[0] + rng.uniform(0, duration, n_steps), rng.uniform(0.75, 1.3, n_steps)], -1)
    light_phase = rng.uniform(0, 2 * np.pi)
    vignette = (1.0 - 0.25 * (((u - K.cx) / w) ** 2 + ((v - K.cy) / h) ** 2))[..., None].astype(np.float32)
    for i in range(len(times)):
        t = times[i]
        ang = light_phase + (0.15 * t if config.lighting_changes else 0.0)
        ldir = np.array([0.4 * np.cos(ang), 0.4 * np.sin(ang), 1.0])
        ldir_world = ldir / np.linalg.norm(ldir)
        T_world_camera = Ts_world_camera[i]
        lamp_xy = T_world_camera[:2, 3] + 1.5 * np.array([np.cos(ang), np.sin(ang)])
        light = np.concatenate([T_world_camera[:3, :3].T @ ldir_world, lamp_xy])
        rgb, z, obj = _render_one(scene, geo, i, config, light, T_world_camera, fps)
        gain = exposure_gain(t, steps, config.lighting_changes)
        img = rgb * (gain * 255.0) * vignette
        img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(config.colour_noise)
        colour = np.clip(np.round(img), 0, 255).astype(np.uint8)
        depth = depth_camera(
            z,
            rng,
            depth_range,
            config.depth_sigma_at_1m,
            config.depth_edge_threshold,
            config.depth_edge_width,
            config.depth_dropout,
        )
        counts = np.bincount(obj[obj >= 0].astype(np.int64).ravel(), minlength=_N_COLOURS)[
            :_N_COLOURS
        ].reshape(VISIBLE_SHAPE)
        zc = np.maximum(geo["markers"][i, ..., 2], 1e-6)
        disc = np.pi * (np.sqrt(K.fx * K.fy) * config.marker_radius / zc) ** 2 * (zc > 0)
        yield RenderedFrame(colour, depth, counts.astype(np.int32), disc.astype(np.float32))


def render_session(
    session: Mapping[str, np.ndarray], config: RenderConfig = RenderConfig(), progress: bool = False
) -> dict[str, np.ndarray]:
    """Render all frames into memory: colour (T, H, W, 3), depth (T, H, W) and the ground truth.

    Returns a dict with `colour`, `depth`, `timestamps`, `intrinsics`, `floor_normal_camera` and
    `ground_truth` (a dict: `markers` (T, 2, 3, 3) centres in the camera frame, `marker_visible`
    (T, 2, 3) bool (at least a fifth of the disc and 3 pixels seen), `marker_pixels` (T, 2, 3),
    `marker_disc_pixels` (T, 2, 3), `T_camera_foot` (T, 2, 4, 4), `marker_radius` ()).
    """
    frames = render_frames(session, config)
    if progress:
        from tqdm import tqdm

        frames = tqdm(frames, total=len(session["timestamps"]), desc="render", unit="frame")
    colour, depth, pixels, disc = [], [], [], []
    for fr in frames:
        colour.append(fr.colour)
        depth.append(fr.depth)
        pixels.append(fr.marker_pixels)
        disc.append(fr.marker_disc_pixels)
    return {
        "colour": np.stack(colour),
        "depth": np.stack(depth),
        "timestamps": session["timestamps"].astype(np.float64),
        "intrinsics": session["intrinsics"].astype(np.float32),
        "floor_normal_camera": session["floor_normal_camera"].astype(np.float32),
        "ground_truth": ground_truth(session, np.stack(pixels), np.stack(disc), config),
    }


def ground_truth(session, marker_pixels, marker_disc_pixels, config: RenderConfig) -> dict[str, np.ndarray]:
    """The rendered recording's ground truth (the `ground_truth` dict of `render_session`) from the
    session and the per-frame pixel counts `marker_pixels`, `marker_disc_pixels` (T, 2, 3)."""
    geo = camera_geometry(session)
    visible = (marker_pixels >= 3) & (marker_pixels >= 0.2 * marker_disc_pixels)
    return {
        "markers": geo["markers"].astype(np.float32),
        "marker_visible": visible,
        "marker_pixels": marker_pixels.astype(np.int32),
        "marker_disc_pixels": marker_disc_pixels.astype(np.float32),
        "T_camera_foot": geo["T_camera_foot"].astype(np.float32),
        "marker_radius": np.float32(config.marker_radius),
    }
