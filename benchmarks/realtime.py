"""Real time: the tracker's per-frame step at batch 1 (with and without the vision front end), the batch
version over a one-hour session, and memory.

    .venv/bin/python benchmarks/realtime.py [--minutes 60] [--vision-steps 3000]

- Without vision: an hour of simulated markers (25 fps, 90,000 frames) streamed through
  `llt_jax.StreamingTracker.push_markers` one frame at a time (the jitted step + host transfer of the
  output), each frame timed. Flatness: median latency of the first and the last tenth of the hour.
- With vision: 640x480 RGB-D frames rendered (`training.sim.render`) from a short simulated walk (stand,
  then straight ahead), looped with increasing timestamps, each timed through `vision.track_frame`
  (OpenCV) plus the step; then the same frames pipelined (`StreamingTracker.track_frames`: the front end
  of frame t+1 while the step of frame t computes), timed between consecutive results:
  `step_ms_p50_vision_pipelined` (target: 3 ms).
- With IMU fusion: the same session's simulated D435i samples fused by a tracker with the shipped IMU
  model, against the vision-only tracker, in alternating blocks of frames (5 rounds; medians), without the
  vision front end: `step_ms_p50_imu` and the difference `imu_overhead_ms` (target: within 0.3 ms).
- Live outputs: the tracker's frames (the first 3000 of the hour) sent to `vmc://`, `vrchat://` and
  `vmt://` at once (`llt_jax.outputs`, loopback ports with a socket bound on each), each
  `Outputs.send` timed: the conversion to Unity's frames, the OSC encoding (python-osc) and the sends;
  5 rounds, `stream_ms_p50` the median of the rounds' medians (target: within 0.2 ms).
- Batch: `llt_jax.track_batch` over the whole hour (fits and LLT vectorised, the feet and IK in one scan),
  timed warm (the second call).
- Peak memory: the process's maximum resident set (ru_maxrss).

Targets: per-frame compute <= 5 ms including vision and <= 1 ms without it; the live outputs within 0.2 ms;
latency flat over the hour; no frame over 20 ms after the first (`step_ms_max`: the slowest frame of the
hour's stream, whose first frame is already compiled by the warm-up of the same tracker). The last line is one
JSON object of those figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import sys
import time

# benchmarks/kinematics.py would shadow the kinematics package: keep this folder off the path.
sys.path = [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]

import jax  # noqa: E402
import numpy as np  # noqa: E402

import llt_jax as L  # noqa: E402
from llt_jax.recording import ArraySource  # noqa: E402
from training.app.demo import frame_latency  # noqa: E402
from training.app.track import tracker_for  # noqa: E402
from training.data.simulated import simulate_session  # noqa: E402


def stream_latency(tracker, session, steps: int | None = None) -> np.ndarray:
    """Per-frame milliseconds of `push_markers` (with the frame's IMU samples for a tracker with IMU)."""
    stream = L.StreamingTracker(tracker)  # a new stream of the same tracker: no compilation
    m, v, n, t = (session[k] for k in ("markers", "marker_visible", "floor_normal_camera", "timestamps"))
    total = len(t) if steps is None else min(steps, len(t))
    imu = None
    if tracker.imu:
        ends = np.searchsorted(session["imu_time"], t[:total], side="right")
        starts = np.concatenate([[0], ends[:-1]])
        imu = [
            tuple(session[k][a:b] for k in ("imu_time", "gyro", "accel"))
            for a, b in zip(starts, ends, strict=True)
        ]
    out = np.empty(total)
    for i in range(total):
        a = time.perf_counter()
        jax.device_get(stream.push_markers(m[i], v[i], n[i], t[i], imu=None if imu is None else imu[i]))
        out[i] = time.perf_counter() - a
    return 1e3 * out


def stream_send_latency(frames: list, skeleton, rounds: int = 5) -> tuple[list[float], float]:
    """Per round, the median milliseconds of one `Outputs.send` to vmc + vrchat + vmt on loopback; and the
    99th percentile over all rounds."""
    import socket

    from llt_jax.outputs import open_outputs

    receivers = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3)]
    for r in receivers:  # bound, so that no "port unreachable" comes back; never read (the kernel drops)
        r.bind(("127.0.0.1", 0))
    ports = [r.getsockname()[1] for r in receivers]
    urls = [
        f"{scheme}://127.0.0.1:{port}" for scheme, port in zip(("vmc", "vrchat", "vmt"), ports, strict=True)
    ]
    medians, every = [], []
    with open_outputs(urls, skeleton) as outputs:
        for i, out in enumerate(frames[:20]):  # warm-up
            outputs.send(i, out)
        for _ in range(rounds):
            ms = np.empty(len(frames))
            for i, out in enumerate(frames):
                a = time.perf_counter()
                outputs.send(i, out)
                ms[i] = time.perf_counter() - a
            medians.append(float(np.median(ms)) * 1e3)
            every.append(ms * 1e3)
    for r in receivers:
        r.close()
    return medians, float(np.percentile(np.concatenate(every), 99))


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--minutes", type=float, default=60.0, help="length of the streamed session")
    parser.add_argument(
        "--vision-steps", type=int, default=3000, help="frames timed with the vision front end"
    )
    parser.add_argument("--render-frames", type=int, default=100, help="rendered frames looped for vision")
    args = parser.parse_args()

    model = L.load_model()
    t0 = time.perf_counter()
    session = simulate_session(0, args.minutes)
    n = len(session["timestamps"])
    print(f"simulated {args.minutes:g} min ({n} frames) in {time.perf_counter() - t0:.1f} s")
    tracker = tracker_for(session, model)

    # without vision, the whole hour, frame by frame
    stream_latency(tracker, session, 20)  # compile
    ms = stream_latency(tracker, session)
    tenth = max(1, n // 10)
    first, last = float(np.median(ms[:tenth])), float(np.median(ms[-tenth:]))
    print(
        f"step without vision: median {np.median(ms):.3f} ms, p99 {np.percentile(ms, 99):.3f} ms, max "
        f"{ms.max():.1f} ms over {n} frames; first tenth {first:.3f} ms, last tenth {last:.3f} ms"
    )
    slow = np.flatnonzero(ms > 20.0)
    if len(slow):
        print(
            f"frames over 20 ms: {len(slow)}, at {slow[:10].tolist()} ({ms[slow[:10]].round(1).tolist()} ms)"
        )
    rss_stream = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    # with IMU fusion, against vision only, in alternating blocks of the same frames
    imu_tracker = tracker_for(session, L.load_model(imu=True), imu=True)
    stream_latency(imu_tracker, session, 20)  # compile
    block = min(n, 3000)
    rounds_vision, rounds_imu = [], []
    for _ in range(5):
        rounds_vision.append(float(np.median(stream_latency(tracker, session, block))))
        rounds_imu.append(float(np.median(stream_latency(imu_tracker, session, block))))
    step_imu, step_plain = float(np.median(rounds_imu)), float(np.median(rounds_vision))
    overhead = float(np.median(np.subtract(rounds_imu, rounds_vision)))
    print(
        f"step with IMU fusion (IMU model): median {step_imu:.3f} ms against {step_plain:.3f} ms from vision "
        f"only in the same rounds ({block} frames x 5 each): +{overhead:.3f} ms"
    )

    # the live outputs: the tracker's own frames sent to vmc + vrchat + vmt at once
    live = L.StreamingTracker(tracker)
    m, v, nc, ts = (session[k] for k in ("markers", "marker_visible", "floor_normal_camera", "timestamps"))
    frames_out = [jax.device_get(live.push_markers(m[i], v[i], nc[i], ts[i])) for i in range(min(n, 3000))]
    stream_rounds, stream_p99 = stream_send_latency(frames_out, tracker.skeleton)
    stream_ms = float(np.median(stream_rounds))
    print(
        f"live outputs vmc + vrchat + vmt (loopback): median {stream_ms:.3f} ms per frame (rounds "
        f"{', '.join(f'{r:.3f}' for r in stream_rounds)}), p99 {stream_p99:.3f} ms over {len(frames_out)} "
        "frames x 5"
    )

    # with vision: rendered frames, looped
    from training.sim.render import RenderConfig, render_session

    # a short simulated walk, `--render-frames` frames: stand 1 s, then straight ahead
    walk_s = max(args.render_frames / 25.0 - 1.0, 0.04)
    demo = simulate_session(0, 1.0, fps=25.0, plan=(("stand", 1.0, 0.0, 0.0), ("walk", walk_s, 1.1, 0.0)))
    frames = render_session(demo, RenderConfig(seed=0))
    vtracker = L.make_tracker(demo["template"], demo["T_waist_camera"], fps=25.0, model=model)
    loop = list(
        ArraySource(
            frames["colour"],
            frames["depth"],
            frames["timestamps"],
            frames["intrinsics"],
            floor_normal_camera=frames["floor_normal_camera"],
        )
    )
    # 20 frames compile the step and warm OpenCV before the timed ones
    vis_ms, step_ms = frame_latency(L.StreamingTracker(vtracker), loop, args.vision_steps, warmup=20)
    total = vis_ms + step_ms
    print(
        f"step with vision: median {np.median(total):.3f} ms (vision {np.median(vis_ms):.3f} ms + step "
        f"{np.median(step_ms):.3f} ms), p99 {np.percentile(total, 99):.3f} ms over {args.vision_steps} frames"
    )
    # pipelined (StreamingTracker.track_frames): the front end of frame t+1 while the step of t computes;
    # the time between consecutive frames' results, the same frames and the same number of them
    piped = L.StreamingTracker(vtracker)
    period = loop[-1].timestamp - loop[0].timestamp + 1.0 / 25.0
    frames_in = (
        dataclasses.replace(
            loop[i % len(loop)], timestamp=loop[i % len(loop)].timestamp + period * (i // len(loop))
        )
        for i in range(20 + args.vision_steps + 1)
    )
    stamps = []
    for _ in piped.track_frames(frames_in):
        stamps.append(time.perf_counter())
    pipelined = 1e3 * np.diff(np.asarray(stamps[20:]))
    print(
        f"step with vision, pipelined: median {np.median(pipelined):.3f} ms per frame, p99 "
        f"{np.percentile(pipelined, 99):.3f} ms ({np.median(total) / np.median(pipelined):.2f}x the frames/s of "
        "the front end and the step one after the other, measured just before)"
    )

    # the batch version over the hour
    args_batch = (
        session["markers"],
        session["marker_visible"],
        session["floor_normal_camera"],
        session["timestamps"],
    )
    t0 = time.perf_counter()
    jax.block_until_ready(L.track_batch(tracker, *args_batch))
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(L.track_batch(tracker, *args_batch))
    warm = time.perf_counter() - t0
    print(
        f"batch over {args.minutes:g} min: {warm:.1f} s warm ({n / warm:,.0f} frames/s), {cold:.1f} s with compilation"
    )
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory: {rss_stream:.0f} MB after streaming, {peak:.0f} MB overall")
    figures = {
        "step_ms_p50": float(np.median(total)),
        "step_ms_p99": float(np.percentile(total, 99)),
        "step_ms_p50_no_vision": float(np.median(ms)),
        "step_ms_p99_no_vision": float(np.percentile(ms, 99)),
        "step_ms_max": float(ms.max()),
        "step_ms_p50_imu": step_imu,
        "step_ms_p50_vision_only_paired": step_plain,
        "imu_overhead_ms": overhead,
        "stream_ms_p50": stream_ms,
        "stream_ms_p99": stream_p99,
        "frames_over_20ms": int(len(slow)),
        "vision_ms_p50": float(np.median(vis_ms)),
        "step_ms_p50_vision_pipelined": float(np.median(pipelined)),
        "step_ms_p99_vision_pipelined": float(np.percentile(pipelined, 99)),
        "first_tenth_ms_p50": first,
        "last_tenth_ms_p50": last,
        "hour_seconds_batch": warm * 60.0 / args.minutes,
        "peak_rss_mb": peak,
        "frames": n,
    }
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
