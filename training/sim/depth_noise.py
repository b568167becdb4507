"""The depth camera's degradations: what a RealSense-like stereo depth image adds to the true depth.

`depth_camera(z, rng, depth_range, ...)` takes the ray-cast z image and returns uint16 millimetres with
noise growing as z squared (spatially correlated plus white), holes in a band at depth discontinuities
(where the stereo pair cannot match, widest on the left), random clumps of dropouts, and zeros outside
the valid range. Batching: numpy and OpenCV over one frame.
"""

from __future__ import annotations

import cv2
import numpy as np


def depth_camera(
    z: np.ndarray,
    rng: np.random.Generator,
    depth_range,
    sigma_at_1m: float,
    edge_threshold: float,
    edge_width: int,
    dropout: float,
) -> np.ndarray:
    """RealSense-like depth (uint16 mm, 0 = no measurement) of the true z image (H, W) in metres.

    Noise sigma = `sigma_at_1m` * z**2 with spatial correlation; a jump in depth between neighbours larger
    than `edge_threshold` (m) makes a hole band `edge_width` pixels wide; a fraction `dropout` of pixels
    loses its depth at random (in small clumps); depths outside `depth_range` (2,) are dropped."""
    h, w = z.shape
    coarse = rng.standard_normal((max(h // 8, 2), max(w // 8, 2))).astype(np.float32)
    corr = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_LINEAR)
    white = rng.standard_normal((h, w)).astype(np.float32)
    sigma = sigma_at_1m * z * z
    zn = z + sigma * (0.7 * corr + 0.7 * white)
    # holes at depth discontinuities (the stereo pair cannot match there), widest on the left side
    zf = z.astype(np.float32)
    jump_x = np.abs(np.diff(zf, axis=1, prepend=zf[:, :1])) > edge_threshold
    jump_y = np.abs(np.diff(zf, axis=0, prepend=zf[:1])) > edge_threshold
    edges = (jump_x | jump_y).astype(np.uint8)
    if edge_width > 0:
        kernel = np.ones((1 + edge_width, 1 + 2 * edge_width), np.uint8)
        edges = cv2.dilate(edges, kernel, anchor=(2 * edge_width, edge_width))
    holes = edges.astype(bool)
    if dropout > 0:
        seeds = (rng.random((h, w)) < dropout / 5).astype(np.uint8)
        holes |= cv2.dilate(seeds, np.ones((2, 3), np.uint8)).astype(bool)
    lo, hi = float(depth_range[0]), float(depth_range[1])
    valid = (zn >= lo) & (zn <= hi) & ~holes
    return np.where(valid, np.round(zn * 1000.0), 0).astype(np.uint16)
