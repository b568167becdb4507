"""`LiveRun`: the live runtime, source -> calibration -> `StreamingTracker` -> sinks, as a context manager.

    with LiveRun(source, tracker, sinks=[outputs, preview, recorder], calibration=GuidedCalibration(30)) as run:
        run.run()                 # until the source ends, `max_seconds` of tracking, or Ctrl-C
    print(run.summary())

A sink is any object with `open(run)`, `send(index, detection, out)`, `close()` and `summary()` (`Sink`);
the run opens every sink when it starts, sends it every frame (while calibrating with `index` and `out`
None) and closes every sink it opened when it ends, whether it ended well or raised.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from .. import vision
from .._streaming import StreamingTracker
from .._tracker import Tracker, TrackerFrame
from ._calibration import Calibration, GuidedCalibration
from ._pacer import Pacer


@runtime_checkable
class Sink(Protocol):
    """Where a live run's frames go (the VR outputs, the browser preview, the session recorder)."""

    def open(self, run: LiveRun) -> None:
        """The run starts: `run.source`, `run.fps` and `run.vision_config` are known; `run.tracker` is
        None until the calibration is done."""

    def send(self, index: int | None, detection: Any, out: TrackerFrame | None) -> None:
        """One frame: `index` counts tracked frames from 0; `detection` has the frame's `markers`,
        `marker_visible`, `floor_normal_camera`; `out` is the `TrackerFrame` (NumPy). While the run
        calibrates, `index` and `out` are None. `run.frame` is the source's frame."""

    def close(self) -> None:
        """The run ended (also on an error or Ctrl-C)."""

    def summary(self) -> list[str]:
        """Lines that say what the sink did."""


def fps_guess(source) -> float:
    """The recording's frame rate from its timestamps where the reader knows them up front, else 30."""
    timestamps = getattr(source, "timestamps", None)
    if timestamps is not None and len(timestamps) > 1:
        dt = np.diff(np.asarray(timestamps, float))
        dt = dt[dt > 0]
        if len(dt):
            return float(1.0 / np.median(dt))
    return 30.0


class SessionFrame(NamedTuple):
    """A frame of a session (markers tracked already): what `SessionSource` yields."""

    index: int
    timestamp: float
    detection: vision.Detection
    colour: np.ndarray | None
    """Shape: (H, W, 3) uint8, the recording's image where one came with the session, else None."""
    imu: tuple[np.ndarray, np.ndarray, np.ndarray] | None
    """The IMU samples after the previous frame up to this one (time, gyro, accel), or None."""


class SessionSource:
    """A session (`llt_jax.session` format) as a live run's source: each frame's markers, visibility and
    floor normal as its detection, the IMU samples since the frame before, and the images of `colours`
    (an iterable of (H, W, 3) images, or None) beside them."""

    def __init__(self, session, colours: Iterable[np.ndarray | None] | None = None):
        self.session = session
        self.colours = colours
        self.timestamps = np.asarray(session["timestamps"], np.float64)
        self.fps = float(session["fps"])
        self.intrinsics = np.asarray(session["intrinsics"], np.float32)
        self.image_size = tuple(int(v) for v in session["image_size"])
        self.T_camera_imu = session.get("T_camera_imu")

    def __len__(self) -> int:
        return len(self.timestamps)

    def __iter__(self):
        s = self.session
        imu = None
        if "imu_time" in s:
            ends = np.searchsorted(np.asarray(s["imu_time"], np.float64), self.timestamps, side="right")
            starts = np.concatenate([[0], ends[:-1]])
            imu = (s["imu_time"], s["gyro"], s["accel"])
        images = iter(self.colours) if self.colours is not None else None
        for i, t in enumerate(self.timestamps):
            det = vision.Detection(
                s["markers"][i],
                s["marker_visible"][i],
                np.full((2, 3, 2), np.nan, np.float32),
                np.zeros((2, 3), bool),
                s["floor_normal_camera"][i],
                "",
            )
            colour = None if images is None else next(images, None)
            frame_imu = None if imu is None else tuple(a[starts[i] : ends[i]] for a in imu)
            yield SessionFrame(i, float(t), det, colour, frame_imu)


class LiveRun:
    """One live run (a context manager): frames from `source` (a `llt_jax.recording` source of RGB-D
    frames, a RealSense camera, or a `SessionSource`), the guided `calibration` first where the template is
    not known, then the tracker frame by frame, each frame to every sink.

    Args:
      source: an iterable of frames (`Frame`s, or `SessionFrame`s whose detection is known); its
        `intrinsics`, `image_size` and `T_camera_imu` (None: no IMU) are read where present.
      tracker: a `llt_jax.Tracker` (the template known: no calibration), or a function of the
        `Calibration` that returns one (made once the calibration succeeds).
      sinks: objects with the `Sink` protocol.
      calibration: a `GuidedCalibration`, with a function as `tracker`.
      pacer: `Pacer`; default: no sleeping (as fast as the frames come), lateness measured.
      fps: the source's rate; default its `fps`, else `fps_guess(source)`.
      vision_config: the front end's `vision.DetectorConfig` (its defaults when None).
      max_seconds: stop after this much tracked time (None: at the end of the source).
      label: what the calibration row of a preview says when the template was given.
      on_status: gets each new status line ("hold still ...", "preparing the tracker ...", "tracking").

    After `run()`: `frames_read`, `interrupted` (Ctrl-C), `calibration` (None where given), `tracker`
    (the `StreamingTracker`, None where the calibration never succeeded), `vision_ms` and `step_ms` per
    tracked frame, `pace` (the pacer's figures)."""

    def __init__(
        self,
        source: Iterable,
        tracker: Tracker | Callable[[Calibration], Tracker],
        *,
        sinks: Sequence[Sink] = (),
        calibration: GuidedCalibration | None = None,
        pacer: Pacer | None = None,
        fps: float | None = None,
        vision_config: vision.DetectorConfig | None = None,
        max_seconds: float | None = None,
        label: str = "template given",
        on_status: Callable[[str], None] | None = None,
    ):
        if isinstance(tracker, Tracker) == (calibration is not None):
            raise ValueError(
                "tracker: give a llt_jax.Tracker (the template known) without calibration, or a function of "
                "the Calibration with calibration=GuidedCalibration(...)"
            )
        for sink in sinks:
            if not isinstance(sink, Sink):
                raise TypeError(f"sinks: {type(sink).__name__} lacks open, send, close or summary")
        self.source = source
        self._make_tracker = tracker
        self.sinks = list(sinks)
        self.guided = calibration
        self.pacer = Pacer(sleep=False) if pacer is None else pacer
        self.fps = float(fps or getattr(source, "fps", None) or fps_guess(source))
        self.vision_config = vision.DetectorConfig() if vision_config is None else vision_config
        self.max_seconds = max_seconds
        self.T_camera_imu = getattr(source, "T_camera_imu", None)
        self._on_status = on_status
        self.status = "calibrating" if calibration is not None else "starting"
        self.calibration_label = self.status if calibration is not None else label
        self.calibration: Calibration | None = None
        self.tracker: StreamingTracker | None = None
        self.frame: Any = None
        self.frames_read = 0
        self.interrupted = False
        self.imu_parts: list = []
        """The IMU samples given to the tracker, in time order (`llt_jax.session.imu_arrays`)."""
        self.vision_ms: list[float] = []
        self.step_ms: list[float] = []
        self.last_ms = 0.0
        """The last tracked frame's milliseconds (vision front end and step)."""
        self._opened: list[Sink] = []

    def __enter__(self) -> LiveRun:
        try:
            for sink in self.sinks:
                sink.open(self)
                self._opened.append(sink)
        except BaseException:
            self._close(raise_errors=False)
            raise
        return self

    def __exit__(self, kind, value, traceback) -> None:
        self._close(raise_errors=kind is None)  # a sink's failure to close does not hide the run's error

    def _close(self, raise_errors: bool = True) -> None:
        errors = []
        for sink in reversed(self._opened):
            try:
                sink.close()
            except Exception as err:  # noqa: BLE001 - every sink is closed; the first failure is raised
                errors.append(err)
        self._opened = []
        if errors and raise_errors:
            raise errors[0]

    @property
    def frame_ms(self) -> list[float]:
        """Milliseconds per tracked frame: the vision front end and the tracker's step."""
        return [a + b for a, b in zip(self.vision_ms, self.step_ms, strict=True)]

    def _say(self, text: str) -> None:
        if text != self.status:
            self.status = text
            if self._on_status is not None:
                self._on_status(text)

    def run(self) -> LiveRun:
        """Run until the source ends, `max_seconds` of tracked time, or Ctrl-C (`interrupted`: what was
        tracked is kept). Another exception (a sink failed) is raised after the frames so far were sent;
        the context manager closes the sinks either way."""
        if len(self._opened) != len(self.sinks):
            raise RuntimeError("LiveRun.run: use the run as a context manager (`with LiveRun(...) as run:`)")
        state = vision.DetectorState.initial()
        first_time = None
        try:
            for frame in self.source:
                self.frames_read += 1
                self.frame = frame
                t = float(frame.timestamp)
                self.pacer.wait(t)
                if self.tracker is None and self.guided is not None:
                    det, state = vision.track_frame(frame, state, self.vision_config, None)
                    self._say(self.guided.add(frame, det))
                    self.calibration_label = self.status
                    for sink in self.sinks:
                        sink.send(None, det, None)
                    self.pacer.done(t)
                    if self.guided.result is None:
                        continue
                    self.calibration = self.guided.result
                    self._start(self._make_tracker(self.calibration), state)
                    self.calibration_label = f"calibrated ({self.calibration.kind})"
                    continue  # the frame that finished the calibration is not tracked: the clock restarts
                if self.tracker is None:
                    self._start(self._make_tracker, state)
                index, det, out = self._track(frame)
                if out is None:
                    continue
                for sink in self.sinks:
                    sink.send(index, det, out)
                self.pacer.done(t)
                first_time = t if first_time is None else first_time
                if self.max_seconds is not None and t - first_time >= self.max_seconds:
                    break
        except KeyboardInterrupt:
            self.interrupted = True
        return self

    def _start(self, tracker: Tracker, vision_state) -> None:
        self._say("preparing the tracker (the first run compiles it; later runs load it from the cache)")
        warm = StreamingTracker(tracker)  # shares the compiled step with every stream of `tracker`
        warm.push_markers(np.zeros((2, 3, 3)), np.zeros((2, 3), bool), np.full(3, np.nan), 0.0)
        self.tracker = StreamingTracker(tracker, self.vision_config)
        self.tracker.vision_state = vision_state
        self.pacer.restart()
        self._say("tracking")

    def _track(self, frame) -> tuple[int, Any, TrackerFrame | None]:
        """`StreamingTracker.push_frame`, with the front end and the step timed apart."""
        import jax

        stream = self.tracker
        t0 = time.perf_counter()
        det = getattr(frame, "detection", None)
        if det is None:
            det, stream.vision_state = vision.track_frame(
                frame, stream.vision_state, stream.vision_config, np.asarray(stream.tracker.template)
            )
        stream.last_detection = det
        t1 = time.perf_counter()
        imu = getattr(frame, "imu", None) if stream.tracker.imu else None
        if imu is not None:  # a dropped frame's samples are fused with the next
            self.imu_parts.append(imu if not isinstance(imu, tuple) else _Samples(*imu))
        out = stream.push_markers(
            det.markers, det.marker_visible, det.floor_normal_camera, frame.timestamp, imu
        )
        if out is None:
            return len(self.step_ms), det, None
        out = jax.device_get(out)
        self.vision_ms.append((t1 - t0) * 1e3)
        self.step_ms.append((time.perf_counter() - t1) * 1e3)
        self.last_ms = self.vision_ms[-1] + self.step_ms[-1]
        return len(self.step_ms) - 1, det, out

    def summary(self) -> dict[str, Any]:
        """The run's figures: frames read and tracked, the per-frame milliseconds, the pace, the feet seen
        and each sink's lines."""
        ms = np.asarray(self.frame_ms) if self.step_ms else np.zeros(1)
        return {
            "frames_read": self.frames_read,
            "frames_tracked": len(self.step_ms),
            "interrupted": self.interrupted,
            "fps": self.fps,
            "calibration": "given" if self.calibration is None else self.calibration.kind,
            "pace": self.pacer.summary(1.0 / self.fps),
            "frame_ms": {
                "p50": float(np.median(ms)),
                "p99": float(np.percentile(ms, 99)),
                "max": float(ms.max()),
            },
            "sinks": [line for sink in self.sinks for line in sink.summary()],
        }


class _Samples(NamedTuple):
    time: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
