"""Labels from a trunk trajectory, and their exact inverse, the integration (DESIGN.md, "Labels").

At frame i with time step dt_i: `v_i = R_z(psi_i)^T (p_{i+1} - p_i) / dt_i` (forward, left; m/s) and
`theta_i = wrap(psi_{i+1} - psi_i)` (radians, positive = left). Integration: `psi_{i+1} = psi_i + theta_i`,
`p_{i+1} = p_i + dt_i R_z(psi_i) v_i`. Both are vectorised with cumulative sums (no Python loop, no
`lax.scan`), batch over leading axes, and are differentiable.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from kinematics._geometry import planar_pose, wrap_angle


def smooth_heading(yaw: ArrayLike, window: int) -> Array:
    """Low-pass a yaw curve with a centred moving average of `window` frames (on the unwrapped angle).

    Shape: (..., T) -> (..., T). Edges are padded by repeating the end values.
    """
    yaw = jnp.unwrap(jnp.asarray(yaw), axis=-1)
    if window <= 1:
        return yaw
    half = window // 2
    pad = [(0, 0)] * (yaw.ndim - 1) + [(half, window - 1 - half)]
    padded = jnp.pad(yaw, pad, mode="edge")
    c = jnp.cumsum(padded, axis=-1)
    c = jnp.concatenate([jnp.zeros_like(c[..., :1]), c], axis=-1)
    return (c[..., window:] - c[..., :-window]) / window


def labels_from_trajectory(
    T_world_waist: ArrayLike,
    dt: ArrayLike,
    smoothing_window: int = 0,
) -> tuple[Array, Array]:
    """Per-frame labels `(v_fwd, v_left, theta)` of a waist trajectory.

    Args:
      T_world_waist: (..., T, 4, 4) waist poses in the z-up world.
      dt: time step in seconds, a scalar (`1 / fps`) or per frame (..., T-1) for timestamps with gaps.
      smoothing_window: 0 or 1 for the raw waist heading (the default, DESIGN.md); otherwise the heading
        is low-passed over this many frames (about one gait cycle) before the labels are taken. The
        position is never smoothed.

    Returns:
      labels (..., T, 3) and valid (..., T) bool. The last frame has no successor: its label is zero
      and `valid` is False there.
    """
    p, yaw = planar_pose(T_world_waist)
    if smoothing_window and smoothing_window > 1:
        yaw = smooth_heading(yaw, smoothing_window)
    dt = jnp.broadcast_to(jnp.asarray(dt, dtype=p.dtype), p.shape[:-2] + (p.shape[-2] - 1,))
    dp = p[..., 1:, :] - p[..., :-1, :]
    c, s = jnp.cos(yaw[..., :-1]), jnp.sin(yaw[..., :-1])
    v_fwd = (c * dp[..., 0] + s * dp[..., 1]) / dt
    v_left = (-s * dp[..., 0] + c * dp[..., 1]) / dt
    theta = wrap_angle(yaw[..., 1:] - yaw[..., :-1])
    labels = jnp.stack([v_fwd, v_left, theta], axis=-1)
    labels = jnp.concatenate([labels, jnp.zeros_like(labels[..., :1, :])], axis=-2)
    valid = jnp.ones(labels.shape[:-1], dtype=bool).at[..., -1].set(False)
    return labels, valid


def integrate_labels(
    labels: ArrayLike,
    dt: ArrayLike,
    p0: ArrayLike | None = None,
    yaw0: ArrayLike = 0.0,
) -> tuple[Array, Array]:
    """Integrate `(v_fwd, v_left, theta)` into a floor trajectory: the exact inverse of the labels.

    Args:
      labels: (..., T, 3).
      dt: a scalar or per-frame steps (..., T) in seconds (real time steps, for dropped frames).
      p0: start position (..., 2); zeros by default.
      yaw0: start heading (...), radians.

    Returns:
      positions (..., T + 1, 2) and yaw (..., T + 1); index 0 is the start.
    """
    labels = jnp.asarray(labels)
    dt = jnp.broadcast_to(jnp.asarray(dt, dtype=labels.dtype), labels.shape[:-1])
    yaw0 = jnp.asarray(yaw0, dtype=labels.dtype)
    theta = labels[..., 2]
    yaw0 = jnp.broadcast_to(yaw0, theta.shape[:-1])[..., None]
    yaw = jnp.concatenate([yaw0, yaw0 + jnp.cumsum(theta, axis=-1)], axis=-1)
    return integrate_path(labels[..., :2], dt, yaw[..., :-1], p0), yaw


def integrate_path(velocity: ArrayLike, dt: ArrayLike, yaw: ArrayLike, p0: ArrayLike | None = None) -> Array:
    """The floor path of egocentric velocities `(v_fwd, v_left)` (..., T, 2) over steps `dt` (..., T) on
    the headings `yaw` (..., T) at the start of each step (the labels' own, or a measured heading's):
    positions (..., T + 1, 2), index 0 the start `p0` (zeros by default)."""
    velocity = jnp.asarray(velocity)
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    step_x = dt * (c * velocity[..., 0] - s * velocity[..., 1])
    step_y = dt * (s * velocity[..., 0] + c * velocity[..., 1])
    steps = jnp.stack([step_x, step_y], axis=-1)
    start = jnp.zeros(steps.shape[:-2] + (1, 2), steps.dtype)
    if p0 is not None:
        start = jnp.broadcast_to(jnp.asarray(p0, dtype=steps.dtype)[..., None, :], start.shape)
    return jnp.concatenate([start, start + jnp.cumsum(steps, axis=-2)], axis=-2)


def integrate_labels_np(
    labels: np.ndarray, dt: np.ndarray, p0=(0.0, 0.0), yaw0: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """`integrate_labels`' float64 NumPy twin for the evaluation (one session (T, 3), no batch axes):
    positions (T + 1, 2) and yaw (T + 1,). tests/test_trajectory.py checks it against the JAX one."""
    labels, dt = np.asarray(labels, np.float64), np.asarray(dt, np.float64)
    yaw = yaw0 + np.concatenate([[0.0], np.cumsum(labels[:, 2])])
    c, s = np.cos(yaw[:-1]), np.sin(yaw[:-1])
    steps = dt[:, None] * np.stack(
        [c * labels[:, 0] - s * labels[:, 1], s * labels[:, 0] + c * labels[:, 1]], -1
    )
    p0 = np.asarray(p0, np.float64)
    return np.concatenate([p0[None], p0 + np.cumsum(steps, 0)]), yaw
