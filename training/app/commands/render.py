"""`llt render SESSION --out RECORDING`: the waist camera's RGB-D view of a session (training.sim.render)."""

from __future__ import annotations

import argparse


def register(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "render",
        help="render a session to an RGB-D recording (colour + depth + ground truth)",
        description=(
            "Render what the waist camera would record for SESSION: textured floor, shoes, trouser legs, "
            "shaded coloured markers, lighting and exposure changes, motion blur, RealSense-like depth "
            "noise and holes. Writes a recording folder (or a single .npz when RECORDING ends with .npz) "
            "with the ground-truth marker positions and visibility, and the session's IMU samples where it "
            "has them; or, for a path ending in .bag, a RealSense recording as a D435i writes one (colour, "
            "aligned depth, gyro and accel; no ground truth: a bag has no place for it), for `llt live "
            "--playback`. See docs/vision.md."
        ),
    )
    parser.add_argument("session", help="session file (.npz) from the simulator or the BVH importer")
    parser.add_argument(
        "--out",
        required=True,
        help="recording to write: a folder, a path ending in .npz, or a RealSense .bag",
    )
    parser.add_argument("--start", type=float, default=0.0, help="first second of the session to render")
    parser.add_argument(
        "--seconds", type=float, default=None, help="how many seconds to render (default all)"
    )
    parser.add_argument("--seed", type=int, default=0, help="floor, clothes, lighting and noise seed")
    parser.add_argument("--no-blur", action="store_true", help="draw moving feet sharp")
    parser.add_argument("--no-lighting-changes", action="store_true", help="constant exposure and light")
    parser.add_argument("--jpeg", action="store_true", help="store colour frames as JPEG (folder only)")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    import dataclasses

    import numpy as np
    from tqdm import tqdm

    from llt_jax.recording import RecordingWriter
    from training.data.session import load_session
    from training.sim.render import RenderConfig, ground_truth, render_frames, session_window

    session = session_window(load_session(args.session), args.start, args.seconds)  # IMU samples windowed too
    imu = {k: session[k] for k in ("imu_time", "gyro", "accel", "T_camera_imu") if k in session}
    config = RenderConfig(seed=args.seed)
    if args.no_blur:
        config = dataclasses.replace(config, exposure_s=0.0)
    if args.no_lighting_changes:
        config = dataclasses.replace(config, lighting_changes=False)
    n = len(session["timestamps"])
    width, height = (int(v) for v in session["image_size"])
    if str(args.out).endswith((".bag", ".db3")):
        return _render_bag(args, session, config, imu, n, width, height)
    pixels, disc = [], []
    with RecordingWriter(
        args.out,
        session["intrinsics"],
        (width, height),
        colour_format=".jpg" if args.jpeg else ".png",
        T_camera_imu=imu.get("T_camera_imu"),
    ) as writer:
        if imu:
            writer.add_imu(imu["imu_time"], imu["gyro"], imu["accel"])
        frames = render_frames(session, config)
        for i, frame in enumerate(tqdm(frames, total=n, desc=f"render {args.session}", unit="frame")):
            writer.add(frame.colour, frame.depth, session["timestamps"][i], session["floor_normal_camera"][i])
            pixels.append(frame.marker_pixels)
            disc.append(frame.marker_disc_pixels)
        gt = ground_truth(session, np.stack(pixels), np.stack(disc), config)
        gt.update({f"session.{k}": v for k, v in session.items()})
        path = writer.close(gt)
    visible = gt["marker_visible"]
    with_imu = f", {len(imu['imu_time'])} IMU samples" if imu else ""
    print(
        f"wrote {path}: {n} frames {width}x{height}{with_imu}; "
        f"markers visible in {visible.mean():.1%} of marker-frames"
    )
    return 0


def _render_bag(args, session, config, imu, n, width, height) -> int:
    """`llt render --out X.bag`: the rendered frames straight into a RealSense recording."""
    import numpy as np
    from tqdm import tqdm

    from llt_jax.recording import Frame, split_imu, write_realsense_bag
    from training.sim.render import render_frames

    times = np.asarray(session["timestamps"], np.float64)
    per_frame = split_imu(times, imu["imu_time"], imu["gyro"], imu["accel"]) if imu else [None] * n
    intrinsics = np.asarray(session["intrinsics"], np.float32)

    def frames():
        for i, frame in enumerate(render_frames(session, config)):
            yield Frame(i, float(times[i]), frame.colour, frame.depth, intrinsics, imu=per_frame[i])

    path = write_realsense_bag(
        args.out,
        frames(),
        (width, height),
        intrinsics,
        fps=int(round(float(session["fps"]))),
        imu=bool(imu),
        progress=lambda f: tqdm(f, total=n, desc=f"render {args.session}", unit="frame"),
    )
    with_imu = f", {len(imu['imu_time'])} IMU samples" if imu else ""
    print(f"wrote {path}: {n} frames {width}x{height}{with_imu} (RealSense recording, no ground truth)")
    if str(path) != str(args.out):
        print(
            f"  ({path.suffix}: this librealsense writes ROS 2 bags only; `llt live --playback` takes either name)"
        )
    return 0
