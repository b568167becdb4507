"""Safe versions of the non-smooth operations.

Each guards the *input* of the non-smooth operation with the double-`where` trick: guarding only the
output still lets a NaN or inf gradient through the unselected branch (STYLE.md, "Numerics").
All functions broadcast over leading axes.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike


def safe_norm(x: ArrayLike, axis: int = -1, keepdims: bool = False, eps: float = 1e-12) -> Array:
    """Euclidean norm with a zero (not NaN) gradient where `x` is zero."""
    x = jnp.asarray(x)
    sq = jnp.sum(x * x, axis=axis, keepdims=keepdims)
    tiny = sq <= eps * eps
    safe_sq = jnp.where(tiny, 1.0, sq)
    return jnp.where(tiny, 0.0, jnp.sqrt(safe_sq))


def safe_normalize(x: ArrayLike, axis: int = -1, eps: float = 1e-12) -> Array:
    """`x / |x|`; where `|x|` is (nearly) zero the result is zero, with finite gradients."""
    x = jnp.asarray(x)
    sq = jnp.sum(x * x, axis=axis, keepdims=True)
    tiny = sq <= eps * eps
    safe_sq = jnp.where(tiny, 1.0, sq)
    return jnp.where(tiny, 0.0, x / jnp.sqrt(safe_sq))


def safe_div(num: ArrayLike, den: ArrayLike, eps: float = 1e-12) -> Array:
    """`num / den`, zero where `|den| <= eps`, with finite gradients."""
    num = jnp.asarray(num)
    den = jnp.asarray(den)
    tiny = jnp.abs(den) <= eps
    safe_den = jnp.where(tiny, 1.0, den)
    return jnp.where(tiny, 0.0, num / safe_den)


def safe_arctan2(y: ArrayLike, x: ArrayLike, eps: float = 1e-12) -> Array:
    """`arctan2(y, x)`, zero at the origin, with finite gradients there."""
    y = jnp.asarray(y)
    x = jnp.asarray(x)
    tiny = (jnp.abs(x) <= eps) & (jnp.abs(y) <= eps)
    safe_x = jnp.where(tiny, 1.0, x)
    safe_y = jnp.where(tiny, 0.0, y)
    return jnp.where(tiny, 0.0, jnp.arctan2(safe_y, safe_x))


def wrap_angle(angle: ArrayLike) -> Array:
    """Wrap radians to [-pi, pi)."""
    angle = jnp.asarray(angle)
    return (angle + jnp.pi) % (2.0 * jnp.pi) - jnp.pi
