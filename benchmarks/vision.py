"""Speed and accuracy of the vision front end: frames per second at 640x480 with six markers.

What is timed: `llt_jax.vision.track_frame` on frames already in memory (colour + aligned depth, as a
camera delivers them), i.e. the whole front end from pixels to `markers` / `marker_visible`: the coarse
HSV search, per-region HSV conversion and thresholds, morphology, connected components, blob depth,
back-projection and assignment. Reading PNG files is not (a camera does not decode them); it is timed
separately, as is the rigid fit (`fit_feet`) after the tracker. Reference in the same run: one full-frame
HSV conversion + one threshold + connected components (what a naive tracker does six times).

Recordings: rendered here from simulator sessions (`training.sim.simulator.simulate_session`) unless given
with --recordings (rendered by `llt render`, which stores the ground truth). Accuracy is scored against
the renderer's ground truth: marker 3D error (markers 0.4-1.2 m away), identity, markers reported while
absent; foot-pose error after the rigid fit with the session's template.

Ends with one JSON line: {"fps": ..., "marker_err_mm_p50": ..., "marker_err_mm_p95": ...}.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

# benchmarks/kinematics.py would shadow the kinematics package: keep this folder off the path.
sys.path = [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from llt_jax import vision  # noqa: E402
from llt_jax.recording import open_recording  # noqa: E402


def _render(seconds: float, seed: int, out: str) -> str:
    from llt_jax.recording import RecordingWriter
    from training.data.simulated import simulate_session
    from training.sim.render import RenderConfig, ground_truth, render_frames

    session = simulate_session(seed, seconds / 60.0 + 0.01, fps=25.0)
    n = int(seconds * 25)
    session = {k: (v[:n] if k not in ("template", "intrinsics", "image_size", "depth_range", "T_waist_camera")
                   and np.ndim(v) and np.shape(v)[0] == len(session["timestamps"]) else v)
               for k, v in session.items()}  # fmt: skip
    pixels, disc = [], []
    with RecordingWriter(out, session["intrinsics"], tuple(int(v) for v in session["image_size"])) as w:
        for i, fr in enumerate(render_frames(session, RenderConfig(seed=seed))):
            w.add(fr.colour, fr.depth, session["timestamps"][i], session["floor_normal_camera"][i])
            pixels.append(fr.marker_pixels)
            disc.append(fr.marker_disc_pixels)
        gt = ground_truth(session, np.stack(pixels), np.stack(disc), RenderConfig(seed=seed))
        gt.update({f"session.{k}": v for k, v in session.items()})
        w.close(gt)
    return out


def _naive(frame) -> None:
    hsv = cv2.cvtColor(frame.colour, cv2.COLOR_RGB2HSV)
    mask = cv2.inRange(hsv, (0, 110, 40), (9, 255, 255))
    cv2.connectedComponentsWithStats(mask)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--recordings", nargs="*", default=None, help="rendered recordings (default: render two)"
    )
    parser.add_argument("--seconds", type=float, default=6.0, help="seconds per rendered recording")
    parser.add_argument("--runs", type=int, default=5, help="timing runs (the median is reported)")
    args = parser.parse_args(argv)

    recordings = args.recordings
    if not recordings:
        import atexit
        import shutil
        import tempfile

        tmp = tempfile.mkdtemp(prefix="llt-vision-bench-")
        atexit.register(shutil.rmtree, tmp, True)
        recordings = []
        for seed in (101, 102):
            t0 = time.perf_counter()
            recordings.append(_render(args.seconds, seed, f"{tmp}/sim{seed}"))
            print(f"rendered {recordings[-1]} in {time.perf_counter() - t0:.0f} s", file=sys.stderr)

    all_m, all_v, all_gm, all_gv, all_gp, fits = [], [], [], [], [], []
    fps_runs, naive_runs, read_runs = [], [], []
    for path in recordings:
        t0 = time.perf_counter()
        src = open_recording(path)
        frames = list(src)
        read_runs.append(len(frames) / (time.perf_counter() - t0))
        gt = src.ground_truth
        template = gt["session.template"]
        if frames[0].colour.shape[:2] != (480, 640):
            print(f"note: {path} is {frames[0].colour.shape[1]}x{frames[0].colour.shape[0]}", file=sys.stderr)
        for _ in range(args.runs):
            state = vision.DetectorState.initial()
            out = []
            t0 = time.perf_counter()
            for f in frames:
                det, state = vision.track_frame(f, state, template=template)
                out.append(det)
            fps_runs.append(len(frames) / (time.perf_counter() - t0))
            t0 = time.perf_counter()
            for f in frames:
                _naive(f)
            naive_runs.append(len(frames) / (time.perf_counter() - t0))
        markers = np.stack([d.markers for d in out])
        visible = np.stack([d.marker_visible for d in out])
        all_m.append(markers)
        all_v.append(visible)
        all_gm.append(gt["markers"])
        all_gv.append(gt["marker_visible"])
        all_gp.append(gt["marker_pixels"])
        normals = np.stack([d.floor_normal_camera for d in out])  # the normals the front end used
        fits.append((markers, visible, template, normals, gt["T_camera_foot"]))
        s = vision.score_markers(markers, visible, gt["markers"], gt["marker_visible"], gt["marker_pixels"])
        print(f"{path}: {len(frames)} frames; {s}")

    m, v = np.concatenate(all_m), np.concatenate(all_v)
    score = vision.score_markers(m, v, np.concatenate(all_gm), np.concatenate(all_gv), np.concatenate(all_gp))
    fps = statistics.median(fps_runs)
    naive = statistics.median(naive_runs)
    print(
        f"front end: {fps:.0f} fps median of {len(fps_runs)} runs (min {min(fps_runs):.0f}, max {max(fps_runs):.0f})"
    )
    print(
        f"reference (ONE full-frame HSV + threshold + components): {naive:.0f} fps; x6 would be {naive / 6:.0f} fps"
    )
    print(f"reading the recordings from disk (PNG decode): {statistics.median(read_runs):.0f} fps")
    print(
        f"markers 0.4-1.2 m: error p50 {score.err_mm_p50:.2f} mm, p95 {score.err_mm_p95:.2f} mm over "
        f"{score.err_count} detections; right identity {score.correct_identity:.3%}; reported while absent "
        f"{score.reported_absent:.3%} of marker-frames, {score.frames_reported_absent:.3%} of frames; recall "
        f"{score.recall:.1%}"
    )
    for kinds, name in (
        ((1, 2), "all fits"),
        ((2,), "3D fits (3 markers)"),
        ((1,), "planar fits (2 markers)"),
    ):
        poses = [vision.foot_pose_errors(*f, fit_kinds=kinds) for f in fits]
        weights = [max(p.frames, 1) for p in poses]
        rot = (
            float(np.nanmean([p.rotation_deg_p50 for p in poses]))
            if len(poses) == 1
            else float(np.average(np.nan_to_num([p.rotation_deg_p50 for p in poses]), weights=weights))
        )
        tra = float(np.average(np.nan_to_num([p.translation_mm_p50 for p in poses]), weights=weights))
        n = sum(p.frames for p in poses)
        if n == 0:
            print(f"foot pose after fit_feet, session template, {name}: no foot-frames")
            continue
        print(f"foot pose after fit_feet, session template, {name}: rotation p50 {rot:.2f} deg, "
              f"translation p50 {tra:.1f} mm ({n} foot-frames)")  # fmt: skip
    print(json.dumps({"fps": round(fps, 1), "marker_err_mm_p50": round(score.err_mm_p50, 3),
                      "marker_err_mm_p95": round(score.err_mm_p95, 3)}))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
