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
            "command.txt. An interrupted run continues with --resume and gives the result of an "
            "uninterrupted one."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument(
        "--data", nargs="+", required=True, metavar="DIR", help="session folders or .npz files"
    )
    parser.add_argument("--out", required=True, metavar="CKPT", help="checkpoint folder")
    parser.add_argument(
        "--preset",
        choices=("default", "paper"),
        default="default",
        help="'paper': Adam lr 1e-2, batch 32, 30 epochs, early stopping (paper §3.2.3)",
    )
    parser.add_argument(
        "--minutes", type=float, default=None, help="wall-clock budget; stops after a checkpoint"
    )
    parser.add_argument("--resume", action="store_true", help="continue the run in --out")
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
    dist = parser.add_argument_group(
        "multi-host (jax.distributed); data-parallel over local devices is automatic"
    )
    dist.add_argument("--coordinator", default=None, metavar="HOST:PORT", help="address of process 0")
    dist.add_argument("--num-processes", type=int, default=None)
    dist.add_argument("--process-id", type=int, default=None)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    import dataclasses
    import json
    import os
    import pathlib
    import shlex

    import jax

    if args.coordinator is not None:
        if args.num_processes is None or args.process_id is None:
            raise ValueError("--coordinator needs --num-processes and --process-id")
        jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)

    from llt_jax import LLTConfig
    from training.data.windows import AugmentConfig, frames_from_sessions, load_sessions, split_by_session
    from training.learn.train import PRESETS, plot_learning_curves, train

    config = PRESETS[args.preset]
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
    config = dataclasses.replace(config, **{k: v for k, v in overrides.items() if v is not None})
    if args.no_augment:
        config = dataclasses.replace(config, augment=AugmentConfig(0.0, 0.0, 0.0, 1))
    sizes = {
        k: getattr(args, k)
        for k in (
            "window",
            "d_foot",
            "foot_layers",
            "fusion_layers",
            "heads",
            "mlp_hidden",
            "frame_differences",
        )
    }
    model_config = LLTConfig(**{k: v for k, v in sizes.items() if v is not None})

    sessions, names, errors = load_sessions(args.data)
    for e in errors:
        print(f"llt train: skipping {e}", file=sys.stderr)
    if not sessions:
        raise ValueError(f"no readable sessions in {' '.join(args.data)}")
    train_idx, val_idx = split_by_session(names, args.val_fraction, config.seed)
    train_frames = frames_from_sessions([sessions[i] for i in train_idx], [names[i] for i in train_idx])
    val_frames = (
        frames_from_sessions([sessions[i] for i in val_idx], [names[i] for i in val_idx]) if val_idx else None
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
    )
    if is_main:
        if log_path.exists():
            plot_learning_curves(log_path, out / "learning_curves.png")
        print(json.dumps(result), file=sys.stderr)
        print(f"checkpoint: {os.fspath(out)} (step {result.get('step')}, {result['stopped']})")
    return 0
