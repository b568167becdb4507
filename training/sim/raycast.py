"""The rendered scene and its ray casting: spheres (markers), ellipsoids (shoes), capsules (trouser legs)
and the floor plane, seen from a camera at the origin of its own frame.

`Scene` holds what stays fixed over a session (intrinsics, image size, the per-pixel unit rays, the shoe
shapes and the materials); `Hits` keeps the nearest hit per pixel (distance along the ray, object id,
normal). `cast_foot`, `cast_legs` and `cast_floor` offer one body part each to a `Hits`, ray-casting only
inside the object's projected bounding box (`sphere_box`, `capsule_box`, clipped by `region`);
`ray_sphere`, `ray_ellipsoid` and `ray_capsule` are the closed-form intersections, `depth_of` turns hits
into a z image. Object ids: markers 3 f + k, shoes 10 + f, legs 20 + 2 f + j, floor -1, nothing -2.
Batching: numpy over the pixels of one frame (rays (h, w, 3) float32, geometry float64).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from llt_jax.camera import Intrinsics, project


class Hits:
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


def sphere_box(center: np.ndarray, radius: float, K: Intrinsics, shape: tuple[int, int], pad: int = 2):
    """Pixel slices covering a sphere of `radius` at `center` (camera frame), or None if not in view."""
    z = center[2]
    if z <= radius * 1.05:
        return None
    fx, fy = K.fx, K.fy
    u, v = project(center, K)[0]
    # the projected sphere's extent, conservatively
    s = radius / np.sqrt(max(z * z - radius * radius, 1e-12))
    ru, rv = fx * s * (1 + abs(center[0] / z) * 2) + pad, fy * s * (1 + abs(center[1] / z) * 2) + pad
    h, w = shape
    x0, x1 = int(max(0, np.floor(u - ru))), int(min(w, np.ceil(u + ru) + 1))
    y0, y1 = int(max(0, np.floor(v - rv))), int(min(h, np.ceil(v + rv) + 1))
    if x0 >= x1 or y0 >= y1:
        return None
    return slice(y0, y1), slice(x0, x1)


def ray_sphere(d: np.ndarray, c: np.ndarray, r: float):
    """Ray-sphere for unit rays `d` (..., 3) from the origin: distances (...) (inf on a miss), normals."""
    b = d @ c
    disc = b * b - (c @ c - r * r)
    t = np.where(disc >= 0, b - np.sqrt(np.maximum(disc, 0)), np.inf)
    p = d * t[..., None]
    return t, (p - c) / r


def ray_ellipsoid(d: np.ndarray, c: np.ndarray, R: np.ndarray, axes: np.ndarray):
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


def ray_capsule(d: np.ndarray, pa: np.ndarray, pb: np.ndarray, r: float):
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
        tc, _ = ray_sphere(d, end, r)
        t = np.minimum(t, tc)
    t = np.where(body, t_body, t)
    p = d * t[..., None]
    s = np.clip(((p - pa) @ ba) / baba, 0.0, 1.0)
    n = (p - (pa + s[..., None] * ba)) / r
    return t, n


def capsule_box(pa, pb, r, K: Intrinsics, shape, near: float = 0.03):
    """Pixel slices covering a capsule: its axis sampled, clipped to z > near, each sample padded by r."""
    s = np.linspace(0.0, 1.0, 12)[:, None]
    pts = pa + s * (pb - pa)
    pts = pts[pts[:, 2] > near + r]
    if len(pts) == 0:
        return None
    fx, fy = K.fx, K.fy
    z = pts[:, 2]
    u, v = project(pts, K)[0].T
    # between samples the axis moves at most half a sample spacing; pad by that and the radius
    gap = np.linalg.norm(pb - pa) / 22 + r
    pu, pv = fx * gap / (z - r) * 1.2 + 2, fy * gap / (z - r) * 1.2 + 2
    h, w = shape
    x0, x1 = int(max(0, np.floor((u - pu).min()))), int(min(w, np.ceil((u + pu).max()) + 1))
    y0, y1 = int(max(0, np.floor((v - pv).min()))), int(min(h, np.ceil((v + pv).max()) + 1))
    if x0 >= x1 or y0 >= y1:
        return None
    return slice(y0, y1), slice(x0, x1)


@dataclasses.dataclass
class Scene:
    """What stays fixed over a session's frames: the camera, its rays, the shoes' shapes, the materials."""

    K: Intrinsics
    """The camera's intrinsics (pixels)."""
    shape: tuple[int, int]
    """Image (height, width)."""
    dirs: np.ndarray
    """Shape: (H, W, 3) float32 unit rays, camera frame."""
    texture: np.ndarray
    """Shape: (S, S, 3) float32 RGB floor texture (tiled)."""
    tex_scale: float
    """Texture pixels per metre."""
    shoe: np.ndarray
    """Shape: (2 feet, 2 ellipsoids, 2 = centre / semi-axes, 3), foot frame."""
    marker_rgb: np.ndarray
    """Shape: (2, 3, 3) RGB in [0, 1] per (foot, marker)."""
    shoe_rgb: np.ndarray
    """Shape: (2, 3)."""
    trouser_rgb: np.ndarray
    """Shape: (3,)."""


def region(box, ys: slice, xs: slice):
    """`box` (global slices) intersected with the region ys, xs, in the region's coordinates."""
    if box is None:
        return None
    by, bx = box
    ly = slice(max(by.start, ys.start) - ys.start, min(by.stop, ys.stop) - ys.start)
    lx = slice(max(bx.start, xs.start) - xs.start, min(bx.stop, xs.stop) - xs.start)
    if ly.start >= ly.stop or lx.start >= lx.stop:
        return None
    return ly, lx


def cast_foot(
    scene: Scene, hits: Hits, ys, xs, f: int, T_camera_foot: np.ndarray, markers: np.ndarray, r: float
):
    """Shoe f and its three markers. Object ids: markers 3 f + k, shoe 10 + f."""
    R, t = T_camera_foot[:3, :3], T_camera_foot[:3, 3]
    for centre, axes in scene.shoe[f]:
        c = R @ centre + t
        box = region(sphere_box(c, float(axes.max()), scene.K, scene.shape), ys, xs)
        if box is not None:
            tt, nn = ray_ellipsoid(hits.dirs[box], c, R, axes)
            hits.offer(tt, nn, 10 + f, *box)
    for k in range(3):
        box = region(sphere_box(markers[k], r, scene.K, scene.shape), ys, xs)
        if box is not None:
            tt, nn = ray_sphere(hits.dirs[box], markers[k], r)
            hits.offer(tt, nn, 3 * f + k, *box)


def cast_legs(
    scene: Scene,
    hits: Hits,
    ys,
    xs,
    legs: np.ndarray,
    thigh_start: float,
    thigh_radius: float,
    shank_radius: float,
):
    """Trouser legs (ids 20 + 2 f + j: j = 0 thigh, 1 shank); `legs` (2, 3, 3) hip, knee, ankle, camera
    frame. The thigh starts `thigh_start` of the way from hip to knee; the shank stops 4 cm above the ankle."""
    for f in range(2):
        hip, knee, ankle = legs[f]
        shin_end = ankle + 0.04 * (knee - ankle) / max(np.linalg.norm(knee - ankle), 1e-9)
        # the top of the thigh, level with the camera, would be a capsule end a few centimetres from
        # the lens; on a body it is hidden by the belly and the mount, so the trousers start lower
        thigh_top = hip + thigh_start * (knee - hip)
        for j, (pa, pb, r) in enumerate(((thigh_top, knee, thigh_radius), (knee, shin_end, shank_radius))):
            box = region(capsule_box(pa, pb, r, scene.K, scene.shape), ys, xs)
            if box is not None:
                tt, nn = ray_capsule(hits.dirs[box], pa, pb, r)
                hits.offer(tt, nn, 20 + 2 * f + j, *box)


def cast_floor(hits: Hits, floor: np.ndarray) -> None:
    """The floor plane `floor` (4,) = (n, d), n . p + d = 0 in the camera frame, where nearer than the hits."""
    denom = hits.dirs @ floor[:3].astype(np.float32)
    t_floor = np.where(denom < -1e-6, -floor[3] / denom, np.inf)
    sel = t_floor < hits.t
    hits.t[sel] = t_floor[sel]
    hits.obj[sel] = -1


def depth_of(hits: Hits) -> np.ndarray:
    """The z image (H, W) float32 of the hits, 0 where nothing was hit."""
    return np.where(np.isfinite(hits.t), hits.t * hits.dirs[..., 2], 0.0).astype(np.float32)
