"""The Lower Limb Transformer: shapes, masking laws, finiteness, purity of the split apply."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from llt_jax import LLTConfig, init_model

TINY = LLTConfig(window=8, d_foot=16, foot_layers=1, fusion_layers=1, heads=2, mlp_hidden=16)


@pytest.fixture(
    scope="module",
    params=[(False, False), (True, False), (True, True)],
    ids=["features", "with-differences", "with-odometry"],
)
def tiny(request):
    # Every law below holds with and without the frame-difference and odometry inputs.
    differences, odometry = request.param
    apply_fn, params = init_model(
        dataclasses.replace(TINY, frame_differences=differences, odometry=odometry), jax.random.key(0)
    )
    # Perturb the zero-initialised parameters (biases, norms) so that every path carries signal.
    rng = np.random.default_rng(1)
    params = jax.tree_util.tree_map(
        lambda p: p + np.float32(0.1) * rng.normal(size=p.shape).astype(np.float32), params
    )
    return jax.jit(apply_fn), apply_fn, params


def _inputs(seed, batch, p_visible=0.7):
    rng = np.random.default_rng(seed)
    feats = rng.normal(size=batch + (TINY.window, 2, 9)).astype(np.float32)
    vis = rng.uniform(size=batch + (TINY.window, 2)) < p_visible
    return jnp.asarray(feats), jnp.asarray(vis)


@pytest.mark.parametrize("batch", [(), (1,), (3, 1, 2)])
def test_shapes_over_batch_axes_and_vmap(tiny, batch):
    f, apply_fn, params = tiny
    feats, vis = _inputs(0, batch)
    out = f(params, feats, vis)
    assert out.shape == batch + (TINY.window, 3) and out.dtype == jnp.float32
    if batch:  # leading axes and vmap agree
        flat = jax.jit(jax.vmap(lambda x, v: apply_fn(params, x, v)))(
            feats.reshape((-1,) + feats.shape[-3:]), vis.reshape((-1,) + vis.shape[-2:])
        )
        np.testing.assert_allclose(np.asarray(flat).reshape(out.shape), np.asarray(out), rtol=1e-5, atol=1e-6)


@settings(max_examples=10)
@given(seed=st.integers(0, 2**16), p_visible=st.sampled_from([0.0, 0.3, 0.8, 1.0]))
def test_invisible_frames_change_nothing(tiny, seed, p_visible):
    f, _, params = tiny
    feats, vis = _inputs(seed, (2,), p_visible)
    junk = jnp.asarray(np.random.default_rng(seed + 1).normal(scale=100.0, size=feats.shape), jnp.float32)
    changed = jnp.where(vis[..., None], feats, junk)
    np.testing.assert_array_equal(np.asarray(f(params, feats, vis)), np.asarray(f(params, changed, vis)))


_GRADS = {}


def _grad(apply_fn):
    # One compiled gradient for every parametrisation.
    if apply_fn not in _GRADS:
        _GRADS[apply_fn] = jax.jit(jax.grad(lambda p, x, v: jnp.sum(apply_fn(p, x, v) ** 2), argnums=(0, 1)))
    return _GRADS[apply_fn]


@pytest.mark.parametrize("hidden", [(0,), (1,), (0, 1)])
def test_never_visible_foot_gives_finite_outputs_and_gradients(tiny, hidden):
    f, apply_fn, params = tiny
    feats, vis = _inputs(3, (2,), 0.8)
    vis = vis.at[..., list(hidden)].set(False)
    feats = feats.at[..., list(hidden), :].set(jnp.nan)  # whatever an invisible foot carries, even NaN
    out = f(params, feats, vis)
    assert bool(jnp.all(jnp.isfinite(out)))
    grads = _grad(apply_fn)(params, feats, vis)
    for g in jax.tree_util.tree_leaves(grads):
        assert bool(jnp.all(jnp.isfinite(g)))
    if hidden == (0,):  # the hidden foot's stream is zeroed: the other foot alone decides the output
        other = jnp.where(vis[..., None], feats, 0.0).at[..., 0, :].set(7.0)
        np.testing.assert_array_equal(np.asarray(f(params, other, vis)), np.asarray(out))


def test_apply_is_pure_and_compiles_once(tiny):
    _, apply_fn, params = tiny
    traces = []

    def counted(p, x, v):
        traces.append(1)
        return apply_fn(p, x, v)

    g = jax.jit(counted)
    feats, vis = _inputs(4, (5,))
    a = g(params, feats, vis)
    b = g(jax.tree_util.tree_map(lambda p: p * 1.0, params), feats + 0.0, vis)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert len(traces) == 1


def test_config_is_validated():
    with pytest.raises(ValueError, match="heads"):
        LLTConfig(d_foot=10, heads=4)
    assert LLTConfig.from_dict(__import__("json").loads(TINY.to_json())) == TINY
    with pytest.raises(ValueError, match="unknown keys"):
        LLTConfig.from_dict({"width": 3})


def test_shipped_model_loads_and_runs():
    from llt_jax import load_model

    apply_fn, params, config = load_model()
    # the shipped checkpoint: the default preset's model (the default architecture with the odometry
    # inputs), fine-tuned with the camera's frame interval as an input (its REPRODUCE.md)
    import dataclasses

    from training.learn.config import MODEL_PRESETS

    assert MODEL_PRESETS["default"] == LLTConfig(odometry=True)
    assert config == dataclasses.replace(MODEL_PRESETS["default"], rate_input=True)
    assert dataclasses.replace(config, rate_input=False) == MODEL_PRESETS["default"]
    feats, vis = jnp.zeros((config.window, 2, 9), jnp.float32), jnp.zeros((config.window, 2), bool)
    out = jax.jit(apply_fn)(params, feats, vis.at[:, 0].set(True))
    assert out.shape == (config.window, 3) and bool(jnp.all(jnp.isfinite(out)))


def test_small_and_large_batches_take_the_same_math(tiny):
    # StackedLinear uses per-stream 2-D dots for few rows and one batched dot (streams first) for many: both
    # must agree.
    f, _, params = tiny
    feats, vis = _inputs(5, (1,))
    many = f(params, jnp.repeat(feats, 40, 0), jnp.repeat(vis, 40, 0))  # 40 x 8 rows > 256
    np.testing.assert_allclose(np.asarray(many[:1]), np.asarray(f(params, feats, vis)), rtol=1e-5, atol=1e-6)


def _planar(psi, p):
    c, s = np.cos(psi), np.sin(psi)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:2, 3] = p
    return T


def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def test_odometry_gives_the_floor_frames_motion_about_the_point_that_stood_still():
    """Leg odometry's law: the camera's floor frame F(t) moves by (d, dpsi) between frames; a foot whose toe
    (or whole sole) stands still in the world yields exactly that motion in its toe entries."""
    from kinematics._geometry import rot6d_from_matrix
    from llt_jax._model import ODOMETRY_CONTACTS, ODOMETRY_SCALE, _odometry

    rng = np.random.default_rng(5)
    toe, heel = ODOMETRY_CONTACTS.astype(np.float64)
    floors = [_planar(0.3, [0.2, -0.1])]
    for _ in range(3):  # each step: a known planar motion of the floor frame, in the previous frame
        floors.append(floors[-1] @ _planar(rng.uniform(-0.05, 0.05), rng.uniform(-0.06, 0.06, 2)))
    R0 = _planar(-0.4, [0, 0])[:3, :3] @ _rot_y(0.2)
    T_world_foot = [np.eye(4) for _ in floors]
    for k, pitch in enumerate([0.2, 0.2, 0.35, 0.5]):  # flat, then rolling over a toe fixed in the world
        R = _planar(-0.4, [0, 0])[:3, :3] @ _rot_y(pitch)
        T_world_foot[k][:3, :3] = R
        T_world_foot[k][:3, 3] = np.array([1.0, 0.5, 0.09]) + R0 @ toe - R @ toe
    feats = []
    for F, T in zip(floors, T_world_foot, strict=True):
        A = np.linalg.inv(F) @ T  # the foot in the floor frame
        f = np.concatenate([A[:3, 3], np.asarray(rot6d_from_matrix(A[:3, :3]))])
        feats.append([f, np.zeros(9)])  # the right foot unseen
    feats = jnp.asarray(np.array(feats), jnp.float32)
    visible = jnp.asarray(np.array([[True, False]] * 4))
    odo = np.asarray(_odometry(jnp.where(visible[..., None], feats, 0.0), visible))
    assert odo.shape == (4, 2, 5)
    np.testing.assert_array_equal(odo[0], 0.0)  # no previous frame
    np.testing.assert_array_equal(odo[:, 1], 0.0)  # the unseen foot
    for k in range(1, 4):
        step = np.linalg.inv(floors[k - 1]) @ floors[k]
        dpsi = np.arctan2(step[1, 0], step[0, 0])
        np.testing.assert_allclose(odo[k, 0, 4] / ODOMETRY_SCALE[1], dpsi, atol=2e-6)
        np.testing.assert_allclose(odo[k, 0, 0:2] / ODOMETRY_SCALE[0], step[:2, 3], atol=2e-6)
        if k == 1:  # the foot still flat: the heel stood still too
            np.testing.assert_allclose(odo[k, 0, 2:4] / ODOMETRY_SCALE[0], step[:2, 3], atol=2e-6)
        else:  # rolling over the toe: the heel rose and moved, its entries are not the motion
            assert np.abs(odo[k, 0, 2:4] / ODOMETRY_SCALE[0] - step[:2, 3]).max() > 5e-3
