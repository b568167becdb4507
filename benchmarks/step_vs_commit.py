"""The per-frame step of this tree against another checkout's (an older commit), interleaved in one run.

    git worktree add /tmp/llt-old <commit>
    .venv/bin/python benchmarks/step_vs_commit.py --against /tmp/llt-old [--rounds 5] [--frames 1500]

Each round runs one child process per tree, alternately (this tree, the other, ...), each importing its
tree's `llt_jax` (PYTHONPATH) and streaming the same simulated session through
`StreamingTracker.push_markers` (the jitted step and the output fetched to the host, as a live loop does),
vision only and with IMU fusion, after a warm-up that compiles. A child prints the median milliseconds
per frame. The figures are the medians over the rounds and the ratio this / other; the last line is one
JSON object of them.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys

HERE = pathlib.Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, time
import jax, numpy as np
import llt_jax as L
from training.data.simulated import simulate_session
frames = int(sys.argv[1])
s = simulate_session(3, frames / 25.0 / 60.0 + 0.05)
out = {}
for imu in (False, True):
    model = L.load_model(imu=imu)
    tracker = L.make_tracker(s["template"], s["T_waist_camera"], fps=float(s["fps"]), model=model,
                             T_camera_imu=s["T_camera_imu"] if imu else None)
    m, v, n, t = (s[k] for k in ("markers", "marker_visible", "floor_normal_camera", "timestamps"))
    parts = None
    if imu:
        k = np.searchsorted(s["imu_time"], t, side="right")
        parts = [(s["imu_time"][a:b], s["gyro"][a:b], s["accel"][a:b]) for a, b in zip(np.r_[0, k[:-1]], k)]
    stream = L.StreamingTracker(tracker)
    for i in range(50):  # compile and warm
        jax.device_get(stream.push_markers(m[i], v[i], n[i], t[i], imu=parts[i] if imu else None))
    ms = []
    for i in range(50, min(frames, len(t))):
        a = time.perf_counter()
        jax.device_get(stream.push_markers(m[i], v[i], n[i], t[i], imu=parts[i] if imu else None))
        ms.append(1e3 * (time.perf_counter() - a))
    out["imu" if imu else "vision"] = float(np.median(ms))
print(json.dumps(out))
"""


def run_child(tree: pathlib.Path, frames: int) -> dict[str, float]:
    env = {**os.environ, "PYTHONPATH": str(tree), "LLT_JAX_CACHE": "0"}
    done = subprocess.run(
        [sys.executable, "-c", CHILD, str(frames)],
        env=env,
        cwd=tree,
        capture_output=True,
        text=True,
        check=False,
    )
    if done.returncode != 0:
        raise SystemExit(f"the child for {tree} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--against", required=True, type=pathlib.Path, help="the other checkout (a folder)")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--frames", type=int, default=1500, help="frames streamed per child and tracker")
    args = parser.parse_args()
    other = args.against.expanduser().resolve()
    if not (other / "llt_jax" / "__init__.py").is_file():
        raise SystemExit(f"--against {other}: not a checkout of this project (no llt_jax/__init__.py)")
    rounds: dict[str, list[dict[str, float]]] = {"this": [], "other": []}
    for r in range(args.rounds):
        for name, tree in (
            (("this", HERE), ("other", other)) if r % 2 == 0 else (("other", other), ("this", HERE))
        ):
            rounds[name].append(run_child(tree, args.frames))
        print(f"round {r + 1}: this {rounds['this'][-1]}, other {rounds['other'][-1]}", flush=True)
    med = lambda name, key: float(sorted(x[key] for x in rounds[name])[len(rounds[name]) // 2])
    figures = {}
    for key in ("vision", "imu"):
        figures[f"step_ms_{key}_this"] = med("this", key)
        figures[f"step_ms_{key}_other"] = med("other", key)
        figures[f"ratio_{key}"] = figures[f"step_ms_{key}_this"] / figures[f"step_ms_{key}_other"]
    print(
        f"per-frame step, median of {args.rounds} rounds: vision {figures['step_ms_vision_this']:.3f} ms against "
        f"{figures['step_ms_vision_other']:.3f} ms ({figures['ratio_vision']:.3f}x); with IMU "
        f"{figures['step_ms_imu_this']:.3f} against {figures['step_ms_imu_other']:.3f} ms ({figures['ratio_imu']:.3f}x)"
    )
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
