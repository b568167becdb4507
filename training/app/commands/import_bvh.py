"""`llt import-bvh`: motion capture (BVH) into session files, with the simulator's waist camera."""

from __future__ import annotations

import argparse
import json
import pathlib


def register(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "import-bvh",
        help="import BVH motion capture into session files",
        description=(
            "Read BVH files (any channel order, 3 or 6 channels per joint, cm / m / mm / inches, Y-up or "
            "Z-up), find the legs by name, resample to the session rate, put the simulated waist camera and "
            "shoe markers on them, and write one session .npz per clip. Segment classes come from the "
            "heading curve. A file that cannot be read is reported and skipped. See docs/bvh.md."
        ),
        epilog=(
            "examples:\n"
            "  llt import-bvh ../shared/data/bandai-walk --out sessions/bandai\n"
            "  llt import-bvh ../shared/data/bandai-walk --split test --out sessions/bandai-test\n"
            "  llt import-bvh take.bvh --out out --units inch --joints 'hip_l=LThigh,hip_r=RThigh'"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "inputs", nargs="+", metavar="FILES_OR_DIRS", help="BVH files, or folders searched for *.bvh"
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder for the session files")
    parser.add_argument(
        "--fps",
        type=float,
        default=30.0,
        help="session frame rate (default: 30, a RealSense camera's default)",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of the camera rig, markers and noise (default: 0)"
    )
    parser.add_argument(
        "--joints",
        metavar="MAP",
        help=(
            "explicit joint mapping for any of pelvis, hip_l, knee_l, ankle_l, toe_l, hip_r, knee_r, "
            "ankle_r, toe_r: 'role=Joint,role=Joint', a JSON object, or a .json file holding one"
        ),
    )
    parser.add_argument(
        "--units",
        default="auto",
        choices=["auto", "m", "cm", "mm", "inch"],
        help="file units (default: from the leg length)",
    )
    parser.add_argument(
        "--up", default="auto", help="file up axis: auto (from the legs), y, z, -z, ... (default: auto)"
    )
    parser.add_argument(
        "--smoothing-window",
        type=int,
        default=0,
        help="label heading: 0 = raw waist yaw (default), N > 1 = low-passed over N frames",
    )
    parser.add_argument(
        "--split",
        choices=["all", "train", "test"],
        default="all",
        help="bandai-walk only: import the train or test clips of the real-data split (training/data/split.py)",
    )
    parser.add_argument(
        "--mirror",
        action="store_true",
        help="also write each clip's left-right mirror image (<name>_mirrored.npz; labels exact): training data",
    )
    parser.add_argument(
        "--augment",
        type=int,
        default=0,
        metavar="N",
        help=(
            "also write N time-warped and body-scaled copies of each clip (and of each mirror image): "
            "played 0.85-1.15x as fast within real cadences, bodies 0.9-1.1x the size; labels exact "
            "(<name>_aug<i>.npz; training data, see training/data/warp.py)"
        ),
    )
    parser.add_argument(
        "--no-imu",
        action="store_true",
        help="write no IMU samples (a D435 without IMU); by default each session carries a simulated "
        "D435i gyro and accelerometer (docs/simulator.md, 'IMU')",
    )
    parser.add_argument(
        "--standing-start",
        type=float,
        default=0.0,
        metavar="S",
        help="prepend S seconds of standing (the clip's first pose held, the IMU at rest) to each clip: "
        "the still start in which the tracker estimates the gyro's bias (default: 0; evaluation of IMU "
        "fusion uses 2)",
    )
    parser.add_argument("--workers", type=int, default=1, help="processes to import with (default: 1)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)
    return parser


def parse_joint_map(text: str | None) -> dict[str, str] | None:
    """`--joints`: 'role=Joint,...', a JSON object, or the path of a JSON file."""
    if not text:
        return None
    if text.strip().startswith("{"):
        try:
            mapping = json.loads(text)
        except json.JSONDecodeError as err:
            raise ValueError(f"--joints: not valid JSON ({err})") from None
    elif text.endswith(".json"):
        path = pathlib.Path(text)
        if not path.is_file():
            raise FileNotFoundError(f"--joints: no such file {path}")
        try:
            mapping = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"--joints: {path} is not valid JSON ({err})") from None
    else:
        mapping = {}
        for item in text.split(","):
            if "=" not in item:
                raise ValueError(f"--joints: {item!r} is not role=Joint")
            role, joint = item.split("=", 1)
            mapping[role.strip()] = joint.strip()
    if not isinstance(mapping, dict) or not all(isinstance(v, str) for v in mapping.values()):
        raise ValueError("--joints: expected a mapping of role names to joint names")
    return mapping


def run(args: argparse.Namespace) -> int:
    from kinematics import atomic_write
    from training.data.bvh.batch import collect_bvh_files, import_files
    from training.data.split import split_of

    if not args.fps > 0:
        raise ValueError(f"--fps must be positive, got {args.fps}")
    if args.augment < 0:
        raise ValueError(f"--augment must be 0 or more copies per clip, got {args.augment}")
    if not (args.standing_start >= 0 and args.standing_start < 60):
        raise ValueError(f"--standing-start must be 0 to 60 seconds, got {args.standing_start}")
    joints = parse_joint_map(args.joints)
    files = collect_bvh_files(args.inputs)
    if args.split != "all":
        keep = []
        for f in files:
            try:
                if split_of(f) == args.split:
                    keep.append(f)
            except ValueError:
                pass  # not a bandai-walk clip: the split does not apply to it
        files = keep
    if not files:
        raise FileNotFoundError(f"no .bvh files found in {' '.join(map(str, args.inputs))}")
    report = import_files(
        files,
        args.out,
        fps=args.fps,
        seed=args.seed,
        joints=joints,
        units=args.units,
        up=args.up,
        smoothing_window=args.smoothing_window,
        workers=max(1, args.workers),
        progress=not args.no_progress,
        mirror=args.mirror,
        augment=args.augment,
        imu=not args.no_imu,
        standing_start=args.standing_start,
    )
    summary = report.summary()
    out = pathlib.Path(args.out)
    with atomic_write(out / "import_summary.json") as f:
        json.dump(summary, f, indent=2)
    print(report.format())
    print(f"sessions and import_summary.json in {out}")
    return 0 if report.imported else 1
