"""The Lower Limb Transformer (paper §3.2.2, Figure 4; DESIGN.md, "The Lower Limb Transformer").

Two streams, one per foot: the 9 features of each frame are embedded, with (`frame_differences`, the
default) their change since the previous frame and a flag, 19 inputs in all (features of invisible frames
are zeroed first, differences are zero unless the foot is visible in both frames, and a learned "visible"
embedding is added; with `odometry`, 5 more: each foot's planted-foot odometry, `_odometry`), a temporal
position encoding is added, and
self-attention blocks run whose keys are masked where that foot is invisible. A stream whose foot is never
visible in the window is zeroed explicitly (a fully masked attention row would otherwise come out as the
mean of all frames). Both streams are concatenated per frame, pass a fusion self-attention block, then an
MLP and a linear head give `(v_fwd, v_left, theta)` for every frame.

Batching: the module is written for leading batch axes `(..., N, 2, 9)`; the pure `apply_fn` from
`load_model` / `make_apply` can be `jit`ted, `vmap`ped and differentiated by any JAX code.

The two per-foot streams have their own weights (paper: "two Transformer blocks ... respectively") but are
computed together: every per-foot weight carries a leading axis of 2 and is applied with one einsum, which
is about twice as fast on CPU as two separate streams.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import pathlib
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx
from jax import Array

from kinematics._geometry import matrix_from_rot6d, safe_arctan2, wrap_angle

from ._imu import N_IMU

N_FEATURES = 9
DEFAULT_CHECKPOINT = pathlib.Path(__file__).resolve().parent / "checkpoints" / "default"
IMU_CHECKPOINT = pathlib.Path(__file__).resolve().parent / "checkpoints" / "imu"
"""The shipped model with IMU inputs (`LLTConfig.imu`), for recordings with a D435i's IMU."""


class ModelInputs(NamedTuple):
    """The model's optional input streams, one pytree for the tracker, its batch path and the trainer.
    A field is None where the stream is absent; the model then fills it as a frame without it."""

    imu: Array | None = None
    """Shape: (..., N, N_IMU). The per-frame IMU summary (`llt_jax._imu`), for a model with `imu`."""
    imu_valid: Array | None = None
    """Shape: (..., N) bool. Frames with a valid IMU summary."""
    frame_interval: Array | None = None
    """Shape: (...,). The camera's frame interval in model frames, for a model with `rate_input` (None: 1,
    the model's own rate)."""

    def for_model(self, config: LLTConfig) -> ModelInputs:
        """Only the streams a model of `config` takes (the others dropped, so a jitted caller does not
        trace them)."""
        return ModelInputs(
            imu=self.imu if config.imu else None,
            imu_valid=self.imu_valid if config.imu else None,
            frame_interval=self.frame_interval if config.rate_input else None,
        )


@dataclasses.dataclass(frozen=True)
class LLTConfig:
    """Sizes of the Lower Limb Transformer (the paper gives none; defaults chosen by measurement).

    The head predicts normalised outputs that are multiplied by `label_scale` (m/s, m/s, rad per frame), so
    that the three outputs, and their losses, are of order one.
    """

    window: int = 50
    """N, frames per window (paper §3.2.3)."""
    d_foot: int = 64
    """Width of each per-foot stream."""
    foot_layers: int = 2
    """Masked self-attention blocks per foot."""
    fusion_layers: int = 1
    """Self-attention blocks over the concatenated streams (width 2 * d_foot)."""
    heads: int = 4
    ffn_factor: int = 2
    """Feed-forward width = ffn_factor * block width."""
    mlp_hidden: int = 128
    frame_differences: bool = True
    """Also embed each foot's change since the previous frame (zero unless the foot is visible in both)."""
    odometry: bool = False
    """Also embed each foot's planted-foot odometry: the planar motion of the camera's floor frame between
    the previous frame and this one if the foot's toe, or its heel, stood still (zero unless the foot is
    visible in both frames; `_odometry`)."""
    imu: bool = False
    """Also take the per-frame IMU summary (`llt_jax._imu`, N_IMU numbers and a valid flag per frame): it
    is embedded and added to the fused streams before the fusion blocks (zero where not valid)."""
    rate_input: bool = False
    """Also take the camera's frame interval in model frames (1 at the model's rate, 2 for a 15 fps camera
    under a 30 fps model, 1.2 for 25 fps; `llt_jax.resampling`): it is embedded and added to the fused
    streams, and the model predicts the motion over that interval from the newest frame, the label at
    the camera's own rate (trained on windows emulated at those rates, `training.data.windows`)."""
    label_scale: tuple[float, float, float] = (1.0, 1.0, 0.05)

    def __post_init__(self):
        if self.d_foot % self.heads:
            raise ValueError(f"LLTConfig: d_foot={self.d_foot} must be a multiple of heads={self.heads}")
        if self.window < 1 or self.foot_layers < 1 or self.fusion_layers < 0:
            raise ValueError(f"LLTConfig: invalid sizes {self}")
        object.__setattr__(self, "label_scale", tuple(float(s) for s in self.label_scale))

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LLTConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"LLTConfig: unknown keys {sorted(unknown)}")
        return cls(**d)


def _lift(a: Array, ndim: int) -> Array:
    """Add leading axes to `a` up to `ndim` (explicit broadcasting; the tests raise on rank promotion)."""
    return jnp.reshape(a, (1,) * (ndim - a.ndim) + a.shape)


def _masked_attention(q: Array, k: Array, v: Array, key_mask: Array | None) -> Array:
    """Scaled dot-product attention. q, k, v: (..., N, H, Dh); key_mask: (..., N) bool or None.

    Logits are filled with `finfo.min` (never -inf, which gives NaN for a fully masked row) and the
    softmax runs in float32 (STYLE.md, "Numerics").
    """
    logits = jnp.einsum("...qhd,...khd->...hqk", q, k).astype(jnp.float32) / np.sqrt(q.shape[-1])
    if key_mask is not None:
        logits = jnp.where(key_mask[..., None, None, :], logits, jnp.finfo(jnp.float32).min)
    weights = jax.nn.softmax(logits, axis=-1).astype(v.dtype)
    return jnp.einsum("...hqk,...khd->...qhd", weights, v)


_SMALL_ROWS = 256


class StackedLinear(nnx.Module):
    """`streams` independent linear maps applied to the stream axis -2: (..., S, d_in) -> (..., S, d_out)."""

    def __init__(self, streams: int, d_in: int, d_out: int, *, rngs: nnx.Rngs):
        init = nnx.initializers.lecun_normal(in_axis=-2, out_axis=-1, batch_axis=(0,))
        self.kernel = nnx.Param(init(rngs.params(), (streams, d_in, d_out), jnp.float32))
        self.bias = nnx.Param(jnp.zeros((streams, d_out), jnp.float32))

    def __call__(self, x: Array) -> Array:
        kernel, bias = self.kernel[...], self.bias[...]
        if int(np.prod(x.shape[:-2])) <= _SMALL_ROWS:
            # Few rows (streaming inference): XLA's CPU batched dot is slow here; plain 2-D dots per stream
            # cost less at batch 1 (benchmarks/model.py measures it). Same parameters, same result.
            ys = [x[..., s, :] @ kernel[s] for s in range(kernel.shape[0])]
            return jnp.stack(ys, axis=-2) + _lift(bias, x.ndim)
        # Many rows (training): the stream axis first and the rows contiguous, one batched dot. XLA:CPU runs
        # this (and its gradient) faster than the einsum "...si,sio->...so" with the stream axis in the
        # middle (benchmarks/model.py measures training throughput). Same parameters, same result.
        streams, d_in, d_out = kernel.shape
        lead = x.shape[:-2]
        xs = jnp.moveaxis(x, -2, 0).reshape(streams, -1, d_in)
        y = jax.lax.dot_general(xs, kernel, (((2,), (1,)), ((0,), (0,))))
        return jnp.moveaxis(y.reshape(streams, *lead, d_out), 0, -2) + _lift(bias, x.ndim)


class StackedLayerNorm(nnx.Module):
    def __init__(self, streams: int, d: int):
        self.scale = nnx.Param(jnp.ones((streams, d), jnp.float32))
        self.bias = nnx.Param(jnp.zeros((streams, d), jnp.float32))

    def __call__(self, x: Array) -> Array:
        mean = jnp.mean(x, axis=-1, keepdims=True)
        var = jnp.mean(jnp.square(x - mean), axis=-1, keepdims=True)
        return (x - mean) * jax.lax.rsqrt(var + 1e-6) * _lift(self.scale[...], x.ndim) + _lift(
            self.bias[...], x.ndim
        )


class Block(nnx.Module):
    """Pre-norm transformer block over time for S parallel streams: (..., N, S, d) -> (..., N, S, d)."""

    def __init__(self, streams: int, d: int, heads: int, ffn_factor: int, *, rngs: nnx.Rngs):
        self.heads = heads
        self.norm1 = StackedLayerNorm(streams, d)
        self.qkv = StackedLinear(streams, d, 3 * d, rngs=rngs)
        self.out = StackedLinear(streams, d, d, rngs=rngs)
        self.norm2 = StackedLayerNorm(streams, d)
        self.ffn_in = StackedLinear(streams, d, ffn_factor * d, rngs=rngs)
        self.ffn_out = StackedLinear(streams, ffn_factor * d, d, rngs=rngs)

    def __call__(self, x: Array, key_mask: Array | None, last_only: bool = False) -> Array:
        """key_mask: (..., N, S) bool (True = attend to this frame) or None. With `last_only` only the last
        frame's query is computed and (..., 1, S, d) returned (what streaming inference needs)."""
        *lead, n, s, d = x.shape
        qkv = self.qkv(self.norm1(x)).reshape(*lead, n, s, 3, self.heads, d // self.heads)
        # Streams become a batch axis of the attention: (..., S, N, H, Dh).
        q, k, v = (jnp.moveaxis(qkv[..., i, :, :], -4, -3) for i in range(3))
        if last_only:  # projecting only this query measured no faster (benchmarks/model_ideas.py)
            q, x, n = q[..., -1:, :, :], x[..., -1:, :, :], 1
        mask = None if key_mask is None else jnp.moveaxis(key_mask, -1, -2)
        y = _masked_attention(q, k, v, mask)
        y = jnp.moveaxis(y, -3, -4).reshape(*lead, n, s, d)
        x = x + self.out(y)
        return x + self.ffn_out(jax.nn.gelu(self.ffn_in(self.norm2(x))))


DIFFERENCE_SCALE = 10.0
"""Frame differences are multiplied by this (a foot in stance moves ~5 cm per frame at 25 fps)."""


def _frame_differences(x: Array, visible: Array) -> tuple[Array, Array]:
    """(features(t) - features(t - 1)) * DIFFERENCE_SCALE where the foot is visible in both frames, else 0,
    and that condition as a 0/1 column. x: (..., N, 2, F) with invisible frames already zero."""
    prev = jnp.concatenate([jnp.zeros_like(x[..., :1, :, :]), x[..., :-1, :, :]], axis=-3)
    prev_vis = jnp.concatenate([jnp.zeros_like(visible[..., :1, :]), visible[..., :-1, :]], axis=-2)
    both = (visible & prev_vis)[..., None]
    return jnp.where(both, (x - prev) * DIFFERENCE_SCALE, 0.0), both.astype(x.dtype)


ODOMETRY_CONTACTS = np.array([[0.15, 0.0, -0.09], [-0.05, 0.0, -0.09]], np.float32)
"""Toe and heel contact points in the foot frame (m; origin at the ankle joint, x toward the toes): a
nominal adult shoe (GAIT-STATS.md: ankle joint 0.117 m and toe joint 0.042 m above the floor when flat)."""
ODOMETRY_SCALE = (10.0, 20.0)
"""Odometry inputs are multiplied by these: displacement (m per frame), turn (rad per frame)."""
N_ODOMETRY = 5


def _odometry(x: Array, visible: Array) -> Array:
    """Planted-foot odometry per foot and frame (DESIGN.md, leg odometry): where a contact point `c` of the
    foot (toe, heel: `ODOMETRY_CONTACTS`) stands still in the world, the camera's floor frame turned by
    `dpsi = psi(t-1) - psi(t)` (psi the foot's yaw in that frame) and moved by `d = p(t-1) - Rz(dpsi) p(t)`
    (p the contact point's position in the frame) between frames t-1 and t. Returns (..., N, 2, 5) =
    (d_toe xy, d_heel xy, dpsi) * `ODOMETRY_SCALE`, zero unless the foot is visible in both frames.
    x: (..., N, 2, 9) features (translation, 6D rotation) with invisible frames zero."""
    R = matrix_from_rot6d(x[..., 3:9])
    psi = safe_arctan2(R[..., 1, 0], R[..., 0, 0])
    contacts = jnp.asarray(ODOMETRY_CONTACTS, x.dtype)
    p = (x[..., None, :3] + jnp.einsum("...ij,cj->...ci", R, contacts))[..., :2]  # (..., N, 2, C, 2)

    psi_prev = jnp.concatenate([jnp.zeros_like(psi[..., :1, :]), psi[..., :-1, :]], axis=-2)
    p_prev = jnp.concatenate([jnp.zeros_like(p[..., :1, :, :, :]), p[..., :-1, :, :, :]], axis=-4)
    vis_prev = jnp.concatenate([jnp.zeros_like(visible[..., :1, :]), visible[..., :-1, :]], axis=-2)
    dpsi = wrap_angle(psi_prev - psi)
    c, s = jnp.cos(dpsi)[..., None], jnp.sin(dpsi)[..., None]
    turned = jnp.stack([c * p[..., 0] - s * p[..., 1], s * p[..., 0] + c * p[..., 1]], -1)
    d = (p_prev - turned).reshape(*p.shape[:-2], -1)
    out = jnp.concatenate([d * ODOMETRY_SCALE[0], dpsi[..., None] * ODOMETRY_SCALE[1]], -1)
    return jnp.where((visible & vis_prev)[..., None], out, 0.0)


def _sinusoid(n: int, d: int) -> np.ndarray:
    """Fixed temporal position encoding (Vaswani et al. 2017), (n, d)."""
    pos = np.arange(n)[:, None]
    freq = np.exp(-np.log(10000.0) * np.arange(0, d, 2) / d)[None, :]
    enc = np.zeros((n, d), np.float32)
    enc[:, 0::2] = np.sin(pos * freq)
    enc[:, 1::2] = np.cos(pos * freq)
    return enc


class LowerLimbTransformer(nnx.Module):
    """features (..., N, 2, 9), visible (..., N, 2) bool -> (..., N, 3) = (v_fwd m/s, v_left m/s, theta rad)."""

    def __init__(self, config: LLTConfig, *, rngs: nnx.Rngs):
        c = config
        self.config = c
        n_in = (2 * N_FEATURES + 1 if c.frame_differences else N_FEATURES) + (N_ODOMETRY if c.odometry else 0)
        self.embed = StackedLinear(2, n_in, c.d_foot, rngs=rngs)
        self.visible_embed = nnx.Param(jnp.zeros((2, c.d_foot), jnp.float32))
        self.position = nnx.Param(jnp.asarray(_sinusoid(c.window, c.d_foot)))
        self.foot_blocks = nnx.List(
            [Block(2, c.d_foot, c.heads, c.ffn_factor, rngs=rngs) for _ in range(c.foot_layers)]
        )
        self.foot_norm = StackedLayerNorm(2, c.d_foot)
        d = 2 * c.d_foot
        if c.imu:
            self.imu_embed = StackedLinear(1, N_IMU + 1, d, rngs=rngs)
        if c.rate_input:
            self.rate_embed = StackedLinear(1, 1, d, rngs=rngs)
        self.fusion_blocks = nnx.List(
            [Block(1, d, c.heads, c.ffn_factor, rngs=rngs) for _ in range(c.fusion_layers)]
        )
        self.fusion_norm = StackedLayerNorm(1, d)
        self.mlp = StackedLinear(1, d, c.mlp_hidden, rngs=rngs)
        self.head = StackedLinear(1, c.mlp_hidden, 3, rngs=rngs)

    def __call__(
        self, features: Array, visible: Array, inputs: ModelInputs | None = None, last_only: bool = False
    ) -> Array:
        """features (..., N, 2, 9) and visible (..., N, 2) -> (..., N, 3). `inputs`: the optional streams
        (`ModelInputs`; None: none of them). With `last_only` the output is (..., 1, 3), the last frame's,
        computed without the other frames' fusion queries and heads (streaming inference; same values as
        the full output's last frame)."""
        inputs = ModelInputs() if inputs is None else inputs
        imu, imu_valid, frame_interval = inputs.imu, inputs.imu_valid, inputs.frame_interval
        c = self.config
        assert features.shape[-3:] == (c.window, 2, N_FEATURES), features.shape
        assert visible.shape == features.shape[:-1], (visible.shape, features.shape)
        visible = visible.astype(bool)
        vis = visible[..., None].astype(jnp.float32)
        # Zero invisible frames' features so that nothing downstream can depend on them.
        x = jnp.where(visible[..., None], features.astype(jnp.float32), 0.0)
        parts = [x]
        if c.frame_differences:
            parts += _frame_differences(x, visible)
        if c.odometry:
            parts.append(_odometry(x, visible))
        x = jnp.concatenate(parts, axis=-1) if len(parts) > 1 else x
        x = self.embed(x)
        x = x + vis * _lift(self.visible_embed[...], x.ndim) + _lift(self.position[...][:, None, :], x.ndim)
        for block in self.foot_blocks:
            x = block(x, visible)
        x = self.foot_norm(x)
        # A foot never visible in the window: its stream carries no information; zero it explicitly.
        seen = jnp.any(visible, axis=-2, keepdims=True)[..., None]
        x = jnp.where(seen, x, 0.0)
        *lead, n, s, d = x.shape
        z = x.reshape(*lead, n, 1, s * d)
        if c.imu:
            if imu is None:
                imu = jnp.zeros((*lead, n, N_IMU), jnp.float32)
                imu_valid = jnp.zeros((*lead, n), bool)
            ok = imu_valid.astype(bool)[..., None]
            u = jnp.concatenate([jnp.where(ok, imu.astype(jnp.float32), 0.0), ok.astype(jnp.float32)], -1)
            z = z + jnp.where(ok[..., None], self.imu_embed(u[..., None, :]), 0.0)
        if c.rate_input:  # 0 at the model's own rate; one embedding per window, added to every frame
            extra = jnp.zeros(lead, jnp.float32) if frame_interval is None else frame_interval - 1.0
            z = z + self.rate_embed(jnp.reshape(extra, (*lead, 1, 1, 1)).astype(jnp.float32))
        blocks = list(self.fusion_blocks)
        if last_only and not blocks:
            z = z[..., -1:, :, :]
        for i, block in enumerate(blocks):
            z = block(z, None, last_only=last_only and i == len(blocks) - 1)
        z = self.fusion_norm(z)
        y = self.head(jax.nn.gelu(self.mlp(z)))[..., 0, :]
        return y * _lift(jnp.asarray(c.label_scale, jnp.float32), y.ndim)


ApplyFn = Callable[..., Array]
"""`apply_fn(params, features, visible, inputs=None, last_only=False)`."""


def init_model(config: LLTConfig, key: Array) -> tuple[ApplyFn, Any]:
    """A fresh model as `(apply_fn, params)`; `params` is a pure nested dict of arrays."""
    return apply_for(config), _init_params(config, key)


@functools.partial(jax.jit, static_argnums=0)
def _init_params(config: LLTConfig, key: Array) -> Any:
    # Jitted: eager initialisation dispatches hundreds of small ops, which is slow on a busy CPU.
    return nnx.to_pure_dict(nnx.state(LowerLimbTransformer(config, rngs=nnx.Rngs(params=key))))


def make_apply(graphdef: nnx.GraphDef) -> ApplyFn:
    """The pure inference function of a split module: `apply_fn(params, features, visible)`."""

    def apply_fn(
        params: Any, features: Array, visible: Array, inputs: ModelInputs | None = None, last_only: bool = False
    ) -> Array:
        return nnx.merge(graphdef, nnx.State(params))(features, visible, inputs, last_only=last_only)

    return apply_fn


def abstract_params(config: LLTConfig) -> tuple[nnx.GraphDef, Any]:
    """Graph and params shapes (`jax.ShapeDtypeStruct`s) of a model of `config`, without computing weights."""
    graphdef, state = nnx.split(nnx.eval_shape(lambda: LowerLimbTransformer(config, rngs=nnx.Rngs(params=0))))
    return graphdef, nnx.to_pure_dict(state)


def count_params(params: Any) -> int:
    return int(sum(np.size(p) for p in jax.tree_util.tree_leaves(params)))


@functools.cache
def apply_for(config: LLTConfig) -> ApplyFn:
    """The one `apply_fn` of every model of `config` in this process: a function that jitted code takes
    as static (the tracker does) is then the same object for every load, and compiles once."""
    graphdef, _ = abstract_params(config)
    return make_apply(graphdef)


_LOADED: dict[tuple, tuple[ApplyFn, Any, LLTConfig]] = {}


def _checkpoint_key(path: pathlib.Path) -> tuple:
    """What identifies a checkpoint's contents on disk: its resolved path and its step folders with their
    modification times (a new or rewritten step gives a new key)."""
    path = path.resolve()
    if not path.exists():
        return (str(path),)
    steps = sorted(p for p in path.iterdir() if p.name.isdigit()) if path.is_dir() else []
    return (str(path), path.stat().st_mtime_ns, *((p.name, p.stat().st_mtime_ns) for p in steps))


def load_model(
    checkpoint: str | pathlib.Path | None = None, imu: bool = False
) -> tuple[ApplyFn, Any, LLTConfig]:
    """`(apply_fn, params, config)` of a trained model; the shipped one when `checkpoint` is None (with
    `imu`, the shipped model with IMU inputs, `IMU_CHECKPOINT`; else the vision-only default).

    `checkpoint` is a directory written by `llt train` (its latest step is used) or a single step
    directory. `apply_fn(params, features (..., N, 2, 9), visible (..., N, 2)) -> (..., N, 3)` is pure:
    `jax.jit(apply_fn)` it once and call that. A checkpoint is read once per process (again only when its
    step folders change on disk), and every model of one config shares one `apply_fn` (`apply_for`), so
    trackers built from it compile their step once.
    """
    from .checkpoint import restore_params  # Orbax loads here, not on `import llt_jax`

    path = (IMU_CHECKPOINT if imu else DEFAULT_CHECKPOINT) if checkpoint is None else pathlib.Path(checkpoint)
    key = _checkpoint_key(path)
    if key not in _LOADED:
        config, params = restore_params(path)
        _LOADED[key] = (apply_for(config), params, config)
    return _LOADED[key]
