"""FK and IK of the leg chain: IK of FK recovers poses, limits hold, batch shapes, gradients, no retracing."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import kinematics as kin

SK = kin.template_skeleton()
POS_TOL_M = 1e-3  # the accuracy targets of the leg IK (docs/kinematics.md)
ROT_TOL_RAD = np.radians(0.5)


def _targets(key, shape, margin=0.05):
    q = kin.sample_angles(SK, jax.random.key(key), shape, margin)
    return q, kin.foot_poses(SK, q)


def test_fk_shapes_and_zero_pose():
    for shape in [(), (1,), (5, 7)]:
        q = jnp.zeros((*shape, SK.n_joints), jnp.float32)
        T = kin.forward_kinematics(SK, q)
        assert T.shape == (*shape, SK.n_links, 4, 4) and T.dtype == jnp.float32
    F = kin.foot_poses(SK, jnp.zeros(SK.n_joints, jnp.float32))
    # Standing: feet flat under the hips, left at +y.
    np.testing.assert_allclose(F[:, :3, :3], np.broadcast_to(np.eye(3), (2, 3, 3)), atol=1e-7)
    assert F[0, 1, 3] > 0 > F[1, 1, 3]
    with pytest.raises(ValueError, match="shape"):
        kin.forward_kinematics(SK, jnp.zeros(5))


def test_joint_signs_name_the_motion():
    """Positive flexion moves the ankle forward, positive knee flexion moves it back, abduction outward."""
    zero = np.zeros(SK.n_joints, np.float32)
    base = np.asarray(kin.foot_poses(SK, zero))
    for side, out_sign in ((0, 1.0), (1, -1.0)):

        def foot(name, angle, side=side):
            q = zero.copy()
            q[SK.joint_index(name)] = angle
            return np.asarray(kin.foot_poses(SK, q))[side, :3, 3] - base[side, :3, 3]

        prefix = ("left_", "right_")[side]
        assert foot(prefix + "hip_flexion", 0.3)[0] > 0.05
        assert foot(prefix + "knee_flexion", 0.3)[0] < -0.05
        assert out_sign * foot(prefix + "hip_abduction", 0.3)[1] > 0.05


def test_analytic_guess_is_exact_inside_the_limits():
    q, T = _targets(0, (256,), margin=0.0)
    dp, dr = kin.pose_error(SK, kin.analytic_ik(SK, T), T)
    assert float(dp.max()) < 1e-5 and float(dr.max()) < 1e-4


def test_ik_of_fk_recovers_poses_and_respects_limits():
    q, T = _targets(1, (256,))
    sol = kin.solve_ik(SK, T)
    dp, dr = kin.pose_error(SK, sol, T)
    assert float(dp.max()) < POS_TOL_M and float(dr.max()) < ROT_TOL_RAD
    assert bool(jnp.all(sol >= SK.lower[None] - 1e-6)) and bool(jnp.all(sol <= SK.upper[None] + 1e-6))
    assert sol.dtype == jnp.float32


def test_batch_shapes_and_warm_start():
    for shape in [(), (1,), (5, 7)]:
        q, T = _targets(2, shape)
        sol = kin.solve_ik(SK, T, q_init=q)
        assert sol.shape == (*shape, SK.n_joints)
        dp, dr = kin.pose_error(SK, sol, T)
        assert float(dp.max()) < POS_TOL_M and float(dr.max()) < ROT_TOL_RAD


def test_warm_start_follows_a_sequence():
    """Frame-to-frame warm starting with the previous solution tracks a smooth motion."""
    t = jnp.linspace(0.0, 1.0, 20, dtype=jnp.float32)
    q = jnp.zeros((20, SK.n_joints), jnp.float32)
    q = q.at[:, 2].set(0.2 + 0.4 * jnp.sin(6.0 * t)).at[:, 3].set(0.7 + 0.5 * jnp.sin(6.0 * t))
    T = kin.foot_poses(SK, q)
    prev = jnp.zeros((1, SK.n_joints), jnp.float32)
    for i in range(20):
        prev = kin.solve_ik(SK, T[i : i + 1], q_init=prev)
        dp, dr = kin.pose_error(SK, prev, T[i : i + 1])
        assert float(dp.max()) < POS_TOL_M and float(dr.max()) < ROT_TOL_RAD


def _walking_pose(n: int, key: int) -> jnp.ndarray:
    """Mild walking-like angles (flexions only), well inside the limits."""
    u = jax.random.uniform(jax.random.key(key), (n, 2, 4), jnp.float32)
    q = jnp.zeros((n, SK.n_joints), jnp.float32)
    for side, leg in enumerate(SK.legs):
        q = q.at[:, leg[2]].set(-0.3 + 0.6 * u[:, side, 0])  # hip flexion
        q = q.at[:, leg[3]].set(0.1 + 0.4 * u[:, side, 1])  # knee
        q = q.at[:, leg[4]].set(-0.2 + 0.3 * u[:, side, 2])  # ankle
    return q


def test_unreachable_targets_give_the_closest_straight_leg():
    T = kin.foot_poses(SK, _walking_pose(8, 3))
    T = T.at[..., 2, 3].add(-0.3)  # well below reach
    sol = kin.solve_ik(SK, T)
    assert bool(jnp.all(jnp.isfinite(sol)))
    knees = sol[:, [SK.joint_index("left_knee_flexion"), SK.joint_index("right_knee_flexion")]]
    assert float(knees.max()) < 0.02  # fully extended toward the target
    hip = kin.forward_kinematics(SK, sol)[:, SK.link_index("left_thigh"), :3, 3]
    reach = float(kin.leg_geometry(SK).thigh_length[0] + kin.leg_geometry(SK).shank_length[0])
    ankle = kin.foot_poses(SK, sol)[:, 0, :3, 3]
    np.testing.assert_allclose(jnp.linalg.norm(ankle - hip, axis=-1), reach, atol=2e-3)
    # The miss is no worse than the distance beyond reach (closest point of the reachable sphere).
    beyond = jnp.linalg.norm(T[:, 0, :3, 3] - hip, axis=-1) - reach
    miss = jnp.linalg.norm(T[:, 0, :3, 3] - ankle, axis=-1)
    assert bool(jnp.all(miss <= beyond + 0.02))


def _jacobian_fd(f, x, eps=1e-6):
    cols = []
    for i in range(x.size):
        d = jnp.zeros(x.size, x.dtype).at[i].set(eps).reshape(x.shape)
        cols.append((f(x + d) - f(x - d)) / (2 * eps))
    return jnp.stack(cols, -1)


def test_gradients_match_finite_differences():
    """Implicit-function gradients (forward and reverse mode) equal central differences of the solver,
    for a reachable frame and one 10 cm beyond reach (batched: one compilation for both)."""
    T = kin.foot_poses(SK, _walking_pose(2, 4)).astype(jnp.float64)
    T = T.at[1, :, 2, 3].add(-0.1)

    def f(dx):
        return kin.solve_ik(SK, T.at[..., :3, 3].add(dx), iterations=64)

    x0 = jnp.zeros((2, 2, 3), jnp.float64)
    J_fwd = jax.jacfwd(f)(x0)  # (frame, joint, frame', foot, xyz)
    J_fd = _jacobian_fd(f, x0).reshape(J_fwd.shape)
    assert bool(jnp.all(jnp.isfinite(J_fwd)))
    for frame in range(2):
        block = J_fd[frame, :, frame]
        np.testing.assert_allclose(
            J_fwd[frame, :, frame], block, atol=1e-4 * max(1.0, float(jnp.abs(block).max()))
        )
    v = jnp.arange(2 * SK.n_joints, dtype=jnp.float64).reshape(2, SK.n_joints)
    g_rev = jax.grad(lambda x: jnp.sum(v * f(x)))(x0)
    np.testing.assert_allclose(g_rev, jnp.einsum("fj,fjgek->gek", v, J_fwd), rtol=1e-8, atol=1e-8)


def test_no_recompilation_for_same_shapes():
    traces = []

    @jax.jit
    def track(T, q):
        traces.append(1)
        return kin.solve_ik(SK, T, q_init=q)

    q, T = _targets(5, (3,))
    track(T, q).block_until_ready()
    size = kin.solve_ik._cache_size()
    for key in (6, 7, 8):
        q, T = _targets(key, (3,))
        track(T, q).block_until_ready()
        kin.solve_ik(SK, T, q_init=q).block_until_ready()
    kin.solve_ik(SK, T, q_init=q).block_until_ready()
    size_after = kin.solve_ik._cache_size()
    for key in (9, 10):
        q, T = _targets(key, (3,))
        kin.solve_ik(SK, T, q_init=q).block_until_ready()
    assert len(traces) == 1
    assert kin.solve_ik._cache_size() == size_after <= size + 1


def test_bad_targets_are_refused():
    with pytest.raises(ValueError, match=r"\(\*batch, 2, 4, 4\)"):
        kin.solve_ik(SK, jnp.zeros((3, 4, 4)))
