"""Losses of the Lower Limb Transformer (paper §3.2.2, eq. 1; DESIGN.md, "The Lower Limb Transformer").

`L = L_v + λ L_θ + μ L_drift`, every term masked where the label is undefined (`label_valid` False).
Errors are measured in the model's normalised units (divided by `LLTConfig.label_scale`), so that the
velocity (about 1 m/s) and the per-frame turn (about 0.02 rad) weigh alike at λ = 1.

`L_drift` integrates the predicted and the true labels with `llt_jax.integrate_labels` (the DESIGN.md
contract) over consecutive sub-windows of 1, 3, 9 and 27 frames and over the whole window (TransPose,
Yi et al. 2021, does the same for its root velocity), each starting from the origin, and penalises the
position difference at every integrated frame divided by the sub-window's duration (so it reads as a
velocity error in m/s) and the heading difference divided by the sub-window's length (a per-frame turn).
The gradient flows through the integration.

Batching: arrays are (B, N, ...) windows.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from llt_jax import integrate_labels

DRIFT_SUBWINDOWS = (1, 3, 9, 27)


class LossTerms(NamedTuple):
    total: Array
    velocity: Array
    turn: Array
    drift: Array


def _masked_mean(x: Array, mask: Array) -> Array:
    mask = mask.astype(x.dtype)
    return jnp.sum(x * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def drift_loss(
    pred: Array,
    labels: Array,
    valid: Array,
    dt: Array,
    label_scale: tuple[float, float, float],
    subwindows: tuple[int, ...] = DRIFT_SUBWINDOWS,
) -> Array:
    """Integrated position and heading error over sub-windows. pred, labels (B, N, 3); valid, dt (B, N)."""
    n = pred.shape[-2]
    lengths = sorted({k for k in subwindows if k <= n} | {n})
    total = jnp.zeros((), pred.dtype)
    for k in lengths:
        s = n // k
        shape = pred.shape[:-2] + (s, k)
        p_pred, yaw_pred = integrate_labels(
            pred[..., : s * k, :].reshape(*shape, 3), dt[..., : s * k].reshape(shape)
        )
        p_true, yaw_true = integrate_labels(
            labels[..., : s * k, :].reshape(*shape, 3), dt[..., : s * k].reshape(shape)
        )
        duration = jnp.sum(dt[..., : s * k].reshape(shape), axis=-1)  # (B, s)
        ok = jnp.all(
            valid[..., : s * k].reshape(shape), axis=-1
        )  # a sub-window with any undefined label is skipped
        pos = jnp.sum(jnp.square(p_pred[..., 1:, :] - p_true[..., 1:, :]), axis=-1)  # (B, s, k)
        pos = jnp.mean(pos, axis=-1) / jnp.square(jnp.maximum(duration, 1e-6) * label_scale[0])
        yaw = jnp.mean(jnp.square(yaw_pred[..., 1:] - yaw_true[..., 1:]), axis=-1) / jnp.square(
            k * label_scale[2]
        )
        total = total + _masked_mean(pos + yaw, ok)
    return total / len(lengths)


def llt_loss(
    pred: Array,
    labels: Array,
    valid: Array,
    dt: Array,
    label_scale: tuple[float, float, float],
    turn_weight: float = 1.0,
    drift_weight: float = 0.0,
) -> LossTerms:
    """`L_v + λ L_θ + μ L_drift` for windows: pred, labels (B, N, 3), valid (B, N) bool, dt (B, N) seconds."""
    assert pred.shape == labels.shape and pred.shape[-1] == 3, (pred.shape, labels.shape)
    assert valid.shape == pred.shape[:-1] and dt.shape == valid.shape, (valid.shape, dt.shape)
    scale = jnp.asarray(label_scale, pred.dtype)
    err = (pred - labels) / jnp.reshape(scale, (1,) * (pred.ndim - 1) + (3,))
    l_v = _masked_mean(jnp.mean(jnp.square(err[..., :2]), axis=-1), valid)
    l_t = _masked_mean(jnp.square(err[..., 2]), valid)
    l_d = drift_loss(pred, labels, valid, dt, label_scale) if drift_weight else jnp.zeros((), pred.dtype)
    return LossTerms(l_v + turn_weight * l_t + drift_weight * l_d, l_v, l_t, l_d)
