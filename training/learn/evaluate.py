"""Evaluation of a trained model on whole sessions (DESIGN.md, "Evaluation"), and its plots.

Every frame gets the streaming estimate: the last frame's output of the window that ends there (the first
N - 1 frames, which have no full window, take the first window's outputs). Features come from the
markers through the same rigid fit as in training. The legs run too (the session's subject's leg chain,
the IK and, by default, the planted-feet lock), for the avatar's figures. Figures: `llt_jax._metrics`.
"""

from __future__ import annotations

import pathlib
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from kinematics._atomic import atomic_path
from llt_jax._metrics import (
    CLASSES,
    MIN_ANGULAR_RADPS,
    MIN_SPEED_MPS,
    PAPER,
    TOLERANCE_ANGULAR,
    TOLERANCE_LINEAR,
    avatar_metrics,
    class_metrics,
    combine_avatar,
    combine_trajectories,
    trajectory_metrics,
)
from llt_jax._model import LLTConfig
from llt_jax._trajectory import integrate_labels_np

BUCKET = 1024


def session_dt(session: dict[str, np.ndarray]) -> np.ndarray:
    """Per-frame dt (T,) from the timestamps; the last frame repeats 1 / fps."""
    t = np.asarray(session["timestamps"], np.float64)
    dt = np.full(t.shape, 1.0 / float(session["fps"]))
    dt[:-1] = np.diff(t)
    return dt


def scored_predictions(session: dict[str, np.ndarray], out: Any) -> np.ndarray:
    """(T, 3) labels as the tracker integrated them: its turn is omega * dt (theta scaled by the real time
    step), which equals the model's theta wherever no frame was dropped. `out`: a `TrackerFrame` of the
    whole session, or a mapping with its `labels` and `angular_speed`."""
    get = out.get if isinstance(out, dict) else lambda k: getattr(out, k)
    pred = np.array(get("labels"), np.float64)
    pred[:, 2] = np.asarray(get("angular_speed"), np.float64) * session_dt(session)
    return pred


def uses_imu(session: dict[str, np.ndarray], imu: bool = True) -> bool:
    """Whether the tracker fuses the session's IMU: it has IMU samples and `imu` (not `--no-imu`)."""
    return bool(imu) and "imu_time" in session


def track_session_batch(
    apply_fn: Callable,
    params: Any,
    config: LLTConfig,
    session: dict[str, np.ndarray],
    imu: bool = True,
    legs: bool = True,
    **tracker_options: Any,
) -> dict[str, np.ndarray]:
    """The tracker over a whole session, causally (`llt_jax.track_batch`: frame i's output uses frames up
    to i, the stream starting with a window of invisible frames): the `TrackerFrame` fields as numpy arrays
    with a time axis (T, ...). The session's IMU samples are fused where it has them and `imu`
    (`uses_imu`); the avatar is the session's subject (`training.data.session.session_skeleton`). `legs=False`: the trunk only
    (the feet are the neutral stance, no IK). `tracker_options` go to `make_tracker` (`plant_feet`, ...)."""
    import llt_jax as L
    from training.data.session import session_skeleton

    if len(session["markers"]) < 2:
        raise ValueError(f"session has {len(session['markers'])} frame(s); at least 2 are needed")
    fps = float(session["fps"])
    fused = uses_imu(session, imu)
    tracker = L.make_tracker(
        session["template"],
        session["T_waist_camera"],
        fps=fps,
        skeleton=session_skeleton(session),
        model=(apply_fn, params, config),
        T_camera_imu=session["T_camera_imu"] if fused else None,
        **tracker_options,
    )
    # Sessions are padded at the end to a multiple of BUCKET frames (unseen feet, later frames), so that
    # sessions of many lengths share a few compilations; a causal estimate never sees the padding.
    t = len(session["markers"])
    pad = (-t) % BUCKET
    times = np.asarray(session["timestamps"], np.float64)
    normals = np.asarray(session["floor_normal_camera"], np.float32)
    out = L.track_batch(
        tracker,
        np.concatenate([session["markers"], np.zeros((pad, 2, 3, 3), np.float32)]),
        np.concatenate([session["marker_visible"], np.zeros((pad, 2, 3), bool)]),
        np.concatenate([normals, np.repeat(normals[-1:], pad, 0)]) if normals.ndim == 2 else normals,
        np.concatenate([times, times[-1] + np.arange(1, pad + 1) / fps]),
        imu=(session["imu_time"], session["gyro"], session["accel"]) if fused else None,
        legs=legs,
    )
    return {k: np.asarray(v)[:t] for k, v in out._asdict().items() if v is not None}


def predict_session(
    apply_fn: Callable,
    params: Any,
    config: LLTConfig,
    session: dict[str, np.ndarray],
    imu: bool = True,
    with_path: bool = False,
    **tracker_options: Any,
) -> np.ndarray | tuple[np.ndarray, tuple[np.ndarray, np.ndarray], np.ndarray]:
    """Causal streaming predictions (T, 3) for every frame of a session, exactly as the tracker makes them
    (`track_session_batch`, the trunk only), so `llt evaluate` and `llt track` give the same figures on the
    same session. With `with_path`, also the tracker's own path (`tracker_path`), on which the trajectory
    figures rest, and the frames (T,) bool where it fused valid IMU data."""
    out = track_session_batch(apply_fn, params, config, session, imu=imu, legs=False, **tracker_options)
    pred = scored_predictions(session, out)
    if with_path:
        valid = out["imu_valid"] if "imu_valid" in out else np.zeros(len(pred), bool)
        return pred, tracker_path(out["T_world_waist"]), valid
    return pred


def session_avatar(session: dict[str, np.ndarray], out: Any) -> dict[str, float] | None:
    """`llt_jax._metrics.avatar_metrics` of the tracker's avatar feet (`out`: a `TrackerFrame` of the
    whole session, or a mapping with its `Ts_world_foot` (T, 2, 4, 4)) against the session's true feet;
    None where the session has no true feet (no `T_world_foot`, or no ground truth at all)."""
    if "T_world_foot" not in session or not np.any(session.get("label_valid", True)):
        return None  # no true feet (a real recording's session holds identity placeholders)
    get = out.get if isinstance(out, dict) else lambda k: getattr(out, k)
    return avatar_metrics(session["T_world_foot"], np.asarray(get("Ts_world_foot")), session_dt(session))


def tracker_path(T_world_waist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The tracker's floor positions (T, 2) and headings (T,) from its trunk poses (T, 4, 4)."""
    T = np.asarray(T_world_waist, np.float64)
    return T[:, :2, 3], np.unwrap(np.arctan2(T[:, 1, 0], T[:, 0, 0]))


def evaluate_sessions(
    apply_fn: Callable,
    params: Any,
    config: LLTConfig,
    sessions: Sequence[dict[str, np.ndarray]],
    names: Sequence[str],
    progress: bool = True,
    imu: bool = True,
    avatar: bool = True,
    **tracker_options: Any,
) -> tuple[dict[str, Any], list[np.ndarray]]:
    """The report (a JSON-ready dict: figures per class and of the trajectory, the tolerances, the paper's
    figures, figures per session; `"imu"`: whether IMU fusion ran, on how many sessions; `"avatar"`: the
    avatar's feet against the true ones, `combine_avatar`, over the sessions with true feet) and the
    per-session predictions (T, 3) each. `imu=False` tracks from vision only (`--no-imu`); `avatar=False`
    tracks the trunk only (no leg IK, no `"avatar"` figures); `tracker_options` go to `make_tracker`
    (`plant_feet=False`: the avatar's feet not locked while planted)."""
    from tqdm.auto import tqdm

    preds, trajs, imu_valid, feet = [], [], [], []
    for s, name in tqdm(
        list(zip(sessions, names, strict=True)), desc="evaluate", unit="session", disable=not progress
    ):
        out = track_session_batch(apply_fn, params, config, s, imu=imu, legs=avatar, **tracker_options)
        pred, path = scored_predictions(s, out), tracker_path(out["T_world_waist"])
        preds.append(pred)
        imu_valid.append(out.get("imu_valid", np.zeros(len(pred), bool)))
        trajs.append(
            {"session": str(name), **trajectory_metrics(pred, s["labels"], session_dt(s), path=path)}
        )
        figures = session_avatar(s, out) if avatar else None
        if figures is not None:
            feet.append(figures)
            trajs[-1]["avatar"] = figures
    cat = lambda key: np.concatenate([np.asarray(s[key]) for s in sessions])
    classes = class_metrics(
        np.concatenate(preds),
        cat("labels"),
        cat("label_valid"),
        cat("segment"),
        np.concatenate([session_dt(s) for s in sessions]),
    )
    headings = sorted({str(s["label_heading"]) if "label_heading" in s else "raw" for s in sessions})
    report = {
        "classes": classes,
        "trajectory": combine_trajectories(trajs),
        **({"avatar": combine_avatar(feet)} if feet else {}),
        "label_heading": headings[0] if len(headings) == 1 else headings,
        "imu": any(uses_imu(s, imu) for s in sessions),
        "imu_sessions": int(sum(uses_imu(s, imu) for s in sessions)),
        "imu_valid_fraction": float(np.mean(np.concatenate(imu_valid))),
        "sessions": len(sessions),
        "frames": int(sum(len(s["labels"]) for s in sessions)),
        "tolerance": {
            "linear": list(TOLERANCE_LINEAR),
            "angular": list(TOLERANCE_ANGULAR),
            "min_speed_mps": MIN_SPEED_MPS,
            "min_angular_radps": MIN_ANGULAR_RADPS,
        },
        "paper": PAPER,
        "per_session": trajs,
    }
    return report, preds


def plot_report(
    sessions: Sequence[dict[str, np.ndarray]],
    preds: Sequence[np.ndarray],
    names: Sequence[str],
    out_dir: str | pathlib.Path,
    max_sessions: int = 3,
) -> list[pathlib.Path]:
    """Figure 7-like (speed and angular speed over time, integrated path against the truth) per session,
    and Figure 8-like relative-error histograms per class with the tolerance bands. Returns the files.

    Each figure is drawn on its own Agg canvas, outside pyplot, so the caller's backend stays as it is."""

    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for k, (s, pred, name) in enumerate(zip(sessions, preds, names, strict=True)):
        if k >= max_sessions:
            break
        dt = session_dt(s)
        t = np.concatenate([[0.0], np.cumsum(dt)])[:-1]
        lab = np.asarray(s["labels"], np.float64)
        fig, axes = _figure(3, 1, figsize=(11, 9))
        axes[0].plot(t, np.linalg.norm(lab[:, :2], axis=-1), "k", lw=1, label="true")
        axes[0].plot(t, np.linalg.norm(pred[:, :2], axis=-1), "C1", lw=1, label="LLT")
        axes[0].set_ylabel("speed (m/s)")
        axes[0].legend(loc="upper right")
        axes[1].plot(t, lab[:, 2] / dt, "k", lw=1, label="true")
        axes[1].plot(t, pred[:, 2] / dt, "C1", lw=1, label="LLT")
        axes[1].set_ylabel("angular speed (rad/s)")
        axes[1].set_xlabel("time (s)")
        for cls, color in ((2, "C2"), (3, "C3")):
            m = np.asarray(s["segment"]) == cls
            axes[1].fill_between(t, -2, 2, where=m, color=color, alpha=0.1, lw=0)
        axes[1].set_ylim(-2, 2)
        p_true, _ = integrate_labels_np(lab, dt)
        p_pred, _ = integrate_labels_np(pred, dt)
        axes[2].plot(p_true[:, 0], p_true[:, 1], "k", lw=1, label="true")
        axes[2].plot(p_pred[:, 0], p_pred[:, 1], "C1", lw=1, label="integrated LLT")
        axes[2].set_aspect("equal", adjustable="datalim")
        axes[2].set_xlabel("x (m)")
        axes[2].set_ylabel("y (m)")
        axes[2].legend(loc="upper right")
        fig.suptitle(pathlib.Path(name).name)
        fig.tight_layout()
        written.append(_save(fig, out_dir / f"figure7_{k:02d}_{pathlib.Path(name).stem}.png"))

    lab = np.concatenate([s["labels"] for s in sessions]).astype(np.float64)
    pred = np.concatenate(preds).astype(np.float64)
    valid = np.concatenate([s["label_valid"] for s in sessions])
    seg = np.concatenate([s["segment"] for s in sessions])
    dt = np.concatenate([session_dt(s) for s in sessions])
    fig, axes = _figure(2, 3, figsize=(13, 6.5))
    for j, (cname, cls) in enumerate(CLASSES.items()):
        m = valid & (seg == cls)
        sp_t, sp_p = np.linalg.norm(lab[m, :2], axis=-1), np.linalg.norm(pred[m, :2], axis=-1)
        ok = sp_t >= MIN_SPEED_MPS
        _hist(axes[0, j], (sp_p[ok] - sp_t[ok]) / sp_t[ok], TOLERANCE_LINEAR, f"{cname}: linear speed")
        om_t, om_p = lab[m, 2] / dt[m], pred[m, 2] / dt[m]
        ok = np.abs(om_t) >= MIN_ANGULAR_RADPS
        _hist(axes[1, j], (om_p[ok] - om_t[ok]) / om_t[ok], TOLERANCE_ANGULAR, f"{cname}: angular speed")
    fig.tight_layout()
    written.append(_save(fig, out_dir / "figure8_relative_errors.png"))
    return written


def _figure(rows: int, cols: int, figsize: tuple[float, float]):
    """A figure on its own Agg canvas (no pyplot, no backend switch) and its (rows, cols) axes."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(rows, cols)


def _hist(ax, rel: np.ndarray, band: tuple[float, float], title: str) -> None:
    if rel.size:
        ax.hist(np.clip(rel, -1.0, 1.0), bins=80, range=(-1, 1), color="C0")
        inside = np.mean((rel >= band[0]) & (rel <= band[1]))
        title += f" ({100 * inside:.1f} % of {rel.size} in tolerance)"
    ax.axvspan(*band, color="C2", alpha=0.2, label="perceptual tolerance")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("relative error")


def _save(fig, path: pathlib.Path) -> pathlib.Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)
    return path
