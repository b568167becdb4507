"""`llt demo`: the whole system on a simulated walk, from rendered RGB-D frames to the avatar, with a report.

Steps (each timed): simulate a scripted walk (2 s standing still, then stand, straight, left turn, straight,
right turn, straight, stand; `training.sim.commands.DEMO_PLAN`) with the camera's D435i IMU, render the waist
camera's RGB-D frames (two processes), track the markers with the OpenCV front end, run the tracker (rigid
fits -> LLT -> integrated trunk -> leg IK) twice, from vision only (the default model) and with IMU fusion
(the IMU model), measure the per-frame step latency of both, and write the video (of the fused run),
plots and `report.html` / `report.md` with both columns next to the paper's figures.
"""

from __future__ import annotations

import concurrent.futures
import html
import multiprocessing
import pathlib
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from kinematics import atomic_path, atomic_write
from training.app import track as track_mod


def _render_part(session: dict, seed: int) -> dict[str, np.ndarray]:
    from training.sim.render import RenderConfig, render_session

    r = render_session(session, RenderConfig(seed=seed))
    gt = r["ground_truth"]
    return {
        "colour": r["colour"],
        "depth": r["depth"],
        "pixels": gt["marker_pixels"],
        "disc": gt["marker_disc_pixels"],
    }


def render_parallel(
    session: Mapping[str, np.ndarray], seed: int = 0, workers: int = 2
) -> dict[str, np.ndarray]:
    """Render the session's frames in `workers` processes, contiguous parts with the same seed: the same
    floor, shoes and clothes in every part; the noise sequence and the lighting schedule restart where a
    part begins (a demo, not training data)."""
    from training.sim.render import session_window

    t = np.asarray(session["timestamps"], np.float64)
    duration = t[-1] - t[0] + 1.0 / float(session["fps"])
    bounds = np.linspace(0.0, duration, workers + 1)
    parts = [session_window(dict(session), b, e - b) for b, e in zip(bounds[:-1], bounds[1:], strict=True)]
    if workers == 1:
        results = [_render_part(parts[0], seed)]
    else:
        ctx = multiprocessing.get_context("spawn")  # JAX is initialised here: never fork it
        with concurrent.futures.ProcessPoolExecutor(workers, mp_context=ctx) as pool:
            results = list(pool.map(_render_part, parts, [seed] * workers))
    return {k: np.concatenate([r[k] for r in results]) for k in results[0]}


def frame_latency(stream, frames, steps: int | None = None, warmup: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Time `steps` frames (default: each once) through `vision.track_frame` and then `stream.push_markers`
    (the jitted step and the transfer of its output), looping over `frames` with increasing timestamps.
    The first `warmup` frames (compilation) are not timed. Returns (vision ms, step ms) per timed frame."""
    import jax

    from llt_jax import vision

    steps = len(frames) - warmup if steps is None else steps
    period = frames[-1].timestamp - frames[0].timestamp + 1.0 / 25.0
    template = np.asarray(stream.tracker.template)
    vision_ms, step_ms = np.empty(steps), np.empty(steps)
    for i in range(warmup + steps):
        frame = frames[i % len(frames)]
        a = time.perf_counter()
        det, stream.vision_state = vision.track_frame(
            frame, stream.vision_state, stream.vision_config, template
        )
        b = time.perf_counter()
        ts = frame.timestamp + period * (i // len(frames))
        fresh = i < len(frames) and stream.tracker.imu  # later loops: no fresh samples
        imu = getattr(frame, "imu", None) if fresh else None
        jax.device_get(
            stream.push_markers(det.markers, det.marker_visible, det.floor_normal_camera, ts, imu=imu)
        )
        c = time.perf_counter()
        if i >= warmup:
            vision_ms[i - warmup], step_ms[i - warmup] = 1e3 * (b - a), 1e3 * (c - b)
    return vision_ms, step_ms


def live_latency(tracker, frames, warmup: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(vision ms, step ms) per frame of `frames` (RGB-D `Frame`s) through the live runtime
    (`llt_jax.live.LiveRun`, the tracker compiled before the first frame), less the first `warmup`."""
    from llt_jax import live

    with live.LiveRun(frames, tracker) as run:
        run.run()
    return np.asarray(run.vision_ms[warmup:]), np.asarray(run.step_ms[warmup:])


def run_demo(
    out_dir: pathlib.Path, seed: int = 0, progress: bool = True, workers: int = 2, quick: bool = False
) -> dict[str, Any]:
    """Run every step and write the report; returns the figures (also in DIR/demo.json). `quick`: the
    short plan (a 4.6 s smoke test) instead of the 23.5 s demo walk."""

    import llt_jax as L
    from llt_jax import vision
    from llt_jax.recording import ArraySource
    from training.data.simulated import simulate_session
    from training.sim.commands import DEMO_PLAN, QUICK_PLAN
    from training.sim.render import RenderConfig, ground_truth

    out_dir.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    say = print if progress else (lambda *a, **k: None)

    t0 = time.perf_counter()
    session = simulate_session(seed, 1.0, plan=QUICK_PLAN if quick else DEMO_PLAN, standing_start=2.0)
    n, fps = len(session["timestamps"]), float(session["fps"])
    timings["simulate"] = time.perf_counter() - t0
    say(f"[1/5] simulated a {n / fps:.1f} s walk ({n} frames at {fps:g} fps) in {timings['simulate']:.1f} s")

    t0 = time.perf_counter()
    frames = render_parallel(session, seed, workers)
    timings["render"] = time.perf_counter() - t0
    say(f"[2/5] rendered {n} RGB-D frames 640x480 in {timings['render']:.1f} s ({workers} processes)")

    t0 = time.perf_counter()
    source = ArraySource(
        frames["colour"],
        frames["depth"],
        session["timestamps"],
        session["intrinsics"],
        floor_normal_camera=session["floor_normal_camera"],
        imu_time=session["imu_time"],
        gyro=session["gyro"],
        accel=session["accel"],
        T_camera_imu=session["T_camera_imu"],
    )
    template, template_note = None, ""
    tracked = vision.track_recording(iter(source), vision.DetectorConfig())
    stand = int(2.5 * fps)
    try:
        template = vision.standing_template(
            tracked.markers[:stand], tracked.marker_visible[:stand], tracked.floor_normal_camera[:stand]
        )
        template_note = "standing calibration over the first 2.5 s"
    except ValueError as err:
        template = np.asarray(session["template"], np.float32)
        template_note = (
            f"the shoe's measured template (standing calibration impossible with this mount: {err})"
        )
    timings["vision"] = time.perf_counter() - t0
    gt = ground_truth(session, frames["pixels"], frames["disc"], RenderConfig(seed=seed))
    score = vision.score_markers(
        tracked.markers, tracked.marker_visible, gt["markers"], gt["marker_visible"], gt["marker_pixels"]
    )
    say(
        f"[3/5] tracked the markers in {timings['vision']:.1f} s ({n / timings['vision']:.0f} frames/s): "
        f"error p50 {score.err_mm_p50:.1f} mm, identity {score.correct_identity:.2%}; template: {template_note}"
    )

    tracked_session = dict(session)
    tracked_session.update(
        markers=tracked.markers,
        marker_visible=tracked.marker_visible,
        floor_normal_camera=tracked.floor_normal_camera,
        template=template,
    )
    runs: dict[str, Any] = {}
    for name, imu in (("vision", False), ("imu", True)):
        model = L.load_model(imu=imu)
        t0 = time.perf_counter()
        tracker, result = track_mod.track_session(tracked_session, model, imu=imu)
        timings[f"tracker_{name}"] = time.perf_counter() - t0
        report = track_mod.evaluation(tracked_session, result, imu=imu)
        # per-frame latency of the streaming step, with and without the vision front end, as `llt live`
        # runs it (the live runtime over the first frames; the first 10 are not counted)
        vision_ms, step_ms = live_latency(tracker, list(source)[: min(150, n)], warmup=10)
        latency = {
            "step_ms_p50_no_vision": float(np.median(step_ms)),
            "vision_ms_p50": float(np.median(vision_ms)),
            "step_ms_p50": float(np.median(np.add(step_ms, vision_ms))),
            "step_ms_p99": float(np.percentile(np.add(step_ms, vision_ms), 99)),
        }
        runs[name] = (tracker, result, report, latency)
    say(
        f"[4/5] ran the tracker over {n} frames from vision only in {timings['tracker_vision']:.1f} s and with "
        f"IMU fusion in {timings['tracker_imu']:.1f} s (batch version, compilation included)"
    )
    tracker, result, report, latency = runs["imu"]

    t0 = time.perf_counter()
    written = track_mod.write_track(
        out_dir,
        tracked_session,
        tracker,
        result,
        source="demo",
        colour_frames=iter(frames["colour"]),
        progress=progress,
    )
    timings["outputs"] = time.perf_counter() - t0
    keyframes = _keyframes(written["video"], out_dir / "keyframes.png", session["segment"])
    say(f"[5/5] wrote the video, avatar, plots in {timings['outputs']:.1f} s")

    figures = {
        "evaluation": report,
        "evaluation_vision": runs["vision"][2],
        "latency_vision": runs["vision"][3],
        "vision": score._asdict(),
        "template": template_note,
        "latency": latency,
        "timings_s": timings,
        "feet_seen": [float(v) for v in np.mean(result["fit_kind"] > 0, axis=0)],
        "imu_samples": int(len(session["imu_time"])),
        "frames": n,
        "seconds": n / fps,
        "seed": seed,
        "plan": ", ".join(f"{name} {sec:g} s" for name, sec, _, _ in (QUICK_PLAN if quick else DEMO_PLAN)),
    }
    track_mod.write_json(out_dir / "demo.json", figures)
    files = {k: p.name if p.parent == out_dir else str(p.relative_to(out_dir)) for k, p in written.items()}
    files["keyframes"] = keyframes.name
    _write_report(out_dir, figures, files)
    return figures


def _keyframes(video: pathlib.Path, path: pathlib.Path, segment: np.ndarray) -> pathlib.Path:
    """Four frames of the video (standing, straight, turning left, turning right) stacked, half size."""
    import cv2

    picks = []
    for cls in (0, 1, 2, 3):
        idx = np.flatnonzero(np.asarray(segment) == cls)
        if len(idx):
            picks.append(int(idx[len(idx) // 2]))
    cap = cv2.VideoCapture(str(video))
    rows = []
    for i in picks:
        cap.set(cv2.CAP_PROP_POS_FRAMES, i)
        ok, img = cap.read()
        if ok:
            rows.append(cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2), interpolation=cv2.INTER_AREA))
    cap.release()
    if rows:
        with atomic_path(path) as tmp:
            if not cv2.imwrite(str(tmp), np.concatenate(rows, 0)):
                raise OSError(f"{path}: OpenCV could not write the image")
    return path


def _fmt(v: Any, pct: bool = False) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "n/a"
    return f"{100 * v:.1f} %" if pct else f"{v:.3f}"


def _write_report(out_dir: pathlib.Path, figures: dict[str, Any], files: dict[str, str]) -> None:
    ev = figures["evaluation"]
    ev_vision = figures["evaluation_vision"]
    paper = ev["paper"]
    rows = []
    for name in ("straight", "left", "right"):
        c, v = ev["classes"][name], ev_vision["classes"][name]
        p = paper[name]
        pair = lambda key, pct=False, c=c, v=v: f"{_fmt(v[key], pct)} / **{_fmt(c[key], pct)}**"
        rows.append(
            [
                name,
                str(c["frames"]),
                f"{pair('speed_mae_mps')} ({paper['speed_mae_mps']})",
                f"{pair('angular_mae_radps')} ({paper['angular_mae_radps']})",
                f"{pair('linear_in_tolerance', True)} of {c['linear_frames']} ({100 * p['linear_in_tolerance']:.1f} %)",
                f"{pair('angular_in_tolerance', True)} of {c['angular_frames']} ({100 * p['angular_in_tolerance']:.2f} %)",
            ]
        )
    head = [
        "class",
        "frames",
        "speed MAE m/s (paper)",
        "angular MAE rad/s (paper)",
        "linear in tolerance (paper)",
        "angular in tolerance (paper)",
    ]
    trajectory = [
        f"- {label}: ATE {t['ate_m']:.2f} m, RTE over 10 s {_fmt(t['rte_10s_m'])} m, end-point drift "
        f"{t['drift_pct']:.1f} % of {t['distance_m']:.1f} m walked, heading drift "
        f"{t['heading_drift_deg_per_min']:.2f} degrees per minute."
        for label, t in (
            ("Vision only", ev_vision["trajectory"]),
            ("Vision + IMU", ev["trajectory"]),
        )
    ]
    lat_vision = figures["latency_vision"]
    vis = figures["vision"]
    lat = figures["latency"]
    t = figures["timings_s"]
    lines = [
        "# llt-jax demo report",
        "",
        f"A simulated {figures['seconds']:.1f} s walk (seed {figures['seed']}: {figures['plan']}) rendered as the waist camera's 640x480 RGB-D frames, tracked by the OpenCV front "
        "end, then fitted feet -> the shipped Lower Limb Transformer -> integrated trunk path -> leg IK, twice: "
        "from vision only (the default model) and with the camera's simulated D435i IMU fused "
        f"({figures['imu_samples']} samples: gravity, the gyro's heading and the IMU model). "
        f"Labels: {ev['label_heading']} heading. Marker template: {figures['template']}.",
        "",
        f"Video: [{files['video']}]({files['video']}) (camera view with markers and foot axes | avatar | dashboard); "
        f"avatar animation: [{files['bvh']}]({files['bvh']}); per-frame output: [{files['track']}]({files['track']}).",
        "",
        f"![key frames]({files['keyframes']})",
        "",
        "## Figures against the paper (in brackets): vision only / **vision + IMU**",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
        *("| " + " | ".join(r) + " |" for r in rows),
        "",
        "Trajectory:",
        "",
        *trajectory,
        "",
        f"Feet seen (left, right): {100 * figures['feet_seen'][0]:.0f} %, "
        f"{100 * figures['feet_seen'][1]:.0f} % of frames. The plots and the video show the vision + IMU run.",
        "",
        *(f"![{k}]({v})" for k, v in files.items() if k.startswith("plot")),
        "",
        "## Vision front end (against the renderer's ground truth)",
        "",
        f"Marker 3D error (0.4-1.2 m): median {vis['err_mm_p50']:.1f} mm, 95th percentile {vis['err_mm_p95']:.1f} mm over "
        f"{vis['err_count']} detections; right identity {100 * vis['correct_identity']:.2f} %; reported while absent "
        f"{100 * vis['reported_absent']:.2f} % of marker-frames; recall {100 * vis['recall']:.1f} %.",
        "",
        "## Real time (this machine)",
        "",
        f"Per-frame step, streaming, batch 1: {lat['step_ms_p50']:.2f} ms median with the vision front end "
        f"({lat['vision_ms_p50']:.2f} ms of it vision), {lat['step_ms_p50_no_vision']:.2f} ms without; 99th percentile "
        f"{lat['step_ms_p99']:.2f} ms, with IMU fusion; from vision only {lat_vision['step_ms_p50']:.2f} ms "
        f"({lat_vision['step_ms_p50_no_vision']:.2f} ms without the front end). The paper runs at about 25 fps "
        "(40 ms per frame). "
        "`benchmarks/realtime.py` measures this properly (quiet machine, one-hour stream).",
        "",
        "| step | seconds |",
        "|---|---|",
        *(f"| {k} | {v:.1f} |" for k, v in t.items()),
        f"| total | {sum(t.values()):.1f} |",
        "",
    ]
    md = "\n".join(lines)
    with atomic_write(out_dir / "report.md") as f:
        f.write(md)
    with atomic_write(out_dir / "report.html") as f:
        f.write(_markdown_to_html(md))


def _markdown_to_html(md: str) -> str:
    """Just enough Markdown (headings, tables, images, links, paragraphs) for the report."""
    import re

    def inline(s: str) -> str:
        s = html.escape(s)
        s = re.sub(r"!\[([^\]]*)\]\(([^)]+)\)", r'<img alt="\1" src="\2" style="max-width:100%">', s)
        s = re.sub(r"\[([^\]]+)\]\(([^)]+)\)", r'<a href="\2">\1</a>', s)
        return re.sub(r"`([^`]+)`", r"<code>\1</code>", s)

    out = [
        '<!doctype html><meta charset="utf-8"><title>llt-jax demo</title>',
        "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto}table{border-collapse:collapse}"
        "td,th{border:1px solid #ccc;padding:4px 8px}</style>",
    ]
    table: list[list[str]] = []
    for line in md.split("\n") + [""]:
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if not all(set(c) <= set("-") for c in cells):
                table.append(cells)
            continue
        if table:
            out.append(
                "<table>"
                + "".join(
                    "<tr>"
                    + "".join(
                        f"<{'th' if i == 0 else 'td'}>{inline(c)}</{'th' if i == 0 else 'td'}>" for c in r
                    )
                    + "</tr>"
                    for i, r in enumerate(table)
                )
                + "</table>"
            )
            table = []
        if line.startswith("## "):
            out.append(f"<h2>{inline(line[3:])}</h2>")
        elif line.startswith("# "):
            out.append(f"<h1>{inline(line[2:])}</h1>")
        elif line.strip():
            out.append(f"<p>{inline(line)}</p>")
    out.insert(3, '<video src="track.mp4" controls style="max-width:100%"></video>')
    return "\n".join(out) + "\n"
