"""Scores against rendered ground truth: tracked markers (`score_markers`) and the foot poses fitted to
them (`foot_pose_errors`), as `llt markers`, the demo and benchmarks/vision.py report them.

Inputs stack frames along a leading axis T: markers (T, 2, 3, 3) in the camera frame (metres),
visibility (T, 2, 3), foot poses (T, 2, 4, 4).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .._markers import N_FEET, N_MARKERS, VISIBLE_SHAPE
from .._procrustes import fit_feet


class MarkerScore(NamedTuple):
    err_mm_p50: float
    """Median 3D error (mm) of right detections within the depth band."""
    err_mm_p95: float
    err_count: int
    """Detections the errors are measured on."""
    correct_identity: float
    """Fraction of detections of markers in view that are their own marker."""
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
    """Score tracked markers against rendered ground truth (shapes (T, 2, 3, 3) and (T, 2, 3); gt_pixels
    (T, 2, 3): each marker's visible pixel count).

    A detection has the right identity when it lies within `identity_tol` of its own marker's true
    centre and nearer to it than to any other marker in view. The 3D error is measured on right
    detections of markers whose true depth is within `depth_band`."""
    visible = np.asarray(visible, bool)
    present = np.asarray(gt_pixels) > 0
    err = np.linalg.norm(markers - gt_markers, axis=-1)  # (T, 2, 3)
    n = N_FEET * N_MARKERS
    flat_gt = gt_markers.reshape(-1, 1, n, 3)
    flat = markers.reshape(-1, n, 1, 3)
    d_all = np.linalg.norm(flat - flat_gt, axis=-1)  # (T, 6 detections, 6 truths)
    d_all = np.where(present.reshape(-1, 1, n), d_all, np.inf)
    nearest = np.argmin(d_all, -1).reshape(visible.shape)
    own = np.arange(n).reshape(VISIBLE_SHAPE)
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
