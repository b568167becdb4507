"""Inverse kinematics of both feet: analytic initial guess, then damped least squares (Levenberg-Marquardt).

Batching: targets `Ts_waist_foot` are (*batch, 2, 4, 4) (left, right); solutions are (*batch, J). The
solver is written for one frame and vmapped.

Method. Each frame starts from the closed-form solution of the 6-DoF humanoid leg (hip z-x-y, knee y,
ankle y-x with intersecting axes; Kajita et al. 2014, section 2.5), which is exact for the template body
and a good guess for any chain with the same joint order; with a warm start (the previous frame's
solution) the better of the two per leg is kept. Then a fixed number of Levenberg-Marquardt steps in a
`lax.fori_loop` minimise the weighted pose residual (position in metres, orientation as a rotation vector
times `rotation_weight` metres per radian), with an optional posture prior pulling chosen joints toward
the neutral stance, and project onto the joint limits after every step (projected LM). Targets beyond
full extension converge to the closest reachable pose in that weighted sense; nothing divides by a
quantity that can vanish, so no NaN.

Gradients: implicit differentiation (a `custom_jvp`), not unrolled iterations. The solution q* is
defined by the LM fixed point g(q*, targets, skeleton) = 0 with g = J^T W r + prior; differentiating that
equation (implicit function theorem) on the joints that are not at a limit gives dq* exactly at the
solution, independent of the iteration count, the initial guess (whose acos/atan2 branches are not
differentiated at all) and the warm start, at the cost of one J x J Jacobian of g and one solve. Joints
held at a limit follow their limit. Being a JVP rule, it serves forward mode (jacfwd) and reverse mode
(grad, vjp) alike; d q*/d skeleton comes out of the same rule (used by calibration tests).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from ._fk import foot_poses, link_rotations_translations
from ._geometry import matvec3, rot_x, rot_y, so3_log
from ._skeleton import CANONICAL_AXES, Skeleton

# A joint closer than this to a limit counts as held by it in the implicit derivative (radians).
_LIMIT_TOL = 1e-6
_IFT_RIDGE = 1e-10


def _leg_angles_canonical(p_hip: Array, R_foot: Array, p_foot: Array, thigh: Array, shank: Array) -> Array:
    """Closed-form angles (hip z, x, y; knee y; ankle y, x) of legs about the canonical +axes.

    Shapes: (..., 3), (..., 3, 3), (..., 3), (...), (...) -> (..., 6). Targets beyond reach clamp the knee
    straight and aim the leg at the target; every `arccos`/`arcsin` argument is clipped and `arctan2` of
    (0, 0) is 0, so no NaN.
    """
    r = jnp.sum(R_foot * (p_hip - p_foot)[..., :, None], axis=-2)  # R^T (hip - ankle): in the foot frame
    rx, ry, rz = r[..., 0], r[..., 1], r[..., 2]
    C = jnp.maximum(jnp.sqrt(rx * rx + ry * ry + rz * rz), 1e-9)
    cos_knee = (C * C - thigh * thigh - shank * shank) / (2.0 * thigh * shank)
    knee = jnp.arccos(jnp.clip(cos_knee, -1.0, 1.0))
    # Keep the ankle roll within +-90 degrees also when the hip is below the ankle (foot raised high).
    up = jnp.where(rz >= 0.0, 1.0, -1.0).astype(r.dtype)
    ankle_roll = jnp.arctan2(up * ry, up * rz)
    alpha = jnp.arcsin(jnp.clip(thigh * jnp.sin(knee) / C, -1.0, 1.0))
    ankle_pitch = -jnp.arctan2(rx, up * jnp.sqrt(ry * ry + rz * rz)) - alpha
    ankle_pitch = jnp.mod(ankle_pitch + jnp.pi, 2.0 * jnp.pi) - jnp.pi
    # R_foot = R_thigh Ry(knee + ankle_pitch) Rx(ankle_roll): peel the lower joints off.
    M = R_foot @ jnp.swapaxes(
        rot_y(knee + ankle_pitch) @ rot_x(ankle_roll), -1, -2
    )  # Rz(yaw) Rx(roll) Ry(pitch)
    yaw = jnp.arctan2(-M[..., 0, 1], M[..., 1, 1])
    roll = jnp.arcsin(jnp.clip(M[..., 2, 1], -1.0, 1.0))
    pitch = jnp.arctan2(-M[..., 2, 0], M[..., 2, 2])
    return jnp.stack([yaw, roll, pitch, knee, ankle_pitch, ankle_roll], axis=-1)


def _zero_pose_points(skeleton: Skeleton, dtype) -> Array:
    """Hip, knee and ankle joint centres of each leg at zero angles, (2, 3, 3), by composing only the
    fixed offsets along each path (joint rotations are identity at zero)."""
    jl = skeleton.joint_link
    offsets = skeleton.T_parent_link.astype(dtype)
    out = []
    for leg in skeleton.legs:
        pts = []
        for link in (jl[leg[0]], jl[leg[3]], jl[leg[4]]):
            T = offsets[0]
            for a in skeleton.ancestors(link)[1:]:
                T = T @ offsets[a]
            pts.append(T[:3, 3])
        out.append(jnp.stack(pts))
    return jnp.stack(out)


def _analytic_one(skeleton: Skeleton, T_target: Array) -> Array:
    """Analytic guess for one frame. Shape: (2, 4, 4) -> (J,)."""
    dtype = T_target.dtype
    q = skeleton.q_neutral.astype(dtype)
    if skeleton.legs is None:
        return q
    pts = _zero_pose_points(skeleton, dtype)
    hip, knee, ankle = pts[:, 0], pts[:, 1], pts[:, 2]
    angles = _leg_angles_canonical(
        hip,
        T_target[:, :3, :3],
        T_target[:, :3, 3],
        jnp.linalg.norm(knee - hip, axis=-1),
        jnp.linalg.norm(ankle - knee, axis=-1),
    )
    legs = np.asarray(skeleton.legs)  # (2, 6)
    # The joints' axes may be the canonical ones or their negatives (positive = flexion etc.).
    signs = jnp.einsum(
        "lja,ja->lj", skeleton.joint_axis.astype(dtype)[legs], jnp.asarray(CANONICAL_AXES, dtype)
    )
    q = q.at[legs].set(signs * angles)
    return jnp.clip(q, skeleton.lower.astype(dtype), skeleton.upper.astype(dtype))


class _Layout(NamedTuple):
    """Static layout of the normal equations: B blocks of n_b joints solved independently."""

    joints: np.ndarray  # (B, n_b) joint indices of each block
    moves: np.ndarray  # (B, 2, n_b) 1 where that joint moves that foot
    uses_foot: np.ndarray  # (B, 2) which feet's residual rows the block sees
    free: np.ndarray  # (J,) bool: joints in some block (others, e.g. toes, keep their initial value)


@functools.lru_cache(maxsize=64)
def _layout_of(feet_joints: tuple[tuple[int, ...], tuple[int, ...]], n_joints: int) -> _Layout:
    a, b = feet_joints
    if not (set(a) & set(b)) and len(a) == len(b):
        # Legs share no joint: the normal equations are block diagonal, two 6x6 solves (stacked).
        blocks = (a, b)
    else:
        blocks = (tuple(sorted(set(a) | set(b))),)
    joints = np.asarray(blocks)
    moves = np.asarray(
        [[[j in feet_joints[e] for j in block] for e in range(2)] for block in blocks], np.float32
    )
    uses = moves.any(axis=-1)
    free = np.zeros(n_joints, bool)
    free[joints.reshape(-1)] = True
    return _Layout(joints, moves, uses, free)


def _layout(skeleton: Skeleton) -> _Layout:
    feet_joints = tuple(
        tuple(skeleton.link_joint[i] for i in skeleton.ancestors(foot) if skeleton.link_joint[i] >= 0)
        for foot in skeleton.feet
    )
    return _layout_of(feet_joints, skeleton.n_joints)


def _residual_and_jacobian(skeleton: Skeleton, q: Array, T_target: Array, rotation_weight: float):
    """The weighted residual r (12,) = per foot (target - current position, w log(R_target R^T)), and per
    block the weighted Jacobian (B, 12, n_b) with r(q + dq) ~ r - J dq on that block's joints."""
    R, t = link_rotations_translations(skeleton, q)
    feet = np.asarray(skeleton.feet)
    dp = T_target[:, :3, 3] - t[feet]
    dr = so3_log(T_target[:, :3, :3] @ jnp.swapaxes(R[feet], -1, -2))
    r = jnp.concatenate([dp, rotation_weight * dr], axis=-1)  # (2, 6)
    lay = _layout(skeleton)
    links = np.asarray(skeleton.joint_link)[lay.joints]  # (B, n_b)
    z = matvec3(
        R[links], skeleton.joint_axis.astype(q.dtype)[lay.joints]
    )  # joint axes, waist frame (B, n_b, 3)
    o = t[links]
    rows = []
    for e in range(2):
        m = jnp.broadcast_to(jnp.asarray(lay.moves[:, e, :, None], q.dtype), z.shape)
        p = jnp.broadcast_to(t[feet[e]], o.shape)
        rows += [jnp.cross(z, p - o) * m, rotation_weight * z * m]
    J = jnp.swapaxes(jnp.concatenate(rows, axis=-1), -1, -2)  # (B, 12, n_b)
    return r, J


def _cholesky_solve(A: Array, b: Array) -> Array:
    """Solve A x = b for small SPD matrices, batched over leading axes: (..., n, n), (..., n) -> (..., n).

    An unrolled Cholesky factorisation: for 6x6 systems a few dozen elementwise operations that XLA fuses,
    where a batch of LAPACK calls pays a library call per problem on the CPU (docs/kinematics.md has the
    timings). The pivots are floored, so a semidefinite `A` still gives finite values.
    """
    n = A.shape[-1]
    zero = jnp.zeros(A.shape[:-2], A.dtype)
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        s = A[..., j, j] - sum((L[j][k] * L[j][k] for k in range(j)), zero)
        L[j][j] = jnp.sqrt(jnp.maximum(s, 1e-12))
        for i in range(j + 1, n):
            L[i][j] = (A[..., i, j] - sum((L[i][k] * L[j][k] for k in range(j)), zero)) / L[j][j]
    y = []
    for i in range(n):
        y.append((b[..., i] - sum((L[i][k] * y[k] for k in range(i)), zero)) / L[i][i])
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum((L[k][i] * x[k] for k in range(i + 1, n)), zero)) / L[i][i]
    return jnp.stack(x, axis=-1)


def _gradient_terms(skeleton, q, T_target, posture_weight, rotation_weight):
    """Per block: g_b = J_b^T r + w (q_neutral - q) (B, n_b), J_b (B, 12, n_b), and r (12,)."""
    lay = _layout(skeleton)
    r, J = _residual_and_jacobian(skeleton, q, T_target, rotation_weight)
    r_rows = r.reshape(1, 12) * jnp.asarray(np.repeat(lay.uses_foot, 6, axis=-1), q.dtype)  # (B, 12)
    q_neutral = skeleton.q_neutral.astype(q.dtype)
    prior = posture_weight[lay.joints] * (q_neutral[lay.joints] - q[lay.joints])
    g = jnp.sum(J * r_rows[:, :, None], axis=1) + prior  # J^T r
    return g, J, r_rows


def _stationarity(skeleton, q, T_target, posture_weight, rotation_weight):
    """g(q) (J,): zero at the LM fixed point on the block joints when no limit is active; 0 elsewhere."""
    g, _, _ = _gradient_terms(skeleton, q, T_target, posture_weight, rotation_weight)
    return jnp.zeros_like(q).at[_layout(skeleton).joints].set(g)


def _lm_iterations(skeleton, T_target, q, posture_weight, iterations, rotation_weight, damping):
    lay = _layout(skeleton)
    lower = skeleton.lower.astype(q.dtype)[lay.joints]
    upper = skeleton.upper.astype(q.dtype)[lay.joints]
    n_b = lay.joints.shape[-1]
    eye = jnp.eye(n_b, dtype=q.dtype)

    def step(_, q):
        g, J, r_rows = _gradient_terms(skeleton, q, T_target, posture_weight, rotation_weight)
        # Levenberg-Marquardt damping that grows with the squared residual (as pytorch-kinematics'
        # lm_damping): far targets (unreachable) take short, stable steps; near ones converge fast.
        lam = damping + 0.1 * jnp.sum(r_rows * r_rows, axis=-1)
        H = (
            jnp.einsum("bri,brj->bij", J, J)
            + jnp.broadcast_to(eye, J.shape[:1] + eye.shape)
            * (posture_weight[lay.joints] + lam[:, None])[:, :, None]
        )
        dq = _cholesky_solve(H, g)
        return q.at[lay.joints].set(jnp.clip(q[lay.joints] + dq, lower, upper))

    return jax.lax.fori_loop(0, iterations, step, q)


def _pose_cost(skeleton, q, T_target, rotation_weight):
    """Per-foot squared weighted pose residual. Shapes: (J,), (2, 4, 4) -> (2,)."""
    R, t = link_rotations_translations(skeleton, q)
    feet = np.asarray(skeleton.feet)
    dp = T_target[:, :3, 3] - t[feet]
    dr = so3_log(T_target[:, :3, :3] @ jnp.swapaxes(R[feet], -1, -2))
    return jnp.sum(dp * dp, -1) + rotation_weight**2 * jnp.sum(dr * dr, -1)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1, 2, 3))
def _solve_one(iterations, rotation_weight, damping, has_init, skeleton, T_target, q_init, posture_weight):
    q0 = _analytic_one(skeleton, T_target)
    if has_init:
        q_init = jnp.clip(q_init, skeleton.lower.astype(q0.dtype), skeleton.upper.astype(q0.dtype))
        if skeleton.legs is None:
            q0 = q_init
        else:
            # Keep the warm start per leg unless the analytic guess fits that foot better. (Two FK calls:
            # one FK of the stacked pair trips an XLA layout-verifier bug inside lax.scan, jax 0.10.2.)
            cost_analytic = _pose_cost(skeleton, q0, T_target, rotation_weight)
            cost_warm = _pose_cost(skeleton, q_init, T_target, rotation_weight)
            for side, leg in enumerate(skeleton.legs):
                idx = np.asarray(leg)
                q0 = q0.at[idx].set(jnp.where(cost_warm[side] <= cost_analytic[side], q_init[idx], q0[idx]))
    return _lm_iterations(skeleton, T_target, q0, posture_weight, iterations, rotation_weight, damping)


@_solve_one.defjvp
def _solve_one_jvp(iterations, rotation_weight, damping, has_init, primals, tangents):
    skeleton, T_target, q_init, posture_weight = primals
    d_skeleton, d_target, _, d_posture = tangents
    q = _solve_one(iterations, rotation_weight, damping, has_init, skeleton, T_target, q_init, posture_weight)
    lower, upper = skeleton.lower.astype(q.dtype), skeleton.upper.astype(q.dtype)
    at_lower = q <= lower + _LIMIT_TOL
    at_upper = q >= upper - _LIMIT_TOL
    in_block = _layout(skeleton).free
    free = ~(at_lower | at_upper) & jnp.asarray(in_block)
    # Joints held at a limit move with the limit; the free ones solve the linearised fixed-point equation.
    dq_held = jnp.where(at_lower, d_skeleton.lower, jnp.where(at_upper, d_skeleton.upper, 0.0)).astype(
        q.dtype
    )
    dq_held = jnp.where(jnp.asarray(in_block), dq_held, 0.0)

    def g(q, skeleton, T_target, posture_weight):
        return _stationarity(skeleton, q, T_target, posture_weight, rotation_weight)

    # dg/dq is a primal (not tangent) quantity, so that reverse mode can transpose the rule.
    n = skeleton.n_joints
    _, dg = jax.jvp(g, (q, skeleton, T_target, posture_weight), (dq_held, d_skeleton, d_target, d_posture))
    H = jax.jacfwd(g)(q, skeleton, T_target, posture_weight)
    # A tiny ridge keeps the derivative finite at the straight-knee singularity without biasing it
    # elsewhere (the solver's own damping, 1e-6, would: the weighted J^T J has eigenvalues near 1e-5).
    H = H - _IFT_RIDGE * jnp.eye(n, dtype=q.dtype)
    both_free = free[:, None] & free[None, :]
    H_free = jnp.where(both_free, H, 0.0) + jnp.diag(jnp.where(free, 0.0, 1.0).astype(q.dtype))
    dq_free = jnp.linalg.solve(H_free, -jnp.where(free, dg, 0.0))
    return q, jnp.where(free, dq_free, dq_held)


def _check_targets(T: Array) -> Array:
    T = jnp.asarray(T)
    if not jnp.issubdtype(T.dtype, jnp.floating):
        T = T.astype(jnp.float32)
    if T.ndim < 3 or T.shape[-3:] != (2, 4, 4):
        raise ValueError(f"Ts_waist_foot must have shape (*batch, 2, 4, 4) (left, right), got {T.shape}")
    return T


@functools.partial(jax.jit, static_argnames=("iterations", "rotation_weight", "damping"))
def solve_ik(
    skeleton: Skeleton,
    Ts_waist_foot: ArrayLike,
    q_init: ArrayLike | None = None,
    posture_weight: ArrayLike | None = None,
    *,
    iterations: int = 8,
    rotation_weight: float = 0.1,
    damping: float = 1e-6,
) -> Array:
    """Joint angles that put both feet at `Ts_waist_foot`.

    Args:
      skeleton: the leg chain.
      Ts_waist_foot: (*batch, 2, 4, 4) target foot frames (left, right) in the waist frame.
      q_init: optional warm start (*batch, J), e.g. the previous frame's solution.
      posture_weight: optional (J,) weights of a prior pulling joints toward `skeleton.q_neutral` (zero:
        none). Keep it zero to hit reachable targets exactly; calibration uses it to pin the twists.
      iterations: Levenberg-Marquardt steps after the initial guess (fixed: jit-friendly, no early exit).
      rotation_weight: metres of position error worth one radian of orientation error.
      damping: the constant part of the LM damping.

    Returns:
      q (*batch, J), inside the joint limits. Differentiable (implicit function theorem; module docstring).
    """
    T = _check_targets(Ts_waist_foot)
    batch = T.shape[:-3]
    dtype = T.dtype
    n = skeleton.n_joints
    has_init = q_init is not None
    q_init = (
        jnp.zeros((*batch, n), dtype)
        if q_init is None
        else jnp.broadcast_to(jnp.asarray(q_init, dtype), (*batch, n))
    )
    w = (
        jnp.zeros(n, dtype)
        if posture_weight is None
        else jnp.broadcast_to(jnp.asarray(posture_weight, dtype), (n,))
    )
    solve = functools.partial(_solve_one, iterations, float(rotation_weight), float(damping), has_init)
    flat_T = T.reshape(-1, 2, 4, 4)
    flat_init = q_init.reshape(-1, n)
    q = jax.vmap(solve, in_axes=(None, 0, 0, None))(skeleton, flat_T, flat_init, w)
    return q.reshape(*batch, n)


@jax.jit
def analytic_ik(skeleton: Skeleton, Ts_waist_foot: ArrayLike) -> Array:
    """The closed-form initial guess alone (exact for the template body within its limits).

    Shape: (*batch, 2, 4, 4) -> (*batch, J).
    """
    T = _check_targets(Ts_waist_foot)
    flat = jax.vmap(_analytic_one, in_axes=(None, 0))(skeleton, T.reshape(-1, 2, 4, 4))
    return flat.reshape(*T.shape[:-3], skeleton.n_joints)


@jax.jit
def pose_error(skeleton: Skeleton, q: ArrayLike, Ts_waist_foot: ArrayLike) -> tuple[Array, Array]:
    """Position error (metres) and orientation error (radians) of each foot.

    Shapes: (*batch, J), (*batch, 2, 4, 4) -> (*batch, 2), (*batch, 2).
    """
    T = _check_targets(Ts_waist_foot)
    F = foot_poses(skeleton, jnp.asarray(q, T.dtype))
    dp = jnp.linalg.norm(T[..., :3, 3] - F[..., :3, 3], axis=-1)
    dr = jnp.linalg.norm(so3_log(T[..., :3, :3] @ jnp.swapaxes(F[..., :3, :3], -1, -2)), axis=-1)
    return dp, dr
