"""`Pacer`: a played-back recording at its recorded pace, and how late each frame was processed."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


class Pacer:
    """Keeps a played-back recording at its recorded pace: `wait(t)` sleeps until frame time `t` (seconds,
    the recording's clock) is due on the wall clock, and records how late each frame was processed
    (`lag_s`). `restart()` re-anchors the clock (after a pause that is not the recording's: compiling the
    tracker) and starts a new record: the figures are those of the frames since (the tracked ones; the
    calibration's last frame, which fits the template and compiles that fit on a first run, is not among
    them). A live camera needs no pacing: give `sleep=False` and only the lateness is measured."""

    def __init__(self, sleep: bool = True, clock: Callable[[], float] = time.perf_counter):
        self.sleep = sleep
        self.clock = clock
        self.anchor: tuple[float, float] | None = None
        self.lag_s: list[float] = []

    def restart(self) -> None:
        self.anchor = None
        self.lag_s = []

    def wait(self, t: float) -> None:
        now = self.clock()
        if self.anchor is None:
            self.anchor = (now, t)
        due = self.anchor[0] + (t - self.anchor[1])
        if self.sleep and due > now:
            time.sleep(due - now)

    def done(self, t: float) -> float:
        """The frame at time `t` is processed: its lateness (seconds after it was due, >= 0)."""
        if self.anchor is None:
            return 0.0
        lag = max(0.0, self.clock() - (self.anchor[0] + (t - self.anchor[1])))
        self.lag_s.append(lag)
        return lag

    def summary(self, frame_interval_s: float) -> dict[str, float]:
        lag = np.asarray(self.lag_s) if self.lag_s else np.zeros(1)
        return {
            "lag_ms_p50": float(np.median(lag) * 1e3),
            "lag_ms_p99": float(np.percentile(lag, 99) * 1e3),
            "lag_ms_max": float(lag.max() * 1e3),
            "frames_late": int(np.sum(lag > frame_interval_s)),
            "kept_pace": bool(np.percentile(lag, 99) <= frame_interval_s),
        }
