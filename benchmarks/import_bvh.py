"""Seconds to import every shared bandai-walk clip into session files (target: under 60 s on 2 cores).

Runs `training.data.bvh.batch.import_files` (what `llt import-bvh` runs) over ../shared/data/bandai-walk into a
temporary folder, several times, and prints the median; then one pass timed phase by phase (parse, FK and
motion, camera and session, save) and one run with two worker processes. The last line is the JSON
`{"seconds": median of the default single-process runs, "clips": clips imported}`.

    .venv/bin/python benchmarks/import_bvh.py [--runs 2] [--data ../shared/data/bandai-walk]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys
import tempfile
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
TARGET_S = 60.0


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--data", default=str(REPO.parent / "shared" / "data" / "bandai-walk"))
    parser.add_argument("--runs", type=int, default=2, help="timed runs of the whole import (default: 2)")
    parser.add_argument("--no-phases", action="store_true", help="skip the per-phase pass")
    parser.add_argument("--no-workers", action="store_true", help="skip the two-process run")
    args = parser.parse_args()

    sys.path.insert(0, str(REPO))
    from training.data.bvh.batch import collect_bvh_files, import_files

    data = pathlib.Path(args.data)
    if not data.is_dir():
        print(f"benchmark needs the shared clips: {data} not found", file=sys.stderr)
        return 2
    files = collect_bvh_files([data])
    print(f"{len(files)} BVH files in {data}")

    seconds, clips = [], 0
    for run in range(args.runs):
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            report = import_files(files, out, progress=False)
            seconds.append(time.perf_counter() - t0)
        clips = len(report.imported)
        note = " (includes the label function's first compiles)" if run == 0 else ""
        print(f"run {run + 1}: {seconds[-1]:.1f} s for {clips} clips, {len(report.skipped)} skipped{note}")
    median = statistics.median(seconds)
    summary = report.summary()
    print(f"median {median:.1f} s = {median / max(clips, 1) * 1000:.0f} ms per clip; target {TARGET_S:.0f} s "
          f"(ratio to target {median / TARGET_S:.2f})")  # fmt: skip
    print(
        f"imported {summary['minutes']:.2f} min: "
        + ", ".join(f"{k} {v:.2f} min" for k, v in summary["minutes_per_class"].items())
    )

    if not args.no_phases:
        _phases(files)
    if not args.no_workers:
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            two = import_files(files, out, progress=False, workers=2)
            print(f"two worker processes: {time.perf_counter() - t0:.1f} s for {len(two.imported)} clips")
    print(json.dumps({"seconds": round(median, 2), "clips": clips}))
    return 0


def _phases(files) -> None:
    from kinematics import read_bvh
    from llt_jax import shoe_template
    from training.data.bvh.batch import clip_seed
    from training.data.bvh.motion import motion_from_clip
    from training.data.session import build_session, save_session
    from training.sim.observe import sample_rig

    totals = {"parse": 0.0, "fk + motion": 0.0, "camera + session": 0.0, "save": 0.0}
    with tempfile.TemporaryDirectory() as out:
        for f in files:
            t0 = time.perf_counter()
            clip = read_bvh(f)
            t1 = time.perf_counter()
            motion = motion_from_clip(clip)
            t2 = time.perf_counter()
            rng = clip_seed(0, f.name)
            rig = sample_rig(rng)
            template = shoe_template(motion.subject["foot_length"], motion.subject["ankle_height"], rng=rng)
            session = build_session(motion, rig, template, rng, source=motion.source)
            t3 = time.perf_counter()
            save_session(pathlib.Path(out) / f"{f.stem}.npz", session)
            t4 = time.perf_counter()
            for key, dt in zip(totals, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
                totals[key] += dt
    print(
        "phases (one pass, label function already compiled): "
        + ", ".join(f"{k} {v:.1f} s" for k, v in totals.items())
    )


if __name__ == "__main__":
    sys.exit(main())
