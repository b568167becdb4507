"""The trunk stage: the walking path integrated from the estimates, and the waist's pose in the world.

Frame t moves by the previous frame's estimate over the real time step (DESIGN.md's integration):
`psi_t = psi_{t-1} + omega_{t-1} dt`, `p_t = p_{t-1} + dt R(psi_{t-1}) v_{t-1}`. For the nominal step this
is exactly `integrate_labels`; after a dropped frame the turn and the path scale with the time that
really passed. Where a stage before it wrote a `heading` measurement (the gyro's), the heading follows
it up to an offset, re-taken while the measurement is not valid. Roll and pitch come from the floor
normal (or gravity), the height from the standing waist height.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from kinematics._geometry import floor_frame, make_transform, rot_z

from .._trajectory import integrate_labels, integrate_path
from ._base import Signals, Stage, stage


class TrunkState(NamedTuple):
    position: Array
    """Shape: (2,). Trunk position on the floor (world, metres) at the last frame."""
    yaw: Array
    """Shape: (). Trunk heading at the last frame (radians, unwrapped)."""
    velocity: Array
    """Shape: (3,). The last frame's estimate (v_fwd, v_left in m/s, omega in rad/s)."""
    heading_offset: Array
    """Shape: (). The trunk's heading minus the measured one (kept while the measurement is valid)."""


def _fuse_heading(yaw, heading, offset):
    """(yaw, offset) with a heading measurement `(measured, valid)`: the measurement plus the offset where
    valid; else the integrated yaw, and the offset re-taken."""
    measured, valid = heading
    yaw = jnp.where(valid, measured + offset, yaw)
    return yaw, jnp.where(valid, offset, yaw - measured)


@stage
class Trunk(Stage):
    """Reads the clock's `dt`, the estimate's `labels` and `omega`, `normal`, optionally `heading`; writes
    `position` (2,), `yaw` () and `T_world_waist` (4, 4)."""

    name = "trunk"
    T_waist_camera: Array
    """Shape: (4, 4). The camera mount."""
    waist_height: Array
    """Shape: (). Height of the waist above the floor when standing (metres)."""

    def init(self) -> TrunkState:
        z = jnp.zeros((), jnp.float32)
        return TrunkState(
            position=jnp.zeros(2, jnp.float32), yaw=z, velocity=jnp.zeros(3, jnp.float32), heading_offset=z
        )

    def pose(self, position: Array, yaw: Array, normal: Array) -> Array:
        """T_world_waist from the floor position and heading and the floor normal seen by the camera."""
        R_waist_camera = self.T_waist_camera[:3, :3]
        up_waist = jnp.einsum("ij,...j->...i", R_waist_camera, normal)
        # Columns of floor_frame: the heading frame's axes in waist coordinates (x = waist x on the floor).
        R_heading_waist = jnp.swapaxes(floor_frame(up_waist, jnp.array([1.0, 0.0, 0.0], jnp.float32)), -1, -2)
        R = rot_z(yaw) @ R_heading_waist
        t = jnp.concatenate(
            [position, jnp.broadcast_to(self.waist_height, position.shape[:-1])[..., None]], -1
        )
        return make_transform(R, t)

    def _signals(self, signals: Signals, position, yaw) -> Signals:
        T_world_waist = self.pose(position, yaw, signals["normal"])
        return {**signals, "position": position, "yaw": yaw, "T_world_waist": T_world_waist}

    def update(self, state: TrunkState, signals: Signals) -> tuple[TrunkState, Signals]:
        dt, v = signals["dt"], state.velocity
        positions, yaws = integrate_labels(
            jnp.stack([v[0], v[1], dt * v[2]])[None], dt[None], p0=state.position, yaw0=state.yaw
        )
        position, yaw = positions[1], yaws[1]
        offset = state.heading_offset
        if "heading" in signals:
            yaw, offset = _fuse_heading(yaw, signals["heading"], offset)
        labels, omega = signals["labels"], signals["omega"]
        new = TrunkState(
            position=position,
            yaw=yaw,
            velocity=jnp.stack([labels[0], labels[1], omega]),
            heading_offset=offset,
        )
        return new, self._signals(signals, position, yaw)

    def batch(self, signals: Signals, chunk: int) -> Signals:
        labels, omega, frame_dt = signals["labels"], signals["omega"], signals["dt"]
        dt = frame_dt[1:]
        if "heading" in signals:  # the heading recurrence frame by frame; then the path on those headings

            def turn(carry, x):
                yaw, omega_prev, offset = carry
                d, heading, omega_t = x
                yaw, offset = _fuse_heading(yaw + d * omega_prev, heading, offset)
                return (yaw, omega_t, offset), yaw

            zero = jnp.zeros((), jnp.float32)
            _, yaw = jax.lax.scan(turn, (zero, zero, zero), (frame_dt, signals["heading"], omega))
            position = integrate_path(labels[:-1, :2], dt, yaw[:-1])
        else:
            position, yaw = integrate_labels(
                jnp.stack([labels[:-1, 0], labels[:-1, 1], dt * omega[:-1]], -1), dt
            )
        return self._signals(signals, position, yaw)
