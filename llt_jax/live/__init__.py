"""The live runtime: a source of frames -> the guided calibration -> `llt_jax.StreamingTracker` -> sinks.

    import llt_jax as L
    from llt_jax import live

    recorder = live.Recorder()
    with live.LiveRun(
        L.recording.open_recording("walk.bag"),
        lambda cal: L.make_tracker(cal.template, L.DEFAULT_MOUNT.transform(), fps=30, model=L.load_model()),
        calibration=live.GuidedCalibration(window=30),
        sinks=[live.OutputsSink(["vmc://127.0.0.1"]), recorder],
        pacer=live.Pacer(),            # a recording at its recorded pace
    ) as run:
        run.run()
    print(run.summary())
    recorder.write("out")              # session.npz, track.npz, avatar.bvh

A sink is any object with `open(run)`, `send(index, detection, out)`, `close()`, `summary()` (`Sink`).
The calibration rule (stand still, else the walking frames) is one: `calibrate_from_frames` for a
recording at once (`llt markers`), `GuidedCalibration` frame by frame (`llt live`). Loaded on first use
(`llt_jax.live`); it imports OpenCV (the front end) and nothing of `training`.
"""

from ._calibration import FLOOR_FRACTION as FLOOR_FRACTION
from ._calibration import MISSING_FRACTION as MISSING_FRACTION
from ._calibration import STILL_RANGE_M as STILL_RANGE_M
from ._calibration import CalibratedTemplate as CalibratedTemplate
from ._calibration import Calibration as Calibration
from ._calibration import CalibrationError as CalibrationError
from ._calibration import GuidedCalibration as GuidedCalibration
from ._calibration import calibrate_from_frames as calibrate_from_frames
from ._calibration import marker_label as marker_label
from ._calibration import walking_fallback as walking_fallback
from ._pacer import Pacer as Pacer
from ._run import LiveRun as LiveRun
from ._run import SessionFrame as SessionFrame
from ._run import SessionSource as SessionSource
from ._run import Sink as Sink
from ._run import fps_guess as fps_guess
from ._sinks import OutputsSink as OutputsSink
from ._sinks import Recorder as Recorder
from ._sinks import save_track as save_track
