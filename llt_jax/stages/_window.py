"""The window stage: a ring buffer of the last N slots of a stream at the model's rate.

Data at another rate than the model's is resampled into the window (`resampling`): frame i adds the slots
in (i - 1, i] at the model's rate (`frame_slots`), each made by `slot_rule` from the frame and the one
before it. The feet's features and the IMU's summary are two instances of this one stage.
"""

from __future__ import annotations

import dataclasses
import fractions
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from ._base import BatchOnly, Signals, Stage, stage, static

NEAREST_SLOT = 0.25
"""A slot within this fraction of a frame interval from a frame that saw the foot, where the other frame
did not, takes that frame's features (else it is invisible)."""


def resampling(fps: float, model_fps: float) -> tuple[int, int]:
    """`(p, q)`: the tracker's window gets p slots at the model's rate for every q frames of data at `fps`,
    `p / q` the ratio `model_fps / fps` as a fraction with a small denominator (up to 16, more for data
    over 16 times the model's rate), within 1 %: (2, 1) at 15 fps for a 30 fps model, (1, 2) at 60 fps,
    (6, 5) at 25 fps, (3, 100) at 1000 fps; (1, 1) where the rates are within 5 % (frame for slot)."""
    ratio = float(model_fps) / float(fps)
    if abs(ratio - 1.0) <= 0.05:
        return 1, 1
    # denominators up to 16 for rates up to the model's; more for faster data, so that p / q stays close
    frac = fractions.Fraction(ratio).limit_denominator(max(16, math.ceil(16.0 / ratio)))
    if frac.numerator == 0 or abs(frac.numerator / frac.denominator / ratio - 1.0) > 0.01:
        raise ValueError(f"cannot resample {fps:g} fps data for a {model_fps:g} fps model")
    return frac.numerator, frac.denominator


def slot_rule(w, prev, prev_visible, this, this_visible):
    """A window slot at fraction w of the way from the previous frame (prev (..., S, F), prev_visible
    (..., S)) to this one: interpolated where both frames saw the foot, else taken from the nearer frame
    where that one saw it (within `NEAREST_SLOT` of it), else invisible; w = 1 is this frame itself.
    w (..., 1) broadcasts against the visibility. Returns (slot (..., S, F), slot_visible (..., S)). The
    trainer's rate emulation (`training.data.windows.emulate_rate`) uses the same rule."""
    own = w >= 1.0  # the frame itself
    near = w >= 1.0 - NEAREST_SLOT  # close enough to this frame to stand for it
    near_prev = w <= NEAREST_SLOT  # ... or to the previous frame
    both = prev_visible & this_visible
    interpolated = prev + (this - prev) * w[..., None]
    from_frame = (own | near) & this_visible
    from_prev = ~own & near_prev & prev_visible
    slot = jnp.where(
        (own | ~both)[..., None],
        jnp.where(from_frame[..., None], this, jnp.where(from_prev[..., None], prev, 0.0)),
        interpolated,
    )
    return slot, jnp.where(own, this_visible, both | from_frame | from_prev)


class WindowState(NamedTuple):
    window: Array
    """Shape: (N, S, F). The last N slots, oldest first (zeros where invisible)."""
    visible: Array
    """Shape: (N, S) bool."""
    last: Array
    """Shape: (S, F). The last frame's own values (the next frame's slots may be resampled from them)."""
    last_visible: Array
    """Shape: (S,) bool."""


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class WindowSeq(BatchOnly):
    """A batch's slots at the model's rate, with N - 1 invisible slots before the first (as the stream
    starts), and where each frame's window ends: frame t's window is `slots[ends[t] + arange(N)]`."""

    slots: Array
    """Shape: (M + N - 1, S, F)."""
    visible: Array
    """Shape: (M + N - 1, S) bool."""
    ends: Array
    """Shape: (T,) int. The first slot of frame t's window."""


@stage
class Window(Stage):
    """Reads the signals `source` (S, F) and `source_visible` (S,) (and the clock's `index`); writes `out`
    (N, S, F) and `out + "_visible"` (N, S): the window after this frame (in a batch, `out` is a
    `WindowSeq`)."""

    name: str = static("window")
    source: str = static("features")
    source_visible: str = static("visible")
    out: str = static("window")
    length: int = static(50)
    streams: int = static(2)
    size: int = static(9)
    upsample: int = static(1)
    """p of `resampling`: the window gets `upsample` slots at the model's rate ..."""
    downsample: int = static(1)
    """... for every `downsample` frames of data."""

    @property
    def max_slots(self) -> int:
        """The most slots one frame adds: ceil(p / q)."""
        return -(-self.upsample // self.downsample)

    def init(self) -> WindowState:
        n, s, f = self.length, self.streams, self.size
        return WindowState(
            window=jnp.zeros((n, s, f), jnp.float32),
            visible=jnp.zeros((n, s), bool),
            last=jnp.zeros((s, f), jnp.float32),
            last_visible=jnp.zeros(s, bool),
        )

    def frame_slots(self, i):
        """(first slot index, number of slots) that frame `i` (int, any shape) adds to the window: slot m
        at the model's rate sits at frame m q / p, and frame i adds the slots in (i - 1, i] (frame 0:
        slot 0). Integer arithmetic, so the step and the batch agree exactly."""
        p, q = self.upsample, self.downsample
        last = (p * i) // q
        first = jnp.where(i > 0, (p * (i - 1)) // q + 1, 0)
        return first, last - first + 1

    def slot_candidates(self, first, i, prev, prev_visible, x, x_visible):
        """The `max_slots` candidate slots (K, S, F), (K, S) that frame `i` may add, from slot `first` on
        (the first `frame_slots` count of them are used), by `slot_rule`."""
        p, q = self.upsample, self.downsample
        m = first + jnp.arange(self.max_slots)
        w = (m * q - (i - 1) * p).astype(x.dtype) / p  # (K,), in (0, 1] for the used slots
        return slot_rule(w[:, None], prev[None], prev_visible[None], x[None], x_visible[None])

    def update(self, state: WindowState, signals: Signals) -> tuple[WindowState, Signals]:
        x, x_visible = signals[self.source], signals[self.source_visible]
        if self.upsample == self.downsample:
            window = jnp.concatenate([state.window[1:], x[None]], 0)
            visible = jnp.concatenate([state.visible[1:], x_visible[None]], 0)
        else:
            i = signals["index"]
            first, count = self.frame_slots(i)
            slots, slots_visible = self.slot_candidates(
                first, i, state.last, state.last_visible, x, x_visible
            )
            n = self.length
            window = jax.lax.dynamic_slice_in_dim(jnp.concatenate([state.window, slots], 0), count, n, 0)
            visible = jax.lax.dynamic_slice_in_dim(
                jnp.concatenate([state.visible, slots_visible], 0), count, n, 0
            )
        new = WindowState(window=window, visible=visible, last=x, last_visible=x_visible)
        return new, {**signals, self.out: window, self.out + "_visible": visible}

    def batch(self, signals: Signals, chunk: int) -> Signals:
        """Every frame's slots at global slot indices (what stepping writes), padded as the stream starts."""
        x, x_visible = signals[self.source], signals[self.source_visible]
        T = x.shape[0]
        if self.upsample == self.downsample:
            slots, slots_visible, ends = x, x_visible, jnp.arange(T)
        else:
            p, q = self.upsample, self.downsample
            i = jnp.arange(T)
            first, count = self.frame_slots(i)
            prev = jnp.concatenate([jnp.zeros_like(x[:1]), x[:-1]], 0)
            prev_visible = jnp.concatenate([jnp.zeros_like(x_visible[:1]), x_visible[:-1]], 0)
            cand, cand_visible = jax.vmap(self.slot_candidates)(first, i, prev, prev_visible, x, x_visible)
            M = (p * (T - 1)) // q + 1
            k = jnp.arange(self.max_slots)
            index = jnp.where(k[None] < count[:, None], first[:, None] + k[None], M)  # M: unused, dropped
            slots = jnp.zeros((M, *x.shape[1:]), x.dtype).at[index].set(cand, mode="drop")
            slots_visible = (
                jnp.zeros((M, *x_visible.shape[1:]), bool).at[index].set(cand_visible, mode="drop")
            )
            ends = (p * i) // q
        pad = lambda a: jnp.concatenate([jnp.zeros((self.length - 1, *a.shape[1:]), a.dtype), a], 0)
        return {**signals, self.out: WindowSeq(pad(slots), pad(slots_visible), ends)}
