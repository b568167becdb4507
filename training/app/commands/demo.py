"""`llt demo`: what `make demo` runs: the whole system on a simulated walk, with a report."""

from __future__ import annotations

import argparse
import pathlib
import time


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = sub.add_parser(
        "demo",
        help="simulate, render, track and embody a walk with the shipped model; writes a report",
        description=(
            "The whole system with no input: simulate a walk with straight stretches and left and right "
            "turns, render the waist camera's RGB-D frames, track the shoe markers with the OpenCV front "
            "end, run the tracker (foot fits -> Lower Limb Transformer -> trunk trajectory -> leg IK) with "
            "the shipped checkpoint, and write DIR/report.html (and report.md) with the video, the velocity "
            "and trajectory plots against the ground truth and the figures next to the paper's. About 3 "
            "minutes on 2 CPU cores."
        ),
    )
    parser.add_argument(
        "--out", type=pathlib.Path, default=pathlib.Path("demo"), help="output folder (default ./demo)"
    )
    parser.add_argument("--seed", type=int, default=0, help="simulator and renderer seed (default 0)")
    parser.add_argument("--workers", type=int, default=2, help="processes that render the frames (default 2)")
    parser.add_argument(
        "--quick", action="store_true", help="a 4.6 s walk instead of 23.5 s (a smoke test of every step)"
    )
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    if args.workers < 1:
        raise ValueError(f"--workers must be at least 1, got {args.workers}")
    from training.app.demo import run_demo

    t0 = time.perf_counter()
    figures = run_demo(args.out, seed=args.seed, workers=args.workers, quick=args.quick)
    for label, key, lat_key in (
        ("vision only", "evaluation_vision", "latency_vision"),
        ("vision + IMU", "evaluation", "latency"),
    ):
        ev, lat = figures[key], figures[lat_key]
        print(f" {label}:")
        for name, c in ev["classes"].items():
            print(
                f"  {name:9s} speed MAE {c['speed_mae_mps']:.3f} m/s, angular MAE {c['angular_mae_radps']:.3f} "
                f"rad/s, angular in tolerance {100 * c['angular_in_tolerance']:.1f} %"
            )
        tr = ev["trajectory"]
        print(
            f"  drift {tr['drift_pct']:.1f} %, heading {tr['heading_drift_deg_per_min']:.2f} deg/min; per-frame "
            f"step {lat['step_ms_p50']:.2f} ms with vision, {lat['step_ms_p50_no_vision']:.2f} ms without"
        )
    print(f"demo done in {time.perf_counter() - t0:.0f} s; report: {(args.out / 'report.html').resolve()}")
    return 0
