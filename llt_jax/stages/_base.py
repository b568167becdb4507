"""Stages and their composition: the tracker's per-frame pipeline as `(init, update)` pairs.

A stage is a frozen pytree dataclass (its arrays are data, its sizes and switches static) with

- `name`: a class attribute, the key of its state in `TrackerState` and of its place in the chain;
- `init(self)`: its state before the first frame, a pytree of fixed shapes (`()` for a stateless stage);
- `update(self, state, signals)`: one frame. `signals` is a dict of this frame's arrays (the frame's
  inputs, and what the stages before it wrote); the stage returns its new state and the dict with what
  it adds or replaces;
- `batch(self, signals, chunk)` (optional): the same over a whole recording at once, every signal with a
  leading time axis (vectorised; the LLT over `chunk` windows at a time). A stage without it is run by
  `run_batch` in a `lax.scan` of its `update`, fused with its stateful neighbours into one scan.

As optax's `chain` composes gradient transformations, `run_step` composes the stages of one frame and
`run_batch` runs the same stage functions over a recording, so the stream and the batch agree by
construction (and tests/test_tracker.py checks it). An optional sensor is a stage present or absent; a
stage reads what it needs by key, and where a key is optional (a heading measurement) it looks whether an
earlier stage wrote it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import jax

Signals = dict[str, Any]
"""One frame's named arrays (leading time axis in a batch)."""


def static(default: Any = dataclasses.MISSING) -> Any:
    """A static (hashable, compile-time) field of a stage."""
    return dataclasses.field(default=default, metadata={"static": True})


def stage(cls: type) -> type:
    """Class decorator: a frozen dataclass registered as a pytree (fields data unless `static()`)."""
    return jax.tree_util.register_dataclass(dataclasses.dataclass(frozen=True)(cls))


class Stage:
    """The protocol of a stage (see the module docstring); subclasses are `@stage` dataclasses."""

    name: ClassVar[str] = "stage"

    def init(self) -> Any:
        return ()

    def update(self, state: Any, signals: Signals) -> tuple[Any, Signals]:
        raise NotImplementedError

    # `batch(self, signals, chunk) -> signals`: optional, see the module docstring.


class BatchOnly:
    """Marks a signal that a stage's `batch` writes without a per-frame time axis (the window stage's
    slots): it is not sliced frame by frame when later stages are scanned."""

    per_frame: ClassVar[bool] = False


def init_states(stages: Sequence[Stage]) -> tuple:
    return tuple(s.init() for s in stages)


def run_step(stages: Sequence[Stage], states: Sequence[Any], signals: Signals) -> tuple[tuple, Signals]:
    """One frame through every stage in order: (new states, the frame's signals)."""
    signals = dict(signals)
    new = []
    for s, state in zip(stages, states, strict=True):
        state, signals = s.update(state, signals)
        new.append(state)
    return tuple(new), signals


def _scanned(run: Sequence[Stage], signals: Signals) -> Signals:
    """A run of stages without `batch`, in one `lax.scan` over the frames from their initial states."""
    frames = {k: v for k, v in signals.items() if getattr(v, "per_frame", True)}
    fixed = {k: v for k, v in signals.items() if k not in frames}

    def body(states, x):
        states, out = run_step(run, states, {**fixed, **x})
        return states, {k: v for k, v in out.items() if k not in fixed}

    _, out = jax.lax.scan(body, init_states(run), frames)
    return {**signals, **out}


def run_batch(stages: Sequence[Stage], signals: Signals, chunk: int) -> Signals:
    """A whole recording through every stage: each stage's `batch` where it has one, else its `update`
    scanned (consecutive such stages in one scan). Signals have a leading time axis."""
    signals = dict(signals)
    run: list[Stage] = []
    for s in stages:
        batch = getattr(s, "batch", None)
        if batch is None:
            run.append(s)
            continue
        if run:
            signals, run = _scanned(run, signals), []
        signals = batch(signals, chunk)
    return _scanned(run, signals) if run else signals


def find(stages: Sequence[Stage], name: str) -> int | None:
    """The index of the stage called `name`, None where there is none."""
    return next((i for i, s in enumerate(stages) if s.name == name), None)


def check_names(stages: Sequence[Stage]) -> None:
    names = [s.name for s in stages]
    if len(set(names)) != len(names):
        raise ValueError(f"stage names must be unique, got {names}")


def as_mapping(stages: Sequence[Stage], states: Sequence[Any]) -> Mapping[str, Any]:
    return {s.name: st for s, st in zip(stages, states, strict=True)}


class Stateless(Stage):
    """A stage without state whose `update` broadcasts over a leading time axis: its batch is its update."""

    def update(self, state: Any, signals: Signals) -> tuple[Any, Signals]:
        return state, self(signals)

    def __call__(self, signals: Signals) -> Signals:
        raise NotImplementedError

    def batch(self, signals: Signals, chunk: int) -> Signals:
        return self(signals)
