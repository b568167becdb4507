"""The sinks of a live run that need no server of their own: the VR outputs (`OutputsSink`) and the
recorder of what was tracked (`Recorder`: the session, the track and the avatar written at the end).
The browser preview's sink is `training.app.preview_sink.PreviewSink` (the preview lives with the app)."""

from __future__ import annotations

import json
import os
import pathlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from kinematics import atomic_write

from .. import session as session_format
from .._tracker import TrackerFrame


class OutputsSink:
    """Every tracked frame to the VR outputs of `urls` (`llt_jax.outputs.open_outputs`: `vmc://`,
    `vrchat://`, `vmt://`, `udp://`, `ws://`, any registered protocol), opened with the tracker's leg chain
    at the first tracked frame."""

    def __init__(self, urls: Sequence[str]):
        self.urls = list(urls)
        self.outputs = None
        self._run = None

    def open(self, run) -> None:
        self._run = run

    def send(self, index, detection, out) -> None:
        if out is None:
            return
        if self.outputs is None:
            from ..outputs import open_outputs

            self.outputs = open_outputs(self.urls, self._run.tracker.tracker.skeleton)
        self.outputs.send(index, out)

    def close(self) -> None:
        if self.outputs is not None:
            self.outputs.close()

    def counts(self) -> list[dict[str, Any]]:
        return [] if self.outputs is None else [c._asdict() for c in self.outputs.counts()]

    def summary(self) -> list[str]:
        return [] if self.outputs is None else list(self.outputs.summary())


class Recorder:
    """Keeps what a run tracked: each frame's detection and `TrackerFrame`. After the run, `result` (the
    frames' fields stacked on a time axis, NumPy), `session()` (the `llt_jax.session` of the tracked
    frames, no ground truth) and `write(out_dir)` (session.npz, track.npz, avatar.bvh)."""

    def __init__(self):
        self.rows: list[TrackerFrame] = []
        self.kept: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = []
        self._run = None

    def open(self, run) -> None:
        self._run = run

    def send(self, index, detection, out) -> None:
        if out is None:
            return
        t = float(self._run.frame.timestamp)
        self.kept.append((t, detection.markers, detection.marker_visible, detection.floor_normal_camera))
        self.rows.append(out)

    def close(self) -> None:
        n = min(len(self.rows), len(self.kept))  # a Ctrl-C between the appends: the frames both hold
        self.rows, self.kept = self.rows[:n], self.kept[:n]

    def summary(self) -> list[str]:
        return []

    @property
    def result(self) -> dict[str, np.ndarray] | None:
        """Per-frame `TrackerFrame` fields with a time axis; None where nothing was tracked."""
        if not self.rows:
            return None
        return {
            k: np.stack([np.asarray(getattr(r, k)) for r in self.rows])
            for k in TrackerFrame._fields
            if getattr(self.rows[0], k) is not None
        }

    def session(self, source: Mapping[str, Any] | None = None, subject: Mapping | None = None):
        """The session of the tracked frames (None where none was): the run's source's intrinsics and
        image size, the tracker's template and mount, the IMU samples the tracker fused; `source`: the
        provenance (JSON), `subject`: the leg lengths (`kinematics.skeleton_from_subject`), where known."""
        if not self.rows:
            return None
        run = self._run
        tracker = run.tracker.tracker
        markers, visible, normals = (np.stack([k[i] for k in self.kept]) for i in (1, 2, 3))
        session = session_format.make_session(
            fps=run.fps,
            timestamps=np.asarray([k[0] for k in self.kept], np.float64),
            markers=markers,
            marker_visible=visible,
            floor_normal_camera=normals,
            template=tracker.template,
            intrinsics=run.source.intrinsics,
            image_size=tuple(run.source.image_size),
            depth_range=run.vision_config.depth_range,
            T_waist_camera=tracker.T_waist_camera,
            source=dict(source or {}),
            imu=session_format.imu_arrays(run.imu_parts, run.T_camera_imu if tracker.imu else None),
        )
        if subject:
            session["subject"] = np.asarray(session_format.to_json(dict(subject)))
        return session

    def write(
        self, out_dir: str | os.PathLike, source: Mapping[str, Any] | None = None, subject=None, input_name=""
    ) -> dict[str, pathlib.Path]:
        """session.npz, track.npz and avatar.bvh in `out_dir` (nothing where no frame was tracked)."""
        out = pathlib.Path(out_dir)
        session = self.session(source, subject)
        if session is None:
            return {}
        written = {"session": session_format.save_session(out / "session.npz", session)}
        tracker = self._run.tracker.tracker
        written.update(save_track(out, session, tracker.skeleton, self.result, input_name, bool(tracker.imu)))
        return written


def save_track(
    out_dir: str | os.PathLike,
    session: Mapping[str, np.ndarray],
    skeleton,
    result: Mapping[str, np.ndarray],
    source: str,
    imu: bool,
) -> dict[str, pathlib.Path]:
    """track.npz (the tracker's per-frame output, the frames' timestamps, the joint names, the mount) and
    avatar.bvh (the legs' animation) in `out_dir`, written atomically."""
    import kinematics as kin

    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fps = float(session["fps"])
    arrays = dict(result)
    arrays.update(
        timestamps=np.asarray(session["timestamps"], np.float64),
        fps=np.float32(fps),
        joint_names=np.asarray(skeleton.joint_names),
        T_waist_camera=np.asarray(session["T_waist_camera"], np.float32),
        source=np.asarray(json.dumps({"generator": "llt track", "input": source, "imu": bool(imu)})),
    )
    with atomic_write(out / "track.npz", "wb") as f:
        np.savez_compressed(f, **arrays)
    bvh = kin.export_avatar_bvh(out / "avatar.bvh", skeleton, result["q"], result["T_world_waist"], fps)
    return {"track": out / "track.npz", "bvh": bvh}
