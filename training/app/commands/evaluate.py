"""`llt evaluate`: the paper's figures for a trained model on session files (docs/training.md)."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "evaluate",
        help="speed / angular-speed errors, perceptual-tolerance fractions, ATE / RTE / drift of a model",
        description=(
            "Run the Lower Limb Transformer over whole sessions (the streaming estimate of every frame) and "
            "report, per motion class (straight, left, right), speed MAE, angular-speed MAE and the fraction "
            "of frames inside the perceptual tolerance with the frames each rests on, plus ATE, RTE over "
            "10 s and end-point drift in % of the distance walked, and the avatar's feet: foot skate (how far "
            "a truly planted foot's avatar slides per stance) and foot height error (DESIGN.md, "
            "'Evaluation'). Writes the JSON report and, with --plots, Figure 7/8-like plots."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument(
        "--checkpoint",
        default=None,
        metavar="CKPT",
        help="checkpoint folder from `llt train` (default: the shipped model)",
    )
    parser.add_argument(
        "--data", nargs="+", required=True, metavar="DIR", help="session folders or .npz files"
    )
    parser.add_argument(
        "--no-imu",
        action="store_true",
        help="track from vision only, ignoring the sessions' IMU samples (by default sessions with IMU "
        "samples are tracked with IMU fusion and, without --checkpoint, the shipped IMU model)",
    )
    parser.add_argument(
        "--no-avatar",
        action="store_true",
        help="track the trunk only (no leg IK): faster, and no 'avatar' figures (foot skate, foot height)",
    )
    parser.add_argument(
        "--no-plant-feet",
        action="store_true",
        help="do not lock the avatar's planted feet in the world (make_tracker(plant_feet=False)): the "
        "foot skate of the feet as fitted",
    )
    parser.add_argument("--json", required=True, metavar="OUT.json", help="report file (written atomically)")
    parser.add_argument("--plots", default=None, metavar="DIR", help="folder for the plots")
    parser.add_argument(
        "--split",
        choices=("all", "train", "test"),
        default="all",
        help="keep only the bandai-walk clips of this side of training/data/split.py's split",
    )
    parser.add_argument("--no-progress", action="store_true")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    import json
    import os
    import pathlib
    import sys

    from kinematics import atomic_write
    from llt_jax import load_model
    from training.data.session import json_safe
    from training.data.windows import load_sessions
    from training.learn.evaluate import evaluate_sessions, plot_report

    sessions, names, errors = load_sessions(args.data)
    for e in errors:
        print(f"llt evaluate: skipping {e}", file=sys.stderr)
    if args.split != "all":
        from training.data.split import split_of

        keep = [i for i, n in enumerate(names) if split_of(n) == args.split]
        sessions, names = [sessions[i] for i in keep], [names[i] for i in keep]
    window = load_model(args.checkpoint)[2].window if args.checkpoint else 50
    short = [n for s, n in zip(sessions, names, strict=True) if len(s["labels"]) < window]
    for n in short:
        print(f"llt evaluate: skipping {n}: fewer frames than the window of {window}", file=sys.stderr)
    keep = [i for i, n in enumerate(names) if n not in short]
    sessions, names = [sessions[i] for i in keep], [names[i] for i in keep]
    if not sessions:
        raise ValueError(f"no usable sessions in {' '.join(args.data)}")
    imu = not args.no_imu and any("imu_time" in s for s in sessions)
    apply_fn, params, config = load_model(args.checkpoint, imu=imu)
    report, preds = evaluate_sessions(
        apply_fn,
        params,
        config,
        sessions,
        names,
        not args.no_progress,
        imu=not args.no_imu,
        avatar=not args.no_avatar,
        plant_feet=not args.no_plant_feet,
    )
    report["plant_feet"] = not args.no_plant_feet
    shipped = "imu" if imu else "default"
    report["checkpoint"] = (
        os.fspath(args.checkpoint) if args.checkpoint else f"shipped (llt_jax/checkpoints/{shipped})"
    )
    report["data"] = list(args.data)
    out = pathlib.Path(args.json)
    with atomic_write(out) as f:
        json.dump(json_safe(report), f, indent=1, allow_nan=False)
    if args.plots:
        for p in plot_report(sessions, preds, names, args.plots):
            print(f"plot: {p}")
    for name, c in report["classes"].items():
        print(
            f"{name:9s} frames {c['frames']:6d}  speed MAE {c['speed_mae_mps']:.4f} m/s  angular MAE "
            f"{c['angular_mae_radps']:.4f} rad/s  in tolerance {100 * c['linear_in_tolerance']:.1f} % "
            f"({c['linear_frames']}) / {100 * c['angular_in_tolerance']:.1f} % ({c['angular_frames']})"
        )
    t = report["trajectory"]
    print(
        f"trajectory: ATE {t['ate_m']:.3f} m, RTE(10 s) {t['rte_10s_m']:.3f} m, drift {t['drift_pct']:.2f} % "
        f"of {t['distance_m']:.0f} m; labels: {report['label_heading']} heading"
    )
    if "avatar" in report:
        a = report["avatar"]
        print(
            f"avatar: foot skate {a['foot_skate_cm']:.2f} cm per stance ({a['stances']} stances; the true "
            f"feet {a['foot_skate_true_cm']:.2f} cm), foot height error {a['foot_height_error_cm']:.2f} cm "
            f"planted / {a['foot_height_error_all_cm']:.2f} cm all frames; feet "
            + ("planted" if report["plant_feet"] else "not planted (--no-plant-feet)")
        )
    print(f"report: {out}")
    return 0
