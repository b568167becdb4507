"""Feet the camera does not see: a short linear-regression extrapolation that decays to a neutral stance.

The paper (section 6) extrapolates the transforms of invisible feet by linear regression from recent
frames. Here, per foot: fit position and orientation (as a rotation vector relative to the last seen
orientation) linearly in time over the last `history` visible frames; while the foot stays hidden,
follow that line for at most `horizon_s` seconds (bounded: a foot never flies off), then blend toward the
neutral stance with weight `1 - exp(-(t - horizon_s) / decay_s)` (t = time hidden), so the avatar
neither jumps nor freezes. When the foot is seen again its observed pose is used at once.

Streaming: `ExtrapolationState` + `extrapolate_step` (one frame). Offline: `extrapolate_feet` scans a
sequence. Poses are foot frames in the waist frame, (..., 2, 4, 4).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from ._geometry import make_transform, so3_exp, so3_log


class ExtrapolationState(NamedTuple):
    times: Array
    """Shape: (H, 2). Seconds of the stored visible samples of each foot (oldest first)."""
    positions: Array
    """Shape: (H, 2, 3). Their positions."""
    rotations: Array
    """Shape: (H, 2, 3, 3). Their orientations."""
    count: Array
    """Shape: (2,) int32. How many samples are stored (at most H)."""
    last_seen: Array
    """Shape: (2,). Time each foot was last visible."""
    time: Array
    """Shape: (). Time of the last frame processed."""


def init_extrapolation(history: int = 8) -> ExtrapolationState:
    """An empty state keeping the last `history` visible samples per foot."""
    return ExtrapolationState(
        times=jnp.zeros((history, 2), jnp.float32),
        positions=jnp.zeros((history, 2, 3), jnp.float32),
        rotations=jnp.broadcast_to(jnp.eye(3, dtype=jnp.float32), (history, 2, 3, 3)),
        count=jnp.zeros(2, jnp.int32),
        last_seen=jnp.full(2, -jnp.inf, jnp.float32),
        time=jnp.zeros((), jnp.float32),
    )


def _fit_line(t: Array, y: Array, weight: Array) -> tuple[Array, Array]:
    """Weighted least-squares line y = a + b (t - t_mean); returns (value at t_mean, slope, t_mean).

    Shapes: t (H,), y (H, D), weight (H,) -> (D,), (D,). One sample gives slope 0.
    """
    wsum = jnp.maximum(jnp.sum(weight), 1e-9)
    t_mean = jnp.sum(weight * t) / wsum
    dt = t - t_mean
    y_mean = jnp.sum(weight[:, None] * y, axis=0) / wsum
    var = jnp.sum(weight * dt * dt)
    cov = jnp.sum((weight * dt)[:, None] * (y - y_mean[None]), axis=0)
    slope = jnp.where(var > 1e-12, cov / jnp.where(var > 1e-12, var, 1.0), 0.0)
    return y_mean, slope, t_mean


def extrapolate_step(
    state: ExtrapolationState,
    Ts_waist_foot: ArrayLike,
    visible: ArrayLike,
    time: ArrayLike,
    Ts_neutral: ArrayLike,
    *,
    horizon_s: float = 0.3,
    decay_s: float = 0.4,
) -> tuple[ExtrapolationState, Array]:
    """One frame: store visible feet, extrapolate the invisible ones.

    Args:
      state: from `init_extrapolation` or the previous step.
      Ts_waist_foot: (2, 4, 4) observed foot poses (ignored where not visible).
      visible: (2,) bool.
      time: () seconds of this frame.
      Ts_neutral: (2, 4, 4) the neutral stance (e.g. `foot_poses(skeleton, skeleton.q_neutral)`).
      horizon_s: longest time the regression line is followed.
      decay_s: time constant of the blend toward the neutral stance, which starts at the horizon.

    Returns:
      (new state, (2, 4, 4) poses to use: observed where visible, extrapolated elsewhere).
    """
    T = jnp.asarray(Ts_waist_foot, jnp.float32)
    visible = jnp.asarray(visible, bool)
    time = jnp.asarray(time, jnp.float32)
    neutral = jnp.asarray(Ts_neutral, jnp.float32)
    H = state.times.shape[0]

    out = []
    for f in range(2):
        n = state.count[f]
        weight = (jnp.arange(H) >= H - n).astype(jnp.float32)  # stored samples sit at the end
        R_ref = state.rotations[H - 1, f]
        omegas = so3_log(jnp.einsum("ba,hbc->hac", R_ref, state.rotations[:, f]))  # relative to the last
        p0, vp, t_mean = _fit_line(state.times[:, f], state.positions[:, f], weight)
        w0, vw, _ = _fit_line(state.times[:, f], omegas, weight)
        hidden = jnp.clip(time - state.last_seen[f], 0.0, None)
        # No history yet: last_seen is -inf; keep the line finite (it gets zero weight below).
        ahead = jnp.where(n > 0, jnp.minimum(time, state.last_seen[f] + horizon_s) - t_mean, 0.0)
        p_line = p0 + vp * ahead
        R_line = R_ref @ so3_exp(w0 + vw * ahead)
        # Blend toward the neutral stance; with no history at all, the neutral stance itself.
        blend = jnp.where(n > 0, 1.0 - jnp.exp(-jnp.clip(hidden - horizon_s, 0.0, None) / decay_s), 1.0)
        p = (1.0 - blend) * p_line + blend * neutral[f, :3, 3]
        R = R_line @ so3_exp(blend * so3_log(R_line.T @ neutral[f, :3, :3]))
        extrapolated = make_transform(R, p)
        out.append(jnp.where(visible[f], T[f], extrapolated))
    poses = jnp.stack(out)

    def push(buf, new):
        rolled = jnp.roll(buf, -1, axis=0).at[-1].set(new)
        mask = visible.reshape((2,) + (1,) * (new.ndim - 1))
        return jnp.where(jnp.broadcast_to(mask, new.shape)[None], rolled, buf)

    new_state = ExtrapolationState(
        times=push(state.times, jnp.broadcast_to(time, (2,))),
        positions=push(state.positions, T[:, :3, 3]),
        rotations=push(state.rotations, T[:, :3, :3]),
        count=jnp.where(visible, jnp.minimum(state.count + 1, H), state.count),
        last_seen=jnp.where(visible, time, state.last_seen),
        time=time,
    )
    return new_state, poses


@jax.jit
def _scan(state, Ts, visible, times, neutral, horizon_s, decay_s):
    def body(state, x):
        T, v, t = x
        return _step_traced(state, T, v, t, neutral, horizon_s, decay_s)

    return jax.lax.scan(body, state, (Ts, visible, times))[1]


def _step_traced(state, T, v, t, neutral, horizon_s, decay_s):
    return extrapolate_step(state, T, v, t, neutral, horizon_s=horizon_s, decay_s=decay_s)


def extrapolate_feet(
    Ts_waist_foot: ArrayLike,
    visible: ArrayLike,
    fps: float,
    Ts_neutral: ArrayLike,
    *,
    history: int = 8,
    horizon_s: float = 0.3,
    decay_s: float = 0.4,
) -> Array:
    """A whole sequence, causally: (T, 2, 4, 4) poses and (T, 2) visibility -> (T, 2, 4, 4) poses to use."""
    Ts = jnp.asarray(Ts_waist_foot, jnp.float32)
    visible = jnp.asarray(visible, bool)
    if Ts.ndim != 4 or Ts.shape[1:] != (2, 4, 4) or visible.shape != Ts.shape[:2]:
        raise ValueError(
            f"Ts_waist_foot must be (T, 2, 4, 4) and visible (T, 2); got {Ts.shape} and {visible.shape}"
        )
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    times = jnp.arange(Ts.shape[0], dtype=jnp.float32) / jnp.float32(fps)
    return _scan(
        init_extrapolation(history),
        Ts,
        visible,
        times,
        jnp.asarray(Ts_neutral, jnp.float32),
        horizon_s,
        decay_s,
    )
