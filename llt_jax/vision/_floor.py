"""The floor seen by the camera: its up direction from one depth image, and its plane from a normal.

For recordings without an IMU channel the floor normal is estimated from depth (RANSAC, then least
squares); with a normal (IMU or estimate) the floor plane's offset is found in the depth, and the
candidate search uses it to drop floor patches in a marker's colour. Depth images are (H, W) float32
metres (0 where there is no measurement), intrinsics (4,) fx, fy, cx, cy; normals (3,) in the camera
frame, pointing up (toward the camera).
"""

from __future__ import annotations

import numpy as np

from .._camera import unproject


def _points(depth_m: np.ndarray, intrinsics, step: int) -> np.ndarray:
    """Every `step`-th pixel's point (N, 3) in the camera frame, where it has depth."""
    z = depth_m[::step, ::step]
    v, u = np.mgrid[0 : depth_m.shape[0] : step, 0 : depth_m.shape[1] : step]
    ok = z > 0
    return unproject(np.stack([u[ok], v[ok]], -1), z[ok], intrinsics)


def estimate_floor_normal(
    depth_m: np.ndarray, intrinsics, step: int = 8, iterations: int = 60, tol: float = 0.015, seed: int = 0
) -> np.ndarray | None:
    """The floor's up direction (3,) float32 in the camera frame from one depth image (RANSAC plane, then
    least squares on its inliers), for recordings without an IMU; None when no plane holds a third of
    the points. The camera looks down, so up is the normal pointing toward the camera (-y-ish)."""
    P = _points(depth_m, intrinsics, step)
    if len(P) < 30:
        return None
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


def floor_plane(depth_m: np.ndarray, intrinsics, normal: np.ndarray, step: int = 8) -> np.ndarray | None:
    """The floor plane (4,) = (n, d) with n . p + d = 0 (n up, toward the camera) from the floor normal and
    one depth image: the floor is the farthest large surface along -n, so its offset is found among the
    farthest tenth of the (subsampled) points. None when there is too little depth."""
    P = _points(depth_m, intrinsics, step)
    if len(P) < 20:
        return None
    n = np.asarray(normal, np.float64)
    n = n / np.linalg.norm(n)
    below = -(P @ n)  # depth below the camera
    far = float(np.percentile(below, 90))
    near_floor = below[np.abs(below - far) < 0.03]
    return np.array([*n, float(np.median(near_floor))])
