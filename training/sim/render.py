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

Batching: one frame at a time (numpy and OpenCV); each object is ray-cast only inside its projected
bounding box, so a 640x480 frame takes a few tens of milliseconds.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator, Mapping
from typing import NamedTuple

import cv2
import numpy as np

from llt_jax._markers import DEFAULT_COLOURS, MarkerColour, shoe_shape

LEFT_RIGHT = ("left", "right")


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """What the renderer draws and how the camera degrades it. Defaults: a D435-like camera indoors."""

    marker_radius: float = 0.012
    """Sphere radius of each marker, metres."""
    colours: tuple[MarkerColour, ...] = DEFAULT_COLOURS
    """Marker colours in (foot, marker) order, 6 entries (llt_jax.vision.DEFAULT_COLOURS)."""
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
    thigh_radius: float = 0.06
    thigh_start: float = 0.35
    """The trouser thigh is drawn from this fraction of the way from hip to knee."""
    shank_radius: float = 0.045
    """Trouser legs (capsules); the same radii as training.sim.observe's occlusion model. The shank stops
    4 cm above the ankle, inside the shoe's top."""
    seed: int = 0


class RenderedFrame(NamedTuple):
    colour: np.ndarray
    """Shape: (H, W, 3) uint8 RGB."""
    depth: np.ndarray
    """Shape: (H, W) uint16 millimetres, 0 = no measurement."""
    marker_pixels: np.ndarray
    """Shape: (2, 3) int: pixels in which each marker is the nearest surface (at the frame time)."""
    marker_disc_pixels: np.ndarray
    """Shape: (2, 3) float: area (px) the marker's disc would cover unoccluded, pi (f r / z)^2."""


# ------------------------------------------------------------------ geometry helpers


def _inv(T: np.ndarray) -> np.ndarray:
    R, t = T[..., :3, :3], T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def _apply(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,...j->...i", T[..., :3, :3], p) + T[..., :3, 3]


def _lerp_pose(Ta: np.ndarray, Tb: np.ndarray, w: float) -> np.ndarray:
    """Pose between Ta and Tb (w in [0, 1]): translation lerped, rotation lerped and re-orthonormalised."""
    T = (1 - w) * Ta + w * Tb
    U, _, Vt = np.linalg.svd(T[..., :3, :3])
    T[..., :3, :3] = U @ Vt
    return T


def camera_geometry(session: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Camera-frame ground truth of every frame: markers (T, 2, 3, 3), T_camera_foot (T, 2, 4, 4),
    legs (T, 2, 3, 3) hip/knee/ankle, floor plane (T, 4) as (n, d) with n . p + d = 0 and n up."""
    T_wc = session["T_world_waist"].astype(np.float64) @ session["T_waist_camera"].astype(np.float64)
    T_cw = _inv(T_wc)  # (T, 4, 4)
    T_cf = T_cw[:, None] @ session["T_world_foot"].astype(np.float64)  # (T, 2, 4, 4)
    template = session["template"].astype(np.float64)
    markers = _apply(T_cf[:, :, None], template[None])  # (T, 2, 3, 3)
    if "legs_world" in session:
        legs_w = session["legs_world"].astype(np.float64)
    else:
        legs_w = _synthetic_legs(session)
    legs = _apply(T_cw[:, None, None], legs_w)
    n = T_cw[:, :3, 2]  # world z in the camera frame
    d = T_cw[:, 2, 3] * 0.0 - np.einsum("ti,ti->t", n, T_cw[:, :3, 3])  # floor passes through world origin
    return {
        "markers": markers,
        "T_camera_foot": T_cf,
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
    T_ww, T_wf = session["T_world_waist"].astype(np.float64), session["T_world_foot"].astype(np.float64)
    side = np.array([[0.0, 0.5, -0.05], [0.0, -0.5, -0.05]]) * np.array([1.0, hip_width, 1.0])
    hip = _apply(T_ww[:, None], side[None])  # (T, 2, 3)
    ankle = T_wf[:, :, :3, 3]
    forward = np.broadcast_to(T_ww[:, None, :3, 0], hip.shape)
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


# ------------------------------------------------------------------ ray casting (camera at the origin)


class _Hits:
    """Nearest hit per pixel inside a region: distance along the unit ray, object id, normal."""

    def __init__(self, dirs: np.ndarray):
        self.dirs = dirs  # (h, w, 3) unit rays
        self.t = np.full(dirs.shape[:2], np.inf, np.float32)
        self.obj = np.full(dirs.shape[:2], -2, np.int16)  # -2 nothing, -1 floor
        self.normal = np.zeros(dirs.shape, np.float32)

    def offer(self, t: np.ndarray, normal: np.ndarray, obj: int, ys: slice, xs: slice) -> None:
        sub_t = self.t[ys, xs]
        better = np.isfinite(t) & (t > 0) & (t < sub_t)
        sub_t[better] = t[better]
        self.obj[ys, xs][better] = obj
        self.normal[ys, xs][better] = normal[better]


def _box(center: np.ndarray, radius: float, K: np.ndarray, shape: tuple[int, int], pad: int = 2):
    """Pixel slices covering a sphere of `radius` at `center` (camera frame), or None if not in view."""
    z = center[2]
    if z <= radius * 1.05:
        return None
    fx, fy, cx, cy = K
    u, v = fx * center[0] / z + cx, fy * center[1] / z + cy
    # the projected sphere's extent, conservatively
    s = radius / np.sqrt(max(z * z - radius * radius, 1e-12))
    ru, rv = fx * s * (1 + abs(center[0] / z) * 2) + pad, fy * s * (1 + abs(center[1] / z) * 2) + pad
    h, w = shape
    x0, x1 = int(max(0, np.floor(u - ru))), int(min(w, np.ceil(u + ru) + 1))
    y0, y1 = int(max(0, np.floor(v - rv))), int(min(h, np.ceil(v + rv) + 1))
    if x0 >= x1 or y0 >= y1:
        return None
    return slice(y0, y1), slice(x0, x1)


def _sphere(d: np.ndarray, c: np.ndarray, r: float):
    b = d @ c
    disc = b * b - (c @ c - r * r)
    t = np.where(disc >= 0, b - np.sqrt(np.maximum(disc, 0)), np.inf)
    p = d * t[..., None]
    return t, (p - c) / r


def _ellipsoid(d: np.ndarray, c: np.ndarray, R: np.ndarray, axes: np.ndarray):
    """Ray-ellipsoid: centre c, rotation R (columns = axes directions), semi-axes `axes`."""
    dl = (d @ R) / axes  # ray in the unit-sphere space
    ol = -(c @ R) / axes
    a = np.sum(dl * dl, -1)
    b = dl @ ol
    cc = ol @ ol - 1.0
    disc = b * b - a * cc
    t = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / a, np.inf)
    pl = ol + dl * t[..., None]
    n = (pl / axes) @ R.T
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    return t, n


def _capsule(d: np.ndarray, pa: np.ndarray, pb: np.ndarray, r: float):
    """Ray-capsule (Inigo Quilez's closed form) with the ray starting at the origin."""
    ba = pb - pa
    oa = -pa
    baba = ba @ ba
    bard = d @ ba
    baoa = ba @ oa
    rdoa = d @ oa
    oaoa = oa @ oa
    a = baba - bard * bard
    b = baba * rdoa - baoa * bard
    c = baba * oaoa - baoa * baoa - r * r * baba
    h = b * b - a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t_body = (-b - np.sqrt(np.maximum(h, 0))) / a
    y = baoa + t_body * bard
    body = (h >= 0) & (y > 0) & (y < baba) & (a > 1e-12)
    # caps
    t = np.full(d.shape[:-1], np.inf)
    for end in (pa, pb):
        tc, _ = _sphere(d, end, r)
        t = np.minimum(t, tc)
    t = np.where(body, t_body, t)
    t = np.where(h >= 0, t, t)
    p = d * t[..., None]
    s = np.clip(((p - pa) @ ba) / baba, 0.0, 1.0)
    n = (p - (pa + s[..., None] * ba)) / r
    return t, n


def _capsule_radius_box(pa, pb, r, K, shape, near: float = 0.03):
    """Pixel slices covering a capsule: its axis sampled, clipped to z > near, each sample padded by r."""
    s = np.linspace(0.0, 1.0, 12)[:, None]
    pts = pa + s * (pb - pa)
    pts = pts[pts[:, 2] > near + r]
    if len(pts) == 0:
        return None
    fx, fy, cx, cy = K
    z = pts[:, 2]
    u, v = fx * pts[:, 0] / z + cx, fy * pts[:, 1] / z + cy
    # between samples the axis moves at most half a sample spacing; pad by that and the radius
    gap = np.linalg.norm(pb - pa) / 22 + r
    pu, pv = fx * gap / (z - r) * 1.2 + 2, fy * gap / (z - r) * 1.2 + 2
    h, w = shape
    x0, x1 = int(max(0, np.floor((u - pu).min()))), int(min(w, np.ceil((u + pu).max()) + 1))
    y0, y1 = int(max(0, np.floor((v - pv).min()))), int(min(h, np.ceil((v + pv).max()) + 1))
    if x0 >= x1 or y0 >= y1:
        return None
    return slice(y0, y1), slice(x0, x1)


# ------------------------------------------------------------------ textures and materials


def _hsv_rgb(h: float, s: float, v: float) -> np.ndarray:
    """OpenCV HSV (h in [0, 180), s, v in [0, 255]) -> RGB float in [0, 1]."""
    px = np.uint8([[[int(round(h)) % 180, int(round(s)), int(round(v))]]])
    return cv2.cvtColor(px, cv2.COLOR_HSV2RGB)[0, 0].astype(np.float64) / 255.0


def floor_texture(
    rng: np.random.Generator, colours: tuple[MarkerColour, ...], size: int = 1024
) -> np.ndarray:
    """A tiling floor texture (size, size, 3) float32 RGB in four materials, so a walk crosses several:
    wood planks (orange-brown, near the red and yellow markers' hues), grey concrete, a checker of
    desaturated green and cyan tiles with grout, and a rug striped in hues halfway between the markers'
    with desaturated spots of each marker's own hue. A tracker has to use saturation, size and shape,
    not hue alone."""
    yy, xx = (np.mgrid[0:size, 0:size] / size).astype(np.float32)

    def noise(scale: int, amp: float) -> np.ndarray:
        n = rng.standard_normal((scale, scale)).astype(np.float32)
        return amp * cv2.resize(n, (size, size), interpolation=cv2.INTER_CUBIC)

    ones = np.ones_like(xx)
    plank = np.floor(yy * 24)
    grain = 0.08 * np.sin(xx * 300 + noise(16, 3.0)) + noise(64, 0.04)
    wood = np.stack([12 + 3 * np.sin(plank * 1.7), 150 * ones, 150 + 60 * grain], -1)
    concrete = np.stack([100 * ones, 12 * ones, 140 + noise(32, 12) + noise(128, 6)], -1)
    tile = (np.floor(xx * 16) + np.floor(yy * 16)) % 2
    grout = np.minimum(np.abs((xx * 16) % 1 - 0.5), np.abs((yy * 16) % 1 - 0.5)) > 0.47
    tiles = np.stack([45 + 30 * tile, 60 + 20 * tile, 170 + noise(64, 5) - 70 * grout], -1)
    stripe = (np.floor(yy * 40) % 6).astype(np.int64)
    between = np.array([(c.hue + (15 if k % 2 else -15)) % 180 for k, c in enumerate(colours)], np.float32)
    rug = np.stack([between[stripe], 170 * ones, 120 + noise(64, 6)], -1)
    for k in range(6):
        for _ in range(6):
            centre = (int(rng.integers(size)), int(rng.integers(size)))
            radius = int(rng.uniform(0.01, 0.03) * size)
            cv2.circle(rug, centre, radius, (float(colours[k].hue), 70.0, 170.0), -1)
    quadrant = (xx >= 0.5).astype(np.int64) + 2 * (yy >= 0.5).astype(np.int64)
    hsv = np.choose(quadrant[..., None], [wood, concrete, tiles, rug])
    hsv[..., 1:] = np.clip(hsv[..., 1:], 0, 255)
    hsv[..., 0] = np.mod(hsv[..., 0], 180)
    rgb = cv2.cvtColor(np.round(hsv).astype(np.uint8), cv2.COLOR_HSV2RGB).astype(np.float32) / 255.0
    return cv2.GaussianBlur(rgb, (3, 3), 0.8)


@dataclasses.dataclass
class _Scene:
    K: np.ndarray
    shape: tuple[int, int]
    dirs: np.ndarray  # (H, W, 3) float32 unit rays
    texture: np.ndarray  # float32 RGB
    tex_scale: float  # texture pixels per metre
    shoe: np.ndarray  # (2 feet, 2 ellipsoids, 2 = centre / semi-axes, 3) foot frame
    marker_rgb: np.ndarray  # (2, 3, 3)
    shoe_rgb: np.ndarray  # (2, 3)
    trouser_rgb: np.ndarray  # (3,)


def _region(box, ys: slice, xs: slice):
    """`box` (global slices) intersected with the region ys, xs, in the region's coordinates."""
    if box is None:
        return None
    by, bx = box
    ly = slice(max(by.start, ys.start) - ys.start, min(by.stop, ys.stop) - ys.start)
    lx = slice(max(bx.start, xs.start) - xs.start, min(bx.stop, xs.stop) - xs.start)
    if ly.start >= ly.stop or lx.start >= lx.stop:
        return None
    return ly, lx


def _cast_foot(scene: _Scene, hits: _Hits, ys, xs, f: int, T_cf: np.ndarray, markers: np.ndarray, r: float):
    """Shoe f and its three markers. Object ids: markers 3 f + k, shoe 10 + f."""
    R, t = T_cf[:3, :3], T_cf[:3, 3]
    for centre, axes in scene.shoe[f]:
        c = R @ centre + t
        box = _region(_box(c, float(axes.max()), scene.K, scene.shape), ys, xs)
        if box is not None:
            tt, nn = _ellipsoid(hits.dirs[box], c, R, axes)
            hits.offer(tt, nn, 10 + f, *box)
    for k in range(3):
        box = _region(_box(markers[k], r, scene.K, scene.shape), ys, xs)
        if box is not None:
            tt, nn = _sphere(hits.dirs[box], markers[k], r)
            hits.offer(tt, nn, 3 * f + k, *box)


def _cast_legs(scene: _Scene, hits: _Hits, ys, xs, legs: np.ndarray, cfg: RenderConfig):
    """Trouser legs (ids 20 + 2 f + j: j = 0 thigh, 1 shank)."""
    for f in range(2):
        hip, knee, ankle = legs[f]
        shin_end = ankle + 0.04 * (knee - ankle) / max(np.linalg.norm(knee - ankle), 1e-9)
        # the top of the thigh, level with the camera, would be a capsule end a few centimetres from
        # the lens; on a body it is hidden by the belly and the mount, so the trousers start lower
        thigh_top = hip + cfg.thigh_start * (knee - hip)
        for j, (pa, pb, r) in enumerate(
            ((thigh_top, knee, cfg.thigh_radius), (knee, shin_end, cfg.shank_radius))
        ):
            box = _region(_capsule_radius_box(pa, pb, r, scene.K, scene.shape), ys, xs)
            if box is not None:
                tt, nn = _capsule(hits.dirs[box], pa, pb, r)
                hits.offer(tt, nn, 20 + 2 * f + j, *box)


def _cast_floor(hits: _Hits, floor: np.ndarray) -> None:
    denom = hits.dirs @ floor[:3].astype(np.float32)
    t_floor = np.where(denom < -1e-6, -floor[3] / denom, np.inf)
    sel = t_floor < hits.t
    hits.t[sel] = t_floor[sel]
    hits.obj[sel] = -1


def _shade(scene: _Scene, hits: _Hits, light: np.ndarray, T_wc: np.ndarray) -> np.ndarray:
    """Linear RGB (before exposure) of the hits: textured floor under a lamp, Lambert + Phong objects."""
    dirs, obj = hits.dirs, hits.obj
    rgb = np.zeros(dirs.shape, np.float32)
    fl = obj == -1
    if fl.any():
        p = dirs[fl] * hits.t[fl, None]
        p_world = p @ T_wc[:3, :3].T.astype(np.float32) + T_wc[:3, 3].astype(np.float32)
        n = len(p_world)
        rows = -(-n // 1024)  # remap wants maps under 32767 wide: fold the list of points into rows
        mx = np.zeros(rows * 1024, np.float32)
        my = np.zeros(rows * 1024, np.float32)
        mx[:n], my[:n] = p_world[:, 0] * scene.tex_scale, p_world[:, 1] * scene.tex_scale
        tex = cv2.remap(
            scene.texture,
            mx.reshape(rows, 1024),
            my.reshape(rows, 1024),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_WRAP,
        ).reshape(-1, 3)[:n]
        # a soft pool of light from a lamp that moves over the floor
        pool = 0.75 + 0.35 * np.exp(
            -((p_world[:, 0] - light[3]) ** 2 + (p_world[:, 1] - light[4]) ** 2) / 4.0
        )
        rgb[fl] = tex * pool[:, None]
    objs = obj >= 0
    if objs.any():
        n = hits.normal[objs]
        ldir = light[:3].astype(np.float32)
        lam = np.clip(n @ ldir, 0, 1)[:, None]
        half = ldir - dirs[objs]
        half /= np.linalg.norm(half, axis=-1, keepdims=True)
        spec = (np.clip(np.sum(n * half, -1), 0, 1) ** 40)[:, None]
        ids = obj[objs]
        base = np.zeros((len(ids), 3), np.float32)
        diffuse = np.full((len(ids), 1), 0.6, np.float32)
        shine = np.zeros((len(ids), 1), np.float32)
        for label in range(6):
            sel = ids == label
            base[sel], diffuse[sel], shine[sel] = scene.marker_rgb.reshape(6, 3)[label], 0.75, 0.5
        for f in range(2):
            sel = ids == 10 + f
            base[sel], diffuse[sel], shine[sel] = scene.shoe_rgb[f], 0.65, 0.15
        sel = ids >= 20
        base[sel] = scene.trouser_rgb
        ambient = np.where(ids[:, None] >= 20, 0.3, 0.35).astype(np.float32)
        rgb[objs] = base * (ambient + diffuse * lam) + shine * spec
    return rgb


def _depth_of(hits: _Hits) -> np.ndarray:
    return np.where(np.isfinite(hits.t), hits.t * hits.dirs[..., 2], 0.0).astype(np.float32)


def _foot_motion(scene: _Scene, geo, i: int, f: int, half: float):
    """Image motion (px) of foot f's markers during the exposure, and the region it sweeps."""
    K = scene.K
    ends = [_at(geo, i, s)[1][f] for s in (-half, half)]
    uv = []
    for m in ends:
        z = np.maximum(m[:, 2], 1e-3)
        uv.append(np.stack([K[0] * m[:, 0] / z + K[2], K[1] * m[:, 1] / z + K[3]], -1))
    motion = float(np.max(np.linalg.norm(uv[1] - uv[0], axis=-1)))
    pts = np.concatenate(uv)
    zmin = float(min(e[:, 2].min() for e in ends))
    if not np.isfinite(motion) or zmin <= 0.05:
        return 0.0, None
    pad = K[0] * 0.2 / zmin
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
    Tcf = _lerp_pose(geo["T_camera_foot"][i].copy(), geo["T_camera_foot"][j].copy(), w)
    return Tcf, (1 - w) * geo["markers"][i] + w * geo["markers"][j]


def _render_one(scene: _Scene, geo, i: int, cfg: RenderConfig, light, T_wc, fps):
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        return _render_one_inner(scene, geo, i, cfg, light, T_wc, fps)


def _render_one_inner(scene: _Scene, geo, i: int, cfg: RenderConfig, light, T_wc, fps):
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
    T_cf, markers, legs = geo["T_camera_foot"][i], geo["markers"][i], geo["legs"][i]
    r = cfg.marker_radius
    hits = _Hits(scene.dirs)
    _cast_legs(scene, hits, *full, legs, cfg)
    for f in range(2):
        if f not in blurred:
            _cast_foot(scene, hits, *full, f, T_cf[f], markers[f], r)
    _cast_floor(hits, geo["floor"][i])
    rgb = _shade(scene, hits, light, T_wc)
    # the blurred feet: sharp at the frame time for depth and ids, averaged over the exposure for colour
    background_t = hits.t.copy()
    for f, (n, (ys, xs)) in blurred.items():
        acc = np.zeros(rgb[ys, xs].shape, np.float32)
        back_rgb, back_t = rgb[ys, xs], background_t[ys, xs]
        for s in np.linspace(-half, half, n):
            Tcf_s, mk_s = _at(geo, i, float(s))
            sub = _Hits(scene.dirs[ys, xs])
            _cast_foot(scene, sub, ys, xs, f, Tcf_s[f], mk_s[f], r)
            front = sub.t < back_t
            if front.any():
                sub_rgb = _shade(scene, sub, light, T_wc)
                acc += np.where(front[..., None], sub_rgb, back_rgb)
            else:
                acc += back_rgb
        rgb[ys, xs] = acc / n
    for f in blurred:
        _cast_foot(scene, hits, *full, f, T_cf[f], markers[f], r)
    return rgb, _depth_of(hits), hits.obj


def _depth_camera(z: np.ndarray, rng: np.random.Generator, cfg: RenderConfig, depth_range) -> np.ndarray:
    """RealSense-like depth (uint16 mm): z^2 noise with spatial correlation, edge holes, dropouts."""
    h, w = z.shape
    coarse = rng.standard_normal((max(h // 8, 2), max(w // 8, 2))).astype(np.float32)
    corr = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_LINEAR)
    white = rng.standard_normal((h, w)).astype(np.float32)
    sigma = cfg.depth_sigma_at_1m * z * z
    zn = z + sigma * (0.7 * corr + 0.7 * white)
    # holes at depth discontinuities (the stereo pair cannot match there), widest on the left side
    zf = z.astype(np.float32)
    jump_x = np.abs(np.diff(zf, axis=1, prepend=zf[:, :1])) > cfg.depth_edge_threshold
    jump_y = np.abs(np.diff(zf, axis=0, prepend=zf[:1])) > cfg.depth_edge_threshold
    edges = (jump_x | jump_y).astype(np.uint8)
    if cfg.depth_edge_width > 0:
        kernel = np.ones((1 + cfg.depth_edge_width, 1 + 2 * cfg.depth_edge_width), np.uint8)
        edges = cv2.dilate(edges, kernel, anchor=(2 * cfg.depth_edge_width, cfg.depth_edge_width))
    holes = edges.astype(bool)
    if cfg.depth_dropout > 0:
        seeds = (rng.random((h, w)) < cfg.depth_dropout / 5).astype(np.uint8)
        holes |= cv2.dilate(seeds, np.ones((2, 3), np.uint8)).astype(bool)
    lo, hi = float(depth_range[0]), float(depth_range[1])
    valid = (zn >= lo) & (zn <= hi) & ~holes
    return np.where(valid, np.round(zn * 1000.0), 0).astype(np.uint16)


def _exposure(t: float, rng_state: np.ndarray, enabled: bool) -> float:
    if not enabled:
        return 1.0
    steps = rng_state  # (n, 2): times and gains of auto-exposure steps
    gain = 1.0 + 0.2 * np.sin(2 * np.pi * t / 9.0) + 0.08 * np.sin(2 * np.pi * t / 2.3)
    gain *= np.prod(np.where(steps[:, 0] <= t, steps[:, 1], 1.0))
    return float(np.clip(gain, 0.55, 1.6))


def render_frames(
    session: Mapping[str, np.ndarray], config: RenderConfig = RenderConfig()
) -> Iterator[RenderedFrame]:
    """Render every frame of `session` (see the module docstring), one at a time."""
    if len(config.colours) != 6:
        raise ValueError(f"RenderConfig.colours must hold 6 marker colours, got {len(config.colours)}")
    rng = np.random.default_rng(config.seed)
    K = session["intrinsics"].astype(np.float64)
    w, h = (int(v) for v in session["image_size"])
    depth_range = session["depth_range"].astype(np.float64)
    fps = float(session["fps"])
    times = session["timestamps"].astype(np.float64)
    geo = camera_geometry(session)
    T_wc_all = session["T_world_waist"].astype(np.float64) @ session["T_waist_camera"].astype(np.float64)
    u, v = np.meshgrid(np.arange(w) + 0.0, np.arange(h) + 0.0)
    dirs = np.stack([(u - K[2]) / K[0], (v - K[3]) / K[1], np.ones_like(u)], -1)
    dirs = (dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)).astype(np.float32)
    template = session["template"].astype(np.float64)
    ankle_height = float(np.clip(np.percentile(session["T_world_foot"][:, :, 2, 3], 5), 0.05, 0.14))
    shapes = [shoe_shape(template[f], ankle_height) for f in range(2)]
    shoe_palette = np.array([[0.92, 0.92, 0.9], [0.25, 0.25, 0.27], [0.55, 0.55, 0.58], [0.38, 0.35, 0.5]])
    trouser_palette = np.array(
        [[0.2, 0.25, 0.45], [0.12, 0.12, 0.13], [0.55, 0.48, 0.35], [0.35, 0.35, 0.38]]
    )
    shoe = shoe_palette[rng.integers(len(shoe_palette))]
    scene = _Scene(
        K=K,
        shape=(h, w),
        dirs=dirs,
        texture=floor_texture(rng, config.colours).astype(np.float32),
        tex_scale=1024 / config.floor_texture_m,
        shoe=np.stack(shapes),
        marker_rgb=np.stack([_hsv_rgb(c.hue, c.saturation, c.value) for c in config.colours]).reshape(
            2, 3, 3
        ),
        shoe_rgb=np.stack([shoe, shoe]),
        trouser_rgb=trouser_palette[rng.integers(len(trouser_palette))],
    )
    duration = times[-1] - times[0] + 1e-9
    n_steps = max(1, int(duration / 4.0))
    steps = np.stack([times[0] + rng.uniform(0, duration, n_steps), rng.uniform(0.75, 1.3, n_steps)], -1)
    light_phase = rng.uniform(0, 2 * np.pi)
    vignette = (1.0 - 0.25 * (((u - K[2]) / w) ** 2 + ((v - K[3]) / h) ** 2))[..., None].astype(np.float32)
    for i in range(len(times)):
        t = times[i]
        ang = light_phase + (0.15 * t if config.lighting_changes else 0.0)
        ldir = np.array([0.4 * np.cos(ang), 0.4 * np.sin(ang), 1.0])
        ldir_world = ldir / np.linalg.norm(ldir)
        T_wc = T_wc_all[i]
        lamp_xy = T_wc[:2, 3] + 1.5 * np.array([np.cos(ang), np.sin(ang)])
        light = np.concatenate([T_wc[:3, :3].T @ ldir_world, lamp_xy])
        rgb, z, obj = _render_one(scene, geo, i, config, light, T_wc, fps)
        gain = _exposure(t, steps, config.lighting_changes)
        img = rgb * (gain * 255.0) * vignette
        img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(config.colour_noise)
        colour = np.clip(np.round(img), 0, 255).astype(np.uint8)
        depth = _depth_camera(z, rng, config, depth_range)
        counts = np.bincount(obj[obj >= 0].astype(np.int64).ravel(), minlength=6)[:6].reshape(2, 3)
        zc = np.maximum(geo["markers"][i, ..., 2], 1e-6)
        disc = np.pi * (np.sqrt(K[0] * K[1]) * config.marker_radius / zc) ** 2 * (zc > 0)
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


def demo_session(
    n_frames: int = 90,
    fps: float = 30.0,
    image_size: tuple[int, int] = (640, 480),
    stand_s: float = 1.0,
    speed: float = 1.1,
    seed: int = 0,
    pitch_down_deg: float = 85.0,
    forward: float = 0.10,
) -> dict[str, np.ndarray]:
    """A small self-contained session (stand, then walk straight) for tests, benchmarks and docs.

    Not the gait simulator (`training.sim.simulator`): feet alternate between stance and a swing that lifts
    the foot, pitches it heel-up then toe-up and moves it forward; the waist sways. The camera has the
    D435's 69 x 42 degree field of view but is deliberately not the simulator's default mount: held
    landscape, 0.10 m in front of the pelvis, pitched `pitch_down_deg` down (the tests that use it were
    written against this fixed geometry). Arrays follow DESIGN.md's session keys."""
    rng = np.random.default_rng(seed)
    w, h = image_size
    fx, fy = 0.5 * w / np.tan(np.deg2rad(34.5)), 0.5 * h / np.tan(np.deg2rad(21.0))
    t = np.arange(n_frames) / fps
    walk = np.clip(t - stand_s, 0.0, None)
    stride_t = 1.1  # seconds per stride (two steps)
    phase = (walk / stride_t) % 1.0
    cycle = np.floor(walk / stride_t)
    # waist: forward at `speed` once walking, small lateral sway and bob
    x = speed * walk
    y = 0.02 * np.sin(2 * np.pi * walk / stride_t) * (walk > 0)
    z = 0.95 + 0.01 * np.cos(4 * np.pi * walk / stride_t) * (walk > 0)
    yaw = np.deg2rad(4.0) * np.sin(2 * np.pi * walk / stride_t) * (walk > 0)
    T_world_waist = np.tile(np.eye(4), (n_frames, 1, 1))
    c, s = np.cos(yaw), np.sin(yaw)
    T_world_waist[:, 0, 0], T_world_waist[:, 0, 1], T_world_waist[:, 1, 0], T_world_waist[:, 1, 1] = (
        c,
        -s,
        s,
        c,
    )
    T_world_waist[:, :3, 3] = np.stack([x, y, z], -1)
    # feet: foot f swings during half of each stride (left in [0, 0.4), right in [0.5, 0.9))
    ankle_h = 0.09
    step = speed * stride_t
    T_world_foot = np.tile(np.eye(4), (n_frames, 2, 1, 1))
    for f, (lat, start) in enumerate(((0.1, 0.0), (-0.1, 0.5))):
        ph = (phase - start) % 1.0
        swing = (ph < 0.4) & (walk > 0)
        u = np.clip(ph / 0.4, 0, 1)
        n_done = cycle + (phase >= start + 0.4) * 1.0 - (start > 0) * 0.0
        base = step * (n_done - 0.5 * (f == 1) * 0.0)
        fx_pos = np.where(
            swing, base + step * (0.5 - 0.5 * np.cos(np.pi * u)), base + step * (~swing & (walk > 0)) * 0
        )
        fx_pos = np.where(walk > 0, fx_pos - 0.5 * step * f + 0.25 * step, 0.0)
        lift = np.where(swing, 0.08 * np.sin(np.pi * u), 0.0)
        pitch = np.where(swing, np.deg2rad(35) * np.sin(2 * np.pi * u) * (1 - u), 0.0)
        cp, sp = np.cos(pitch), np.sin(pitch)
        R = np.zeros((n_frames, 3, 3))
        R[:, 0, 0], R[:, 0, 2], R[:, 1, 1], R[:, 2, 0], R[:, 2, 2] = cp, sp, 1.0, -sp, cp
        T_world_foot[:, f, :3, :3] = R
        T_world_foot[:, f, :3, 3] = np.stack([fx_pos, np.full(n_frames, lat), ankle_h + lift], -1)
    # camera rigidly on the waist: 0.10 m forward, optical axis pitched down
    a = np.deg2rad(pitch_down_deg)
    R_level = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    R_pitch = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    T_waist_camera = np.eye(4)
    T_waist_camera[:3, :3] = R_pitch @ R_level
    T_waist_camera[:3, 3] = (forward, 0.0, 0.0)
    L = 0.26
    left = np.array(
        [
            [0.52 * L, 0.0, -ankle_h + 0.055],
            [0.17 * L, 0.048, -ankle_h + 0.05],
            [-0.22 * L, 0.0, -ankle_h + 0.075],
        ]
    )
    template = np.stack([left, left * np.array([1.0, -1.0, 1.0])]) + rng.uniform(-0.003, 0.003, (2, 3, 3))
    session = {
        "format_version": np.int32(1),
        "fps": np.float32(fps),
        "timestamps": t.astype(np.float64),
        "template": template.astype(np.float32),
        "intrinsics": np.array([fx, fy, w / 2, h / 2], np.float32),
        "image_size": np.array([w, h], np.int32),
        "depth_range": np.array([0.2, 3.0], np.float32),
        "T_waist_camera": T_waist_camera.astype(np.float32),
        "T_world_waist": T_world_waist.astype(np.float32),
        "T_world_foot": T_world_foot.astype(np.float32),
        "segment": np.where(walk > 0, 1, 0).astype(np.int8),
        "subject": np.asarray('{"leg_length": 0.86, "hip_width": 0.2, "foot_length": 0.26}'),
        "source": np.asarray(json.dumps({"generator": "training.sim.render.demo_session", "seed": seed})),
    }
    from llt_jax import labels_from_trajectory

    labels, valid = labels_from_trajectory(T_world_waist.astype(np.float32), np.float32(1.0 / fps))
    session["labels"] = np.asarray(labels, np.float32)
    session["label_valid"] = np.asarray(valid, bool)
    session["label_heading"] = np.asarray("raw")
    geo = camera_geometry(session)
    session["markers"] = geo["markers"].astype(np.float32)
    session["marker_visible"] = np.ones((n_frames, 2, 3), bool)
    session["floor_normal_camera"] = geo["floor"][:, :3].astype(np.float32)
    return session


def session_window(session: Mapping[str, np.ndarray], start_s: float = 0.0, seconds: float | None = None):
    """The frames of `session` from `start_s` for `seconds` (all when None), other keys unchanged."""
    t = session["timestamps"]
    t0 = t[0] + start_s
    keep = (t >= t0 - 1e-9) & (True if seconds is None else t < t0 + seconds - 1e-9)
    if not keep.any():
        raise ValueError(f"no frames between {start_s} s and {start_s + (seconds or 0)} s of the session")
    n = len(t)
    return {
        k: (v[keep] if k not in _STATIC_KEYS and v.ndim and v.shape[0] == n else v)
        for k, v in session.items()
    }


# session keys that are not per frame (some could have a first axis equal to T by chance)
_STATIC_KEYS = frozenset(
    {"format_version", "fps", "template", "intrinsics", "image_size", "depth_range", "T_waist_camera"}
)
