"""`llt simulate`: write simulated sessions (walker + waist camera) and a summary of what they contain."""

from __future__ import annotations

import argparse
import math


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "simulate",
        help="generate simulated walking sessions (.npz) with a waist-camera view of the shoe markers",
        description=(
            "Generate sessions from the procedural walker observed by a simulated waist-mounted depth "
            "camera (docs/simulator.md). Writes DIR/sim_<seed>_<i>.npz and DIR/summary.json (minutes per "
            "segment class, per-foot fractions of frames with 3, 2 and fewer visible markers) and a "
            "preview figure DIR/summary.png. "
            "The same seed gives identical files."
        ),
    )
    parser.add_argument("--out", required=True, help="output folder (created if missing)")
    parser.add_argument("--minutes", type=float, required=True, help="total minutes of motion")
    parser.add_argument("--seed", type=int, required=True, help="random seed")
    parser.add_argument(
        "--fps", type=float, default=30.0, help="frame rate (default 30, a RealSense camera's default)"
    )
    parser.add_argument(
        "--sessions", type=int, default=None, help="number of sessions (default: one per 5 minutes)"
    )
    parser.add_argument(
        "--smoothing-window",
        type=int,
        default=0,
        help="label heading low-pass window in frames (0 = raw heading, the default; ~28 = one gait cycle)",
    )
    parser.add_argument(
        "--no-imu",
        action="store_true",
        help="write no IMU samples (a D435 without IMU); by default each session carries a simulated D435i "
        "gyro and accelerometer (docs/simulator.md, 'IMU')",
    )
    parser.add_argument(
        "--standing-start",
        type=float,
        default=0.0,
        metavar="S",
        help="hold each session's first pose for S seconds before it (a still start, the IMU at rest: the "
        "tracker estimates the gyro's bias there; default: 0)",
    )
    parser.add_argument(
        "--no-plot", dest="plot", action="store_false", help="do not write DIR/summary.png (a preview figure)"
    )
    parser.set_defaults(func=run)
    return parser


def _plot(path, first: dict, summary: dict) -> None:
    """A preview: the first session's path by segment class, its visibility over a minute, and totals."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from training.data.session import SEGMENT_NAMES

    fig = Figure(figsize=(16, 5))
    FigureCanvasAgg(fig)
    ax = fig.subplots(1, 3)
    xy = first["T_world_waist"][:, :2, 3]
    seg = first["segment"]
    for k, name in enumerate(SEGMENT_NAMES):
        sel = seg == k
        ax[0].scatter(xy[sel, 0], xy[sel, 1], s=1, label=name)
    ax[0].set_aspect("equal")
    ax[0].set_title("first session: waist path by segment")
    ax[0].set_xlabel("x (m)")
    ax[0].set_ylabel("y (m)")
    ax[0].legend(markerscale=8, fontsize=8)
    fps = float(first["fps"])
    n = min(len(seg), int(60 * fps))
    t = np.arange(n) / fps
    counts = first["marker_visible"][:n].sum(-1)
    ax[1].step(t, counts[:, 0] + 0.05, where="post", label="left", lw=0.8)
    ax[1].step(t, counts[:, 1] - 0.05, where="post", label="right", lw=0.8)
    ax[1].set_yticks([0, 1, 2, 3])
    ax[1].set_xlabel("time (s)")
    ax[1].set_title("visible markers per foot, first minute")
    ax[1].legend(fontsize=8)
    names = list(summary["minutes_per_segment"])
    ax[2].bar(names, [summary["minutes_per_segment"][k] for k in names])
    vis = summary["visibility"]
    ax[2].set_title(
        "minutes per segment; >= 2 markers: "
        f"L {vis['left']['3'] + vis['left']['2']:.0%}, R {vis['right']['3'] + vis['right']['2']:.0%}"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=80)


def run(args: argparse.Namespace) -> int:
    import json
    import pathlib

    from tqdm import tqdm

    from kinematics import atomic_write
    from training.data.session import SEGMENT_NAMES, save_session, session_stats
    from training.data.simulated import iter_sessions

    if not args.minutes > 0:
        raise ValueError(f"--minutes must be positive, got {args.minutes}")
    if not args.fps > 0:
        raise ValueError(f"--fps must be positive, got {args.fps}")
    sessions = args.sessions if args.sessions is not None else max(1, math.ceil(args.minutes / 5.0))
    if sessions < 1:
        raise ValueError(f"--sessions must be >= 1, got {sessions}")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    per_session = []
    totals = dict.fromkeys(SEGMENT_NAMES, 0.0)
    counts = {foot: {"3": 0.0, "2": 0.0, "fewer": 0.0} for foot in ("left", "right")}
    frames = 0
    stream = iter_sessions(
        args.minutes,
        args.seed,
        args.fps,
        sessions,
        args.smoothing_window,
        imu=not args.no_imu,
        standing_start=args.standing_start,
    )
    first = None
    for i, session in enumerate(tqdm(stream, total=sessions, desc="simulate", unit="session")):
        path = save_session(out / f"sim_{args.seed}_{i:03d}.npz", session)
        first = session if first is None else first
        stats = session_stats(session)
        per_session.append({"file": path.name, **stats})
        for name, value in stats["minutes_per_segment"].items():
            totals[name] += value
        for foot, fractions in stats["visibility"].items():
            for key, value in fractions.items():
                counts[foot][key] += value * stats["frames"]
        frames += stats["frames"]
    summary = {
        "seed": args.seed,
        "fps": args.fps,
        "sessions": sessions,
        "minutes": frames / args.fps / 60.0,
        "label_heading": "smoothed" if args.smoothing_window > 1 else "raw",
        "minutes_per_segment": totals,
        "visibility": {foot: {k: v / max(frames, 1) for k, v in c.items()} for foot, c in counts.items()},
        "per_session": per_session,
    }
    with atomic_write(out / "summary.json") as fh:
        json.dump(summary, fh, indent=2)

    print(f"wrote {sessions} sessions, {summary['minutes']:.1f} min at {args.fps:g} fps, to {out}")
    print("minutes per segment: " + ", ".join(f"{k} {v:.2f}" for k, v in totals.items()))
    for foot, fr in summary["visibility"].items():
        print(f"{foot:5s} foot: 3 markers {fr['3']:.1%}, 2 markers {fr['2']:.1%}, fewer {fr['fewer']:.1%}")
    print(f"summary: {out / 'summary.json'}")
    if args.plot and first is not None:
        _plot(out / "summary.png", first, summary)
        print(f"preview: {out / 'summary.png'}")
    return 0
