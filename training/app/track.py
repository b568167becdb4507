"""Running the tracker over a session and writing what `llt track` and `llt demo` produce.

`track_session` runs `llt_jax`'s tracker over a session's markers (the batch version), `stream_session`
frame by frame through the live runtime (`llt_jax.live`) into its sinks (live output); `write_track`
writes the estimated trajectory and joint angles (`track.npz`), the avatar (`avatar.bvh`), the evaluation
against ground truth where the session has it (`evaluation.json`, plots) and the video (`track.mp4`).
"""

from __future__ import annotations

import json
import os
import pathlib
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

import kinematics as kin
import llt_jax as L
from kinematics import atomic_write
from training.data.session import json_safe, session_skeleton


def tracker_for(session: Mapping[str, np.ndarray], model, imu: bool = False) -> L.Tracker:
    """The tracker for a session; with `imu` (and IMU samples in the session) it fuses them."""
    return L.make_tracker(
        session["template"],
        session["T_waist_camera"],
        fps=float(session["fps"]),
        skeleton=session_skeleton(session),
        model=model,
        T_camera_imu=session["T_camera_imu"] if imu and "imu_time" in session else None,
    )


def track_session(
    session: Mapping[str, np.ndarray], model, imu: bool = False
) -> tuple[L.Tracker, dict[str, np.ndarray]]:
    """The tracker over every frame, the batch version: (tracker, per-frame outputs as numpy arrays with a
    time axis). With `imu`, the session's IMU samples are fused."""
    tracker = tracker_for(session, model, imu)
    args = (session["markers"], session["marker_visible"], session["floor_normal_camera"])
    samples = (session["imu_time"], session["gyro"], session["accel"]) if tracker.imu else None
    out = L.track_batch(tracker, *args, session["timestamps"], imu=samples)
    return tracker, {k: np.asarray(v) for k, v in out._asdict().items() if v is not None}


def stream_session(
    session: Mapping[str, np.ndarray],
    model,
    sinks: Sequence[Any],
    *,
    realtime: bool = False,
    colours: Iterable[np.ndarray | None] | None = None,
    imu: bool = False,
) -> tuple[L.Tracker, dict[str, np.ndarray]]:
    """The streaming step frame by frame through the live runtime (`llt_jax.live.LiveRun` over a
    `SessionSource`), each frame to `sinks` (the VR outputs, the preview), paced to the session's clock
    when `realtime`; `colours`: the images beside the frames (for the preview). Gives the batch version's
    trajectory. Ctrl-C stops it and keeps what was tracked (none tracked: KeyboardInterrupt)."""
    from llt_jax import live

    tracker = tracker_for(session, model, imu)
    recorder = live.Recorder()
    source = live.SessionSource(session, colours)
    pacer = live.Pacer(sleep=realtime)
    with live.LiveRun(
        source, tracker, sinks=[*sinks, recorder], pacer=pacer, label="template from the session"
    ) as run:
        run.run()
    if recorder.result is None:
        if run.interrupted:
            raise KeyboardInterrupt
        raise ValueError("stream_session: no frame was tracked")
    return tracker, recorder.result


MODEL_FPS = 30.0
"""The rate the shipped model was trained at (llt_jax/checkpoints/default/REPRODUCE.md)."""


def mount_unknown(session: Mapping[str, np.ndarray]) -> bool:
    """Whether the session's `T_waist_camera` is a guess: sessions that `llt markers` made from a real
    recording (no ground truth) do not know their mount, unless a profile gave it (`--profile`); simulated
    and rendered ones do."""
    source = json.loads(str(session.get("source", "{}")) or "{}")
    return (
        source.get("generator") == "llt markers"
        and not source.get("ground_truth", False)
        and "profile" not in source
    )


def set_mount(session: dict[str, np.ndarray], mount: str | None) -> str | None:
    """Put the `--mount PITCH,FORWARD[,ROLL]` (or, where the session does not know its mount,
    `L.DEFAULT_MOUNT`) into the session; returns the mount text used, or None where the session's own
    mount stays."""
    if mount is None and not mount_unknown(session):
        return None
    text = mount or L.DEFAULT_MOUNT.text()
    session["T_waist_camera"] = L.Mount.parse(text).transform().astype(np.float32)
    return text


def rate_warning(
    session: Mapping[str, np.ndarray], name: str, model_fps: float = MODEL_FPS, rate_input: bool = False
) -> str | None:
    """A warning where the session's rate is lower than the model serves well, else None. The tracker
    resamples any rate to the model's (`llt_jax.resampling`); a model without `rate_input` saw no
    interpolated slots in training, and under three quarters of its rate its errors grow; a model with
    `rate_input` (the shipped one) was trained for cameras down to half its rate (docs/training.md)."""
    fps = float(session["fps"])
    lowest = 0.49 * model_fps if rate_input else 0.75 * model_fps
    if fps >= lowest:
        return None
    served = (
        f"was trained for cameras of {lowest:.3g} fps and more"
        if rate_input
        else f"was trained at {model_fps:g} fps and serves {lowest:.3g} fps and more well"
    )
    return (
        f"warning: {name} runs at {fps:g} fps; the model {served}, and the tracker fills its window at "
        f"{model_fps:g} fps with slots interpolated between your frames; expect larger errors "
        "(docs/training.md, 'Other camera rates')"
    )


def has_truth(session: Mapping[str, np.ndarray]) -> bool:
    return "labels" in session and "label_valid" in session and bool(np.any(session["label_valid"]))


def evaluation(
    session: Mapping[str, np.ndarray], result: Mapping[str, np.ndarray], imu: bool = False
) -> dict[str, Any]:
    """DESIGN.md's figures of the tracker's estimates against the session's labels, and of the avatar's
    feet against the true ones where the session has them (`"avatar"`: foot skate and foot height error,
    `training.learn.evaluate.session_avatar`); `imu`: whether the tracker fused the IMU (the report says
    so)."""
    from training.learn.evaluate import PAPER, scored_predictions, session_avatar, session_dt, tracker_path

    dt = session_dt(dict(session))
    pred = scored_predictions(dict(session), dict(result))
    path = tracker_path(result["T_world_waist"])
    feet = session_avatar(dict(session), dict(result)) if "Ts_world_foot" in result else None
    if feet is not None:  # with the thresholds, as `llt evaluate` reports it
        feet = L.combine_avatar([feet])
    return {
        "classes": L.class_metrics(pred, session["labels"], session["label_valid"], session["segment"], dt),
        "trajectory": L.trajectory_metrics(pred, session["labels"], dt, path=path),
        **({"avatar": feet} if feet is not None else {}),
        "label_heading": str(session.get("label_heading", "raw")),
        "imu": bool(imu),
        "imu_valid_fraction": float(np.mean(result["imu_valid"])) if "imu_valid" in result else 0.0,
        "frames": int(len(pred)),
        "paper": PAPER,
    }


def write_json(path: pathlib.Path, value: Any) -> None:
    with atomic_write(path) as f:
        f.write(json.dumps(json_safe(value), indent=1, allow_nan=False) + "\n")


def write_track(
    out_dir: str | os.PathLike,
    session: Mapping[str, np.ndarray],
    tracker: L.Tracker,
    result: Mapping[str, np.ndarray],
    *,
    source: str,
    colour_frames: Iterable[np.ndarray | None] | None = None,
    video: bool = True,
    progress: bool = True,
    imu: bool = False,
) -> dict[str, pathlib.Path]:
    """Write track.npz, avatar.bvh, evaluation.json and plots (with ground truth) and track.mp4."""
    from llt_jax.live import save_track

    out = pathlib.Path(out_dir)
    skeleton = tracker.skeleton
    written = save_track(out, session, skeleton, result, source, imu)
    if has_truth(session):
        from training.learn.evaluate import plot_report, scored_predictions

        report = evaluation(session, result, imu=imu)
        write_json(out / "evaluation.json", report)
        written["evaluation"] = out / "evaluation.json"
        s = dict(session)
        plots = plot_report(
            [s], [scored_predictions(s, dict(result))], [pathlib.Path(source).stem], out / "plots"
        )
        for i, p in enumerate(plots):
            written[f"plot{i}"] = p
    if video:
        written["video"] = write_video(out / "track.mp4", session, skeleton, result, colour_frames, progress)
    return written


def write_video(
    path: pathlib.Path,
    session: Mapping[str, np.ndarray],
    skeleton: kin.Skeleton,
    result: Mapping[str, np.ndarray],
    colour_frames: Iterable[np.ndarray | None] | None = None,
    progress: bool = True,
    stride: int = 1,
) -> pathlib.Path:
    """track.mp4: camera view with markers and foot axes | third-person avatar | dashboard."""
    from tqdm.auto import tqdm

    from training.app import video as V

    n = len(result["time"])
    fps = float(session["fps"])
    points, segments = kin.avatar_world_points(skeleton, result["q"], result["T_world_waist"])
    trail = result["T_world_waist"][:, :3, 3]
    truth = None
    if has_truth(session):
        # the true path expressed in the tracker's world (both start at the origin facing +x)
        Tw = np.asarray(session["T_world_waist"], np.float64)
        yaw0 = np.arctan2(Tw[0, 1, 0], Tw[0, 0, 0])
        c, s = np.cos(yaw0), np.sin(yaw0)
        true_path = (Tw[:, :2, 3] - Tw[0, :2, 3]) @ np.array([[c, -s], [s, c]])  # rows times R(-yaw0)
        truth = true_path, np.asarray(session["labels"], np.float64)
    T_camera_waist = np.linalg.inv(np.asarray(session["T_waist_camera"], np.float64))
    T_camera_foot = T_camera_waist @ result.get("Ts_waist_seen", result["Ts_waist_foot"])  # as fitted
    frames = iter(colour_frames) if colour_frames is not None else None
    with V.VideoWriter(path, fps / stride) as writer:
        for i in tqdm(range(n), desc=f"video {path.name}", unit="frame", disable=not progress):
            colour = next(frames, None) if frames is not None else None
            if i % stride:
                continue
            cam = V.camera_panel(
                colour,
                session["intrinsics"],
                session["image_size"],
                session["markers"][i],
                result["marker_visible"][i],
                T_camera_foot[i],
                result["fit_kind"][i],
                session["T_waist_camera"],
            )
            T = result["T_world_waist"][i]
            stick = V.stick_panel(
                points[i],
                segments,
                trail[: i + 1],
                None if truth is None else truth[0][: i + 1],
                heading=float(np.arctan2(T[1, 0], T[0, 0])),
            )
            true_vel = None
            if truth is not None:
                lab = truth[1][i]
                true_vel = (float(lab[0]), float(lab[1]), float(lab[2] * fps))
            dash = V.dashboard_panel(
                result["labels"][i],
                float(result["angular_speed"][i]),
                float(result["time"][i]),
                true_vel,
                tuple(bool(k > 0) for k in result["fit_kind"][i]),
            )
            writer.add(V.compose(cam, stick, dash))
    return path
