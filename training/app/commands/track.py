"""`llt track INPUT --out DIR`: the whole tracker over a session or an RGB-D recording."""

from __future__ import annotations

import argparse
import pathlib

from ._stream import add_stream_argument


def register(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "track",
        help="run the tracker (feet -> LLT -> trajectory -> leg IK) on a session or recording",
        description=(
            "Run the real-time tracker over INPUT: a session file (.npz with markers, from `llt simulate`, "
            "`llt import-bvh` or `llt markers`) or an RGB-D recording (folder, .npz recording, RealSense "
            ".bag), which first goes through the vision front end with a standing calibration. Writes "
            "DIR/track.npz (trajectory, foot poses, joint angles), DIR/avatar.bvh, DIR/track.mp4 (camera "
            "view with markers and fitted foot axes | third-person avatar | dashboard) and, where the "
            "input has ground truth, DIR/evaluation.json and DIR/plots/."
        ),
    )
    parser.add_argument("input", help="session .npz, or recording folder / .npz / .bag")
    parser.add_argument("--out", required=True, type=pathlib.Path, help="output folder")
    parser.add_argument(
        "--checkpoint", default=None, help="model checkpoint directory (default: the shipped model)"
    )
    add_stream_argument(
        parser,
        "send every frame live; repeat for several (README, 'Legs in VRChat / Unity / SteamVR'): "
        "%(protocols)s",
    )
    parser.add_argument(
        "--realtime",
        action="store_true",
        help="with --stream or --view: pace the frames by their timestamps",
    )
    parser.add_argument(
        "--view",
        action="store_true",
        help="serve the browser preview while tracking (camera view, avatar, dashboard; its URL is printed)",
    )
    parser.add_argument("--view-port", type=int, default=8080, help="the preview's port (default 8080)")
    parser.add_argument("--no-video", action="store_true", help="skip track.mp4")
    parser.add_argument(
        "--no-imu",
        action="store_true",
        help="track from vision only, ignoring the input's IMU samples (by default an input with IMU "
        "samples, a D435i's, is tracked with IMU fusion and, without --checkpoint, the shipped IMU model)",
    )
    parser.add_argument(
        "--standing-seconds",
        type=float,
        default=1.0,
        help="recordings: the first seconds (standing still) give the marker template (default 1)",
    )
    parser.add_argument(
        "--template-from",
        metavar="SESSION",
        default=None,
        help="recordings: take the marker template from this session instead of the standing calibration",
    )
    parser.add_argument(
        "--calibrate-colours",
        type=int,
        default=0,
        metavar="N",
        help="recordings: learn HSV thresholds from N frames",
    )
    parser.add_argument(
        "--mount",
        default=None,
        metavar="PITCH_DEG,FORWARD_M[,ROLL_DEG]",
        help="the camera's downward pitch (degrees), its distance in front of the hip joints (metres) and its "
        "roll about the optical axis (degrees; -90, the default, is on its side with image x toward the toes, "
        "0 is landscape), e.g. 85,0.18,-90 (the default where the input does not know its mount: real "
        "recordings and their sessions)",
    )
    from training.app.commands.markers import add_profile_arguments

    add_profile_arguments(parser)
    parser.set_defaults(func=run)
    return parser


def is_session_file(path: pathlib.Path) -> bool:
    """Whether `path` is a session .npz (markers and template), not a recording. A .npz with session keys
    but no markers or template is refused here, naming what it lacks, rather than read as a recording."""
    import zipfile

    import numpy as np

    if path.suffix != ".npz" or not path.is_file():
        return False
    if not zipfile.is_zipfile(path):
        raise ValueError(f"{path}: not a .npz session or recording (not a zip archive)")
    with np.load(path, allow_pickle=False) as z:
        files = set(z.files)
    if {"markers", "template"} <= files:
        return True
    if "format_version" in files or "labels" in files:
        missing = sorted({"markers", "template"} - files)
        raise ValueError(
            f"{path}: read as a session (it has 'format_version' or 'labels'), but key "
            f"{' and '.join(repr(k) for k in missing)} is missing; a session file comes from llt simulate, "
            "llt import-bvh or llt markers"
        )
    return False


def recording_colours(path: pathlib.Path, keep):
    """The colour images of a recording's frames that its session kept (`keep`), read again lazily."""
    from llt_jax.recording import open_recording

    with open_recording(path) as source:
        for i, frame in enumerate(source):
            if i >= len(keep):
                break
            if keep[i]:
                yield frame.colour


def run(args: argparse.Namespace) -> int:
    import sys
    import time

    import numpy as np

    import llt_jax as L
    from llt_jax.session import first_frames, load_session
    from training.app.track import (
        evaluation,
        has_truth,
        rate_warning,
        set_mount,
        stream_session,
        track_session,
        write_track,
    )

    path = pathlib.Path(args.input)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such session or recording")
    if args.mount is not None:
        L.Mount.parse(args.mount, what="--mount")  # a bad --mount is refused before the model loads
    if args.checkpoint is not None:
        L.load_model(args.checkpoint)  # a bad --checkpoint is refused before the input is read
    colour_frames = None
    recording_only = [
        flag
        for flag, given in (
            ("--standing-seconds", args.standing_seconds != 1.0),
            ("--template-from", args.template_from is not None),
            ("--calibrate-colours", args.calibrate_colours != 0),
        )
        if given
    ]
    if args.height is not None and not args.profile:
        raise ValueError("--height sizes the legs of a new --profile: give --profile FILE.json too")
    if args.realtime and not (args.stream or args.view):
        raise ValueError(
            "--realtime paces the live stream: give --stream URL (e.g. --stream vmc://127.0.0.1) or --view too"
        )
    if args.stream:
        from llt_jax.outputs import parse_output_url

        for url in args.stream:
            parse_output_url(url)  # a bad --stream is refused before the input is read
    if is_session_file(path):
        if recording_only:
            raise ValueError(
                f"{path} is a session (markers already tracked): {', '.join(recording_only)} apply to recordings only"
            )
        session = load_session(path)
        print(f"{path}: session of {len(session['timestamps'])} frames at {float(session['fps']):g} fps")
        if args.profile:
            import json

            from training.app import profile as prof

            source = json.loads(str(session.get("source", "{}")) or "{}")
            if source.get("generator") != "llt markers" or source.get("ground_truth", False):
                raise ValueError(
                    f"--profile {args.profile}: {path} knows its camera mount and body already (simulated, "
                    "imported or rendered); profiles are for real recordings and their sessions"
                )
            profile = prof.load_profile(args.profile)
            prof.apply_profile(session, profile)
            print(f"profile {args.profile}: mount {profile.mount} and leg lengths")
    else:
        from training.app.commands.markers import session_from_recording

        ns = argparse.Namespace(
            recording=str(path),
            standing_seconds=args.standing_seconds,
            calibrate_colours=args.calibrate_colours,
            template_from=args.template_from,
            profile=args.profile,
            height=args.height,
            mount=args.mount,
        )
        session, tracked, keep, _, _ = session_from_recording(ns)
        unusable = len(tracked.problems)
        print(
            f"{path}: {int(keep.sum())} frames tracked by the vision front end"
            + (f" ({unusable} of them unusable: no markers)" if unusable else "")
        )
        if not args.no_video:
            colour_frames = recording_colours(path, keep)
    # A mount the session does not know (a real recording through `llt markers` or here): --mount or the
    # default rig's; a mount from the ground truth of a simulated or rendered session is kept unless --mount.
    mount = set_mount(session, args.mount)
    if mount is not None:
        print(
            f"camera mount: {mount} (pitch down in degrees, metres in front of the hips, "
            "roll in degrees: -90 on its side, 0 landscape)"
        )
    imu = not args.no_imu and "imu_time" in session
    model = L.load_model(args.checkpoint, imu=imu)
    warning = rate_warning(session, str(path), rate_input=model[2].rate_input)
    if warning:
        print(warning, file=sys.stderr)
    if imu:
        print(
            f"IMU: {len(session['imu_time'])} samples fused (gravity, gyro heading"
            + (", and the model's IMU inputs)" if model[2].imu else ")")
        )
    elif "imu_time" in session:
        print("IMU: ignored (--no-imu): vision only")

    sinks = []
    if args.stream:
        from llt_jax import live

        sinks.append(live.OutputsSink(args.stream))
    if args.view:
        from training.app.preview_sink import PreviewSink

        sinks.append(PreviewSink(session["intrinsics"], tuple(session["image_size"]), args.view_port))
        print(f"preview: {sinks[-1].url}")
    t0 = time.perf_counter()
    if sinks:
        colours = recording_colours(path, keep) if args.view and not is_session_file(path) else None
        tracker, result = stream_session(
            session, model, sinks, realtime=args.realtime, colours=colours, imu=imu
        )
    else:
        tracker, result = track_session(session, model, imu=imu)
    elapsed = time.perf_counter() - t0
    n = len(result["time"])
    print(f"tracked {n} frames in {elapsed:.1f} s ({n / elapsed:.0f} frames/s, compilation included)")
    if n < len(session["timestamps"]):
        print(f"interrupted after {n} of {len(session['timestamps'])} frames: writing what was tracked")
        session = first_frames(session, n)
    for line in (line for sink in sinks for line in sink.summary()):
        print(line)
    written = write_track(
        args.out,
        session,
        tracker,
        result,
        source=str(path),
        colour_frames=colour_frames,
        video=not args.no_video,
        imu=imu,
    )
    if imu:
        print(f"IMU valid in {np.mean(result['imu_valid']):.1%} of frames (vision only in the others)")
    seen = np.mean(result["fit_kind"] > 0, axis=0)
    print(f"feet seen (left, right): {seen[0]:.1%}, {seen[1]:.1%} of frames")
    if has_truth(session):
        report = evaluation(session, result, imu=imu)
        tr = report["trajectory"]
        for name, c in report["classes"].items():
            if c["frames"]:
                print(
                    f"  {name:9s} speed MAE {c['speed_mae_mps']:.3f} m/s, angular MAE "
                    f"{c['angular_mae_radps']:.3f} rad/s ({c['frames']} frames)"
                )
        print(
            f"  trajectory: ATE {tr['ate_m']:.2f} m, RTE(10 s) {tr['rte_10s_m']:.2f} m, "
            f"drift {tr['drift_pct']:.1f} % of {tr['distance_m']:.1f} m, heading "
            f"{tr['heading_drift_deg_per_min']:.2f} deg/min"
        )
        if "avatar" in report and report["avatar"]["stances"]:
            a = report["avatar"]
            print(
                f"  avatar: foot skate {a['foot_skate_cm']:.1f} cm per stance ({a['stances']} stances), "
                f"foot height error {a['foot_height_error_cm']:.1f} cm planted, "
                f"{a['foot_height_error_all_cm']:.1f} cm all frames"
            )
    for key, p in written.items():
        if not key.startswith("plot"):
            print(f"wrote {p}")
    return 0
