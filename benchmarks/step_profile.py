"""Where the tracker's per-frame step spends its time at batch 1 (issue 17: profile before changing).

    .venv/bin/python benchmarks/step_profile.py [--calls 2000] [--rounds 5]

Each part of `llt_jax._tracker._step` is jitted on its own, with the tracker's arrays as constants as
`StreamingTracker` does, and called on the same frame over and over (the result fetched to the host each
time, as a live loop does): `dispatch` is a jitted function that returns the state it is given (the
overhead of a call that takes and returns the tracker's state, without computing); `fit` the rigid fits of both feet and their
features; `window` pushing them into the window; `model` the LLT's last frame; `legs` the extrapolation,
the contact lock and the IK; `step` the whole step. The rounds interleave the parts (medians of the
rounds' medians), so that a change in the machine's speed hits every part alike. The compiled step's
optimised HLO is counted too: its fusions (kernels XLA runs one after another) and other instructions.

The last line is one JSON object of the figures (ms per call; `step_fusions`, `step_instructions`).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import re
import sys
import time

sys.path = [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import llt_jax as L  # noqa: E402
from llt_jax import _tracker as T  # noqa: E402
from llt_jax._streaming import _constant_step  # noqa: E402
from training.app.track import tracker_for  # noqa: E402
from training.data.simulated import simulate_session  # noqa: E402


def _time(fn, args, calls: int) -> float:
    """Median milliseconds of `calls` calls of fn(*args), each fetched to the host."""
    ms = np.empty(calls)
    for i in range(calls):
        a = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ms[i] = 1e3 * (time.perf_counter() - a)
    return float(np.median(ms))


def hlo_counts(jitted, *args) -> tuple[int, int]:
    """(fusions, instructions) in the entry computation of the optimised HLO of jitted(*args)."""
    text = jitted.lower(*args).compile().as_text()
    entry = text[text.index("ENTRY") :]
    entry = entry[: entry.index("\n}")]
    lines = [ln for ln in entry.splitlines()[1:] if "=" in ln]
    fusions = sum(1 for ln in lines if re.search(r"\bfusion\(|kind=k", ln))
    return fusions, len(lines)


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--calls", type=int, default=2000, help="calls per part and round")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()

    session = simulate_session(3, 0.5)
    tracker = tracker_for(session, None)
    stream = L.StreamingTracker(tracker)
    m, v, n, t = (session[k] for k in ("markers", "marker_visible", "floor_normal_camera", "timestamps"))
    for i in range(200):  # a warm state: a full window, feet seen, the IK converged
        stream.push_markers(m[i], v[i], n[i], t[i])
    state = stream.state
    frame = T._canonical(m[200], v[200], n[200], t[200] - t[0])
    markers, visible, normal, now = frame

    dispatch = jax.jit(lambda s, *_: s)
    fit = jax.jit(functools.partial(T._features, tracker))
    push = jax.jit(functools.partial(T._push, tracker))
    model = jax.jit(
        lambda w, wv: tracker.apply_fn(
            tracker.params, w[None], wv[None], last_only=True, **tracker.model_inputs()
        )
    )
    legs = jax.jit(functools.partial(T._legs, tracker))
    step = _constant_step(tracker)

    features, fvis, _, T_camera_foot = fit(markers, visible, normal)
    window, window_visible = push(
        state.frames, state.features, state.visible, state.last_features, state.last_visible, features, fvis
    )
    T_world_waist = jnp.eye(4, dtype=jnp.float32)
    parts = {
        "dispatch": (dispatch, (state, *frame)),
        "fit": (fit, (markers, visible, normal)),
        "window": (
            push,
            (
                state.frames,
                state.features,
                state.visible,
                state.last_features,
                state.last_visible,
                features,
                fvis,
            ),
        ),
        "model": (model, (window, window_visible)),
        "legs": (
            legs,
            (state.extrapolation, state.contact, state.q, T_camera_foot, fvis, now, T_world_waist),
        ),
        "step": (step, (state, *frame)),
    }
    for fn, a in parts.values():  # compile and warm
        _time(fn, a, 20)
    rounds: dict[str, list[float]] = {k: [] for k in parts}
    for r in range(args.rounds):
        for name, (fn, a) in parts.items():
            rounds[name].append(_time(fn, a, args.calls))
        print(f"round {r + 1}: " + ", ".join(f"{k} {v[-1]:.3f}" for k, v in rounds.items()), flush=True)
    figures = {f"{k}_ms": float(np.median(v)) for k, v in rounds.items()}
    figures["parts_sum_ms"] = float(sum(figures[f"{k}_ms"] for k in ("fit", "window", "model", "legs")))
    figures["step_fusions"], figures["step_instructions"] = hlo_counts(step, state, *frame)
    figures["model_fusions"], figures["model_instructions"] = hlo_counts(model, window, window_visible)
    print(
        f"step {figures['step_ms']:.3f} ms; its parts jitted apart: fit {figures['fit_ms']:.3f}, window "
        f"{figures['window_ms']:.3f}, model {figures['model_ms']:.3f}, legs {figures['legs_ms']:.3f} "
        f"(sum {figures['parts_sum_ms']:.3f}; each includes its call's own overhead, which grows with the "
        f"arrays passed: returning the whole state costs {figures['dispatch_ms']:.3f}); "
        f"the step's HLO: {figures['step_fusions']} fusions in {figures['step_instructions']} instructions"
    )
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
