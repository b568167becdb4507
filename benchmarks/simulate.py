"""How long one hour of 25 fps simulated sessions takes to generate (target < 60 s on 2 cores).

Generates 60 minutes as 12 five-minute sessions (the `llt simulate` default split), writes them with
`save_session` into a temporary folder, and times each stage: walker (`simulate_motion`), camera
(`observe`), labels + assembly (`build_session` minus `observe`) and writing. Several runs; medians.
The reference is the target of 60 s per hour. Ends with one JSON line {"seconds_per_hour": ...}.

Usage: .venv/bin/python benchmarks/simulate.py [--runs 3] [--minutes 60]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

import llt_jax as L
from training.data import session as ses
from training.sim import observe as cam
from training.sim import simulator as sim

TARGET_SECONDS_PER_HOUR = 60.0


def one_run(minutes: float, seed: int, folder: Path) -> dict[str, float]:
    sessions = max(1, int(np.ceil(minutes / 5.0)))
    times = {"walker": 0.0, "camera": 0.0, "labels_and_assembly": 0.0, "write": 0.0}
    frames = 0
    for i, child in enumerate(np.random.SeedSequence(seed).spawn(sessions)):
        motion_ss, camera_ss = child.spawn(2)
        t0 = time.perf_counter()
        motion = sim.simulate_motion(np.random.default_rng(motion_ss), minutes / sessions, 25.0)
        t1 = time.perf_counter()
        rng = np.random.default_rng(camera_ss)
        template = L.shoe_template(motion.subject["foot_length"], motion.subject["ankle_height"], rng)
        rig = cam.sample_rig(rng)
        cam.observe(motion, template, rig, np.random.default_rng(1))  # timed alone, result discarded
        t2 = time.perf_counter()
        session = ses.build_session(motion, rig, template, rng, source={"seed": seed, "index": i})
        t3 = time.perf_counter()
        ses.save_session(folder / f"s{i:03d}.npz", session)
        t4 = time.perf_counter()
        times["walker"] += t1 - t0
        times["camera"] += t2 - t1
        times["labels_and_assembly"] += (t3 - t2) - (t2 - t1)  # build_session observes once more
        times["write"] += t4 - t3
        frames += motion.T_world_waist.shape[0]
    times["total"] = sum(times.values())  # the camera counted once, as in `llt simulate`
    times["frames"] = frames
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--minutes", type=float, default=60.0)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        one_run(1.0, 999, Path(tmp))  # warm-up: imports, JAX compilation of the label ops
        runs = [one_run(args.minutes, seed, Path(tmp)) for seed in range(args.runs)]
    scale = 60.0 / args.minutes
    print(f"{args.minutes:g} min of 25 fps sessions ({runs[0]['frames']} frames), {args.runs} runs, medians:")
    for stage in ("walker", "camera", "labels_and_assembly", "write", "total"):
        values = [r[stage] * scale for r in runs]
        print(
            f"  {stage:20s} {statistics.median(values):7.2f} s per hour   (runs: {', '.join(f'{v:.2f}' for v in values)})"
        )
    seconds_per_hour = statistics.median(r["total"] * scale for r in runs)
    print(
        f"target {TARGET_SECONDS_PER_HOUR:.0f} s per hour: measured / target = {seconds_per_hour / TARGET_SECONDS_PER_HOUR:.3f}"
    )
    print(json.dumps({"seconds_per_hour": round(seconds_per_hour, 3)}))


if __name__ == "__main__":
    main()
