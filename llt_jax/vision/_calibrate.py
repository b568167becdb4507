"""Calibration from the first frames: each marker's HSV threshold, and the standing marker template.

`calibrate_colours` learns the six thresholds from a few frames in which all markers are in view;
`standing_template` turns the markers tracked while the wearer stands still into the template (2, 3, 3)
(the paper's standing calibration, §3.2.1) through `calibrate_template`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable

import cv2
import numpy as np

from .._markers import N_MARKERS_TOTAL, MarkerColour
from .._procrustes import calibrate_template, calibrate_template_walking
from ..recording import Frame
from ._candidates import candidates, colour_tables
from ._config import DEFAULT_CONFIG, DetectorConfig


def calibrate_colours(
    frames: Iterable[Frame], config: DetectorConfig = DEFAULT_CONFIG
) -> tuple[MarkerColour, ...]:
    """Learn each marker's HSV threshold from a few frames in which all six markers are in view.

    Each marker is searched with a wide threshold around its nominal colour (hue +-15, low saturation
    and value floors); the blob most like a marker (area closest to the disc at its depth) is taken in
    every frame, and the hue range, saturation and value floors are set from its pixels (2nd/98th
    percentiles with margins), each hue range kept clear of the neighbouring markers' hues."""
    wide = tuple(dataclasses.replace(c, hue_tol=15.0, s_min=60.0, v_min=25.0) for c in config.colours)
    wide_cfg = dataclasses.replace(config, colours=wide, area_ratio=(0.1, 6.0))
    tables = colour_tables(wide, config.coarse_relax)
    samples: list[list[np.ndarray]] = [[] for _ in range(N_MARKERS_TOTAL)]
    n_frames = 0
    for frame in frames:
        if not frame.usable:
            continue
        n_frames += 1
        depth_m = frame.depth_m()
        cands = candidates(frame.colour, depth_m, frame.intrinsics, tables, wide_cfg)
        hsv = None
        for label in range(N_MARKERS_TOTAL):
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


def standing_template(
    markers: np.ndarray, marker_visible: np.ndarray, floor_normal_camera: np.ndarray
) -> np.ndarray:
    """The marker template (2, 3, 3) from standing frames through `calibrate_template` (§3.2.1).

    markers (T, 2, 3, 3), marker_visible (T, 2, 3), floor_normal_camera (T, 3) or (3,). Raises
    ValueError naming the marker that was not seen often enough."""
    calibration = calibrate_template(markers, marker_visible, floor_normal_camera)
    return np.asarray(calibration.template, np.float32)


def walking_template(
    markers: np.ndarray, marker_visible: np.ndarray, floor_normal_camera: np.ndarray
) -> np.ndarray:
    """The marker template (2, 3, 3) from walking frames through `calibrate_template_walking`: for shoes
    whose markers were not all in view while standing. Raises ValueError naming the shoe whose three
    markers were seen together too rarely."""
    calibration = calibrate_template_walking(markers, marker_visible, floor_normal_camera)
    return np.asarray(calibration.template, np.float32)
