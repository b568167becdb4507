"""`llt train`: train the Lower Limb Transformer on session files (docs/training.md)."""

from __future__ import annotations

import argparse
import sys


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "train",
        help="train the Lower Limb Transformer on sessions (.npz)",
        description=(
            "Train the Lower Limb Transformer on session files (simulated with `llt simulate` or imported "
            "with `llt import-bvh`). Sessions are split into training and validation by session. OUT is an "
            "Orbax checkpoint folder (params, optimiser state, step, data position, configs, checksums); "
            "it also receives metrics.jsonl (one JSON line per validation pass), learning_curves.png and "
            "command.txt. An interrupted run (Ctrl-C saves a checkpoint first) continues with --resume, "
            "which takes every setting from the checkpoint, and gives the result of an uninterrupted one."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument(
        "--data", nargs="+", required=True, metavar="DIR", help="session folders or .npz files"
    )
    parser.add_argument("--out", required=True, metavar="CKPT", help="checkpoint folder")
    parser.add_argument(
        "--preset",
        choices=("default", "paper", "quick"),
        default=None,
        help="'default' (when none is given): the shipped model's settings; 'paper': Adam lr 1e-2, batch 32, "
        "30 epochs, early stopping (paper §3.2.3); 'quick': a small model in about 2 minutes on 2 CPU cores "
        "(--minutes 2 unless given)",
    )
    parser.add_argument(
        "--minutes", type=float, default=None, help="wall-clock budget; stops after a checkpoint"
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out with the settings stored in its checkpoint (flags given must agree)",
    )
    parser.add_argument("--drift-weight", type=float, default=None, help="μ of the integrated drift loss")
    parser.add_argument("--turn-weight", type=float, default=None, help="λ of the turn loss (paper: 1)")
    parser.add_argument("--epochs", type=int, default=None)
    parser.add_argument("--batch-size", type=int, default=None)
    parser.add_argument("--lr", type=float, default=None, help="peak learning rate")
    parser.add_argument("--stride", type=int, default=None, help="frames between training windows")
    parser.add_argument(
        "--eval-every", type=int, default=None, help="steps between validation and checkpoints"
    )
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--max-steps", type=int, default=None, help="stop after this many steps (resumable)")
    parser.add_argument("--val-fraction", type=float, default=0.15, help="fraction of sessions held out")
    parser.add_argument("--no-augment", action="store_true", help="no marker noise or visibility dropping")
    parser.add_argument(
        "--rates",
        nargs="+",
        type=float,
        default=None,
        metavar="FPS",
        help="camera rates below the data's to train for: a share of the windows (--rate-fraction) is made "
        "into what the tracker's resampling gets from a camera at one of these rates (e.g. 15 25 for a "
        "D435 at 15 fps and for 25 fps cameras; off unless given)",
    )
    parser.add_argument(
        "--rate-fraction",
        type=float,
        default=None,
        help="share of the windows emulated at one of --rates (default 0.5)",
    )
    parser.add_argument(
        "--init",
        default=None,
        metavar="CKPT",
        help="fine-tune: start from this checkpoint's weights ('shipped': the shipped model) with a new "
        "optimiser and schedule; the model's settings are taken from it",
    )
    model = parser.add_argument_group("model size (defaults: llt_jax.LLTConfig)")
    for name in ("window", "d_foot", "foot_layers", "fusion_layers", "heads", "mlp_hidden"):
        model.add_argument(f"--{name.replace('_', '-')}", type=int, default=None, dest=name)
    model.add_argument(
        "--frame-differences",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="also embed each foot's change since the previous frame (on by default, as in llt_jax.LLTConfig; "
        "--no-frame-differences turns it off)",
    )
    model.add_argument(
        "--odometry",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="also embed each foot's planted-foot odometry (the camera's planar motion implied if its toe or "
        "heel stood still): on in the default and quick presets, as in the shipped model; --no-odometry "
        "turns it off",
    )
    model.add_argument(
        "--imu",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="also take the per-frame IMU summary of the tracker's IMU fusion (llt_jax._imu) as an input "
        "stream: a model for recordings with a D435i's IMU (sessions without IMU train it as IMU-less "
        "windows); off by default",
    )
    model.add_argument(
        "--rate-input",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="also take the camera's frame interval, and predict the motion over it (a model that serves "
        "15 and 25 fps cameras at their own rates; train it with --rates); off by default; with --init, "
        "added to the given model as a new input that starts at zero",
    )
    dist = parser.add_argument_group(
        "multi-host (jax.distributed); data-parallel over local devices is automatic"
    )
    dist.add_argument("--coordinator", default=None, metavar="HOST:PORT", help="address of process 0")
    dist.add_argument("--num-processes", type=int, default=None)
    dist.add_argument("--process-id", type=int, default=None)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)
    return parser


def check_arguments(args: argparse.Namespace) -> None:
    """Refuse numbers no run can use, before anything loads (each with the flag named)."""
    import math

    positive = {
        "--minutes": args.minutes,
        "--lr": args.lr,
        "--epochs": args.epochs,
        "--batch-size": args.batch_size,
        "--stride": args.stride,
        "--eval-every": args.eval_every,
        "--max-steps": args.max_steps,
    }
    for flag, value in positive.items():
        if value is not None and not (math.isfinite(value) and value > 0):
            raise ValueError(f"{flag} must be a positive number, got {value:g}")
    for flag, value in (("--drift-weight", args.drift_weight), ("--turn-weight", args.turn_weight)):
        if value is not None and not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{flag} must be zero or more, got {value:g}")
    if not 0.0 <= args.val_fraction < 1.0:
        raise ValueError(f"--val-fraction must be in [0, 1), got {args.val_fraction:g}")
    for rate in args.rates or ():
        if not (math.isfinite(rate) and rate > 0):
            raise ValueError(f"--rates must be positive frame rates, got {rate:g}")
    if args.rate_fraction is not None and not 0.0 <= args.rate_fraction <= 1.0:
        raise ValueError(f"--rate-fraction must be in [0, 1], got {args.rate_fraction:g}")
    if args.init is not None and args.resume:
        raise ValueError("--init starts a new run and --resume continues one: give one of them")


FLAGS = {
    "resume": "--resume",
    "out_dir": "--out",
    "max_steps": "--max-steps",
    "minutes": "--minutes",
    "rates": "--rates",
    "rate_fraction": "--rate-fraction",
    "rate_input": "--rate-input",
}
"""`training.learn.train.train`'s parameters as this command's flags, for its messages."""


def run(args: argparse.Namespace) -> int:
    import dataclasses
    import json
    import os
    import pathlib
    import shlex

    import jax

    check_arguments(args)
    if args.coordinator is not None:
        if args.num_processes is None or args.process_id is None:
            raise ValueError("--coordinator needs --num-processes and --process-id")
        jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)

    from llt_jax import LLTConfig
    from training.data.windows import AugmentConfig, frames_from_sessions, load_sessions, split_by_session
    from training.learn.config import MODEL_PRESETS, PRESETS
    from training.learn.curves import plot_learning_curves
    from training.learn.resume import stored_configs
    from training.learn.train import train

    overrides = {
        "drift_weight": args.drift_weight,
        "turn_weight": args.turn_weight,
        "epochs": args.epochs,
        "batch_size": args.batch_size,
        "learning_rate": args.lr,
        "stride": args.stride,
        "eval_every": args.eval_every,
        "seed": args.seed,
    }
    overrides = {k: v for k, v in overrides.items() if v is not None}
    augment_overrides = {
        k: v for k, v in (("rates", args.rates), ("rate_fraction", args.rate_fraction)) if v is not None
    }
    if args.no_augment:
        overrides["augment"] = AugmentConfig(0.0, 0.0, 0.0, 1, **augment_overrides)
    elif augment_overrides and not args.resume:  # on --resume: compared one by one below
        base = PRESETS[args.preset or "default"].augment
        overrides["augment"] = dataclasses.replace(base, **augment_overrides)
    size_keys = (
        "window",
        "d_foot",
        "foot_layers",
        "fusion_layers",
        "heads",
        "mlp_hidden",
        "frame_differences",
        "odometry",
        "imu",
        "rate_input",
    )
    sizes = {k: getattr(args, k) for k in size_keys if getattr(args, k) is not None}
    try:
        stored = stored_configs(args.out) if args.resume else None
    except ValueError as err:
        raise ValueError(f"--resume: {err}") from err
    if stored is not None:  # every setting from the checkpoint; flags given must agree with it
        model_config, config = stored
        given = {**{k: v for k, v in overrides.items()}, **sizes}
        if args.preset is not None:
            preset = PRESETS[args.preset].as_dict()
            given.update({k: v for k, v in preset.items() if k not in overrides})
        have = {**config.as_dict(), **dataclasses.asdict(model_config)}
        if "augment" not in given:  # only the augmentation settings given (--rates, --rate-fraction)
            given.update(augment_overrides)
            have.update({k: getattr(config.augment, k) for k in augment_overrides})
        differ = [
            f"{k}: checkpoint {have[k]!r}, given {v!r}"
            for k, v in sorted(given.items())
            if json.dumps(dataclasses.asdict(v) if dataclasses.is_dataclass(v) else v, sort_keys=True)
            != json.dumps(have[k], sort_keys=True)
        ]
        if differ:
            raise ValueError(
                f"--resume: {args.out} was started with other settings ({'; '.join(differ)}); leave those "
                "flags out to continue it as it was, or train into another --out"
            )
        print(f"resuming {args.out} with its stored settings", file=sys.stderr)
    else:
        preset = args.preset or "default"
        config = dataclasses.replace(PRESETS[preset], **overrides)
        model_config = dataclasses.replace(MODEL_PRESETS.get(preset, LLTConfig()), **sizes)
    init_params = None
    if args.init is not None:
        from llt_jax import load_model

        try:
            _, init_params, model_config = load_model(None if args.init == "shipped" else args.init)
        except (OSError, ValueError, KeyError) as err:
            raise ValueError(f"--init {args.init}: not a checkpoint this version reads ({err})") from err
        if sizes.get("rate_input"):  # a new input on the given model (its weights start at zero)
            model_config = dataclasses.replace(model_config, rate_input=True)
        differ = [
            f"{k}: --init's {getattr(model_config, k)!r}, given {v!r}"
            for k, v in sorted(sizes.items())
            if getattr(model_config, k) != v
        ]
        if differ:
            raise ValueError(
                f"--init {args.init} holds another model ({'; '.join(differ)}); leave the model-size flags "
                "out to fine-tune it"
            )
        print(f"fine-tuning the model in {args.init} ({model_config})", file=sys.stderr)
    if model_config.rate_input and not (config.augment.rates and config.augment.rate_fraction > 0):
        raise ValueError(
            "the model takes the camera's frame interval (--rate-input, or --init of such a model, as the "
            "shipped one): give --rates (e.g. --rates 15 25) so that some windows are emulated at those "
            "rates, or the input is never trained"
        )
    if args.preset == "quick" and args.minutes is None and stored is None:
        args.minutes = 2.0
        print("--preset quick: a 2-minute budget (--minutes 2)", file=sys.stderr)

    sessions, names, errors = load_sessions(args.data)
    for e in errors:
        print(f"llt train: skipping {e}", file=sys.stderr)
    if not sessions:
        raise ValueError(f"no readable sessions in {' '.join(args.data)}")
    train_idx, val_idx = split_by_session(names, args.val_fraction, config.seed)
    imu = bool(model_config.imu)
    train_frames = frames_from_sessions(
        [sessions[i] for i in train_idx], [names[i] for i in train_idx], imu=imu
    )
    val_frames = (
        frames_from_sessions([sessions[i] for i in val_idx], [names[i] for i in val_idx], imu=imu)
        if val_idx
        else None
    )
    is_main = jax.process_index() == 0
    if is_main:
        print(
            f"{len(train_idx)} training sessions ({len(train_frames)} frames), {len(val_idx)} validation "
            f"sessions; {len(jax.devices())} devices in {jax.process_count()} processes",
            file=sys.stderr,
        )

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log_path = out / "metrics.jsonl"

    def log(record: dict) -> None:
        with open(log_path, "a") as f:
            f.write(json.dumps(record) + "\n")

    if is_main:
        (out / "command.txt").open("a").write("llt " + " ".join(map(shlex.quote, sys.argv[1:])) + "\n")
        (out / "splits.json").write_text(
            json.dumps(
                {"train": [names[i] for i in train_idx], "validation": [names[i] for i in val_idx]}, indent=1
            )
        )
    result = train(
        train_frames,
        val_frames,
        out,
        model_config,
        config,
        resume=args.resume,
        minutes=args.minutes,
        max_steps=args.max_steps,
        progress=not args.no_progress,
        log=log,
        say=(lambda line: print(line, file=sys.stderr)) if is_main else None,
        init_params=init_params,
        names=FLAGS,
    )
    if is_main:
        if log_path.exists():
            plot_learning_curves(log_path, out / "learning_curves.png")
        print(json.dumps(result), file=sys.stderr)
        why = {
            "finished": f"all {result['total_steps']} steps of the schedule done",
            "max steps": f"--max-steps {args.max_steps} reached",
            "time budget": f"the --minutes {args.minutes:g} budget was spent"
            if args.minutes
            else "time budget",
            "early stopping": f"no better validation in {config.patience} passes (early stopping)",
            "interrupted": "interrupted (Ctrl-C); a checkpoint was saved",
        }[result["stopped"]]
        step = result.get("step", "?")
        print(f"checkpoint: {os.fspath(out)} (step {step} of {result['total_steps']}; stopped: {why})")
        if result["stopped"] in ("interrupted", "time budget", "max steps"):
            resume = ["llt", "train", "--data", *args.data, "--out", os.fspath(out), "--resume"]
            if result["stopped"] != "interrupted" and args.minutes:
                resume += ["--minutes", f"{args.minutes:g}"]
            print("continue with: " + " ".join(map(shlex.quote, resume)))
    return 130 if result["stopped"] == "interrupted" else 0
