"""Where the tracker's per-frame step spends its time at batch 1 (issue 17: profile before changing).

    .venv/bin/python benchmarks/step_profile.py [--calls 2000] [--rounds 5]

Each stage of the tracker's chain (`llt_jax.stages`: clock, floor, fits, window, llt, trunk, extrapolate,
plant_feet, ik) is jitted on its own (its `update`, with the stage's arrays as constants as
`StreamingTracker` does, on the state and the signals it gets in a warm step), and called on the same
frame over and over (the result fetched to the host each time, as a live loop does); `dispatch` is a
jitted function that returns the state it is given (the overhead of a call that takes and returns the
tracker's state, without computing); `step` the whole step. The rounds interleave the parts (medians of the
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
import numpy as np  # noqa: E402

import llt_jax as L  # noqa: E402
from llt_jax.stages import run_step  # noqa: E402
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
    frame = (m[200].astype(np.float32), v[200], n[200].astype(np.float32), np.float32(t[200] - t[0]))
    markers, visible, normal, now = frame

    # the signals each stage gets in this frame's step, from running the chain once on the host
    signals = {"markers": markers, "marker_visible": visible, "floor_normal_camera": normal, "time": now}
    parts = {"dispatch": (jax.jit(lambda s, *_: s), (state, *frame))}
    for stage in tracker.stages:
        stage_state = state.stages[stage.name]
        parts[stage.name] = (
            jax.jit(functools.partial(type(stage).update, stage)),
            (stage_state, dict(signals)),
        )
        _, signals = run_step([stage], [stage_state], signals)
    step = L.StreamingTracker(tracker)._step
    parts["step"] = (step, (state, *frame))
    for fn, a in parts.values():  # compile and warm
        _time(fn, a, 20)
    rounds: dict[str, list[float]] = {k: [] for k in parts}
    for r in range(args.rounds):
        for name, (fn, a) in parts.items():
            rounds[name].append(_time(fn, a, args.calls))
        print(f"round {r + 1}: " + ", ".join(f"{k} {v[-1]:.3f}" for k, v in rounds.items()), flush=True)
    figures = {f"{k}_ms": float(np.median(v)) for k, v in rounds.items()}
    names = [s.name for s in tracker.stages]
    figures["stages_sum_ms"] = float(sum(figures[f"{k}_ms"] for k in names))
    figures["step_fusions"], figures["step_instructions"] = hlo_counts(step, state, *frame)
    llt, llt_args = parts["llt"]
    figures["model_fusions"], figures["model_instructions"] = hlo_counts(llt, *llt_args)
    print(
        f"step {figures['step_ms']:.3f} ms; its stages jitted apart: "
        + ", ".join(f"{k} {figures[k + '_ms']:.3f}" for k in names)
        + f" (sum {figures['stages_sum_ms']:.3f}; each includes its call's own overhead, which grows with the "
        f"arrays passed: returning the whole state costs {figures['dispatch_ms']:.3f}); "
        f"the step's HLO: {figures['step_fusions']} fusions in {figures['step_instructions']} instructions"
    )
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
