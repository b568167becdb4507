"""Colour tables and blob candidates: where in one RGB-D frame each marker colour could be.

The full frame is converted to HSV only at 1/`coarse_step` of the resolution, where one lookup table on
the hue gives every pixel its marker label (all six thresholds in one pass); only the boxes around the
coarse detections are converted and thresholded at full resolution, which is what keeps the front end
well inside a camera's frame time. Blobs are cleaned by morphology, found by connected components, kept
by area (against the disc a marker of known radius would cover at the blob's depth) and shape, given a
robust depth (holes ignored) and back-projected with the intrinsics (`llt_jax._camera.unproject`).
Images are (H, W, 3) uint8 RGB and (H, W) float32 metres; a candidate's point is (3,) in the camera
frame.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import NamedTuple

import cv2
import numpy as np

from .._camera import unproject
from .._markers import N_MARKERS_TOTAL, MarkerColour
from ._config import DetectorConfig


class _Tables(NamedTuple):
    hue_label: np.ndarray
    """Shape: (256,) uint8: 0 none, 1..6 marker."""
    s_min: np.ndarray
    """Shape: (256,) uint8 per label (entries past 6 unused)."""
    v_min: np.ndarray
    """Shape: (256,) uint8."""
    s_min_coarse: np.ndarray
    """Shape: (256,) uint8, relaxed for the coarse search."""
    v_min_coarse: np.ndarray
    """Shape: (256,) uint8."""


def colour_tables(colours: Sequence[MarkerColour], relax: float = 1.0) -> _Tables:
    """The lookup tables of six marker colours (cached: a tracker uses one or two colour sets)."""
    return _tables(tuple(colours), float(relax))


@functools.lru_cache(maxsize=16)
def _tables(colours: tuple[MarkerColour, ...], relax: float) -> _Tables:
    if len(colours) != N_MARKERS_TOTAL:
        raise ValueError(
            f"DetectorConfig.colours must hold {N_MARKERS_TOTAL} marker colours, got {len(colours)}"
        )
    hue_label = np.zeros(256, np.uint8)
    best = np.full(256, np.inf)
    h = np.arange(256, dtype=np.float64)
    for k, c in enumerate(colours):
        dist = np.abs((h - c.hue + 90.0) % 180.0 - 90.0)
        take = (dist <= c.hue_tol) & (dist < best) & (h < 180)
        hue_label[take] = k + 1
        best[take] = dist[take]

    def lut(values, scale):
        out = np.full(256, 255, np.uint8)
        out[1:7] = np.clip(np.asarray(values, np.float64) * scale, 0, 255).astype(np.uint8)
        return out

    s_min, v_min = [c.s_min for c in colours], [c.v_min for c in colours]
    tables = _Tables(hue_label, lut(s_min, 1.0), lut(v_min, 1.0), lut(s_min, relax), lut(v_min, relax))
    for table in tables:  # shared by every caller of the cache
        table.setflags(write=False)
    return tables


def label_image(hsv: np.ndarray, tables: _Tables, coarse: bool = False) -> np.ndarray:
    """Marker label (0 none, 1..6) of every pixel of an HSV image: one hue lookup, then the label's
    saturation and value floors (all six thresholds in one pass)."""
    lab = cv2.LUT(hsv[..., 0], tables.hue_label)
    s_floor = cv2.LUT(lab, tables.s_min_coarse if coarse else tables.s_min)
    v_floor = cv2.LUT(lab, tables.v_min_coarse if coarse else tables.v_min)
    ok = (hsv[..., 1] >= s_floor) & (hsv[..., 2] >= v_floor)
    return np.where(ok, lab, np.uint8(0))


class Candidate(NamedTuple):
    label: int
    """0..5, (foot, marker) order."""
    uv: np.ndarray
    """Shape: (2,) pixels."""
    point: np.ndarray
    """Shape: (3,) camera frame, metres."""
    area: float
    """Pixels."""
    disc_area: float
    """Pixels a marker would cover at the candidate's depth."""


_KERNEL = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))


def _regions(colour, depth_m, K, tables: _Tables, cfg: DetectorConfig, floor) -> list[tuple[slice, slice]]:
    """Full-resolution boxes around the coarse detections of any marker colour that are not on the floor
    and not larger than a marker can look."""
    s = cfg.coarse_step
    h, w = colour.shape[:2]
    small = cv2.resize(colour, (w // s, h // s), interpolation=cv2.INTER_AREA)
    hsv = cv2.cvtColor(small, cv2.COLOR_RGB2HSV)
    lab = label_image(hsv, tables, coarse=True)
    mask = lab > 0
    if floor is not None:  # drop coarse pixels whose depth puts them on the floor (holes stay in)
        # one depth per coarse pixel: the largest of four samples in its block, so that a hole (0) in
        # one of them does not keep a floor pixel in
        q = max(1, s // 4)
        z = depth_m[q::s, q::s][: lab.shape[0], : lab.shape[1]]
        for oy, ox in ((q, s - q), (s - q, q), (s - q, s - q)):
            z = np.maximum(z, depth_m[oy::s, ox::s][: lab.shape[0], : lab.shape[1]])
        height = z * (_coarse_rays(h, w, s, tuple(float(k) for k in K)) @ floor[:3]) + floor[3]
        # stereo depth noise grows as z^2: far floor needs a wider band
        band = np.maximum(0.5 * cfg.min_height, 3.0 * cfg.depth_noise_at_1m * z * z)
        mask &= (z <= 0) | ((height > band) & (z <= cfg.max_marker_depth))
    n, comp, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    # a marker shows its full colour in at least one coarse pixel; trousers, shoes and floor of a
    # similar hue pass only the relaxed floors
    strict = np.bincount(comp[label_image(hsv, tables) > 0], minlength=n) > 0
    # the largest a marker can look: its disc at the nearest valid depth, stretched by motion blur
    f_mean = float(np.sqrt(K[0] * K[1]))
    max_area = np.pi * (f_mean * cfg.marker_radius / cfg.depth_range[0]) ** 2 * cfg.area_ratio[1] / (s * s)
    boxes = []
    pad = s + 2
    for i in range(1, n):
        x, y, bw, bh, area = stats[i]
        if area > max_area or not strict[i]:
            continue
        x0, y0 = max(0, x * s - pad), max(0, y * s - pad)
        x1, y1 = min(w, (x + bw) * s + pad), min(h, (y + bh) * s + pad)
        boxes.append([x0, y0, x1, y1])
    return _merge_boxes(boxes)


@functools.lru_cache(maxsize=4)
def _coarse_rays(h: int, w: int, step: int, K: tuple[float, ...]) -> np.ndarray:
    """The rays at unit depth (H // step, W // step, 3) through the centres of the coarse search's pixels
    (the same for every frame of a recording: cached)."""
    v, u = np.mgrid[step // 2 : h : step, step // 2 : w : step][:, : h // step, : w // step]
    rays = unproject(np.stack([u, v], -1), np.ones(u.shape), K)
    rays.setflags(write=False)
    return rays


def _merge_boxes(boxes: list[list[int]]) -> list[tuple[slice, slice]]:
    """Merge overlapping boxes so no pixel is converted or counted twice."""
    merged = True
    while merged and len(boxes) > 1:
        merged = False
        out: list[list[int]] = []
        for b in boxes:
            for o in out:
                if b[0] < o[2] and o[0] < b[2] and b[1] < o[3] and o[1] < b[3]:
                    o[0], o[1] = min(o[0], b[0]), min(o[1], b[1])
                    o[2], o[3] = max(o[2], b[2]), max(o[3], b[3])
                    merged = True
                    break
            else:
                out.append(list(b))
        boxes = out
    return [(slice(b[1], b[3]), slice(b[0], b[2])) for b in boxes]


def candidates(
    colour: np.ndarray,
    depth_m: np.ndarray,
    K: np.ndarray,
    tables: _Tables,
    cfg: DetectorConfig,
    floor: np.ndarray | None = None,
) -> list[Candidate]:
    """Every blob in a marker's colour that could be that marker: colour (H, W, 3) uint8 RGB, depth_m
    (H, W) metres, K (4,) intrinsics, floor (4,) the plane n . p + d = 0 (None: no floor test)."""
    fx, fy = float(K[0]), float(K[1])
    r = cfg.marker_radius
    f_mean = float(np.sqrt(fx * fy))
    found: list[Candidate] = []
    for ys, xs in _regions(colour, depth_m, K, tables, cfg, floor):
        hsv = cv2.cvtColor(colour[ys, xs], cv2.COLOR_RGB2HSV)  # one conversion for all six markers
        lab = label_image(hsv, tables)
        present = np.flatnonzero(np.bincount(lab.ravel(), minlength=7)[1:7]) + 1
        dep = depth_m[ys, xs]
        for label in present:
            mask = (lab == label).astype(np.uint8)
            mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, _KERNEL)  # fill specular highlights
            mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, _KERNEL)  # drop speckle
            n, comp, stats, cent = cv2.connectedComponentsWithStats(mask, connectivity=8)
            lo, hi = cfg.depth_range
            for i in range(1, n):
                area = float(stats[i, cv2.CC_STAT_AREA])
                if area < cfg.min_area_px:
                    continue
                bx, by, bw, bh = stats[i, :4]
                iy, ix = np.nonzero(comp[by : by + bh, bx : bx + bw] == i)
                z_all = dep[by + iy, bx + ix]
                valid = (z_all >= lo) & (z_all <= hi)  # holes (0) drop out here
                z = z_all[valid]
                if z.size < max(cfg.min_depth_pixels, cfg.min_depth_fraction * area):
                    continue
                # the marker is the nearest surface under its colour mask: the mask's rim (colour bleed,
                # motion blur) may cover the shoe or the floor behind it
                z = np.sort(z)
                anchor = float(z[len(z) // 5])
                z = z[(z >= anchor - r) & (z <= anchor + 1.5 * r)]  # still sorted
                if z.size < cfg.min_depth_pixels:
                    continue
                zm = float(z[len(z) // 2])
                disc = np.pi * (f_mean * r / zm) ** 2
                ratio = area / disc
                if not (cfg.area_ratio[0] <= ratio <= cfg.area_ratio[1]):
                    continue
                # shape: the ratio of the principal axes of the blob's pixels
                dx, dy = ix - (cent[i, 0] - bx), iy - (cent[i, 1] - by)
                mu20, mu02, mu11 = float(dx @ dx) / area, float(dy @ dy) / area, float(dx @ dy) / area
                spread = np.sqrt(((mu20 - mu02) / 2) ** 2 + mu11**2)
                l1, l2 = (mu20 + mu02) / 2 + spread, (mu20 + mu02) / 2 - spread
                if l2 <= 0 or np.sqrt(l1 / l2) > cfg.max_elongation:
                    continue
                uv = np.array([xs.start + cent[i, 0], ys.start + cent[i, 1]])
                # a blurred marker is smeared over whatever lies around it, nearer or farther, while the
                # depth is taken at one instant: the marker itself is at the middle of the smear
                core_r = max(1.5, cfg.core_radius * f_mean * r / zm)
                zc = z_all[valid & (dx * dx + dy * dy <= core_r * core_r)]
                offset = cfg.depth_offset
                if zc.size >= cfg.min_depth_pixels:
                    zc = np.sort(zc)
                    if zc[(9 * len(zc)) // 10] - zc[len(zc) // 10] > cfg.max_core_spread * r:
                        continue  # the middle of the blob is not one sphere: the marker's depth is lost
                    zm = float(zc[len(zc) // 2])
                    # over the inner 60 % of a sphere's disc the median depth is 0.9 r in front of the centre
                    offset = cfg.depth_offset * np.sqrt(1 - cfg.core_radius**2 / 2) / np.sqrt(0.5)
                ray = unproject(uv, 1.0, K)  # the pixel's ray, at unit depth
                point = ray * zm + ray / np.linalg.norm(ray) * (offset * r)
                if point[2] > cfg.max_marker_depth:
                    continue
                if floor is not None and float(floor[:3] @ point + floor[3]) < cfg.min_height:
                    continue  # on the floor: a patch of floor in a marker's colour
                found.append(Candidate(int(label) - 1, uv, point, area, disc))
    return found
