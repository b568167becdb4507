"""`llt live`'s setup around the live runtime (`llt_jax.live`): what the tracker is built from once the
guided calibration has measured the template and the floor (the mount's pitch, the body from the camera's
height), the wearer's profile that records it (`training.app.profile`), the status lines printed, and the
summary (`live.json`) of a run.

The runtime itself (source -> `GuidedCalibration` -> `StreamingTracker` -> sinks, `Pacer`) is
`llt_jax.live`; the commands (`commands/live.py`, `commands/track.py`) open its sinks and run it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from llt_jax import live


@dataclasses.dataclass
class Setup:
    """What the tracker is built from: the calibration's (or the profile's) template, mount and body."""

    template: np.ndarray
    mount: str
    subject: dict[str, float]
    body_height_m: float | None
    measured: str = ""
    """What the calibration measured, one line to print (empty for a profile)."""


def setup_from_calibration(calibration: live.Calibration, mount: str | None, height: float | None) -> Setup:
    """The template; the mount (`mount`, else the default mount with the pitch, and where observable the
    roll, measured from the standing floor); the leg lengths for `height`, else for the body height the
    camera's height above the floor gives (the template body's where neither is known or it is
    implausible: the line says so)."""
    import llt_jax as L
    from training.app import profile as prof

    notes = []
    if mount is None:
        d = L.DEFAULT_MOUNT
        pitch, roll = mount_from_floor(calibration.floor_normal_camera, d.forward_m, d.roll_deg)
        mount = L.Mount(round(pitch, 2), d.forward_m, round(roll, 2)).text()
        notes.append(f"mount {mount} (pitch measured from the floor)")
    else:
        notes.append(f"mount {mount}")
    if calibration.camera_height_m is not None:
        notes.append(f"camera {calibration.camera_height_m:.2f} m above the floor")
    body, subject = height, prof.subject_for_height(height)
    if height is None and calibration.camera_height_m is not None:
        try:
            body, subject = subject_from_camera_height(calibration.camera_height_m)
            notes.append(f"body height {body:.2f} m (measured)")
        except ValueError as err:
            notes.append(f"{err}; the template body's legs are used")
    elif height is not None:
        notes.append(f"body height {height:.2f} m (--height)")
    notes.append(f"leg {subject['leg_length']:.3f} m")
    return Setup(
        calibration.template, mount, subject, body, f"calibrated ({calibration.kind}): " + ", ".join(notes)
    )


def profile_of(setup: Setup, calibration: live.Calibration, recording: str):
    """The profile that records a calibration (`training.app.profile`)."""
    from training.app import profile as prof

    made = prof.make_profile(
        setup.template, setup.mount, None, {"kind": calibration.kind, "recording": recording}
    )
    floor = {
        "normal_camera": np.asarray(calibration.floor_normal_camera, np.float64).tolist(),
        "camera_height_m": calibration.camera_height_m,
    }
    return dataclasses.replace(made, subject=setup.subject, floor=floor, body_height_m=setup.body_height_m)


def status_printer(stream) -> Callable[[str], None]:
    """An `on_status` that prints a line when the status changes beyond its counters ("hold still
    (12/30 frames)" is printed once, not for every frame)."""
    last = [""]

    def show(text: str) -> None:
        kind = text.split(" (")[0]
        if kind != last[0]:
            print(f"status: {text}", file=stream, flush=True)
            last[0] = kind

    return show


def mount_from_floor(up_camera: np.ndarray, forward_m: float, roll_deg: float) -> tuple[float, float]:
    """(pitch_down_deg, roll_deg) of a camera whose standing up direction is `up_camera` (3,) on an upright
    waist (`llt_jax.camera.mount_transform`: up in camera axes is (-cos p sin r, -cos p cos r, -sin p)). The pitch
    is measured; the roll only where the camera looks less than 75 degrees down (nearer straight down a
    turn about the optical axis hardly moves gravity in the image): else `roll_deg` is kept."""
    up = np.asarray(up_camera, np.float64)
    up = up / np.linalg.norm(up)
    pitch = float(np.degrees(np.arcsin(np.clip(-up[2], -1.0, 1.0))))
    roll = roll_deg
    if pitch < 75.0:
        roll = float(np.degrees(np.arctan2(-up[0], -up[1])))
    return float(np.clip(pitch, 0.0, 90.0)), roll


def subject_from_camera_height(camera_height_m: float) -> tuple[float, dict[str, float]]:
    """(body height, leg lengths) of a wearer whose waist camera stands `camera_height_m` above the floor:
    the camera sits at the waist's origin (`llt_jax.Mount` has no height), which is the template body's
    hip drop above the hip joints, whose leg and ankle height (a fixed fraction of the leg) reach the floor;
    the body height is the leg over the average leg-to-height ratio (`training.app.profile`)."""
    from kinematics import ANKLE_HEIGHT_PER_LEG, HIP_DROP
    from training.app import profile as prof

    leg = (camera_height_m - HIP_DROP) / (1.0 + ANKLE_HEIGHT_PER_LEG)
    height = leg / prof._LEG_PER_HEIGHT
    if not (1.0 <= height <= 2.5):
        raise ValueError(
            f"the camera is {camera_height_m:.2f} m above the floor, which gives a body height of {height:.2f} m "
            "(outside 1.0-2.5 m): is the camera on the waist? Give --height"
        )
    return height, prof.subject_for_height(height)


class LiveTracker:
    """The tracker of a `llt live` run (`llt_jax.live.LiveRun`'s `tracker`): from the wearer's profile at
    once (`tracker()`), or, called with the guided calibration's result, from what it measured (the mount
    and body where `--mount` and `--height` do not give them), then written to `profile_path` where
    given. `setup` is the `Setup` used; `say` prints what was measured and written."""

    def __init__(
        self,
        model,
        T_camera_imu: np.ndarray | None,
        fps: float,
        *,
        mount: str | None = None,
        height: float | None = None,
        profile=None,
        profile_path: str | None = None,
        recording: str = "",
        say: Callable[[str], None] = print,
    ):
        self.model, self.T_camera_imu, self.fps = model, T_camera_imu, float(fps)
        self.mount, self.height = mount, height
        self.profile, self.profile_path, self.recording = profile, profile_path, recording
        self.say = say
        self.setup: Setup | None = None

    def tracker(self):
        """The profile's tracker (no calibration)."""
        p = self.profile
        return self._make(Setup(p.template, p.mount, p.subject, p.body_height_m))

    def __call__(self, calibration: live.Calibration):
        from training.app import profile as prof

        setup = setup_from_calibration(calibration, self.mount, self.height)
        self.say(setup.measured)
        if self.profile_path:
            prof.save_profile(self.profile_path, profile_of(setup, calibration, self.recording))
            self.say(f"wrote profile {self.profile_path}; the next runs with it skip the calibration")
        return self._make(setup)

    def _make(self, setup: Setup):
        import kinematics as kin
        import llt_jax as L

        self.setup = setup
        return L.make_tracker(
            setup.template,
            L.Mount.parse(setup.mount).transform(),
            fps=self.fps,
            skeleton=kin.skeleton_from_subject(setup.subject),
            model=self.model,
            T_camera_imu=self.T_camera_imu,
        )


def live_summary(run: live.LiveRun, recorder: live.Recorder, outputs, made: LiveTracker, **given) -> dict:
    """The figures of a `llt live` run (live.json): `given` adds the source's name, whether the IMU was
    fused, whether the playback was paced, the profile and the error."""
    result = recorder.result
    n = 0 if result is None else len(result["time"])
    seen = np.mean(result["fit_kind"] > 0, axis=0) if n else np.zeros(2)
    figures = run.summary()
    setup = made.setup
    return {
        "source": given["source"],
        "frames_read": run.frames_read,
        "frames_tracked": n,
        "seconds_tracked": float(result["time"][-1]) if n else 0.0,
        "interrupted": run.interrupted,
        "error": given["error"],
        "fps": run.fps,
        "imu": bool(given["imu"]),
        "pace": {**figures["pace"], "paced": bool(given["paced"])},
        "frame_ms": figures["frame_ms"],
        "feet_seen": {"left": float(seen[0]), "right": float(seen[1])},
        "mount": setup.mount,
        "subject": setup.subject,
        "body_height_m": setup.body_height_m,
        "calibration": "profile" if run.calibration is None else run.calibration.kind,
        "profile": given["profile"],
        "outputs": [] if outputs is None else outputs.counts(),
    }


def report_lines(summary: dict[str, Any]) -> list[str]:
    """What `llt live` prints after a run: frames and milliseconds, the pace (played back), the feet seen."""
    n, ms, pace = summary["frames_tracked"], summary["frame_ms"], summary["pace"]
    lines = [f"stopped (Ctrl-C) after {n} tracked frames: keeping them"] if summary["interrupted"] else []
    lines.append(
        f"tracked {n} frames ({summary['seconds_tracked']:.1f} s); per frame (vision + tracker) median "
        f"{ms['p50']:.1f} ms, p99 {ms['p99']:.1f} ms"
    )
    if pace["paced"]:
        lines.append(
            f"pace {'kept' if pace['kept_pace'] else 'NOT kept'}: frames processed a median "
            f"{pace['lag_ms_p50']:.1f} ms after they were due (p99 {pace['lag_ms_p99']:.1f} ms, max "
            f"{pace['lag_ms_max']:.1f} ms); {pace['frames_late']} later than one frame interval"
        )
    seen = summary["feet_seen"]
    lines.append(f"feet seen (left, right): {seen['left']:.1%}, {seen['right']:.1%} of frames")
    return lines


def write_live(out_dir, recorder: live.Recorder, summary: dict[str, Any]) -> dict:
    """session.npz, track.npz, avatar.bvh (what `recorder` kept) and live.json (the run's figures)."""
    import pathlib

    from training.app.track import write_json

    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    source = {"generator": "llt live", "ground_truth": False, "template": summary["calibration"]}
    written = recorder.write(out_dir, source, subject=summary["subject"], input_name=summary["source"])
    write_json(out_dir / "live.json", summary)
    written["summary"] = out_dir / "live.json"
    return written
