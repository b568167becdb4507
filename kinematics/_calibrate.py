"""Body-size calibration: fit hip offsets and leg lengths to a stretch of observed foot poses.

What foot poses can tell. A 6-DoF leg reaches (almost) any 6-DoF foot pose whatever its dimensions, so
the fit needs priors that hold for walking, and even then not everything is observable:
- hip rotation and ankle inversion stay near zero (a weak prior on both): then a wrong hip centre can
  only match the feet by twisting, so the hip offsets become observable;
- the knee straightens in stance (a weaker prior pulling the knee toward 0): the ankle then sweeps an arc
  about the hip whose radius is the leg length thigh + shank;
- the split of that length between thigh and shank is NOT observable from the feet: the thigh, shank and
  ankle pitch form a planar 3R chain that reaches the same foot poses with any split. The fit keeps the
  split of the starting body and scales both segments together (one factor per leg).

Method (`calibrate_body`): gradient descent with optax (Adam) on the hip offsets and the two leg scales.
Every step solves IK for all frames with the current body and the priors (warm-started from the previous
step's angles) and takes the gradient of the prior-augmented cost with the angles held fixed: at an IK
optimum the derivative through the angles vanishes (envelope theorem), so this is the gradient of the
fitted cost as a function of the body, without differentiating the solver. The whole loop is one
`lax.scan`.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax import Array
from jax.typing import ArrayLike

from ._fk import foot_poses
from ._geometry import so3_log
from ._ik import solve_ik
from ._skeleton import LegGeometry, Skeleton, leg_geometry, with_leg_geometry

TWIST_JOINTS = ("hip_rotation", "ankle_inversion")
"""Joints the calibration's twist prior keeps near zero."""


class Calibration(NamedTuple):
    skeleton: Skeleton
    """The input skeleton with the fitted geometry."""
    geometry: LegGeometry
    """The fitted hip offsets and segment lengths."""
    q: Array
    """Shape: (T, J). The joint angles of the last step."""
    loss: Array
    """Shape: (steps,). The calibration cost at every step."""


def prior_weights(skeleton: Skeleton, twist_weight: float, knee_weight: float) -> Array:
    """(J,) posture weights: `twist_weight` on TWIST_JOINTS, `knee_weight` on the knees, zero elsewhere."""
    w = np.zeros(skeleton.n_joints, np.float32)
    for i, name in enumerate(skeleton.joint_names):
        if any(name.endswith(t) for t in TWIST_JOINTS):
            w[i] = twist_weight
        elif name.endswith("knee_flexion"):
            w[i] = knee_weight
    return jnp.asarray(w)


class _Params(NamedTuple):
    hip_offset: Array  # (2, 3)
    log_scale: Array  # (2,) log of each leg's length factor


def _geometry(start: LegGeometry, params: _Params) -> LegGeometry:
    scale = jnp.exp(params.log_scale)
    return LegGeometry(params.hip_offset, start.thigh_length * scale, start.shank_length * scale)


def _cost(skeleton, start, params, q, Ts_target, posture, rotation_weight):
    body = with_leg_geometry(skeleton, _geometry(start, params))
    F = foot_poses(body, q)
    dp = Ts_target[..., :3, 3] - F[..., :3, 3]
    dr = so3_log(Ts_target[..., :3, :3] @ jnp.swapaxes(F[..., :3, :3], -1, -2))
    pose = jnp.sum(dp * dp) + rotation_weight**2 * jnp.sum(dr * dr)
    prior = jnp.sum(
        jnp.broadcast_to(posture, q.shape)
        * (q - jnp.broadcast_to(body.q_neutral.astype(q.dtype), q.shape)) ** 2
    )
    return (pose + prior) / q.shape[0]


@functools.partial(
    jax.jit, static_argnames=("steps", "ik_iterations", "learning_rate", "twist_weight", "knee_weight")
)
def calibrate_body(
    skeleton: Skeleton,
    Ts_waist_foot: ArrayLike,
    *,
    steps: int = 400,
    learning_rate: float = 2e-3,
    ik_iterations: int = 3,
    twist_weight: float = 1.0,
    knee_weight: float = 2e-6,
) -> Calibration:
    """Fit the legs' hip offsets and thigh/shank lengths to observed foot poses.

    Args:
      skeleton: the starting body (e.g. `template_skeleton(BodyDims(...))` from a rough guess); it needs a
        leg table (`Skeleton.legs`).
      Ts_waist_foot: (T, 2, 4, 4) observed foot frames in the waist frame over a stretch of varied motion
        (a few seconds of walking with the knees bending and straightening; standing alone is not enough).
      steps: Adam steps; learning_rate: Adam's step size in metres; ik_iterations: LM steps per Adam step.
      twist_weight, knee_weight: weights of the priors on hip rotation and ankle inversion, and on knee
        flexion (module docstring).

    Returns:
      `Calibration` with the fitted skeleton, its geometry, the last joint angles and the cost per step.
    """
    T = jnp.asarray(Ts_waist_foot, jnp.float32)
    if T.ndim != 4 or T.shape[1:] != (2, 4, 4):
        raise ValueError(f"Ts_waist_foot must have shape (T, 2, 4, 4), got {T.shape}")
    rotation_weight = 0.1
    posture = prior_weights(skeleton, twist_weight, knee_weight)
    start = leg_geometry(skeleton)
    params0 = _Params(start.hip_offset, jnp.zeros(2, jnp.float32))
    # Cosine decay to 1 % lets Adam settle in the flat valley of hip height against leg length.
    optimizer = optax.adam(optax.cosine_decay_schedule(learning_rate, steps, alpha=0.01))

    def step(carry, _):
        params, opt_state, q = carry
        body = with_leg_geometry(skeleton, _geometry(start, params))
        q = solve_ik(body, T, q, posture, iterations=ik_iterations, rotation_weight=rotation_weight)
        q = jax.lax.stop_gradient(q)
        loss, grad = jax.value_and_grad(_cost, argnums=2)(
            skeleton, start, params, q, T, posture, rotation_weight
        )
        updates, opt_state = optimizer.update(grad, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state, q), loss

    q0 = solve_ik(skeleton, T, None, posture, iterations=ik_iterations, rotation_weight=rotation_weight)
    (params, _, q), losses = jax.lax.scan(step, (params0, optimizer.init(params0), q0), None, length=steps)
    geometry = _geometry(start, params)
    return Calibration(with_leg_geometry(skeleton, geometry), geometry, q, losses)
