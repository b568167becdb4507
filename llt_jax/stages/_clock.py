"""The clock stage: the frame's index and the real time step since the previous frame."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from ._base import Signals, Stage, stage


class ClockState(NamedTuple):
    time: Array
    """Shape: (). Timestamp of the last frame (seconds)."""
    frames: Array
    """Shape: () int32. Frames processed."""


@stage
class Clock(Stage):
    """Reads `time`; writes `index` (this frame's number, from 0) and `dt` (the time since the previous
    frame, 0 for the first and where the clock went backwards)."""

    name = "clock"

    def init(self) -> ClockState:
        return ClockState(time=jnp.zeros((), jnp.float32), frames=jnp.zeros((), jnp.int32))

    def update(self, state: ClockState, signals: Signals) -> tuple[ClockState, Signals]:
        time = signals["time"]
        dt = jnp.where(state.frames > 0, jnp.maximum(time - state.time, 0.0), 0.0)
        return ClockState(time=time, frames=state.frames + 1), {**signals, "index": state.frames, "dt": dt}

    def batch(self, signals: Signals, chunk: int) -> Signals:
        times = signals["time"]
        dt = jnp.concatenate([jnp.zeros(1, times.dtype), jnp.maximum(times[1:] - times[:-1], 0.0)])
        return {**signals, "index": jnp.arange(times.shape[0], dtype=jnp.int32), "dt": dt}
