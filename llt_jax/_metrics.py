"""Evaluation figures of the paper (§4.1.1; DESIGN.md, "Evaluation").

Per motion class (straight, turn left, turn right; `segment` 1, 2, 3): speed MAE (m/s) and angular-speed
MAE (rad/s), and the fraction of frames whose relative error lies inside the perceptual tolerance
(linear speed within [-20.635 %, +16.276 %], angular speed within [-32.888 %, +25 %]), counted only where
the true value is not near zero (true speed >= 0.1 m/s, true |omega| >= 0.1 rad/s), with the number of
frames each fraction rests on. Trajectory: ATE (RMSE of positions, both paths starting at the same pose),
RTE over 10 s windows (RMSE of the end-point error of every 10 s stretch, each started from the true pose),
end-point drift in % of the distance walked, and heading drift: the end heading's error in degrees per
minute of walking (frames whose true speed or turn rate is not near zero; both paths start at the same
heading).

Host-side numpy (these are reports, not part of a differentiable program). Inputs are one session's
per-frame arrays: pred and labels (T, 3) = (v_fwd, v_left, theta per frame), valid (T,) bool, segment
(T,) int, dt (T,) seconds. Speed is the norm of (v_fwd, v_left); omega = theta / dt.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

TOLERANCE_LINEAR = (-0.20635, 0.16276)
TOLERANCE_ANGULAR = (-0.32888, 0.25)
MIN_SPEED_MPS = 0.1
MIN_ANGULAR_RADPS = 0.1
SEGMENT_NAMES = ("stand", "straight", "turn_left", "turn_right", "other")
"""The session's `segment` classes (DESIGN.md, "Data contracts"), by their int8 code."""
STAND, STRAIGHT, TURN_LEFT, TURN_RIGHT, OTHER = range(5)
CLASSES = {"straight": STRAIGHT, "left": TURN_LEFT, "right": TURN_RIGHT}
"""The motion classes of the per-class report and their segment codes."""
PAPER = {
    "speed_mae_mps": 0.0288,
    "angular_mae_radps": 0.0234,
    "straight": {"linear_in_tolerance": 0.95, "angular_in_tolerance": 0.71},
    "right": {"linear_in_tolerance": 0.9417, "angular_in_tolerance": 0.775},
    "left": {"linear_in_tolerance": 0.8273, "angular_in_tolerance": 0.7181},
}


def _in_band(pred: np.ndarray, true: np.ndarray, band: tuple[float, float]) -> np.ndarray:
    rel = (pred - true) / true
    return (rel >= band[0]) & (rel <= band[1])


def class_metrics(
    pred: np.ndarray, labels: np.ndarray, valid: np.ndarray, segment: np.ndarray, dt: np.ndarray
) -> dict[str, dict[str, float | int]]:
    """Per-class speed and angular-speed figures (see the module docstring). Frames may come from many
    sessions concatenated. Fractions are NaN where no frame qualifies (the count says 0)."""
    pred, labels = np.asarray(pred, np.float64), np.asarray(labels, np.float64)
    valid, segment, dt = np.asarray(valid, bool), np.asarray(segment), np.asarray(dt, np.float64)
    speed_p, speed_t = np.linalg.norm(pred[:, :2], axis=-1), np.linalg.norm(labels[:, :2], axis=-1)
    omega_p, omega_t = pred[:, 2] / dt, labels[:, 2] / dt
    out: dict[str, dict[str, float | int]] = {}
    for name, cls in CLASSES.items():
        m = valid & (segment == cls)
        lin = m & (speed_t >= MIN_SPEED_MPS)
        ang = m & (np.abs(omega_t) >= MIN_ANGULAR_RADPS)
        out[name] = {
            "frames": int(m.sum()),
            "speed_mae_mps": float(np.mean(np.abs(speed_p[m] - speed_t[m]))) if m.any() else float("nan"),
            "angular_mae_radps": float(np.mean(np.abs(omega_p[m] - omega_t[m]))) if m.any() else float("nan"),
            "linear_in_tolerance": float(np.mean(_in_band(speed_p[lin], speed_t[lin], TOLERANCE_LINEAR)))
            if lin.any()
            else float("nan"),
            "angular_in_tolerance": float(np.mean(_in_band(omega_p[ang], omega_t[ang], TOLERANCE_ANGULAR)))
            if ang.any()
            else float("nan"),
            "linear_frames": int(lin.sum()),
            "angular_frames": int(ang.sum()),
        }
    return out


def integrate(
    labels: np.ndarray, dt: np.ndarray, p0=(0.0, 0.0), yaw0: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Positions (T + 1, 2) and yaw (T + 1,) from labels (T, 3): DESIGN.md's integration, in float64 numpy
    (the same recursion as `llt_jax.integrate_labels`, which is the differentiable one)."""
    labels, dt = np.asarray(labels, np.float64), np.asarray(dt, np.float64)
    yaw = yaw0 + np.concatenate([[0.0], np.cumsum(labels[:, 2])])
    c, s = np.cos(yaw[:-1]), np.sin(yaw[:-1])
    steps = dt[:, None] * np.stack(
        [c * labels[:, 0] - s * labels[:, 1], s * labels[:, 0] + c * labels[:, 1]], -1
    )
    return np.concatenate(
        [np.asarray(p0, np.float64)[None], np.asarray(p0, np.float64) + np.cumsum(steps, 0)]
    ), yaw


def trajectory_metrics(
    pred: np.ndarray,
    labels: np.ndarray,
    dt: np.ndarray,
    rte_seconds: float = 10.0,
    path: tuple[np.ndarray, np.ndarray] | None = None,
) -> dict[str, float]:
    """ATE, RTE, drift and heading drift of one session's integrated prediction against its integrated
    labels. `path`: the tracker's own positions (T, 2) and headings (T,) per frame, both starting at the
    origin facing +x (with IMU fusion the heading follows the gyro, not the integrated turn estimates);
    None: the predictions integrated."""
    # Poses at the session's T frames (the integration's extra point after the last frame rests on the last
    # frame's estimate, whose label does not exist: a session's last label is never valid).
    if path is None:
        p_pred, yaw_pred = integrate(pred, dt)
        p_pred, yaw_pred = p_pred[:-1], yaw_pred[:-1]
    else:
        p_pred, yaw_pred = (np.asarray(a, np.float64) for a in path)
        yaw_pred = np.unwrap(yaw_pred)
    p_true, yaw_true = integrate(labels, dt)
    p_true, yaw_true = p_true[:-1], yaw_true[:-1]
    # minutes of walking: frames whose true speed or turn rate is not near zero (standing left out)
    lab, step = np.asarray(labels, np.float64), np.asarray(dt, np.float64)
    moving = (np.linalg.norm(lab[:, :2], axis=-1) >= MIN_SPEED_MPS) | (
        np.abs(lab[:, 2]) / np.maximum(step, 1e-9) >= MIN_ANGULAR_RADPS
    )
    walking = float(np.sum(step[:-1][moving[:-1]]) / 60.0)
    err = np.linalg.norm(p_pred - p_true, axis=-1)
    distance = float(np.sum(np.linalg.norm(np.diff(p_true, axis=0), axis=-1)))
    # RTE: every stretch of rte_seconds, the prediction started from the true pose at its first frame.
    t = np.concatenate([[0.0], np.cumsum(np.asarray(dt, np.float64))])[:-1]
    ends = np.searchsorted(t, t + rte_seconds - 1e-6)  # the first frame at least rte_seconds later
    starts = np.nonzero(ends < len(t))[0]
    rte_sq = []
    for i in starts:
        j = ends[i]
        R_pred = _rot(yaw_pred[i])
        R_true = _rot(yaw_true[i])
        d_pred = R_pred.T @ (p_pred[j] - p_pred[i])  # in the start's heading frame
        d_true = R_true.T @ (p_true[j] - p_true[i])
        rte_sq.append(np.sum((d_pred - d_true) ** 2))
    return {
        "ate_m": float(np.sqrt(np.mean(err**2))),
        "rte_10s_m": float(np.sqrt(np.mean(rte_sq))) if rte_sq else float("nan"),
        "rte_windows": len(rte_sq),
        "end_error_m": float(err[-1]),
        "distance_m": distance,
        "drift_pct": 100.0 * float(err[-1]) / distance if distance > 0 else float("nan"),
        "heading_error_deg": float(np.degrees(abs(_wrap(yaw_pred[-1] - yaw_true[-1])))),
        "minutes": float(t[-1] / 60.0),
        "walking_minutes": walking,
        "heading_drift_deg_per_min": float(np.degrees(abs(_wrap(yaw_pred[-1] - yaw_true[-1]))) / walking)
        if walking > 0
        else float("nan"),
        "frames": int(len(dt)),
    }


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def _rot(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def combine_trajectories(per_session: Sequence[dict[str, float]]) -> dict[str, float]:
    """Pool sessions: ATE and RTE as RMSE over all frames / windows, drift as total end-point error over
    total distance walked (a long session weighs more)."""
    frames = np.array([s["frames"] for s in per_session], np.float64)
    windows = np.array([s["rte_windows"] for s in per_session], np.float64)
    ate = np.sqrt(np.sum(frames * np.square([s["ate_m"] for s in per_session])) / np.sum(frames))
    rte_vals = np.nan_to_num(np.square([s["rte_10s_m"] for s in per_session]))
    rte = np.sqrt(np.sum(windows * rte_vals) / np.sum(windows)) if windows.sum() else float("nan")
    dist = sum(s["distance_m"] for s in per_session)
    drift = 100.0 * sum(s["end_error_m"] for s in per_session) / dist if dist > 0 else float("nan")
    minutes = sum(s.get("walking_minutes", s.get("minutes", 0.0)) for s in per_session)
    heading = sum(s.get("heading_error_deg", 0.0) for s in per_session)
    return {
        "heading_drift_deg_per_min": float(heading / minutes) if minutes > 0 else float("nan"),
        "ate_m": float(ate),
        "rte_10s_m": float(rte),
        "drift_pct": float(drift),
        "distance_m": float(dist),
    }
