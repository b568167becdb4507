"""The visibility study: which marker layout and camera mount let a waist camera see the feet.

For every candidate (marker layout x mount x camera) the simulator's camera model (field of view, depth
range, facing, occlusion by both legs with anthropometric radii, and the default noise model's random
losses) observes simulated walks and real motion capture (bandai-walk train clips, never the test split),
and `training.sim.visibility` measures: walking frames with a foot fitted in t and t+1 ("pair"), with a
3-marker fit, standing frames with all six markers seen, the median gap, and on the real clips the share
whose first second calibrates. Prints a table (docs/visibility.md has it) and ends with one JSON line.

    python benchmarks/visibility.py [--clips 40] [--sim-minutes 6] [--quick] [--figure PNG]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import pathlib
import sys

import numpy as np

sys.path[:] = [
    p for p in sys.path if pathlib.Path(p or ".").resolve() != pathlib.Path(__file__).resolve().parent
]

from kinematics import read_bvh  # noqa: E402
from llt_jax import CameraRig, MarkerLayout, shoe_template  # noqa: E402
from training.data.bvh.motion import motion_from_clip  # noqa: E402
from training.data.split import split_of  # noqa: E402
from training.sim import visibility  # noqa: E402
from training.sim.observe import ObservationNoise, observe, sample_rig  # noqa: E402
from training.sim.simulator import simulate_motion  # noqa: E402

SHARED = pathlib.Path(__file__).resolve().parents[2] / "shared" / "data" / "bandai-walk"

# Candidate layouts on the left shoe (x toward the toes as a fraction of the shoe's length from the ankle,
# y toward the outside in metres, height above the sole in metres, outward surface normal).
LAYOUTS = {
    "heel counter (before)": MarkerLayout(
        names=("toe box", "lateral mid-foot", "heel counter"),
        along=(0.55, 0.30, -0.22),
        lateral_m=(0.0, 0.050, 0.0),
        above_sole_m=(0.055, 0.045, 0.075),
        normals=((0.45, 0.0, 0.89), (0.0, 0.71, 0.71), (-0.70, 0.0, 0.71)),
    ),
    "top edges": MarkerLayout(
        names=("medial toe cap", "lateral ball", "medial mid-foot"),
        along=(0.62, 0.42, 0.22),
        lateral_m=(-0.022, 0.043, -0.033),
        above_sole_m=(0.045, 0.045, 0.065),
        normals=((0.35, -0.35, 0.87), (0.0, 0.6, 0.8), (0.0, -0.55, 0.83)),
    ),
    "laces": MarkerLayout(
        names=("toe box", "vamp", "lateral collar"),
        along=(0.55, 0.30, 0.02),
        lateral_m=(0.0, 0.0, 0.04),
        above_sole_m=(0.055, 0.075, 0.085),
        normals=((0.45, 0.0, 0.89), (0.3, 0.0, 0.95), (0.0, 0.8, 0.6)),
    ),
    "forefoot (default)": MarkerLayout(),
}
CAMERAS = {"D435 69x42": (69.0, 42.0), "D455 90x65": (90.0, 65.0)}
MOUNTS = [
    (85.0, 0.18),
    (85.0, 0.25),
    (85.0, 0.30),
    (75.0, 0.30),
    (90.0, 0.30),
    (85.0, 0.35),
]  # pitch down (deg), forward of the hips (m)
BELT_TO_HIPS_M = 0.08  # the hip joints sit about 8 cm behind the belt line: the boom is forward - this


def _motions(clips: int, sim_minutes: float, fps: float):
    sim = [simulate_motion(np.random.default_rng(100 + i), sim_minutes / 4, fps) for i in range(4)]
    paths = sorted(p for p in SHARED.glob("*.bvh") if split_of(p) == "train")
    step = max(1, len(paths) // clips) if clips else 1
    real = [motion_from_clip(read_bvh(p), fps=fps) for p in paths[::step][:clips]]
    return sim, real


def _measure(motions, layout, camera, pitch, forward, seed, noise):
    per, calib = [], []
    for i, m in enumerate(motions):
        rng = np.random.default_rng(seed + i)
        rig = sample_rig(rng, base=CameraRig.from_fov(*camera), pitch_down_deg=pitch, forward=forward)
        template = shoe_template(m.subject["foot_length"], m.subject["ankle_height"], rng, layout=layout)
        obs = observe(m, template, rig, rng, noise, layout=layout)
        per.append(visibility.figures(obs.marker_visible, m.segment))
        calib.append(visibility.standing_calibration_ok(obs.marker_visible, m.fps))
    out = visibility.pooled(per)
    out["calibrates"] = float(np.mean(calib))
    return out


def figure(path: str) -> None:
    """The layouts on a left shoe (top view) and the mounts on a standing body (side view)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Ellipse

    from llt_jax import DEFAULT_MOUNT
    from llt_jax.camera import mount_transform

    fig = Figure(figsize=(11, 4.6))
    FigureCanvasAgg(fig)
    ax, bx = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1, 1.5]})
    L, h = 0.26, 0.09
    ax.add_patch(Ellipse((0.28 * L, 0.0), L, 0.10, fc="0.92", ec="0.4"))
    styles = {"heel counter (before)": ("s", "0.55"), "forefoot (default)": ("o", "tab:red")}
    for name, (marker, colour) in styles.items():
        t = shoe_template(L, h, layout=LAYOUTS[name])[0]
        ax.scatter(t[:, 0], t[:, 1], marker=marker, s=90, c=colour, label=name, zorder=3)
        for k, label in enumerate(LAYOUTS[name].names):
            ax.annotate(label, (t[k, 0], t[k, 1]), xytext=(4, 6), textcoords="offset points", fontsize=7)
    ax.plot([0], [0], "k+", ms=10)
    ax.annotate("ankle joint", (0, 0), xytext=(4, -12), textcoords="offset points", fontsize=7)
    ax.set_aspect("equal")
    ax.set_xlim(-0.1, 0.24)
    ax.set_ylim(-0.09, 0.09)
    ax.set_xlabel("toward the toes (m)")
    ax.set_ylabel("toward the outside of the left shoe (m)")
    ax.set_title("markers on the left shoe, seen from above")
    ax.legend(fontsize=8, loc="lower left")
    # side view: a standing body, hips at 0.95 m; the camera's wide (horizontal) field lies in this plane
    hip, knee, ankle = np.array([0.0, 0.95]), np.array([0.03, 0.5]), np.array([0.0, 0.09])
    bx.plot(*np.stack([hip, knee, ankle]).T, "-", lw=10, c="0.7", solid_capstyle="round")
    bx.plot([-0.06, 0.2], [0.0, 0.0], "-", lw=6, c="0.4")
    bx.plot([-0.5, 1.2], [0, 0], "k-", lw=0.8)
    for (pitch, forward), colour in (
        ((85.0, 0.18), "0.55"),
        ((DEFAULT_MOUNT.pitch_down_deg, DEFAULT_MOUNT.forward_m), "tab:red"),
    ):
        T = mount_transform(pitch, forward)
        c = hip + [forward, 0.0]
        axis = T[:3, 2]
        half = np.deg2rad(
            0.5 * CAMERAS["D455 90x65"][0] if colour != "0.55" else 0.5 * CAMERAS["D435 69x42"][0]
        )
        for sign in (-1, 1):
            a = np.arctan2(axis[2], axis[0]) + sign * half
            d = np.array([np.cos(a), np.sin(a)])
            s = c[1] / max(-d[1], 1e-3)
            bx.plot([c[0], c[0] + s * d[0]], [c[1], c[1] + s * d[1]], "--", c=colour, lw=1)
        bx.plot([hip[0] + 0.08, c[0]], [c[1], c[1]], "-", c=colour, lw=3)
        bx.plot(*c, "s", c=colour, ms=9)
        bx.annotate(
            f"{forward:.2f} m, {pitch:.0f} deg", c, xytext=(6, 8), textcoords="offset points", fontsize=8
        )
    bx.set_aspect("equal")
    bx.set_xlim(-0.5, 1.2)
    bx.set_ylim(-0.05, 1.1)
    bx.set_xlabel("forward of the hip joints (m)")
    bx.set_title("the mount: before (grey, D435) and the default (red, D455)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--clips", type=int, default=40, help="bandai-walk train clips (default 40)")
    parser.add_argument("--sim-minutes", type=float, default=6.0, help="simulated minutes (4 walkers)")
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--quick", action="store_true", help="10 clips, 2 simulated minutes")
    parser.add_argument("--figure", help="also draw the layouts and mounts to this PNG")
    args = parser.parse_args()
    if args.figure:
        figure(args.figure)
    if args.quick:
        args.clips, args.sim_minutes = 10, 2.0
    if not SHARED.is_dir():
        print(f"needs {SHARED} (the bandai-walk clips)", file=sys.stderr)
        return 2
    sim, real = _motions(args.clips, args.sim_minutes, args.fps)
    noise = ObservationNoise()
    rows = []
    header = f"{'layout':22s} {'camera':11s} {'mount':10s} {'boom':>5s} | {'sim pair':>8s} {'3-mk':>5s} {'stand6':>6s} | {'real pair':>9s} {'3-mk':>5s} {'stand6':>6s} {'calib':>5s} {'gap':>4s}"
    print(header)
    print("-" * len(header))
    for (lname, layout), (cname, camera), (pitch, forward) in itertools.product(
        LAYOUTS.items(), CAMERAS.items(), MOUNTS
    ):
        s = _measure(sim, layout, camera, pitch, forward, 7, noise)
        r = _measure(real, layout, camera, pitch, forward, 11, noise)
        row = {
            "layout": lname,
            "camera": cname,
            "pitch_down_deg": pitch,
            "forward_m": forward,
            "boom_m": round(forward - BELT_TO_HIPS_M, 3),
            "sim": s,
            "real": r,
        }
        rows.append(row)
        print(
            f"{lname:22s} {cname:11s} {pitch:3.0f}/{forward:.2f}  {forward - BELT_TO_HIPS_M:5.2f} | "
            f"{s['pair']:8.1%} {s['three']:5.0%} {s['stand_all_six']:6.0%} | {r['pair']:9.1%} {r['three']:5.0%} "
            f"{r['stand_all_six']:6.0%} {r['calibrates']:5.0%} {r['gap_median_frames']:4.1f}",
            flush=True,
        )
    best = max(rows, key=lambda x: x["real"]["pair"] + x["real"]["three"])
    print(
        f"\nbest on the real clips: {best['layout']}, {best['camera']}, {best['pitch_down_deg']:g} deg / "
        f"{best['forward_m']:g} m ({best['real']['walking_frames']} walking frames, "
        f"{len(real)} clips; {len(sim)} simulated walkers)"
    )
    print(json.dumps({"rows": rows, "fps": args.fps, "clips": len(real), "noise": dataclasses.asdict(noise)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
