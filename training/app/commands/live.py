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

    import numpy as np

    import llt_jax as L
    from training.app import live as live_mod
    from training.app import profile as prof

    # --- everything that can be refused is refused before the camera opens or the model loads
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
    profile = None
    if args.profile and pathlib.Path(args.profile).exists() and not args.recalibrate:
        profile = prof.load_profile(args.profile)
        for flag, given in (("--height", args.height is not None), ("--mount", args.mount is not None)):
            if given:
                raise ValueError(
                    f"{flag}: {args.profile} has its leg lengths and mount already (edit it, or --recalibrate)"
                )
    outputs_urls = args.stream or []
    if outputs_urls:  # opened once now, so that a bad URL is refused before anyone stands to calibrate
        import kinematics as kin
        from llt_jax.outputs import open_outputs

        open_outputs(outputs_urls, kin.template_skeleton()).close()
    width, height, camera_fps = _camera_mode(args.camera)

    # --- the source
    from llt_jax.recording import RealSenseLiveSource, open_recording
    from training.app.recording_session import fps_guess

    if args.playback:
        path = pathlib.Path(args.playback)
        other = path.with_suffix({".bag": ".db3", ".db3": ".bag"}.get(path.suffix, path.suffix))
        if not path.exists() and other.exists():  # librealsense >= 2.58 writes ROS 2 bags (.db3) only
            print(f"--playback {path}: not found; playing {other}, the same recording as a ROS 2 bag")
            path = other
        if not path.exists():
            raise FileNotFoundError(f"--playback {path}: no such recording")
        source = open_recording(path)
        fps = getattr(source, "fps", None) or fps_guess(source)
        name = str(path)
    else:
        source = RealSenseLiveSource(width, height, camera_fps, serial=args.serial)
        fps, name = float(camera_fps), "RealSense camera"
    on_status = live_mod.status_printer(sys.stdout)
    from llt_jax import vision

    vision_config = vision.DetectorConfig()
    outputs = preview = None
    with source:
        T_camera_imu = getattr(source, "T_camera_imu", None)
        imu = T_camera_imu is not None and not args.no_imu
        model = L.load_model(args.checkpoint, imu=imu)
        ignored = ", IMU ignored (--no-imu)" if T_camera_imu is not None else ", no IMU"
        size = f"{source.image_size[0]}x{source.image_size[1]}"
        print(f"{name}: {size} at {fps:g} fps" + (", IMU fused" if imu else ignored))
        setups: list = []

        def make_tracker(calibration, fps_):
            if profile is not None:
                setup = live_mod.Setup(
                    profile.template, profile.mount, profile.subject, profile.body_height_m
                )
            else:
                setup = live_mod.setup_from_calibration(calibration, args.mount, args.height)
                print(setup.measured)
                if args.profile:
                    prof.save_profile(args.profile, live_mod.profile_of(setup, calibration, name))
                    print(f"wrote profile {args.profile}; the next runs with it skip the calibration")
            setups.append(setup)
            status["calibration"] = (
                f"profile {args.profile}" if profile is not None else setup.measured.split(":")[0]
            )
            stream = live_mod.streaming_tracker(
                setup, fps_, model, T_camera_imu if imu else None, vision_config
            )
            if preview is not None:
                from training.app.preview import PreviewCamera

                preview.skeleton = stream.tracker.skeleton
                preview.camera = PreviewCamera(
                    np.asarray(source.intrinsics),
                    tuple(source.image_size),
                    np.asarray(stream.tracker.T_waist_camera),
                )
            nonlocal outputs
            if outputs_urls:
                from llt_jax.outputs import open_outputs

                outputs = open_outputs(outputs_urls, stream.tracker.skeleton)
            return stream

        calibration = None
        if profile is None:
            window = max(3, int(round(args.standing_seconds * fps)))
            calibration = live_mod.GuidedCalibration(window, args.calibration_timeout, fps)
            print("calibration: stand still with both shoes in view of the camera")
        else:
            print(f"profile {args.profile}: template, mount {profile.mount} and leg lengths (no calibration)")
        status = {"calibration": "calibrating" if profile is None else f"profile {args.profile}"}

        def show_status(text: str) -> None:
            on_status(text)
            if text != "tracking" and not text.startswith("preparing"):
                status["calibration"] = text

        try:
            if args.view:
                from training.app.preview import Preview, PreviewCamera

                camera = PreviewCamera(np.asarray(source.intrinsics), tuple(source.image_size))
                preview = Preview(camera=camera, port=args.view_port)
                print(f"preview: {preview.url}")

            def show(out, frame, det, status_row):
                if preview is not None:
                    preview.update(
                        out,
                        colour=frame.colour,
                        markers=det.markers,
                        marker_visible=det.marker_visible,
                        status=status_row,
                    )

            def on_frame(i, out, frame, det, ms):
                if outputs is not None:
                    outputs.send(i, out)
                show(out, frame, det, {"calibration": status["calibration"], "latency_ms": ms})

            def on_calibration_frame(frame, det, text):
                show(None, frame, det, {"calibration": text})

            live = live_mod.run_live(
                source,
                intrinsics=np.asarray(source.intrinsics, np.float32),
                image_size=tuple(source.image_size),
                T_camera_imu=T_camera_imu if imu else None,
                fps=float(fps),
                make_tracker=make_tracker,
                calibration=calibration,
                template=None if profile is None else profile.template,
                pacer=live_mod.Pacer(sleep=bool(args.playback) and not args.no_pace),
                on_status=show_status,
                on_frame=on_frame,
                on_calibration_frame=on_calibration_frame,
                vision_config=vision_config,
                max_seconds=args.seconds,
            )
        finally:
            if outputs is not None:
                outputs.close()
            if preview is not None:
                preview.close()
    if live.tracker is None:
        if live.error is not None:
            raise live.error
        if live.interrupted:
            when = (
                "the calibration" if live.calibration is None and profile is None else "the tracker's start"
            )
            print(f"stopped (Ctrl-C) during {when} after {live.frames_read} frames: nothing tracked")
            return 0
        raise ValueError(
            f"{name}: the recording ended before the calibration succeeded ({live.frames_read} frames; last "
            f"status: {status['calibration']})"
        )
    setup = setups[-1]
    n = 0 if live.result is None else len(live.result["time"])
    step = np.asarray(live.step_ms) if live.step_ms else np.zeros(1)
    seen = np.mean(live.result["fit_kind"] > 0, axis=0) if n else np.zeros(2)
    paced = bool(args.playback) and not args.no_pace
    summary = {
        "source": name,
        "frames_read": live.frames_read,
        "frames_tracked": n,
        "seconds_tracked": float(live.result["time"][-1]) if n else 0.0,
        "interrupted": live.interrupted,
        "error": None if live.error is None else f"{type(live.error).__name__}: {live.error}",
        "fps": float(fps),
        "imu": bool(imu),
        "pace": {**live.pace, "paced": paced},
        "frame_ms": {
            "p50": float(np.median(step)),
            "p99": float(np.percentile(step, 99)),
            "max": float(step.max()),
        },
        "feet_seen": {"left": float(seen[0]), "right": float(seen[1])},
        "mount": setup.mount,
        "subject": setup.subject,
        "body_height_m": setup.body_height_m,
        "calibration": "profile" if live.calibration is None else live.calibration.kind,
        "profile": args.profile,
        "outputs": [] if outputs is None else [c._asdict() for c in outputs.counts()],
    }
    if live.interrupted:
        print(f"stopped (Ctrl-C) after {n} tracked frames: keeping them")
    print(
        f"tracked {n} frames ({summary['seconds_tracked']:.1f} s); per frame (vision + tracker) median "
        f"{summary['frame_ms']['p50']:.1f} ms, p99 {summary['frame_ms']['p99']:.1f} ms"
    )
    pace = live.pace
    if paced:
        print(
            f"pace {'kept' if pace['kept_pace'] else 'NOT kept'}: frames processed a median {pace['lag_ms_p50']:.1f} "
            f"ms after they were due (p99 {pace['lag_ms_p99']:.1f} ms, max {pace['lag_ms_max']:.1f} ms); "
            f"{pace['frames_late']} later than one frame interval"
        )
    print(f"feet seen (left, right): {seen[0]:.1%}, {seen[1]:.1%} of frames")
    if outputs is not None:
        for line in outputs.summary():
            print(line)
    written = live_mod.write_live(args.out, live, name, imu, summary)
    for key, p in written.items():
        if not key.startswith("plot"):
            print(f"wrote {p}")
    if live.error is not None:
        print(f"the run stopped on an error after {n} tracked frames (kept above)", file=sys.stderr)
        raise live.error
    return 0
