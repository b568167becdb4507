"""Evaluation figures of the paper (§4.1.1; DESIGN.md, "Evaluation").

Per motion class (straight, turn left, turn right; `segment` 1, 2, 3): speed MAE (m/s) and angular-speed
MAE (rad/s), and the fraction of frames whose relative error lies inside the perceptual tolerance
(linear speed within [-20.635 %, +16.276 %], angular speed within [-32.888 %, +25 %]), counted only where
the true value is not near zero (true speed >= 0.1 m/s, true |omega| >= 0.1 rad/s), with the number of
frames each fraction rests on. Trajectory: ATE (RMSE of positions, both paths starting at the same pose),
RTE over 10 s windows (RMSE of the end-point error of every 10 s stretch, each started from the true pose),
end-point drift in % of the distance walked, and heading drift: the end heading's error in degrees per
minute of walking (frames whose true speed or turn rate is not near zero; both paths start at the same
heading). The avatar's feet (`avatar_metrics`): foot skate, the horizontal path of the avatar's ankle over
each true stance, and foot height error, against the session's true feet.

Host-side numpy (these are reports, not part of a differentiable program). Inputs are one session's
per-frame arrays: pred and labels (T, 3) = (v_fwd, v_left, theta per frame), valid (T,) bool, segment
(T,) int, dt (T,) seconds. Speed is the norm of (v_fwd, v_left); omega = theta / dt.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ._trajectory import integrate_labels_np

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
        p_pred, yaw_pred = integrate_labels_np(pred, dt)
        p_pred, yaw_pred = p_pred[:-1], yaw_pred[:-1]
    else:
        p_pred, yaw_pred = (np.asarray(a, np.float64) for a in path)
        yaw_pred = np.unwrap(yaw_pred)
    p_true, yaw_true = integrate_labels_np(labels, dt)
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


# --- The avatar's feet (DESIGN.md, "Evaluation": foot skate and foot height error) --------------------------

STANCE_SPEED_MPS = 0.1
"""A true foot is planted where its ankle's horizontal speed stays under this on both steps around the
frame (into it and out of it)."""
STANCE_HEIGHT_M = 0.02
"""... and its ankle is within this of the foot's floor level (the 2nd percentile of that ankle's height over
the session: the ankle over a flat foot; mocap's floor and ankle heights differ from body to body)."""
MIN_STANCE_S = 0.1
"""A run of planted frames is a stance where it lasts at least this long (first to last frame): shorter
runs are the slow turnarounds of a swing or mocap jitter, not a foot standing."""


def true_stances(T_world_foot: np.ndarray, dt: np.ndarray) -> list[tuple[int, int, int]]:
    """The stances of the true feet: `(foot, first, last)` frame (inclusive) of every run of planted frames
    (`STANCE_SPEED_MPS`, `STANCE_HEIGHT_M`) lasting at least `MIN_STANCE_S`, foot 0 (left) first, then in
    time order. `T_world_foot` (T, 2, 4, 4): the true foot frames (origin at the ankle) in a world with z up
    from the floor; `dt` (T,): seconds from each frame to the next (the last entry is not used)."""
    T_world_foot = np.asarray(T_world_foot, np.float64)
    dt = np.asarray(dt, np.float64)
    n = T_world_foot.shape[0]
    if T_world_foot.shape != (n, 2, 4, 4) or dt.shape != (n,):
        raise ValueError(
            f"T_world_foot must be (T, 2, 4, 4) and dt (T,); got {T_world_foot.shape}, {dt.shape}"
        )
    if n < 2:
        return []
    p = T_world_foot[:, :, :3, 3]
    step = np.linalg.norm(np.diff(p[..., :2], axis=0), axis=-1)  # (T - 1, 2) metres
    slow = step < STANCE_SPEED_MPS * np.maximum(dt[:-1, None], 1e-9)
    true_ = np.ones((1, 2), bool)
    still = np.concatenate([true_, slow]) & np.concatenate([slow, true_])  # both steps around the frame
    low = p[..., 2] <= np.percentile(p[..., 2], 2.0, axis=0)[None] + STANCE_HEIGHT_M
    planted = still & low
    t = np.concatenate([[0.0], np.cumsum(dt[:-1])])
    out = []
    for f in range(2):
        edges = np.diff(np.concatenate([[0], planted[:, f].astype(np.int8), [0]]))
        for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1, strict=True):
            if t[b] - t[a] >= MIN_STANCE_S - 1e-6:
                out.append((f, int(a), int(b)))
    return out


def avatar_metrics(
    T_world_foot_true: np.ndarray, Ts_world_foot: np.ndarray, dt: np.ndarray
) -> dict[str, float]:
    """The avatar's feet against the true ones over one session (host-side numpy).

    `T_world_foot_true` (T, 2, 4, 4): the session's true foot frames; `Ts_world_foot` (T, 2, 4, 4): the
    avatar's (the tracker's `TrackerFrame.Ts_world_foot`, forward kinematics of its joint angles); `dt`
    (T,) seconds to the next frame. Both worlds have z up from the floor, but their x and y differ (each
    starts at its own origin and heading), so only quantities invariant to a turn and shift of the floor
    plane are compared. The foot point is the foot frame's origin, the ankle (the point the tracker locks).

    - `foot_skate_cm`: per true stance (`true_stances`), the horizontal path length of the avatar's ankle
      over the stance (the sum of its frame-to-frame horizontal steps from the stance's first frame to its
      last), in cm, averaged over stances. A path length rather than a net displacement, because a foot
      that slides forth and back has slid: the figure is how far the avatar's foot travels over the floor
      while the real one stands.
    - `foot_skate_displacement_cm`: the net horizontal displacement over each stance (first to last
      frame), mean over stances.
    - `foot_skate_true_cm`: `foot_skate_cm` of the true ankle itself (what the stance thresholds allow).
    - `foot_height_error_cm`: mean |avatar ankle height - true ankle height| over the stance frames;
      `foot_height_error_all_cm`: the same over every frame of both feet.
    - `stances`, `stance_frames`, `frames`: the counts the means rest on (for `combine_avatar`).

    Means are NaN where there is no stance."""
    true = np.asarray(T_world_foot_true, np.float64)
    pred = np.asarray(Ts_world_foot, np.float64)
    if pred.shape != true.shape:
        raise ValueError(f"Ts_world_foot {pred.shape} and T_world_foot_true {true.shape} must have one shape")
    stances = true_stances(true, dt)
    slide, displacement, true_slide, height = [], [], [], []
    for f, a, b in stances:
        xy, xy_true = pred[a : b + 1, f, :2, 3], true[a : b + 1, f, :2, 3]
        slide.append(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=-1)))
        displacement.append(np.linalg.norm(xy[-1] - xy[0]))
        true_slide.append(np.sum(np.linalg.norm(np.diff(xy_true, axis=0), axis=-1)))
        height.append(np.abs(pred[a : b + 1, f, 2, 3] - true[a : b + 1, f, 2, 3]))
    height_all = np.abs(pred[..., 2, 3] - true[..., 2, 3])
    mean_cm = lambda xs: 100.0 * float(np.mean(xs)) if len(xs) else float("nan")
    return {
        "foot_skate_cm": mean_cm(slide),
        "foot_skate_displacement_cm": mean_cm(displacement),
        "foot_skate_true_cm": mean_cm(true_slide),
        "foot_height_error_cm": mean_cm(np.concatenate(height)) if height else float("nan"),
        "foot_height_error_all_cm": mean_cm(height_all.ravel()),
        "stances": len(stances),
        "stance_frames": int(sum(b - a + 1 for _, a, b in stances)),
        "frames": int(true.shape[0]),
    }


def combine_avatar(per_session: Sequence[dict[str, float]]) -> dict[str, float]:
    """Pool `avatar_metrics` of many sessions: the per-stance means over all stances, the stance-frame and
    all-frame height errors over all such frames (a session with more stances or frames weighs more)."""
    stances = np.array([s["stances"] for s in per_session], np.float64)
    stance_frames = np.array([s["stance_frames"] for s in per_session], np.float64)
    frames = np.array([s["frames"] for s in per_session], np.float64)

    def pooled(key, weight):
        values = np.array([s[key] for s in per_session], np.float64)
        keep = weight > 0
        return (
            float(np.sum(weight[keep] * values[keep]) / np.sum(weight[keep])) if keep.any() else float("nan")
        )

    return {
        "foot_skate_cm": pooled("foot_skate_cm", stances),
        "foot_skate_displacement_cm": pooled("foot_skate_displacement_cm", stances),
        "foot_skate_true_cm": pooled("foot_skate_true_cm", stances),
        "foot_height_error_cm": pooled("foot_height_error_cm", stance_frames),
        "foot_height_error_all_cm": pooled("foot_height_error_all_cm", frames),
        "stances": int(stances.sum()),
        "stance_frames": int(stance_frames.sum()),
        "frames": int(frames.sum()),
        "stance_speed_mps": STANCE_SPEED_MPS,
        "stance_height_m": STANCE_HEIGHT_M,
        "min_stance_s": MIN_STANCE_S,
    }
