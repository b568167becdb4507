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


@pytest.fixture(scope="module", params=[False, True], ids=["features", "with-differences"])
def tiny(request):
    # Every law below holds with and without the frame-difference inputs.
    apply_fn, params = init_model(
        dataclasses.replace(TINY, frame_differences=request.param), jax.random.key(0)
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
    assert config == LLTConfig()  # the shipped checkpoint has the default architecture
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
