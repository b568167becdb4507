"""`llt demo`: what `make demo` runs.

For now (issue 2 and the simulator of issue 3): simulate a short walk seen by the waist camera, fit
both feet in every frame with the jitted rigid fit, and report how well the fitted foot poses match the
simulator's ground truth. The end-to-end tracker demo (issue 8) will grow this command.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import time


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = sub.add_parser(
        "demo",
        help="simulate a short walk and fit the feet from the shoe markers (prints what it did)",
        description=(
            "Simulate a walk observed by the waist camera, fit each foot's pose from the markers on its "
            "shoe (3 markers: 3D fit; 2 markers: planar fit; fewer: invisible) and compare with the "
            "simulator's ground truth."
        ),
    )
    parser.add_argument(
        "--seconds", type=float, default=60.0, help="length of the simulated walk (default 60)"
    )
    parser.add_argument("--seed", type=int, default=0, help="simulator seed (default 0)")
    parser.add_argument(
        "--out", type=pathlib.Path, default=None, help="also write the figures as DIR/demo.json"
    )
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    if args.seconds <= 0:
        raise ValueError(f"--seconds must be positive, got {args.seconds}")
    import jax
    import numpy as np

    import llt_jax as L
    from training.simulator import simulate_session

    t0 = time.perf_counter()
    s = simulate_session(args.seed, args.seconds / 60.0)
    T = len(s["timestamps"])
    print(
        f"simulated {T} frames ({T / float(s['fps']):.0f} s at {float(s['fps']):g} fps), seed {args.seed}, "
        f"in {time.perf_counter() - t0:.1f} s"
    )
    seen = s["marker_visible"].sum(-1)
    for f, name in enumerate(("left", "right")):
        print(
            f"  {name} shoe: 3 markers seen in {np.mean(seen[:, f] == 3):5.1%} of frames, "
            f"2 in {np.mean(seen[:, f] == 2):5.1%}, fewer in {np.mean(seen[:, f] < 2):5.1%}"
        )

    fit_args = (s["markers"], s["marker_visible"], s["template"], s["floor_normal_camera"])
    t0 = time.perf_counter()
    fit = jax.block_until_ready(L.fit_feet(*fit_args))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    fit = jax.block_until_ready(L.fit_feet(*fit_args))
    run_s = time.perf_counter() - t0
    print(
        f"fitted {2 * T} feet with llt_jax.fit_feet in {run_s * 1e3:.1f} ms "
        f"({2 * T / run_s:,.0f} fits/s; first call {compile_s:.1f} s with compilation)"
    )

    # Ground truth: T_camera_foot = (T_world_waist T_waist_camera)^-1 T_world_foot.
    T_world_camera = s["T_world_waist"].astype(np.float64) @ s["T_waist_camera"].astype(np.float64)
    T_camera_foot = np.linalg.inv(T_world_camera)[:, None] @ s["T_world_foot"].astype(np.float64)
    kind = np.asarray(fit.fit_kind)
    R_err = np.degrees(
        np.asarray(L.rotation_between(np.asarray(fit.R_camera_foot, np.float64), T_camera_foot[..., :3, :3]))
    )
    t_err = 1e3 * np.linalg.norm(
        np.asarray(fit.t_camera_foot, np.float64) - T_camera_foot[..., :3, 3], axis=-1
    )
    figures: dict[str, object] = {"frames": T, "fits_per_s": 2 * T / run_s}
    for k, label in ((2, "3D fit (3 markers)"), (1, "planar fit (2 markers)")):
        m = kind == k
        share = float(m.mean())
        if m.any():
            print(
                f"  {label:24s} {share:5.1%} of feet: median error {np.median(R_err[m]):.2f} deg, "
                f"{np.median(t_err[m]):.1f} mm"
            )
            figures[f"kind{k}"] = {
                "share": share,
                "rot_err_deg_p50": float(np.median(R_err[m])),
                "trans_err_mm_p50": float(np.median(t_err[m])),
            }
        else:
            print(f"  {label:24s} {share:5.1%} of feet")
    print(
        f"  invisible                {np.mean(kind == 0):5.1%} of feet (fewer than 2 markers, or an implausible set)"
    )
    features, visible = L.features_from_fit(fit, s["floor_normal_camera"])
    print(
        f"features for the Lower Limb Transformer: {tuple(features.shape)} (translation + 6D rotation per foot), "
        f"visible {tuple(visible.shape)}"
    )
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        tmp = args.out / "demo.json.tmp"
        tmp.write_text(json.dumps(figures, indent=2))
        os.replace(tmp, args.out / "demo.json")
        print(f"wrote {args.out / 'demo.json'}")
    return 0
