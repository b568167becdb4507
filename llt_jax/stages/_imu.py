"""The IMU stages: the fusion's filter (gravity, the gyro's heading and bias, the LLT's summary) and the
heading it gives the trunk. The filter's arithmetic is `llt_jax._imu`'s."""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
from jax import Array

from .._imu import ImuState, imu_frames, imu_step, init_imu
from ._base import Signals, Stage, Stateless, stage, static


@stage
class ImuFusion(Stage):
    """Reads the frame's `imu_samples` (M, 8), `imu_mask` (M,) and the clock's `dt`; writes `imu` (an
    `ImuFrame`), `imu_summary` (1, N_IMU) and `imu_summary_visible` (1,) (the LLT's IMU stream), and where
    the IMU is valid replaces `normal` with gravity's up in the camera frame."""

    name = "imu"
    R_camera_imu: Array
    """Shape: (3, 3). The IMU's axes in the camera frame."""
    R_waist_imu: Array
    """Shape: (3, 3). IMU to waist coordinates."""
    lever: Array
    """Shape: (3,). The IMU's position relative to the waist's origin, IMU axes."""
    nominal_dt: Array
    """Shape: (). 1 / the data's nominal frame rate."""

    def init(self) -> ImuState:
        return init_imu()

    def _signals(self, signals: Signals, imu) -> Signals:
        up_camera = jnp.einsum("ij,...j->...i", self.R_camera_imu, imu.up)
        return {
            **signals,
            "imu": imu,
            "imu_summary": imu.summary[..., None, :],
            "imu_summary_visible": imu.valid[..., None],
            "normal": jnp.where(imu.valid[..., None], up_camera, signals["normal"]),
        }

    def update(self, state: ImuState, signals: Signals) -> tuple[ImuState, Signals]:
        state, imu = imu_step(
            state,
            signals["imu_samples"],
            signals["imu_mask"],
            signals["dt"],
            self.R_waist_imu,
            self.nominal_dt,
            self.lever,
        )
        return state, self._signals(signals, imu)

    def batch(self, signals: Signals, chunk: int) -> Signals:
        imu = imu_frames(
            signals["imu_samples"],
            signals["imu_mask"],
            signals["dt"],
            self.R_waist_imu,
            self.nominal_dt,
            self.lever,
        )
        return self._signals(signals, imu)


@stage
class ImuHeading(Stateless):
    """Reads `imu` and the LLT's `omega`; where the IMU is valid writes as `omega` (the turn rate to the next
    frame) the gyro's rate half a frame ahead ("gyro"), the model's ("model": a model with IMU inputs sees
    the gyro's rates of the whole window) or their mean ("blend"), and `heading`: the gyro's heading and
    where it is valid (the trunk follows it, up to an offset). Chosen on the validation sessions
    (docs/training.md, "IMU fusion")."""

    name = "imu_heading"
    turn: str = static("gyro")

    def __call__(self, signals: Signals) -> Signals:
        imu, theta_fps = signals["imu"], signals["omega"]
        ahead = {"model": theta_fps, "gyro": imu.rate_ahead, "blend": 0.5 * (theta_fps + imu.rate_ahead)}[
            self.turn
        ]
        return {
            **signals,
            "omega": jnp.where(imu.valid, ahead, theta_fps),
            "heading": (imu.yaw, imu.valid),
        }


def imu_valid(signals: Signals, shape: tuple[int, ...]) -> Any:
    """The frame's IMU validity for the output: False where no IMU stage ran."""
    return signals["imu"].valid if "imu" in signals else jnp.zeros(shape, bool)
