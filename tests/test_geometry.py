"""The two geometry modules: `kinematics._geometry` (JAX) and `kinematics.geometry_np` (NumPy).

Laws over batch shapes, gradients at the non-smooth points (zero vectors, the identity rotation), and the
two modules against each other and against scipy.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from kinematics import _geometry as G
from kinematics import geometry_np as gnp

SHAPES = [(), (1,), (3, 1, 2)]


def _rotations(shape, seed=0) -> np.ndarray:
    n = int(np.prod(shape)) if shape else 1
    R = Rotation.random(n, random_state=seed).as_matrix()
    return R.reshape(*shape, 3, 3)


@pytest.mark.parametrize(
    "fn",
    [
        lambda x: G.safe_norm(x),
        lambda x: jnp.sum(G.safe_normalize(x)),
        lambda x: G.safe_div(x[0], x[1]),
        lambda x: G.safe_arctan2(x[0], x[1]),
        lambda x: jnp.sum(G.so3_exp(x)),
        lambda x: jnp.sum(G.so3_log(G.so3_exp(x))),
        lambda x: jnp.sum(G.matrix_from_rot6d(jnp.concatenate([x, x]))),
        lambda x: jnp.sum(G.floor_frame(x)),
    ],
    ids=["norm", "normalize", "div", "arctan2", "so3_exp", "so3_log", "rot6d", "floor_frame"],
)
def test_gradients_are_finite_at_zero(fn):
    g = jax.grad(fn)(jnp.zeros(3))
    assert np.all(np.isfinite(np.asarray(g))), g


def test_safe_values_at_zero_and_away_from_it():
    assert float(G.safe_norm(jnp.zeros(3))) == 0.0
    np.testing.assert_array_equal(G.safe_normalize(jnp.zeros(3)), np.zeros(3))
    assert float(G.safe_div(1.0, 0.0)) == 0.0
    assert float(G.safe_arctan2(0.0, 0.0)) == 0.0
    x = np.array([3.0, -4.0, 12.0])
    np.testing.assert_allclose(G.safe_norm(x), 13.0)
    np.testing.assert_allclose(jax.grad(G.safe_norm)(jnp.asarray(x)), x / 13.0)
    np.testing.assert_allclose(
        G.wrap_angle(np.array([np.pi, -np.pi, 3 * np.pi + 0.1])), [-np.pi, -np.pi, -np.pi + 0.1]
    )


@pytest.mark.parametrize("shape", SHAPES)
def test_axis_rotations_agree_across_modules_and_with_scipy(shape):
    angle = np.random.default_rng(1).uniform(-np.pi, np.pi, shape)
    for axis, (fj, fn) in enumerate([(G.rot_x, gnp.rot_x), (G.rot_y, gnp.rot_y), (G.rot_z, gnp.rot_z)]):
        want = Rotation.from_rotvec(np.eye(3)[axis] * angle.reshape(-1, 1)).as_matrix().reshape(*shape, 3, 3)
        np.testing.assert_allclose(fn(angle), want, atol=1e-12)
        np.testing.assert_allclose(fj(angle), want, atol=1e-12)
        unit_axis = np.broadcast_to(np.eye(3)[axis], (*shape, 3))
        np.testing.assert_allclose(G.axis_angle_matrix(unit_axis, angle), want, atol=1e-12)
    np.testing.assert_allclose(
        gnp.rot_2d(angle), gnp.rot_z(angle)[..., :2, :2], atol=0
    )  # the 2-D rotation is the top-left block


@pytest.mark.parametrize("shape", SHAPES)
def test_rpy_matrix_is_the_product_of_axis_rotations(shape):
    rng = np.random.default_rng(2)
    yaw, pitch, roll = (rng.uniform(-np.pi, np.pi, shape) for _ in range(3))
    want = gnp.rot_z(yaw) @ gnp.rot_y(pitch) @ gnp.rot_x(roll)
    np.testing.assert_allclose(gnp.rpy_matrix(yaw, pitch, roll), want, atol=1e-12)


@pytest.mark.parametrize("shape", SHAPES)
def test_inverse_transforms_agree_and_compose_to_identity(shape):
    R = _rotations(shape, seed=3)
    t = np.random.default_rng(3).normal(size=(*shape, 3))
    T = gnp.make_transform(R, t)
    np.testing.assert_allclose(G.make_transform(R, t), T, atol=0)
    Tinv = gnp.invert_transform(T)
    np.testing.assert_allclose(T @ Tinv, np.broadcast_to(np.eye(4), T.shape), atol=1e-12)
    np.testing.assert_allclose(G.invert_transform(T), Tinv, atol=1e-12)
    p = np.random.default_rng(4).normal(size=(*shape, 3))
    np.testing.assert_allclose(gnp.transform_points(Tinv, gnp.transform_points(T, p)), p, atol=1e-12)


@pytest.mark.parametrize("shape", SHAPES)
def test_quaternions_round_trip_and_match_scipy(shape):
    R = _rotations(shape, seed=5)
    q = gnp.quat_from_matrix(R)
    assert np.all(q[..., 0] >= 0)
    xyzw = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()
    want = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], -1)
    want = np.where(want[:, :1] < 0, -want, want).reshape(*shape, 4)
    np.testing.assert_allclose(q, want, atol=1e-12)
    np.testing.assert_allclose(gnp.matrix_from_quat(q), R, atol=1e-12)
    # the JAX fit's structure-of-arrays form gives the same matrix for a unit quaternion
    soa = G.soa_matrix_from_quat(tuple(jnp.asarray(q[..., i]) for i in range(4)))
    np.testing.assert_allclose(np.stack([np.stack(r, -1) for r in soa], -2), R, atol=1e-12)


@given(st.floats(0.0, 1.0))
def test_slerp_interpolates_on_the_shortest_arc(w):
    q0 = gnp.quat_from_matrix(gnp.rot_z(0.2))
    q1 = -gnp.quat_from_matrix(gnp.rot_z(1.0))  # the same rotation as +q1: slerp takes the short way
    q = gnp.slerp(q0, q1, np.asarray(w))
    np.testing.assert_allclose(gnp.matrix_from_quat(q), gnp.rot_z(0.2 + 0.8 * w), atol=1e-12)


@pytest.mark.parametrize("shape", SHAPES)
def test_so3_exp_log_and_rot6d_round_trip(shape):
    omega = np.random.default_rng(6).normal(size=(*shape, 3))
    R = G.so3_exp(omega)
    np.testing.assert_allclose(
        R, Rotation.from_rotvec(omega.reshape(-1, 3)).as_matrix().reshape(*shape, 3, 3), atol=1e-12
    )
    np.testing.assert_allclose(G.so3_exp(G.so3_log(R)), R, atol=1e-10)
    np.testing.assert_allclose(G.matrix_from_rot6d(G.rot6d_from_matrix(R)), R, atol=1e-12)


def test_floor_frame_and_yaw_in_the_camera():
    # a camera looking straight ahead, level: up is -y; its floor frame is x forward (z_c), y left, z up
    F = G.floor_frame(jnp.array([0.0, -1.0, 0.0]))
    np.testing.assert_allclose(F, [[0, -1, 0], [0, 0, -1], [1, 0, 0]], atol=1e-12)
    R = F @ G.rot_z(0.3)  # a foot turned 0.3 rad to the left in that floor frame
    np.testing.assert_allclose(G.yaw_of(R, jnp.array([0.0, -1.0, 0.0])), 0.3, atol=1e-12)
    np.testing.assert_allclose(G.yaw_of(G.rot_z(-1.2)), -1.2, atol=1e-12)
    xy, yaw = G.planar_pose(G.make_transform(G.rot_z(0.5), jnp.array([1.0, 2.0, 3.0])))
    np.testing.assert_allclose(xy, [1.0, 2.0])
    np.testing.assert_allclose(yaw, 0.5)
