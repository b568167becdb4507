"""The LLT stage: the Lower Limb Transformer on the window; the last slot's output is this frame's estimate."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from jax import Array

from .._model import ModelInputs
from ._base import Signals, Stage, stage, static


@stage
class Llt(Stage):
    """Reads `window` (N, 2, 9) and `window_visible` (N, 2), and where an IMU window stage ran and the model
    takes it, `imu_window` (N, 1, N_IMU) and `imu_window_visible` (N, 1); writes `labels` (3,): (v_fwd,
    v_left) m/s and theta, the turn per model frame, and `omega` (rad/s, theta times the model's rate:
    the turn rate to the next frame, which a sensor stage after it may replace)."""

    name = "llt"
    params: Any
    model_fps: Array
    """Shape: (). The rate the model's window runs at: its turn per window slot times this is rad/s."""
    apply_fn: Callable[..., Array] = static()
    imu: bool = static(False)
    """The model takes the IMU summary (`LLTConfig.imu`)."""
    frame_interval: float | None = static(None)
    """The camera's frame interval in model frames for a model with `rate_input` (None: a model without)."""

    window: int = static(50)

    def inputs(self, imu_window, imu_visible) -> ModelInputs:
        """The model's optional inputs for one window (leading axis 1): the IMU window (N, 1, N_IMU), (N, 1)
        (None where no IMU stage ran) and the frame interval, each where the model takes it."""
        imu = imu_valid = interval = None
        if self.imu and imu_window is not None:
            imu, imu_valid = imu_window[None, :, 0], imu_visible[None, :, 0]
        if self.frame_interval is not None:
            interval = jnp.full((1,), self.frame_interval, jnp.float32)
        return ModelInputs(imu=imu, imu_valid=imu_valid, frame_interval=interval)

    def _last(self, window, visible, imu_window=None, imu_visible=None) -> Array:
        """The estimate (3,) of one window's last slot."""
        inputs = self.inputs(imu_window, imu_visible)
        return self.apply_fn(self.params, window[None], visible[None], inputs=inputs, last_only=True)[0, -1]

    def update(self, state: Any, signals: Signals) -> tuple[Any, Signals]:
        labels = self._last(
            signals["window"],
            signals["window_visible"],
            signals.get("imu_window"),
            signals.get("imu_window_visible"),
        )
        return state, {**signals, "labels": labels, "omega": labels[2] * self.model_fps}

    def batch(self, signals: Signals, chunk: int) -> Signals:
        """Every frame's window through the model, `chunk` windows at a time (memory: chunk x N x 2 x 9)."""
        windows, imu = signals["window"], signals.get("imu_window")
        offsets = jnp.arange(self.window)

        def last(end):
            idx = end + offsets
            if imu is None:
                return self._last(windows.slots[idx], windows.visible[idx])
            return self._last(windows.slots[idx], windows.visible[idx], imu.slots[idx], imu.visible[idx])

        labels = jax.lax.map(last, windows.ends, batch_size=chunk)
        return {**signals, "labels": labels, "omega": labels[:, 2] * self.model_fps}
