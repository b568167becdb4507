"""`llt markers RECORDING --out SESSION`: track the shoe markers of an RGB-D recording (llt_jax.vision)."""

from __future__ import annotations

import argparse


def register(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "markers",
        help="track the coloured shoe markers of a recording and write them as a session",
        description=(
            "Segment the six coloured markers in every frame of RECORDING (a recording folder, a .npz, "
            "or a RealSense .bag/.db3), give them 3D positions from the aligned depth, learn the marker "
            "template from the first seconds (the wearer stands still) and write a session file. "
            "Ground truth that came with a rendered recording is copied into the session and scored. "
            "See docs/vision.md."
        ),
    )
    parser.add_argument("recording", help="recording folder, .npz, .bag or .db3")
    parser.add_argument("--out", required=True, help="session file to write (.npz)")
    parser.add_argument(
        "--standing-seconds",
        type=float,
        default=1.0,
        help="the first seconds, in which the wearer stands still, give the marker template (default 1)",
    )
    parser.add_argument(
        "--calibrate-colours",
        type=int,
        default=0,
        metavar="N",
        help="learn the HSV thresholds from the first N frames instead of using the default colour set",
    )
    parser.add_argument(
        "--template-from",
        metavar="SESSION",
        default=None,
        help="take the marker template from this session instead of the standing calibration",
    )
    add_profile_arguments(parser)
    parser.set_defaults(func=run)
    return parser


def add_profile_arguments(parser) -> None:
    """`--profile` and `--height` (shared with `llt track`)."""
    parser.add_argument(
        "--profile",
        metavar="FILE.json",
        default=None,
        help="the wearer's profile (marker template, camera mount, leg lengths): read where it exists (no "
        "standing calibration then), else written after the calibration for the next runs",
    )
    parser.add_argument(
        "--height",
        type=float,
        default=None,
        metavar="M",
        help="with --profile, when it is made: the wearer's height in metres, for the leg lengths",
    )


def run(args: argparse.Namespace) -> int:
    from llt_jax import vision
    from training.data.session import save_session

    session, tracked, keep, gt, template = session_from_recording(args)
    n, fps = len(session["timestamps"]), float(session["fps"])
    save_session(args.out, session)
    vis = tracked.marker_visible[keep]
    print(f"wrote {args.out}: {n} frames at {fps:.1f} fps; markers seen in {vis.mean():.1%} of marker-frames")
    if "markers" in gt and "marker_pixels" in gt:
        score = vision.score_markers(
            tracked.markers[keep],
            vis,
            gt["markers"][keep],
            gt["marker_visible"][keep],
            gt["marker_pixels"][keep],
        )
        print(
            f"  vs ground truth: marker error p50 {score.err_mm_p50:.1f} mm, p95 {score.err_mm_p95:.1f} mm "
            f"(0.4-1.2 m, {score.err_count} detections); right identity {score.correct_identity:.2%}; "
            f"reported while absent {score.reported_absent:.2%} of marker-frames "
            f"({score.frames_reported_absent:.2%} of frames); recall {score.recall:.1%}"
        )
        if "T_camera_foot" in gt:
            pose = vision.foot_pose_errors(
                tracked.markers[keep],
                vis,
                template,
                session["floor_normal_camera"],
                gt["T_camera_foot"][keep],
            )
            which = (
                "the template from " + args.template_from if args.template_from else "the calibrated template"
            )
            print(
                f"  foot pose ({which}): rotation p50 {pose.rotation_deg_p50:.2f} deg, "
                f"translation p50 {pose.translation_mm_p50:.1f} mm over {pose.frames} foot-frames"
            )
    return 0


def session_from_recording(args: argparse.Namespace):
    """`training.app.recording_session.session_from_recording` for the parsed flags (`args.recording`,
    `args.standing_seconds`, `args.calibrate_colours`, `args.template_from`; shared with `llt track`),
    printing the learnt colours and the unusable frames (stderr). Returns (session, tracked, keep,
    ground_truth, template): `tracked` is the `vision.TrackedRecording` of every frame, `keep` the frames
    the session holds."""
    import dataclasses
    import json
    import pathlib
    import sys

    from tqdm import tqdm

    from llt_jax import vision
    from training.app import recording_session as rs
    from training.data.session import load_session

    config = vision.DetectorConfig()
    if args.calibrate_colours > 0:
        colours = rs.calibrate_recording_colours(args.recording, args.calibrate_colours)
        config = dataclasses.replace(config, colours=colours)
        for c in colours:
            print(f"  {c.name}: hue {c.hue:.1f} +- {c.hue_tol:.1f}, s >= {c.s_min:.0f}, v >= {c.v_min:.0f}")

    from training.app import profile as prof

    template = None
    profile_path = getattr(args, "profile", None)
    profile = None
    if getattr(args, "height", None) is not None and not profile_path:
        raise ValueError("--height sizes the legs of a new --profile: give --profile FILE.json too")
    if profile_path and pathlib.Path(profile_path).exists():
        if args.template_from:
            raise ValueError(
                f"--template-from and --profile {profile_path}: the profile holds the template already"
            )
        profile = prof.load_profile(profile_path)
        template = profile.template
        print(f"profile {profile_path}: template, mount {profile.mount} and leg lengths (no calibration)")
    if args.template_from:
        template = load_session(args.template_from)["template"]

    def progress(frames, total):
        return tqdm(frames, total=total, desc=f"markers {args.recording}", unit="frame")

    try:
        result = rs.session_from_recording(
            args.recording,
            config=config,
            standing_seconds=args.standing_seconds,
            template=template,
            progress=progress,
            warn=lambda line: print(line, file=sys.stderr),
        )
    except rs.StandingCalibrationError as err:
        raise ValueError(f"{err} (use --standing-seconds or --template-from)") from None
    session = result.session
    if profile_path and profile is None:
        source = json.loads(str(session["source"]))
        profile = prof.make_profile(
            result.template,
            getattr(args, "mount", None),
            getattr(args, "height", None),
            {"kind": source["template"], "recording": str(args.recording)},
        )
        prof.save_profile(profile_path, profile)
        print(
            f"wrote profile {profile_path} ({source['template']}); the next runs with it skip the calibration"
        )
    if profile is not None and not json.loads(str(session["source"])).get("ground_truth", False):
        prof.apply_profile(session, profile)
    return session, result.tracked, result.keep, result.ground_truth, result.template
