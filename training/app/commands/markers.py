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
    parser.set_defaults(func=run)
    return parser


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
    """Track a recording (`args.recording`, `args.standing_seconds`, `args.calibrate_colours`,
    `args.template_from`) into a session dict. Returns (session, tracked, keep, ground_truth, template):
    `tracked` is the `vision.TrackedRecording` of every frame, `keep` the frames the session holds."""
    import dataclasses
    import itertools
    import json
    import sys

    import numpy as np
    from tqdm import tqdm

    from llt_jax import vision
    from llt_jax._camera import mount_transform
    from llt_jax._recording import open_recording
    from training.data.session import load_session

    config = vision.TrackerConfig()
    if args.calibrate_colours > 0:
        with open_recording(args.recording) as source:
            colours = vision.calibrate_colours(itertools.islice(iter(source), args.calibrate_colours), config)
        config = dataclasses.replace(config, colours=colours)
        for c in colours:
            print(f"  {c.name}: hue {c.hue:.1f} +- {c.hue_tol:.1f}, s >= {c.s_min:.0f}, v >= {c.v_min:.0f}")

    template = None
    if args.template_from:
        template = load_session(args.template_from)["template"]

    with open_recording(args.recording) as source:
        try:
            total = len(source)
        except TypeError:
            total = None
        first_t: list[float] = []

        def frames():
            for frame in tqdm(source, total=total, desc=f"markers {args.recording}", unit="frame"):
                if not first_t and frame.usable:
                    first_t.append(frame.timestamp)
                yield frame

        standing_frames = None
        make_template = None
        if template is None:
            fps_guess = _fps_guess(source)
            standing_frames = max(3, int(round(args.standing_seconds * fps_guess)))

            def make_template(markers, visible, normals):
                try:
                    return vision.standing_template(markers, visible, normals)
                except ValueError as err:
                    raise ValueError(
                        f"{args.recording}: standing calibration over the first {standing_frames} frames "
                        f"failed: {err} (use --standing-seconds or --template-from)"
                    ) from None

        tracked = vision.track_recording(
            frames(), config, template=template, template_after=standing_frames, make_template=make_template
        )
        if template is None:
            template = vision.standing_template(
                tracked.markers[:standing_frames],
                tracked.marker_visible[:standing_frames],
                tracked.floor_normal_camera[:standing_frames],
            )
        gt = dict(source.ground_truth or {})
        image_size = np.asarray(source.image_size, np.int32)
        intrinsics = np.asarray(source.intrinsics, np.float32)

    for index, problem in tracked.problems[:10]:
        print(f"  frame {index}: {problem}", file=sys.stderr)
    if len(tracked.problems) > 10:
        print(f"  ... and {len(tracked.problems) - 10} more unusable frames", file=sys.stderr)

    # a session needs strictly increasing timestamps: frames whose time went backwards are left out
    t = tracked.timestamps
    keep = np.isfinite(t)
    last = -np.inf
    for i in range(len(t)):
        if keep[i] and t[i] <= last:
            keep[i] = False
        elif keep[i]:
            last = t[i]
    if not np.all(np.isfinite(tracked.floor_normal_camera[keep])):
        raise ValueError(
            f"{args.recording}: no floor normal (no IMU channel, and no floor found in the depth)"
        )
    n = int(keep.sum())
    fps = float(1.0 / np.median(np.diff(t[keep]))) if n > 1 else 30.0
    session = {
        "format_version": np.asarray(1, np.int32),
        "fps": np.asarray(fps, np.float32),
        "timestamps": t[keep].astype(np.float64),
        "markers": tracked.markers[keep],
        "marker_visible": tracked.marker_visible[keep],
        "template": np.asarray(template, np.float32),
        "floor_normal_camera": tracked.floor_normal_camera[keep].astype(np.float32),
        "intrinsics": intrinsics,
        "image_size": image_size,
        "depth_range": np.asarray(config.depth_range, np.float32),
    }
    truth = {k[len("session.") :]: v for k, v in gt.items() if k.startswith("session.")}
    per_frame = {"T_world_waist", "T_world_foot", "labels", "label_valid", "segment", "legs_world"}
    if truth:
        for key in ("T_waist_camera", "label_heading", "subject", "depth_range", *per_frame):
            if key in truth:
                session[key] = truth[key][keep] if key in per_frame else truth[key]
        source_info = json.loads(str(truth.get("source", "{}")))
    else:  # a real recording: no ground truth, so no labels (label_valid all False)
        session.update(
            # unknown: the default rig's mount (`llt track --mount` replaces it)
            T_waist_camera=mount_transform().astype(np.float32),
            T_world_waist=np.tile(np.eye(4, dtype=np.float32), (n, 1, 1)),
            T_world_foot=np.tile(np.eye(4, dtype=np.float32), (n, 2, 1, 1)),
            labels=np.zeros((n, 3), np.float32),
            label_valid=np.zeros(n, bool),
            label_heading=np.asarray("raw"),
            segment=np.full(n, 4, np.int8),
            subject=np.asarray("{}"),
        )
        source_info = {}
    source_info = {
        "generator": "llt markers",
        "recording": str(args.recording),
        "ground_truth": bool(truth),
        "frames_left_out": int((~keep).sum()),
        "unusable_frames": len(tracked.problems),
        "from": source_info,
    }
    session["source"] = np.asarray(json.dumps(source_info))
    return session, tracked, keep, gt, template


def _fps_guess(source) -> float:
    import numpy as np

    timestamps = getattr(source, "timestamps", None)
    if timestamps is not None and len(timestamps) > 1:
        dt = np.diff(np.asarray(timestamps, float))
        dt = dt[dt > 0]
        if len(dt):
            return float(1.0 / np.median(dt))
    return 30.0
