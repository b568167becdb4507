"""`llt live`: the tracker on a RealSense camera, or `--playback` on a recording at its recorded pace."""

from __future__ import annotations

import argparse
import pathlib

from ._stream import add_stream_argument


def register(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "live",
        help="run the tracker live on a RealSense camera (or --playback a recording) into VR",
        description=(
            "Track the wearer live: colour, aligned depth and (a D435i's) IMU from a RealSense camera, or "
            "with --playback a recording (.bag/.db3, folder or .npz) at its recorded pace, through the "
            "same loop. It starts with a guided calibration: stand still with both shoes in view; the "
            "status line says what is missing ('left toe tip marker (red) not seen', 'floor not found') "
            "until the marker template, the floor (the camera's pitch and height) and the leg lengths are "
            "measured. With --profile FILE.json they are saved and the next run starts tracking at once. "
            "Every frame's avatar goes to the --stream outputs (VR and game engines, JSON lines) "
            "and the --view browser preview. Ctrl-C stops and keeps the session tracked so far: "
            "DIR/session.npz (for llt track), DIR/track.npz, DIR/avatar.bvh and DIR/live.json."
        ),
    )
    parser.add_argument(
        "--playback",
        metavar="FILE",
        default=None,
        help="play a recording (RealSense .bag/.db3, folder or .npz) instead of the camera, at its pace",
    )
    parser.add_argument(
        "--out", type=pathlib.Path, default=pathlib.Path("live"), help="output folder (default ./live)"
    )
    parser.add_argument(
        "--profile",
        metavar="FILE.json",
        default=None,
        help="the wearer's profile: read where it exists (no calibration then), else written after the "
        "guided calibration",
    )
    parser.add_argument(
        "--recalibrate", action="store_true", help="calibrate again and overwrite the --profile"
    )
    parser.add_argument(
        "--height",
        type=float,
        default=None,
        metavar="M",
        help="the wearer's height in metres, for the leg lengths (default: measured from the camera's "
        "height above the floor while standing)",
    )
    parser.add_argument(
        "--mount",
        default=None,
        metavar="PITCH_DEG,FORWARD_M[,ROLL_DEG]",
        help="the camera mount (as llt track's); default: the pitch measured from the floor while standing, "
        "forward and roll from the default mount",
    )
    add_stream_argument(
        parser,
        "send every frame to URL; repeat for several (README, 'Legs in VRChat / Unity / SteamVR'): "
        "%(protocols)s",
    )
    parser.add_argument("--view", action="store_true", help="serve the browser preview (its URL is printed)")
    parser.add_argument("--view-port", type=int, default=8080, help="the preview's port (default 8080)")
    parser.add_argument(
        "--checkpoint", default=None, help="model checkpoint directory (default: the shipped model)"
    )
    parser.add_argument("--no-imu", action="store_true", help="ignore the camera's IMU (vision only)")
    parser.add_argument(
        "--standing-seconds",
        type=float,
        default=1.0,
        help="how long the wearer must stand still for the calibration (default 1)",
    )
    parser.add_argument(
        "--calibration-timeout",
        type=float,
        default=30.0,
        metavar="S",
        help="seconds of standing calibration before the walking frames are tried instead (default 30)",
    )
    parser.add_argument(
        "--seconds",
        type=float,
        default=None,
        help="stop after this many seconds of tracking (default: never)",
    )
    parser.add_argument(
        "--no-pace",
        action="store_true",
        help="with --playback: as fast as possible, not at the recorded pace",
    )
    parser.add_argument(
        "--camera",
        default="640x480@30",
        metavar="WxH@FPS",
        help="the camera's colour and depth mode (default 640x480@30)",
    )
    parser.add_argument(
        "--serial", default=None, help="the camera's serial number, where several are attached"
    )
    parser.set_defaults(func=run)
    return parser


def _camera_mode(text: str) -> tuple[int, int, int]:
    try:
        size, fps = text.split("@")
        w, h = size.lower().split("x")
        mode = int(w), int(h), int(fps)
    except ValueError:
        raise ValueError(f"--camera: expected WIDTHxHEIGHT@FPS such as 640x480@30, got {text!r}") from None
    if mode[2] not in (6, 15, 30, 60, 90) or min(mode) <= 0:
        raise ValueError(f"--camera: a RealSense D400 runs at 6, 15, 30, 60 or 90 fps, got {text!r}")
    return mode


def run(args: argparse.Namespace) -> int:
    import sys

    from llt_jax import live
    from training.app import live as app_live

    profile = _refuse_early(args)
    source, fps, name = _open_source(args)
    paced = bool(args.playback) and not args.no_pace
    with source:
        T_camera_imu = getattr(source, "T_camera_imu", None)
        imu = T_camera_imu is not None and not args.no_imu
        ignored = ", IMU ignored (--no-imu)" if T_camera_imu is not None else ", no IMU"
        size = f"{source.image_size[0]}x{source.image_size[1]}"
        print(f"{name}: {size} at {fps:g} fps" + (", IMU fused" if imu else ignored))
        made, tracker, calibration = _tracker(args, profile, T_camera_imu if imu else None, fps, name)
        outputs, preview, recorder = _sinks(args, source)
        run = live.LiveRun(
            source,
            tracker,
            sinks=[s for s in (outputs, preview) if s is not None] + [recorder],
            calibration=calibration,
            pacer=live.Pacer(sleep=paced),
            fps=fps,
            max_seconds=args.seconds,
            label=f"profile {args.profile}",
            on_status=app_live.status_printer(sys.stdout),
        )
        error = None
        try:
            with run:
                if preview is not None:
                    print(f"preview: {preview.url}")
                run.run()
        except Exception as err:  # noqa: BLE001 - an output or the preview failed: keep what was tracked
            error = err
    if run.tracker is None:
        return _nothing_tracked(run, error, name, profile)
    return _finish(args, run, recorder, outputs, made, error, source=name, imu=imu, paced=paced)


def _tracker(args: argparse.Namespace, profile, T_camera_imu, fps: float, name: str):
    """(LiveTracker, the run's tracker, its GuidedCalibration or None): the profile's tracker at once, or
    one made from what the guided calibration measures."""
    import llt_jax as L
    from llt_jax import live
    from training.app import live as app_live

    made = app_live.LiveTracker(
        L.load_model(args.checkpoint, imu=T_camera_imu is not None),
        T_camera_imu,
        fps,
        mount=args.mount,
        height=args.height,
        profile=profile,
        profile_path=args.profile,
        recording=name,
    )
    if profile is not None:
        print(f"profile {args.profile}: template, mount {profile.mount} and leg lengths (no calibration)")
        return made, made.tracker(), None
    window = max(3, int(round(args.standing_seconds * fps)))
    print("calibration: stand still with both shoes in view of the camera")
    return made, made, live.GuidedCalibration(window, args.calibration_timeout, fps)


def _finish(args: argparse.Namespace, run, recorder, outputs, made, error, **given) -> int:
    """The run's figures printed and written to `--out` with what was tracked; then the error, if any."""
    import sys

    from training.app import live as app_live

    error_text = None if error is None else f"{type(error).__name__}: {error}"
    summary = app_live.live_summary(
        run, recorder, outputs, made, error=error_text, profile=args.profile, **given
    )
    for line in app_live.report_lines(summary) + ([] if outputs is None else outputs.summary()):
        print(line)
    for p in app_live.write_live(args.out, recorder, summary).values():
        print(f"wrote {p}")
    if error is not None:
        n = summary["frames_tracked"]
        print(f"the run stopped on an error after {n} tracked frames (kept above)", file=sys.stderr)
        raise error
    return 0


def _sinks(args: argparse.Namespace, source):
    """(outputs, preview, recorder): the `--stream` outputs and the `--view` preview (None where not
    asked for) and the recorder of what is written to `--out`."""
    from llt_jax import live

    outputs = live.OutputsSink(args.stream) if args.stream else None
    preview = None
    if args.view:
        from training.app.preview_sink import PreviewSink

        preview = PreviewSink(source.intrinsics, tuple(source.image_size), args.view_port)
    return outputs, preview, live.Recorder()


def _nothing_tracked(run, error: Exception | None, name: str, profile) -> int:
    """A run that never tracked a frame: its error, a Ctrl-C (exit 0), or a recording that ended first."""
    if error is not None:
        raise error
    if run.interrupted:
        when = "the calibration" if run.calibration is None and profile is None else "the tracker's start"
        print(f"stopped (Ctrl-C) during {when} after {run.frames_read} frames: nothing tracked")
        return 0
    raise ValueError(
        f"{name}: the recording ended before the calibration succeeded ({run.frames_read} frames; last "
        f"status: {run.status})"
    )


def _refuse_early(args: argparse.Namespace):
    """Everything that can be refused, refused before the camera opens or the model loads; returns the
    wearer's profile where it is read (no calibration then), else None."""
    import llt_jax as L
    from training.app import profile as prof

    if args.mount is not None:
        L.Mount.parse(args.mount, what="--mount")
    if args.height is not None:
        prof.subject_for_height(args.height)  # refuses a height outside 1.0-2.5 m
    if args.recalibrate and not args.profile:
        raise ValueError("--recalibrate overwrites a --profile: give --profile FILE.json too")
    if args.no_pace and not args.playback:
        raise ValueError("--no-pace is for --playback: a camera gives frames at its own pace")
    if args.seconds is not None and not args.seconds > 0:
        raise ValueError(f"--seconds must be positive, got {args.seconds}")
    if not args.standing_seconds > 0 or not args.calibration_timeout > 0:
        raise ValueError("--standing-seconds and --calibration-timeout must be positive")
    _camera_mode(args.camera)
    profile = None
    if args.profile and pathlib.Path(args.profile).exists() and not args.recalibrate:
        profile = prof.load_profile(args.profile)
        for flag, given in (("--height", args.height is not None), ("--mount", args.mount is not None)):
            if given:
                raise ValueError(
                    f"{flag}: {args.profile} has its leg lengths and mount already (edit it, or --recalibrate)"
                )
    if args.stream:  # opened once now, so that a bad URL is refused before anyone stands to calibrate
        import kinematics as kin
        from llt_jax.outputs import open_outputs

        open_outputs(args.stream, kin.template_skeleton()).close()
    return profile


def _open_source(args: argparse.Namespace):
    """(source, fps, name): the `--playback` recording (a .bag asked for where a .db3 was written: the
    .db3) or the RealSense camera."""
    from llt_jax.live import fps_guess
    from llt_jax.recording import RealSenseLiveSource, open_recording

    if not args.playback:
        width, height, camera_fps = _camera_mode(args.camera)
        source = RealSenseLiveSource(width, height, camera_fps, serial=args.serial)
        return source, float(camera_fps), "RealSense camera"
    path = pathlib.Path(args.playback)
    other = path.with_suffix({".bag": ".db3", ".db3": ".bag"}.get(path.suffix, path.suffix))
    if not path.exists() and other.exists():  # librealsense >= 2.58 writes ROS 2 bags (.db3) only
        print(f"--playback {path}: not found; playing {other}, the same recording as a ROS 2 bag")
        path = other
    if not path.exists():
        raise FileNotFoundError(f"--playback {path}: no such recording")
    source = open_recording(path)
    return source, float(getattr(source, "fps", None) or fps_guess(source)), str(path)
