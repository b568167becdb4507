"""The vision front end: coloured shoe markers in an RGB-D frame -> `markers` / `marker_visible` (§3.2.1).

numpy and OpenCV at this boundary (no JAX): a frame is segmented in HSV, each of the six markers by its
own hue range, saturation and value floor; blobs are cleaned by morphology, found by connected
components, kept by area (against the disc a marker of known radius would cover at the blob's depth)
and shape, given a robust depth (median of the valid pixels, holes ignored) and back-projected with the
intrinsics. Two candidates for one marker are resolved by the previous frame and by the marker
template's distances, or the marker is reported invisible: a missing marker costs a planar fit, a wrong
one a wrong foot pose.

Speed (the issue's >= 200 fps at 640x480): the full frame is converted to HSV only at a quarter of the
resolution, where one lookup table on the hue gives every pixel its marker label (all six thresholds in
one pass); only the regions around the coarse detections are converted and thresholded at full
resolution.

Public API: `MarkerColour`, `DEFAULT_COLOURS`, `TrackerConfig`, `TrackerState`, `Detection`,
`track_frame(frame, state, config, template=None)`, `track_recording(frames, config, ...)`,
`calibrate_colours(frames, config)`, `estimate_floor_normal(depth_m, intrinsics)`, `score_markers(...)`,
and the recording readers of `llt_jax._recording` (`Frame`, `FrameSource`, `open_recording`, ...).
Shapes follow DESIGN.md: markers (2, 3, 3) per frame in the camera frame, metres; visible (2, 3).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence
from typing import NamedTuple

import cv2
import numpy as np

from ._markers import DEFAULT_COLOURS, MarkerColour
from ._recording import Frame


@dataclasses.dataclass(frozen=True)
class TrackerConfig:
    colours: tuple[MarkerColour, ...] = DEFAULT_COLOURS
    marker_radius: float = 0.012
    """Metres; markers are spheres (or discs) of this radius."""
    depth_offset: float = 0.7
    """The marker's centre lies this many radii behind the median depth of its visible surface
    (0.7 for a sphere seen whole: the median of sqrt(1 - rho^2) over a disc; 0 for flat discs)."""
    coarse_step: int = 4
    """The full frame is searched at 1/coarse_step of the resolution."""
    coarse_relax: float = 0.75
    """Saturation and value floors are multiplied by this in the coarse search (small markers blur)."""
    min_area_px: int = 4
    area_ratio: tuple[float, float] = (0.12, 3.5)
    """Blob area / the disc area a marker would cover at the blob's depth."""
    max_elongation: float = 6.0
    """Ratio of the blob's principal axes (motion blur stretches markers)."""
    depth_range: tuple[float, float] = (0.2, 3.0)
    min_depth_pixels: int = 3
    min_depth_fraction: float = 0.15
    """A blob needs valid depth under at least this fraction of its pixels."""
    min_height: float = 0.012
    max_marker_depth: float = 1.8
    """Metres: a waist camera never sees its wearer's shoes further away; farther blobs are not searched."""
    depth_noise_at_1m: float = 0.002
    """Depth noise sigma at 1 m (sigma grows as z^2, RealSense D4xx-like), for the floor test."""
    core_radius: float = 0.6
    max_core_spread: float = 0.8
    """Radii: the depths in that core span at most this much on a sphere (0.2 r plus noise)."""
    """The blob's depth is the median over this fraction of the marker's image radius around its centroid
    (when it holds enough valid depth), else over the nearest cluster of the whole blob."""
    """Metres above the floor plane below which a blob is taken for floor (markers sit on the shoes)."""
    template_tol: float = 0.025
    """Metres: how far a pairwise marker distance may be from the template's."""
    max_speed: float = 8.0
    """m/s: a candidate further than this (times the time since the marker was last seen) from the
    marker's last position loses against one that is nearer."""
    memory_s: float = 0.25
    floor_every: int = 30
    """Frames between floor-normal estimates from depth (only without an IMU channel)."""
    """How long a marker's last position is used for resolving ambiguity."""


class Detection(NamedTuple):
    """What `track_frame` found in one frame."""

    markers: np.ndarray
    """Shape: (2, 3, 3) float32, camera frame, metres; zeros where not visible."""
    marker_visible: np.ndarray
    """Shape: (2, 3) bool."""
    pixels: np.ndarray
    """Shape: (2, 3, 2) float32: image position (u, v) of each marker; NaN where not visible."""
    ambiguous: np.ndarray
    """Shape: (2, 3) bool: several candidates and none clearly right, so reported invisible."""
    problem: str
    """Why the frame was not used ("" when it was)."""


class TrackerState(NamedTuple):
    """What the tracker carries from frame to frame."""

    last_position: np.ndarray
    """Shape: (2, 3, 3) float64; NaN until seen."""
    last_time: np.ndarray
    """Shape: (2, 3) float64 seconds; -inf until seen."""
    floor_normal: np.ndarray | None = None
    """Shape: (3,): the last floor normal estimated from depth (recordings without an IMU)."""
    floor_normal_frame: int = -(10**9)

    @staticmethod
    def initial() -> TrackerState:
        return TrackerState(np.full((2, 3, 3), np.nan), np.full((2, 3), -np.inf))


# ------------------------------------------------------------------ colour lookup tables


class _Tables(NamedTuple):
    hue_label: np.ndarray  # (256,) uint8: 0 none, 1..6 marker
    s_min: np.ndarray  # (256,) uint8 per label (entries past 6 unused)
    v_min: np.ndarray  # (256,) uint8
    s_min_coarse: np.ndarray  # (256,) uint8, relaxed for the coarse search
    v_min_coarse: np.ndarray


_TABLE_CACHE: dict[tuple, _Tables] = {}


def _tables(colours: Sequence[MarkerColour], relax: float = 1.0) -> _Tables:
    key = (tuple(colours), relax)
    tables = _TABLE_CACHE.get(key)
    if tables is None:
        if len(colours) != 6:
            raise ValueError(f"TrackerConfig.colours must hold 6 marker colours, got {len(colours)}")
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
        _TABLE_CACHE[key] = tables
    return tables


def _label_image(hsv: np.ndarray, tables: _Tables, coarse: bool = False) -> np.ndarray:
    """Marker label (0 none, 1..6) of every pixel of an HSV image: one hue lookup, then the label's
    saturation and value floors (all six thresholds in one pass)."""
    lab = cv2.LUT(hsv[..., 0], tables.hue_label)
    s_floor = cv2.LUT(lab, tables.s_min_coarse if coarse else tables.s_min)
    v_floor = cv2.LUT(lab, tables.v_min_coarse if coarse else tables.v_min)
    ok = (hsv[..., 1] >= s_floor) & (hsv[..., 2] >= v_floor)
    return np.where(ok, lab, np.uint8(0))


# ------------------------------------------------------------------ candidates


class _Candidate(NamedTuple):
    label: int  # 0..5
    uv: np.ndarray  # (2,)
    point: np.ndarray  # (3,) camera frame
    area: float
    disc_area: float


_KERNEL = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))


def _regions(colour, depth_m, K, tables: _Tables, cfg: TrackerConfig, floor) -> list[tuple[slice, slice]]:
    """Full-resolution boxes around the coarse detections of any marker colour that are not on the floor
    and not larger than a marker can look."""
    s = cfg.coarse_step
    h, w = colour.shape[:2]
    small = cv2.resize(colour, (w // s, h // s), interpolation=cv2.INTER_AREA)
    hsv = cv2.cvtColor(small, cv2.COLOR_RGB2HSV)
    lab = _label_image(hsv, tables, coarse=True)
    mask = lab > 0
    if floor is not None:  # drop coarse pixels whose depth puts them on the floor (holes stay in)
        fx, fy, cx, cy = (float(v) for v in K)
        # one depth per coarse pixel: the largest of four samples in its block, so that a hole (0) in
        # one of them does not keep a floor pixel in
        q = max(1, s // 4)
        z = depth_m[q::s, q::s][: lab.shape[0], : lab.shape[1]]
        for oy, ox in ((q, s - q), (s - q, q), (s - q, s - q)):
            z = np.maximum(z, depth_m[oy::s, ox::s][: lab.shape[0], : lab.shape[1]])
        v, u = np.mgrid[s // 2 : h : s, s // 2 : w : s][:, : lab.shape[0], : lab.shape[1]]
        height = floor[0] * (u - cx) / fx * z + floor[1] * (v - cy) / fy * z + floor[2] * z + floor[3]
        # stereo depth noise grows as z^2: far floor needs a wider band
        band = np.maximum(0.5 * cfg.min_height, 3.0 * cfg.depth_noise_at_1m * z * z)
        mask &= (z <= 0) | ((height > band) & (z <= cfg.max_marker_depth))
    n, comp, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    # a marker shows its full colour in at least one coarse pixel; trousers, shoes and floor of a
    # similar hue pass only the relaxed floors
    strict = np.bincount(comp[_label_image(hsv, tables) > 0], minlength=n) > 0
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


def _candidates(colour, depth_m, K, tables, cfg, floor=None) -> list[_Candidate]:
    fx, fy, cx, cy = (float(v) for v in K)
    r = cfg.marker_radius
    f_mean = float(np.sqrt(fx * fy))
    found: list[_Candidate] = []
    for ys, xs in _regions(colour, depth_m, K, tables, cfg, floor):
        hsv = cv2.cvtColor(colour[ys, xs], cv2.COLOR_RGB2HSV)  # one conversion for all six markers
        lab = _label_image(hsv, tables)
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
                u = xs.start + cent[i, 0]
                v = ys.start + cent[i, 1]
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
                ray = np.array([(u - cx) / fx, (v - cy) / fy, 1.0])
                point = ray * zm + ray / np.linalg.norm(ray) * (offset * r)
                if point[2] > cfg.max_marker_depth:
                    continue
                if floor is not None and float(floor[:3] @ point + floor[3]) < cfg.min_height:
                    continue  # on the floor: a patch of floor in a marker's colour
                found.append(_Candidate(int(label) - 1, np.array([u, v]), point, area, disc))
    return found


# ------------------------------------------------------------------ assignment


def _choose(
    cands: list[_Candidate], state: TrackerState, t: float, template, cfg: TrackerConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    markers = np.zeros((2, 3, 3))
    visible = np.zeros((2, 3), bool)
    pixels = np.full((2, 3, 2), np.nan)
    ambiguous = np.zeros((2, 3), bool)
    by_label: list[list[_Candidate]] = [[] for _ in range(6)]
    for c in cands:
        by_label[c.label].append(c)
    for label, group in enumerate(by_label):
        f, k = divmod(label, 3)
        if not group:
            continue
        if len(group) > 1:
            group = _resolve(group, f, k, by_label, state, t, template, cfg)
            if len(group) != 1:
                ambiguous[f, k] = True
                continue
        markers[f, k], pixels[f, k], visible[f, k] = group[0].point, group[0].uv, True
    if template is not None:
        _check_geometry(markers, visible, pixels, np.asarray(template, np.float64), state, t, cfg)
    # a marker that moved faster than any foot can, with no way to confirm it, is dropped
    dt = t - state.last_time
    jump = np.linalg.norm(markers - state.last_position, axis=-1)
    recent = dt <= cfg.memory_s
    too_far = visible & recent & (jump > cfg.max_speed * np.maximum(dt, 1e-3) + 3 * cfg.marker_radius)
    visible &= ~too_far
    pixels[too_far] = np.nan
    markers[~visible] = 0.0
    return markers, visible, pixels, ambiguous


def _resolve(group, f, k, by_label, state, t, template, cfg) -> list[_Candidate]:
    """Pick the one candidate that agrees with the previous frame and the template, if exactly one does."""
    score = np.zeros(len(group))
    informative = False
    dt = t - state.last_time[f, k]
    if dt <= cfg.memory_s and np.all(np.isfinite(state.last_position[f, k])):
        reach = cfg.max_speed * max(dt, 1e-3) + 3 * cfg.marker_radius
        d = np.array([np.linalg.norm(c.point - state.last_position[f, k]) for c in group])
        score += d / reach
        informative = True
    if template is not None:
        tmpl = np.asarray(template, np.float64)[f]
        for j in range(3):
            others = by_label[3 * f + j]
            if j == k or len(others) != 1:
                continue
            want = np.linalg.norm(tmpl[k] - tmpl[j])
            d = np.array([abs(np.linalg.norm(c.point - others[0].point) - want) for c in group])
            score += d / cfg.template_tol
            informative = True
    if not informative:
        return group
    order = np.argsort(score)
    best, second = score[order[0]], score[order[1]]
    if best < 1.0 and second > 2.0 * best + 0.25:  # a clear winner, in reach
        return [group[order[0]]]
    return group


def _check_geometry(markers, visible, pixels, template, state, t, cfg) -> None:
    """Drop markers whose distances to the other markers of their shoe disagree with the template."""
    for f in range(2):
        seen = np.flatnonzero(visible[f])
        if len(seen) < 2:
            continue
        want = np.linalg.norm(template[f][:, None] - template[f][None], axis=-1)
        have = np.linalg.norm(markers[f][:, None] - markers[f][None], axis=-1)
        bad = (np.abs(have - want) > cfg.template_tol) & visible[f][:, None] & visible[f][None]
        if not bad.any():
            continue
        if len(seen) == 3:
            votes = bad.sum(1)
            if votes.max() == 2 and (votes == 2).sum() == 1:  # one marker disagrees with both others
                drop = [int(np.argmax(votes))]
            else:
                drop = list(seen)
        else:
            drop = list(seen)  # two markers that disagree: no way to tell which one is wrong
        for k in drop:
            visible[f, k] = False
            pixels[f, k] = np.nan


# ------------------------------------------------------------------ public API


def track_frame(
    frame: Frame,
    state: TrackerState,
    config: TrackerConfig = TrackerConfig(),
    template: np.ndarray | None = None,
) -> tuple[Detection, TrackerState]:
    """Markers in one frame, and the state for the next. An unusable frame gives no markers and the
    state unchanged, with `Detection.problem` saying why."""
    if not frame.usable:
        return _nothing(frame.problem), state
    tables = _tables(config.colours, config.coarse_relax)
    depth_m = frame.depth_m()
    normal, normal_frame = frame.floor_normal_camera, state.floor_normal_frame
    if normal is None:
        normal = state.floor_normal
        if normal is None or frame.index - normal_frame >= config.floor_every:
            estimate = estimate_floor_normal(depth_m, frame.intrinsics)
            if estimate is not None:
                normal, normal_frame = estimate, frame.index
    floor = None if normal is None else floor_plane(depth_m, frame.intrinsics, normal)
    cands = _candidates(frame.colour, depth_m, frame.intrinsics, tables, config, floor)
    markers, visible, pixels, ambiguous = _choose(cands, state, frame.timestamp, template, config)
    last_position = np.where(visible[..., None], markers, state.last_position)
    last_time = np.where(visible, frame.timestamp, state.last_time)
    det = Detection(markers.astype(np.float32), visible, pixels.astype(np.float32), ambiguous, "")
    if frame.floor_normal_camera is None:
        return det, TrackerState(last_position, last_time, normal, normal_frame)
    return det, TrackerState(last_position, last_time, state.floor_normal, state.floor_normal_frame)


def floor_plane(depth_m: np.ndarray, intrinsics, normal: np.ndarray, step: int = 8) -> np.ndarray | None:
    """The floor plane (n, d) with n . p + d = 0 (n up, toward the camera) from the floor normal and one
    depth image: the floor is the farthest large surface along -n, so its offset is found among the
    farthest tenth of the (subsampled) points. None when there is too little depth."""
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    z = depth_m[::step, ::step]
    v, u = np.mgrid[0 : depth_m.shape[0] : step, 0 : depth_m.shape[1] : step]
    ok = z > 0
    if ok.sum() < 20:
        return None
    n = np.asarray(normal, np.float64)
    n = n / np.linalg.norm(n)
    zz = z[ok]
    below = -(
        (u[ok] - cx) / fx * zz * n[0] + (v[ok] - cy) / fy * zz * n[1] + zz * n[2]
    )  # depth below the camera
    far = float(np.percentile(below, 90))
    near_floor = below[np.abs(below - far) < 0.03]
    return np.array([*n, float(np.median(near_floor))])


def _nothing(problem: str) -> Detection:
    return Detection(
        np.zeros((2, 3, 3), np.float32),
        np.zeros((2, 3), bool),
        np.full((2, 3, 2), np.nan, np.float32),
        np.zeros((2, 3), bool),
        problem,
    )


class TrackedRecording(NamedTuple):
    markers: np.ndarray
    """Shape: (T, 2, 3, 3) float32."""
    marker_visible: np.ndarray
    """Shape: (T, 2, 3) bool."""
    pixels: np.ndarray
    """Shape: (T, 2, 3, 2) float32."""
    ambiguous: np.ndarray
    """Shape: (T, 2, 3) bool."""
    timestamps: np.ndarray
    """Shape: (T,) float64."""
    floor_normal_camera: np.ndarray
    """Shape: (T, 3) float32: from the recording's IMU channel, else estimated from the depth."""
    problems: list[tuple[int, str]]
    """(frame index, why) of every frame that could not be used."""


def track_recording(
    frames: Iterable[Frame],
    config: TrackerConfig = TrackerConfig(),
    template: np.ndarray | None = None,
    template_after: int | None = None,
    make_template=None,
) -> TrackedRecording:
    """Track every frame. Unusable frames are kept (no markers, NaN-free zeros) and listed in `problems`.

    With `make_template` (a function of the markers, visibility and floor normals tracked so far that
    returns a template or None) called once `template_after` frames are in, the template's distances
    check the rest of the recording (standing calibration, docs/vision.md)."""
    state = TrackerState.initial()
    out_m, out_v, out_p, out_a, out_t, out_n, problems = [], [], [], [], [], [], []
    normal = None
    for frame in frames:
        det, state = track_frame(frame, state, config, template)
        if frame.floor_normal_camera is not None:
            normal = np.asarray(frame.floor_normal_camera, np.float32)
        elif frame.usable and (normal is None or frame.index % 30 == 0):
            estimate = estimate_floor_normal(frame.depth_m(), frame.intrinsics)
            normal = estimate if estimate is not None else normal
        if det.problem:
            problems.append((frame.index, det.problem))
        out_m.append(det.markers)
        out_v.append(det.marker_visible)
        out_p.append(det.pixels)
        out_a.append(det.ambiguous)
        out_t.append(frame.timestamp)
        out_n.append(normal if normal is not None else np.full(3, np.nan, np.float32))
        if make_template is not None and template is None and len(out_m) == template_after:
            template = make_template(np.stack(out_m), np.stack(out_v), np.stack(out_n))
    if not out_m:
        raise ValueError("track_recording: the recording has no frames")
    normals = np.stack(out_n)
    first = np.flatnonzero(np.all(np.isfinite(normals), -1))
    if len(first):  # frames before the first normal estimate take the first one
        normals[: first[0]] = normals[first[0]]
    return TrackedRecording(
        np.stack(out_m),
        np.stack(out_v),
        np.stack(out_p),
        np.stack(out_a),
        np.asarray(out_t),
        normals,
        problems,
    )


def estimate_floor_normal(
    depth_m: np.ndarray, intrinsics, step: int = 8, iterations: int = 60, tol: float = 0.015, seed: int = 0
) -> np.ndarray | None:
    """The floor's up direction in the camera frame from one depth image (RANSAC plane, then least
    squares on its inliers), for recordings without an IMU; None when no plane holds a third of the
    points. The camera looks down, so up is the normal pointing toward the camera (-y-ish)."""
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    z = depth_m[::step, ::step]
    v, u = np.mgrid[0 : depth_m.shape[0] : step, 0 : depth_m.shape[1] : step]
    ok = z > 0
    if ok.sum() < 30:
        return None
    P = np.stack([(u[ok] - cx) * z[ok] / fx, (v[ok] - cy) * z[ok] / fy, z[ok]], -1)
    rng = np.random.default_rng(seed)
    best, best_n = None, 0
    for _ in range(iterations):
        a, b, c = P[rng.choice(len(P), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-9:
            continue
        n /= norm
        inl = np.abs((P - a) @ n) < tol
        if inl.sum() > best_n:
            best, best_n = inl, int(inl.sum())
    if best is None or best_n < len(P) / 3:
        return None
    Q = P[best]
    centre = Q.mean(0)
    n = np.linalg.svd(Q - centre, full_matrices=False)[2][-1]
    if n @ centre > 0:  # point toward the camera (the camera is above the floor)
        n = -n
    return n.astype(np.float32)


def calibrate_colours(
    frames: Iterable[Frame], config: TrackerConfig = TrackerConfig()
) -> tuple[MarkerColour, ...]:
    """Learn each marker's HSV threshold from a few frames in which all six markers are in view.

    Each marker is searched with a wide threshold around its nominal colour (hue +-15, low saturation
    and value floors); the blob most like a marker (area closest to the disc at its depth) is taken in
    every frame, and the hue range, saturation and value floors are set from its pixels (2nd/98th
    percentiles with margins), each hue range kept clear of the neighbouring markers' hues."""
    wide = tuple(dataclasses.replace(c, hue_tol=15.0, s_min=60.0, v_min=25.0) for c in config.colours)
    wide_cfg = dataclasses.replace(config, colours=wide, area_ratio=(0.1, 6.0))
    tables = _tables(wide, config.coarse_relax)
    samples: list[list[np.ndarray]] = [[] for _ in range(6)]
    n_frames = 0
    for frame in frames:
        if not frame.usable:
            continue
        n_frames += 1
        depth_m = frame.depth_m()
        cands = _candidates(frame.colour, depth_m, frame.intrinsics, tables, wide_cfg)
        hsv = None
        for label in range(6):
            group = [c for c in cands if c.label == label]
            if not group:
                continue
            best = min(group, key=lambda c: abs(np.log(c.area / c.disc_area)))
            if hsv is None:
                hsv = cv2.cvtColor(frame.colour, cv2.COLOR_RGB2HSV)
            u, v = best.uv
            rad = max(2, int(0.6 * np.sqrt(best.disc_area / np.pi)))
            y0, x0 = max(0, int(v) - rad), max(0, int(u) - rad)
            patch = hsv[y0 : int(v) + rad + 1, x0 : int(u) + rad + 1].reshape(-1, 3).astype(np.float64)
            lab = cv2.LUT(patch[:, 0].astype(np.uint8), tables.hue_label)
            samples[label].append(patch[(lab == label + 1) & (patch[:, 1] >= 60)])
    if n_frames == 0:
        raise ValueError("calibrate_colours: no usable frame")
    out = []
    for label, c in enumerate(config.colours):
        px = np.concatenate(samples[label]) if samples[label] else np.zeros((0, 3))
        if len(px) < 10:
            raise ValueError(
                f"calibrate_colours: marker '{c.name}' was not found in the {n_frames} calibration frames "
                "(stand still with both shoes in view, or check the colour set)"
            )
        dh = (px[:, 0] - c.hue + 90.0) % 180.0 - 90.0
        centre = (c.hue + float(np.median(dh))) % 180.0
        spread = np.abs((px[:, 0] - centre + 90.0) % 180.0 - 90.0)
        out.append(
            dataclasses.replace(
                c,
                hue=centre,
                hue_tol=float(np.clip(np.percentile(spread, 98) + 3.0, 5.0, 14.0)),
                s_min=float(np.clip(np.percentile(px[:, 1], 2) - 30.0, 50.0, 200.0)),
                v_min=float(np.clip(np.percentile(px[:, 2], 2) * 0.5, 20.0, 150.0)),
            )
        )
    # keep neighbouring hue ranges apart: each range ends short of the midpoint to the next hue
    hues = np.array([c.hue for c in out])
    final = []
    for label, c in enumerate(out):
        gaps = np.abs((hues - c.hue + 90.0) % 180.0 - 90.0)
        gaps[label] = np.inf
        final.append(dataclasses.replace(c, hue_tol=float(min(c.hue_tol, 0.5 * gaps.min() - 0.5))))
    return tuple(final)


class MarkerScore(NamedTuple):
    err_mm_p50: float
    err_mm_p95: float
    err_count: int
    correct_identity: float
    detections: int
    reported_absent: float
    """Fraction of (frame, marker) pairs reported visible while no pixel of that marker was in view."""
    frames_reported_absent: float
    """Fraction of frames with at least one marker reported while absent."""
    recall: float
    """Detections / markers the ground truth calls visible."""


def score_markers(
    markers: np.ndarray,
    visible: np.ndarray,
    gt_markers: np.ndarray,
    gt_visible: np.ndarray,
    gt_pixels: np.ndarray,
    depth_band: tuple[float, float] = (0.4, 1.2),
    identity_tol: float = 0.03,
) -> MarkerScore:
    """Score tracked markers against rendered ground truth (shapes (T, 2, 3, 3) and (T, 2, 3)).

    A detection has the right identity when it lies within `identity_tol` of its own marker's true
    centre and nearer to it than to any other marker in view. The 3D error is measured on right
    detections of markers whose true depth is within `depth_band`."""
    visible = np.asarray(visible, bool)
    present = np.asarray(gt_pixels) > 0
    err = np.linalg.norm(markers - gt_markers, axis=-1)  # (T, 2, 3)
    flat_gt = gt_markers.reshape(-1, 1, 6, 3)
    flat = markers.reshape(-1, 6, 1, 3)
    d_all = np.linalg.norm(flat - flat_gt, axis=-1)  # (T, 6 detections, 6 truths)
    d_all = np.where(present.reshape(-1, 1, 6), d_all, np.inf)
    nearest = np.argmin(d_all, -1).reshape(visible.shape)
    own = np.arange(6).reshape(2, 3)
    right = visible & present & (err < identity_tol) & (nearest == own)
    det = visible & present
    z = gt_markers[..., 2]
    band = right & (z >= depth_band[0]) & (z <= depth_band[1])
    e = err[band] * 1000.0
    absent = visible & ~present
    return MarkerScore(
        err_mm_p50=float(np.median(e)) if e.size else float("nan"),
        err_mm_p95=float(np.percentile(e, 95)) if e.size else float("nan"),
        err_count=int(e.size),
        correct_identity=float(right.sum() / max(det.sum(), 1)),
        detections=int(visible.sum()),
        reported_absent=float(absent.sum() / absent.size),
        frames_reported_absent=float(np.mean(absent.reshape(len(absent), -1).any(-1))),
        recall=float((visible & gt_visible).sum() / max(np.asarray(gt_visible).sum(), 1)),
    )


def standing_template(
    markers: np.ndarray, marker_visible: np.ndarray, floor_normal_camera: np.ndarray
) -> np.ndarray:
    """The marker template (2, 3, 3) from standing frames through `calibrate_template` (§3.2.1).

    markers (T, 2, 3, 3), marker_visible (T, 2, 3), floor_normal_camera (T, 3) or (3,). Raises
    ValueError naming the marker that was not seen often enough."""
    from ._procrustes import calibrate_template

    calibration = calibrate_template(markers, marker_visible, floor_normal_camera)
    return np.asarray(calibration.template, np.float32)


class PoseScore(NamedTuple):
    rotation_deg_p50: float
    translation_mm_p50: float
    rotation_deg_p95: float
    translation_mm_p95: float
    frames: int
    """Foot-frames with a fit (fit_kind > 0) that the errors are measured on."""


def foot_pose_errors(
    markers: np.ndarray,
    marker_visible: np.ndarray,
    template: np.ndarray,
    floor_normal_camera: np.ndarray,
    T_camera_foot_true: np.ndarray,
    fit_kinds: tuple[int, ...] = (1, 2),
) -> PoseScore:
    """Foot poses fitted to tracked markers (`fit_feet`) against the true ones (T, 2, 4, 4), over the
    foot-frames whose fit is of one of `fit_kinds` (2 = 3D fit, 1 = planar fit from two markers)."""
    from ._procrustes import fit_feet

    fit = fit_feet(
        np.asarray(markers, np.float32),
        np.asarray(marker_visible, bool),
        np.asarray(template, np.float32),
        np.asarray(floor_normal_camera, np.float32),
    )
    kind = np.asarray(fit.fit_kind)
    R, t = np.asarray(fit.R_camera_foot, np.float64), np.asarray(fit.t_camera_foot, np.float64)
    R_true, t_true = T_camera_foot_true[..., :3, :3], T_camera_foot_true[..., :3, 3]
    dR = np.einsum("...ji,...jk->...ik", R_true, R)
    cos = np.clip((np.trace(dR, axis1=-2, axis2=-1) - 1) / 2, -1, 1)
    use = np.isin(kind, fit_kinds)
    rot = np.degrees(np.arccos(cos))[use]
    trans = np.linalg.norm(t - t_true, axis=-1)[use] * 1000
    if rot.size == 0:
        return PoseScore(float("nan"), float("nan"), float("nan"), float("nan"), 0)
    return PoseScore(
        float(np.median(rot)),
        float(np.median(trans)),
        float(np.percentile(rot, 95)),
        float(np.percentile(trans, 95)),
        int(rot.size),
    )
